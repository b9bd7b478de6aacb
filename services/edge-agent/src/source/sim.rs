//! `sim:PRESET`: the simulator on a panel preset, frame by frame, with its tracked poses.

use std::sync::Arc;

use nirf_tof::scene::{PanelPreset, SceneConfig};
use nirf_tof::{SimulationConfig, Simulator};

use super::{CapturedFrame, SensorDescription, SourceError, blocking};

/// The simulator as a sensor.
pub struct SimSource {
    sim: Arc<Simulator>,
    frames: u32,
    next: u32,
}

impl SimSource {
    /// A simulated sweep of `frames` frames over `preset`, with `seed`.
    pub fn new(preset: &str, frames: u32, seed: u64) -> Result<Self, SourceError> {
        let preset = PanelPreset::from_name(preset)
            .ok_or_else(|| SourceError::Spec(format!("sim:{preset}")))?;
        let frames = frames.max(1);
        let sim = Simulator::new(SimulationConfig {
            scene: SceneConfig {
                preset,
                ..SceneConfig::default()
            },
            seed,
            frames: frames as usize,
            ..SimulationConfig::default()
        });
        Ok(Self {
            sim: Arc::new(sim),
            frames,
            next: 0,
        })
    }

    /// The simulated sensor.
    pub fn sensor(&self) -> SensorDescription {
        SensorDescription::of_spec(&self.sim.written_sensor())
    }

    /// Frames in the sweep.
    pub fn frame_count(&self) -> u32 {
        self.frames
    }

    /// Renders the next frame (on a blocking thread).
    pub async fn next_frame(&mut self) -> Result<Option<CapturedFrame>, SourceError> {
        if self.next >= self.frames {
            return Ok(None);
        }
        let k = self.next;
        self.next += 1;
        let sim = self.sim.clone();
        let frame = blocking(move || {
            let i = k as usize;
            Ok(CapturedFrame {
                index: k,
                time_s: sim.trajectory()[i].time_s,
                pose: sim.tracked_poses().get(i).cloned(),
                taps: sim.noisy_frame(i),
            })
        })
        .await?;
        Ok(Some(frame))
    }
}
