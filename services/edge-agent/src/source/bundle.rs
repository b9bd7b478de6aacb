//! `bundle:DIR`: replay of a capture bundle's raw taps, with its times and poses.

use std::path::Path;
use std::sync::Arc;

use nirf_tof::{Bundle, Encoding, FrameData};

use super::{CapturedFrame, SensorDescription, SourceError, blocking};

/// A bundle as a sensor.
pub struct BundleSource {
    bundle: Arc<Bundle>,
    frames: u32,
    next: u32,
}

impl BundleSource {
    /// Opens a bundle (directory or tar) of raw taps; `frames` takes only the first ones.
    pub fn open(path: &Path, frames: Option<u32>) -> Result<Self, SourceError> {
        let bundle = Bundle::open(path)?;
        if bundle.manifest().encoding != Encoding::Taps4U16Png {
            return Err(SourceError::NotTaps {
                bundle: bundle.location(),
                encoding: bundle.manifest().encoding.name().into(),
            });
        }
        let have = u32::try_from(bundle.len()).unwrap_or(u32::MAX);
        Ok(Self {
            frames: frames.map_or(have, |f| f.min(have)),
            bundle: Arc::new(bundle),
            next: 0,
        })
    }

    /// The bundle's sensor.
    pub fn sensor(&self) -> SensorDescription {
        SensorDescription::of_spec(self.bundle.sensor())
    }

    /// Frames to replay.
    pub fn frame_count(&self) -> u32 {
        self.frames
    }

    /// Reads the next frame (on a blocking thread). Frames are renumbered from 0 in order.
    pub async fn next_frame(&mut self) -> Result<Option<CapturedFrame>, SourceError> {
        if self.next >= self.frames {
            return Ok(None);
        }
        let k = self.next;
        self.next += 1;
        let bundle = self.bundle.clone();
        let frame = blocking(move || {
            let i = k as usize;
            let entry = &bundle.manifest().frames[i];
            let taps = match bundle.read_frame(i)? {
                FrameData::Taps(t) => t,
                FrameData::Phase(_) => {
                    return Err(SourceError::NotTaps {
                        bundle: bundle.location(),
                        encoding: bundle.manifest().encoding.name().into(),
                    });
                }
            };
            Ok(CapturedFrame {
                index: k,
                time_s: entry.time_s,
                pose: entry.pose,
                taps,
            })
        })
        .await?;
        Ok(Some(frame))
    }
}
