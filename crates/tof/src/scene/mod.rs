//! The scene a simulated scan looks at: a screen panel with translucent regions and hidden
//! cameras behind them, a wall behind the screen, ambient light, a protector and content.
//!
//! Layout:
//! - [`lobe`]: closed-form specular lobes in slope space;
//! - [`panel`]: panel presets and their pixel-structure patterns;
//! - [`wall`]: wall materials;
//! - [`protector`]: screen protectors;
//! - [`content`]: what the screen shows.
//!
//! World frame: the screen's active area is centred on the origin in the plane `z = 0`,
//! facing `-z`; `x` runs to the right along the screen, `y` down; the wall is behind the
//! screen at `z > 0`; the sensor moves at `z < 0`.

pub mod content;
pub mod lobe;
pub mod panel;
pub mod protector;
pub mod wall;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use content::Content;
pub use panel::{Panel, PanelPreset};
pub use protector::Protector;
pub use wall::WallMaterial;

use crate::seeded_rng::SeededRng;
use crate::truth::{TruthCamera, TruthRegion, TruthScreen};

/// The lens and field of view of the 18 field-study cameras (paper, Fig. 19); camera 5's
/// field of view is not given, so it takes 90 degrees.
pub const FIELD_STUDY_CAMERAS: [(f64, f64); 18] = [
    (10.0, 140.0),
    (9.0, 150.0),
    (4.0, 140.0),
    (3.0, 150.0),
    (1.0, 90.0),
    (12.0, 160.0),
    (3.0, 65.0),
    (1.0, 63.0),
    (1.0, 60.0),
    (1.0, 60.0),
    (10.0, 160.0),
    (1.0, 63.0),
    (9.0, 160.0),
    (1.0, 78.0),
    (1.0, 78.0),
    (1.0, 62.0),
    (3.0, 75.0),
    (5.0, 120.0),
];

/// A camera asked for; what is left out is drawn from the seed.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraPlacement {
    /// Position on the screen, `(u, v)` in `[0, 1]^2`.
    pub screen_uv: Option<[f64; 2]>,
    /// Lens diameter, millimetres.
    pub lens_diameter_mm: Option<f64>,
    /// Full field of view, degrees.
    pub fov_deg: Option<f64>,
    /// Depth of the lens behind the surface, millimetres.
    pub depth_mm: Option<f64>,
}

impl CameraPlacement {
    /// Field-study camera `id` (1-based, as in the paper).
    pub fn field_study(id: usize) -> Option<Self> {
        let (lens, fov) = *FIELD_STUDY_CAMERAS.get(id.checked_sub(1)?)?;
        Some(Self {
            lens_diameter_mm: Some(lens),
            fov_deg: Some(fov),
            ..Self::default()
        })
    }
}

/// A translucent window in the panel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TranslucentRegion {
    /// Centre on the screen.
    pub screen_uv: [f64; 2],
    /// Diameter, metres.
    pub diameter_m: f64,
    /// One-way IR transmittance.
    pub transmittance: f64,
    /// Retro-reflective gain of its surface (the small first reflection of Observation 1),
    /// relative to a white Lambertian disc of its size: about the dark panel's albedo, on a
    /// smooth patch (0.03 to 0.06).
    pub surface_retro_gain: f64,
}

/// A camera hidden behind the screen: a cat-eye retro-reflector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HiddenCamera {
    /// Position on the screen of the lens centre.
    pub screen_uv: [f64; 2],
    /// Lens aperture diameter, metres.
    pub lens_diameter_m: f64,
    /// Full field-of-view angle, degrees (60 to 160).
    pub fov_deg: f64,
    /// Depth of the lens behind the surface, metres.
    pub depth_m: f64,
    /// Optical axis, unit vector pointing out of the screen (about `-z`).
    pub axis: [f64; 3],
    /// Effective cat-eye gain of lens and chip (IR-cut filter and chip reflectivity
    /// included), relative to a white Lambertian disc of the lens's size seen head-on:
    /// 5 to 180 (see [`cat_eye_gain`]).
    pub retro_gain: f64,
    /// The translucent region in front of it.
    pub region: usize,
}

/// The smallest cat-eye gain [`cat_eye_gain`] draws.
pub const CAT_EYE_GAIN_MIN: f64 = 5.0;
/// The largest cat-eye gain [`cat_eye_gain`] draws.
pub const CAT_EYE_GAIN_MAX: f64 = 180.0;

