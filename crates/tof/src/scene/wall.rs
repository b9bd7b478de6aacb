//! The background wall behind the screen (paper, section 6.4, Fig. 14), with its material.

use serde::{Deserialize, Serialize};

use super::lobe::{Blob, Lobe};

/// Wall material presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WallMaterial {
    /// White paper: bright, matte, nearly uniform.
    Paper,
    /// Wood: medium albedo with grain and a weak gloss.
    Wood,
    /// Steel: dark diffuse return, strong brushed specular highlight.
    Steel,
    /// Cement: dark, blotchy, with bright aggregate specks.
    Cement,
    /// Glass: a small, intense mirror highlight, mostly transparent to a surface behind it.
    Glass,
}

impl WallMaterial {
    /// Every material.
    pub const ALL: [WallMaterial; 5] = [
        WallMaterial::Paper,
        WallMaterial::Wood,
        WallMaterial::Steel,
        WallMaterial::Cement,
        WallMaterial::Glass,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Wood => "wood",
            Self::Steel => "steel",
            Self::Cement => "cement",
            Self::Glass => "glass",
        }
    }

    /// Parses a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|w| w.name() == name)
    }

    /// The specular lobe of the material (slope space, see [`super::lobe`]).
    pub fn lobe(self) -> Lobe {
        match self {
            Self::Paper | Self::Cement => Lobe::default(),
            Self::Wood => Lobe::simple(0.2, 0.25),
            Self::Steel => Lobe {
                blobs: vec![
                    Blob::round(0.0, 0.0, 0.05, 2.0),
                    Blob {
                        cx: 0.0,
                        cy: 0.0,
                        sx: 0.15,
                        sy: 0.03,
                        peak: 0.6,
                    },
                ],
                lattices: vec![],
            },
            Self::Glass => Lobe::simple(0.008, 6.0),
        }
    }

    /// One-way transmittance to what lies behind (glass only).
    pub fn transmittance(self) -> f64 {
        if self == Self::Glass { 0.92 } else { 0.0 }
    }

    /// Diffuse albedo at wall position `(x, y)` metres.
    pub fn albedo(self, x: f64, y: f64, seed: u64) -> f64 {
        match self {
            Self::Paper => 0.75 * (1.0 + 0.03 * value_noise(x / 0.005, y / 0.005, seed)),
            Self::Wood => {
                let warp = 0.6 * value_noise(x / 0.03, y / 0.03, seed ^ 1);
                let grain = (std::f64::consts::TAU * (x / 0.008 + warp)).sin();
                0.40 * (1.0 + 0.25 * grain + 0.05 * value_noise(x / 0.004, y / 0.004, seed ^ 2))
            }
            Self::Steel => 0.12,
            Self::Cement => {
                let blotch = 0.30 * value_noise(x / 0.02, y / 0.02, seed ^ 3);
                let grit = 0.15 * value_noise(x / 0.003, y / 0.003, seed ^ 4);
                (0.30 * (1.0 + blotch + grit) + speck(x, y, seed)).max(0.02)
            }
            Self::Glass => 0.01,
        }
    }
}

impl std::fmt::Display for WallMaterial {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

fn hash2(i: i64, j: i64, seed: u64) -> f64 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in `[-1, 1]` over the lattice of unit cells.
pub fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (x0 as i64, y0 as i64);
    let v00 = hash2(i, j, seed);
    let v10 = hash2(i + 1, j, seed);
    let v01 = hash2(i, j + 1, seed);
    let v11 = hash2(i + 1, j + 1, seed);
    let top = v00 + (v10 - v00) * sx;
    let bottom = v01 + (v11 - v01) * sx;
    2.0 * (top + (bottom - top) * sy) - 1.0
}

/// Bright aggregate specks of cement: in about 2% of 6 mm cells, a disc of 2.5 mm radius.
fn speck(x: f64, y: f64, seed: u64) -> f64 {
    let cell = 0.006;
    let (i, j) = ((x / cell).floor() as i64, (y / cell).floor() as i64);
    if hash2(i, j, seed ^ 0x5EC) > 0.02 {
        return 0.0;
    }
    let cx = (i as f64 + 0.5) * cell;
    let cy = (j as f64 + 0.5) * cell;
    if (x - cx).hypot(y - cy) < 0.0025 {
        1.2
    } else {
        0.0
    }
}
