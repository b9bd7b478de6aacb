//! What the screen shows (paper, Figs. 17-18). The display's own emission lies almost all
//! outside the sensor's IR band: what leaks in adds unmodulated light (shot noise) on the
//! panel and, because the display's refresh is not synchronised with the taps, a small
//! signal that varies from frame to frame.

use serde::{Deserialize, Serialize};

use super::wall::value_noise;

/// Screen content.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Content {
    /// Screen off (standby).
    Off,
    /// Moving pictures.
    Video,
    /// Full-brightness red.
    StaticRed,
    /// Full-brightness green.
    StaticGreen,
    /// Full-brightness blue.
    StaticBlue,
    /// Full-brightness white.
    StaticWhite,
}

/// In-band leak of a full-brightness white screen: unmodulated electrons per tap.
pub const WHITE_LEAK_E: f64 = 120.0;
/// Share of the leak that shows as a spurious, frame-varying modulated signal.
pub const MODULATED_SHARE: f64 = 0.03;

impl Content {
    /// Every content.
    pub const ALL: [Content; 6] = [
        Content::Off,
        Content::Video,
        Content::StaticRed,
        Content::StaticGreen,
        Content::StaticBlue,
        Content::StaticWhite,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Video => "video",
            Self::StaticRed => "static-red",
            Self::StaticGreen => "static-green",
            Self::StaticBlue => "static-blue",
            Self::StaticWhite => "static-white",
        }
    }

    /// Parses a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Relative in-band emission at screen position `(u, v)` in `[0, 1]^2` and time
    /// `time_s` (red leaks most into the near infrared, blue least).
    pub fn emission(self, u: f64, v: f64, time_s: f64, seed: u64) -> f64 {
        match self {
            Self::Off => 0.0,
            Self::StaticRed => 0.8,
            Self::StaticGreen => 0.3,
            Self::StaticBlue => 0.12,
            Self::StaticWhite => 1.0,
            Self::Video => {
                // Blocks of picture that change over a few frames.
                let scene = (time_s / 0.4).floor();
                let a = value_noise(u * 6.0 + scene * 13.1, v * 4.0, seed ^ 0xC0);
                let b = value_noise(u * 6.0 + (scene + 1.0) * 13.1, v * 4.0, seed ^ 0xC0);
                let f = time_s / 0.4 - scene;
                (0.55 + 0.4 * (a + (b - a) * f)).clamp(0.05, 1.0)
            }
        }
    }
}

impl std::fmt::Display for Content {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