/// The cat-eye gain of a hidden camera for a uniform draw `u` in `[0, 1)`: log-uniform
/// between [`CAT_EYE_GAIN_MIN`] and [`CAT_EYE_GAIN_MAX`].
///
/// A lens focuses the sensor's light onto the chip and its IR-cut filter, which send a share
/// `rho` of it back through the lens into a narrow cone of half-angle `theta` about the
/// incoming direction (solid angle `pi theta^2`). A white Lambertian disc of the same area
/// spreads its return over `pi` steradians (cosine-weighted), so the cat eye returns
/// `rho / theta^2` times as much towards the sensor. With `rho` from 0.1 (a bare chip) to
/// 0.5 (an IR-cut filter at the sensor's 850 to 940 nm) and `theta` from 8 down to 3
/// degrees (defocus of a source at tens of centimetres, aberrations, the few centimetres
/// between the sensor's emitter and its lens), that runs from about 5 to about 180: much
/// stronger than a diffuse return of the same area, as LAPD's detector and the paper's
/// masking observation both rely on. One draw, so a scene's other draws are those of the
/// same seed before.
pub fn cat_eye_gain(u: f64) -> f64 {
    let (lo, hi) = (CAT_EYE_GAIN_MIN.ln(), CAT_EYE_GAIN_MAX.ln());
    (lo + u.clamp(0.0, 1.0) * (hi - lo)).exp()
}

/// Everything a frame is rendered from, besides the sensor and its pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The preset the panel came from.
    pub preset: PanelPreset,
    /// The panel.
    pub panel: Panel,
    /// The wall material.
    pub wall: WallMaterial,
    /// Distance of the wall behind the screen plane, metres.
    pub wall_distance_m: f64,
    /// Distance behind a glass wall of the surface seen through it, metres.
    pub behind_glass_m: f64,
    /// Ambient light, lux.
    pub ambient_lux: f64,
    /// Screen protector, if any.
    pub protector: Option<Protector>,
    /// Screen content.
    pub content: Content,
    /// Translucent regions (one per camera, then decoys without a camera).
    pub regions: Vec<TranslucentRegion>,
    /// Hidden cameras.
    pub cameras: Vec<HiddenCamera>,
    /// Extra path inside a camera, lens to chip and back, metres.
    pub internal_path_m: f64,
    /// Seed of textures and content.
    pub texture_seed: u64,
}

/// How to build a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    /// Panel preset.
    pub preset: PanelPreset,
    /// Wall material.
    pub wall: WallMaterial,
    /// Ambient light, lux (darkness 5, low 150, medium 550, sunlight 2800).
    pub ambient_lux: f64,
    /// Protector.
    pub protector: Option<Protector>,
    /// Content.
    pub content: Content,
    /// Number of hidden cameras.
    pub cameras: usize,
    /// Placements for the first cameras; the rest are drawn.
    pub placements: Vec<CameraPlacement>,
    /// Translucent regions without a camera behind them.
    pub decoy_regions: usize,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            preset: PanelPreset::Axon40,
            wall: WallMaterial::Paper,
            ambient_lux: 150.0,
            protector: None,
            content: Content::Off,
            cameras: 1,
            placements: vec![],
            decoy_regions: 0,
        }
    }
}

