//! Screen protectors (paper, section 6.4, Figs. 15-16): an extra reflecting layer a fraction
//! of a millimetre in front of the panel, which also filters what passes through it.

use serde::{Deserialize, Serialize};

use super::lobe::Lobe;

/// What kind of protector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtectorKind {
    /// A clear protector.
    Normal,
    /// Anti-blue: lowers IR transmittance a little.
    AntiBlue,
    /// Privacy film: transmits only within about 30 degrees of the normal.
    Privacy,
}

/// What it is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProtectorMaterial {
    /// Plastic film: weaker reflection.
    Plastic,
    /// Tempered glass: stronger reflection.
    Glass,
}

/// A screen protector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Protector {
    /// Kind.
    pub kind: ProtectorKind,
    /// Material.
    pub material: ProtectorMaterial,
}

/// Half-angle of a privacy film's transmission window, degrees.
pub const PRIVACY_HALF_ANGLE_DEG: f64 = 30.0;
/// Thickness of the layer in front of the panel, metres.
pub const PROTECTOR_GAP_M: f64 = 0.0004;

impl Protector {
    /// Parses `none` (gives `None`) or `KIND-MATERIAL`, e.g. `privacy-glass`, `anti-blue-plastic`.
    pub fn parse(text: &str) -> Result<Option<Self>, String> {
        if text == "none" {
            return Ok(None);
        }
        let (kind_text, material_text) = text.rsplit_once('-').ok_or_else(|| {
            format!("protector \"{text}\": expected none or KIND-MATERIAL (e.g. privacy-glass)")
        })?;
        let kind = match kind_text {
            "normal" => ProtectorKind::Normal,
            "anti-blue" => ProtectorKind::AntiBlue,
            "privacy" => ProtectorKind::Privacy,
            other => {
                return Err(format!(
                    "protector kind \"{other}\": expected normal, anti-blue or privacy"
                ));
            }
        };
        let material = match material_text {
            "plastic" => ProtectorMaterial::Plastic,
            "glass" => ProtectorMaterial::Glass,
            other => {
                return Err(format!(
                    "protector material \"{other}\": expected plastic or glass"
                ));
            }
        };
        Ok(Some(Self { kind, material }))
    }

    /// The name `KIND-MATERIAL`.
    pub fn name(&self) -> String {
        let kind = match self.kind {
            ProtectorKind::Normal => "normal",
            ProtectorKind::AntiBlue => "anti-blue",
            ProtectorKind::Privacy => "privacy",
        };
        let material = match self.material {
            ProtectorMaterial::Plastic => "plastic",
            ProtectorMaterial::Glass => "glass",
        };
        format!("{kind}-{material}")
    }

    /// The layer's own reflection: a clean, narrow lobe without pixel structure.
    pub fn lobe(&self) -> Lobe {
        match self.material {
            ProtectorMaterial::Glass => Lobe::simple(0.02, 1.2),
            ProtectorMaterial::Plastic => Lobe::simple(0.03, 0.5),
        }
    }

    /// One-way IR transmittance at `theta_rad` from the normal.
    pub fn transmittance(&self, theta_rad: f64) -> f64 {
        let base = match self.material {
            ProtectorMaterial::Glass => 0.94,
            ProtectorMaterial::Plastic => 0.96,
        };
        match self.kind {
            ProtectorKind::Normal => base,
            ProtectorKind::AntiBlue => base * 0.88,
            ProtectorKind::Privacy => {
                let over = (theta_rad.to_degrees() - PRIVACY_HALF_ANGLE_DEG) / 3.0;
                base * 0.92 / (1.0 + over.exp())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_alike() {
        for text in [
            "normal-plastic",
            "anti-blue-glass",
            "privacy-glass",
            "privacy-plastic",
        ] {
            let p = Protector::parse(text).expect("parses").expect("some");
            assert_eq!(p.name(), text);
        }
        assert_eq!(Protector::parse("none"), Ok(None));
        assert!(Protector::parse("privacy").is_err());
        assert!(
            Protector::parse("matte-glass")
                .expect_err("unknown")
                .contains("matte")
        );
    }

    #[test]
    fn privacy_film_cuts_off_past_30_degrees() {
        let p = Protector::parse("privacy-glass")
            .expect("ok")
            .expect("some");
        assert!(p.transmittance(10f64.to_radians()) > 0.8);
        assert!(p.transmittance(45f64.to_radians()) < 0.01);
    }
}
