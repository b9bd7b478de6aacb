//! Screen panels: size, the dark panel's diffuse return, IR transmittance, and the specular
//! pattern each panel's pixel structure gives its highlight (paper, section 3.1 and Fig. 2).

use serde::{Deserialize, Serialize};

use super::lobe::{Blob, Lattice, Lobe};

/// The panel presets of `tof-physics.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PanelPreset {
    /// ZTE AXON20: strong, wide vertical streak.
    Axon20,
    /// ZTE AXON30: a wider, stronger vertical streak with a faint horizontal one.
    Axon30,
    /// ZTE AXON40: the most compact pattern.
    Axon40,
    /// Xiaomi MIX4: a large, strong lattice of spots.
    Mix4,
    /// Samsung Fold4 (inner screen, nearly square): a large cross and lattice.
    Fold4,
    /// A 65-inch translucent TV (the field study's screen).
    Tv65,
}

impl PanelPreset {
    /// Every preset.
    pub const ALL: [PanelPreset; 6] = [
        PanelPreset::Axon20,
        PanelPreset::Axon30,
        PanelPreset::Axon40,
        PanelPreset::Mix4,
        PanelPreset::Fold4,
        PanelPreset::Tv65,
    ];
    /// The five phones.
    pub const PHONES: [PanelPreset; 5] = [
        PanelPreset::Axon20,
        PanelPreset::Axon30,
        PanelPreset::Axon40,
        PanelPreset::Mix4,
        PanelPreset::Fold4,
    ];