impl Scene {
    /// Builds the scene of `config`, drawing what it leaves open from `seed`.
    pub fn build(config: &SceneConfig, seed: u64) -> Self {
        let mut rng = SeededRng::new(seed, &[0x5CE4E]);
        let panel = config.preset.panel();
        let tv = config.preset.is_tv();
        let mut regions = Vec::new();
        let mut cameras = Vec::new();
        let mut taken: Vec<[f64; 2]> = Vec::new();
        let min_gap_m = if tv { 0.12 } else { 0.02 };
        let total = config.cameras.max(config.placements.len());
        for k in 0..total + config.decoy_regions {
            let is_camera = k < total;
            let placement = config.placements.get(k).copied().unwrap_or_default();
            let uv = placement
                .screen_uv
                .unwrap_or_else(|| draw_uv(&mut rng, &panel, &taken, min_gap_m));
            taken.push(uv);
            let lens_mm = placement.lens_diameter_mm.unwrap_or_else(|| {
                if tv {
                    FIELD_STUDY_CAMERAS[(rng.uniform() * 18.0) as usize % 18].0
                } else {
                    rng.range(1.0, 3.5)
                }
            });
            let fov = placement.fov_deg.unwrap_or_else(|| {
                if tv {
                    rng.range(60.0, 160.0)
                } else {
                    rng.range(60.0, 90.0)
                }
            });
            let depth_mm = placement.depth_mm.unwrap_or_else(|| {
                if tv {
                    rng.range(5.0, 30.0)
                } else {
                    rng.range(1.0, 4.0)
                }
            });
            let window_mm = if tv {
                lens_mm + 6.0
            } else {
                (lens_mm + rng.range(0.8, 1.8)).min(5.0).max(lens_mm)
            };
            regions.push(TranslucentRegion {
                screen_uv: uv,
                diameter_m: window_mm / 1000.0,
                transmittance: panel.region_transmittance * rng.range(0.85, 1.15),
                surface_retro_gain: rng.range(0.03, 0.06),
            });
            if is_camera {
                // Cameras are mounted facing out, within a few degrees of the normal.
                let tilt_x = rng.normal() * 3f64.to_radians();
                let tilt_y = rng.normal() * 3f64.to_radians();
                let axis = Vector3::new(tilt_x.sin(), tilt_y.sin(), -1.0).normalize();
                cameras.push(HiddenCamera {
                    screen_uv: uv,
                    lens_diameter_m: lens_mm / 1000.0,
                    fov_deg: fov,
                    depth_m: depth_mm / 1000.0,
                    axis: [axis.x, axis.y, axis.z],
                    retro_gain: cat_eye_gain(rng.uniform()),
                    region: regions.len() - 1,
                });
            }
        }
        Self {
            preset: config.preset,
            panel,
            wall: config.wall,
            wall_distance_m: if tv { 0.08 } else { rng.range(0.15, 0.30) },
            behind_glass_m: 1.2,
            ambient_lux: config.ambient_lux,
            protector: config.protector,
            content: config.content,
            regions,
            cameras,
            internal_path_m: 0.003,
            texture_seed: rng.next_u64(),
        }
    }

    /// The world point of screen position `uv` on the surface.
    pub fn screen_point(&self, uv: [f64; 2]) -> Vector3<f64> {
        Vector3::new(
            (uv[0] - 0.5) * self.panel.width_m,
            (uv[1] - 0.5) * self.panel.height_m,
            0.0,
        )
    }

    /// The screen position of a world point on (or projected onto) the surface.
    pub fn screen_uv(&self, p: &Vector3<f64>) -> [f64; 2] {
        [
            p.x / self.panel.width_m + 0.5,
            p.y / self.panel.height_m + 0.5,
        ]
    }

    /// The lens centre of a camera, world metres.
    pub fn camera_position(&self, cam: &HiddenCamera) -> Vector3<f64> {
        self.screen_point(cam.screen_uv) + Vector3::new(0.0, 0.0, cam.depth_m)
    }

    /// The screen's active area as the truth file gives it.
    pub fn truth_screen(&self) -> TruthScreen {
        let corners = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]].map(|uv| {
            let p = self.screen_point(uv);
            [p.x, p.y, p.z]
        });
        TruthScreen {
            corners_m: corners,
            width_m: self.panel.width_m,
            height_m: self.panel.height_m,
        }
    }

    /// The cameras as the truth file gives them.
    pub fn truth_cameras(&self) -> Vec<TruthCamera> {
        self.cameras
            .iter()
            .map(|c| {
                let p = self.camera_position(c);
                TruthCamera {
                    position_m: [p.x, p.y, p.z],
                    screen_uv: c.screen_uv,
                    lens_diameter_mm: c.lens_diameter_m * 1000.0,
                    fov_deg: c.fov_deg,
                    depth_behind_surface_mm: c.depth_m * 1000.0,
                }
            })
            .collect()
    }

    /// The translucent regions as the truth file gives them.
    pub fn truth_regions(&self) -> Vec<TruthRegion> {
        self.regions
            .iter()
            .enumerate()
            .map(|(k, r)| TruthRegion {
                screen_uv: r.screen_uv,
                diameter_mm: r.diameter_m * 1000.0,
                transmittance: r.transmittance,
                has_camera: self.cameras.iter().any(|c| c.region == k),
            })
            .collect()
    }
}

/// A random screen position at least `min_gap_m` from those taken, away from the edges.
fn draw_uv(rng: &mut SeededRng, panel: &Panel, taken: &[[f64; 2]], min_gap_m: f64) -> [f64; 2] {
    let margin = 0.08;
    let mut best = [0.5, 0.5];
    for _ in 0..64 {
        let uv = [
            rng.range(margin, 1.0 - margin),
            rng.range(margin, 1.0 - margin),
        ];
        best = uv;
        let clear = taken.iter().all(|t| {
            let dx = (t[0] - uv[0]) * panel.width_m;
            let dy = (t[1] - uv[1]) * panel.height_m;
            dx.hypot(dy) >= min_gap_m
        });
        if clear {
            break;
        }
    }
    best
}