    /// The name used on the command line and in truth files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Axon20 => "axon20",
            Self::Axon30 => "axon30",
            Self::Axon40 => "axon40",
            Self::Mix4 => "mix4",
            Self::Fold4 => "fold4",
            Self::Tv65 => "tv65",
        }
    }

    /// Parses a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether this is the TV (scanned from metres rather than 60 cm).
    pub fn is_tv(self) -> bool {
        self == Self::Tv65
    }

    /// The panel's parameters.
    pub fn panel(self) -> Panel {
        // Slopes: 0.1 is about 5.7 degrees off the mirror direction. Peaks: albedo
        // equivalents (1 = a white Lambertian surface seen head-on).
        let edge_spot = |cx: f64, cy: f64, peak: f64| Blob::round(cx, cy, 0.0045, peak);
        match self {
            Self::Axon20 => Panel {
                width_m: 0.152,
                height_m: 0.070,
                bezel_m: 0.003,
                diffuse_albedo: 0.035,
                base_transmittance: 0.02,
                region_transmittance: 0.35,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.018, 3.0),
                        Blob::round(0.0, 0.0, 0.06, 0.06),
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.012,
                            sy: 0.30,
                            peak: 0.55,
                        },
                        Blob {
                            cx: 0.06,
                            cy: 0.0,
                            sx: 0.006,
                            sy: 0.20,
                            peak: 0.15,
                        },
                        Blob {
                            cx: -0.06,
                            cy: 0.0,
                            sx: 0.006,
                            sy: 0.20,
                            peak: 0.15,
                        },
                        edge_spot(0.03, 0.28, 0.6),
                        edge_spot(-0.03, -0.28, 0.6),
                        edge_spot(0.0, 0.33, 0.35),
                    ],
                    lattices: vec![],
                },
            },
            Self::Axon30 => Panel {
                width_m: 0.153,
                height_m: 0.071,
                bezel_m: 0.003,
                diffuse_albedo: 0.03,
                base_transmittance: 0.02,
                region_transmittance: 0.32,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.018, 3.0),
                        Blob::round(0.0, 0.0, 0.06, 0.06),
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.02,
                            sy: 0.35,
                            peak: 0.7,
                        },
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.25,
                            sy: 0.01,
                            peak: 0.1,
                        },
                        edge_spot(0.0, 0.34, 0.7),
                        edge_spot(0.05, 0.30, 0.5),
                        edge_spot(-0.05, -0.30, 0.5),
                        edge_spot(0.0, -0.36, 0.4),
                    ],
                    lattices: vec![],
                },
            },
            Self::Axon40 => Panel {
                width_m: 0.156,
                height_m: 0.072,
                bezel_m: 0.0025,
                diffuse_albedo: 0.03,
                base_transmittance: 0.02,
                region_transmittance: 0.38,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.015, 2.5),
                        Blob::round(0.0, 0.0, 0.04, 0.04),
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.006,
                            sy: 0.05,
                            peak: 0.2,
                        },
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.05,
                            sy: 0.006,
                            peak: 0.2,
                        },
                        edge_spot(0.05, 0.0, 0.35),
                        edge_spot(-0.05, 0.0, 0.35),
                        edge_spot(0.0, 0.055, 0.3),
                    ],
                    lattices: vec![],
                },
            },
            Self::Mix4 => Panel {
                width_m: 0.154,
                height_m: 0.071,
                bezel_m: 0.003,
                diffuse_albedo: 0.04,
                base_transmittance: 0.02,
                region_transmittance: 0.30,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.025, 3.5),
                        Blob::round(0.0, 0.0, 0.08, 0.08),
                        edge_spot(0.21, 0.07, 0.8),
                        edge_spot(-0.21, -0.07, 0.8),
                        edge_spot(0.07, 0.21, 0.7),
                    ],
                    lattices: vec![Lattice {
                        gx: 0.07,
                        gy: 0.07,
                        orders: 3,
                        spot: 0.008,
                        peak: 0.55,
                        decay: 0.7,
                    }],
                },
            },
            Self::Fold4 => Panel {
                width_m: 0.180,
                height_m: 0.150,
                bezel_m: 0.004,
                diffuse_albedo: 0.04,
                base_transmittance: 0.02,
                region_transmittance: 0.30,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.028, 3.5),
                        Blob::round(0.0, 0.0, 0.09, 0.08),
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.015,
                            sy: 0.40,
                            peak: 0.6,
                        },
                        Blob {
                            cx: 0.0,
                            cy: 0.0,
                            sx: 0.40,
                            sy: 0.015,
                            peak: 0.6,
                        },
                        edge_spot(0.27, 0.0, 0.9),
                        edge_spot(-0.27, 0.18, 0.8),
                        edge_spot(0.09, -0.24, 0.8),
                    ],
                    lattices: vec![Lattice {
                        gx: 0.09,
                        gy: 0.06,
                        orders: 3,
                        spot: 0.01,
                        peak: 0.45,
                        decay: 0.75,
                    }],
                },
            },
            Self::Tv65 => Panel {
                width_m: 1.430,
                height_m: 0.805,
                bezel_m: 0.012,
                diffuse_albedo: 0.04,
                // The field study's screen is translucent all over.
                base_transmittance: 0.30,
                region_transmittance: 0.30,
                lobe: Lobe {
                    blobs: vec![
                        Blob::round(0.0, 0.0, 0.012, 1.8),
                        Blob::round(0.0, 0.0, 0.04, 0.03),
                        edge_spot(0.15, 0.0, 0.25),
                        edge_spot(0.0, -0.15, 0.25),
                    ],
                    lattices: vec![Lattice {
                        gx: 0.05,
                        gy: 0.05,
                        orders: 2,
                        spot: 0.004,
                        peak: 0.15,
                        decay: 0.6,
                    }],
                },
            },
        }
    }
}

impl std::fmt::Display for PanelPreset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A screen panel. The active area is centred on the world origin in the plane `z = 0`, its
/// normal pointing at the viewer (`-z`); u runs along `+x`, v along `+y` (world down).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Panel {
    /// Active area width, metres.
    pub width_m: f64,
    /// Active area height, metres.
    pub height_m: f64,
    /// Width of the dark frame around it, metres.
    pub bezel_m: f64,
    /// Diffuse albedo of the dark panel (a few percent).
    pub diffuse_albedo: f64,
    /// One-way IR transmittance outside translucent regions.
    pub base_transmittance: f64,
    /// One-way IR transmittance of translucent regions (tens of percent).
    pub region_transmittance: f64,
    /// The specular pattern of the panel's highlight.
    pub lobe: Lobe,
}
