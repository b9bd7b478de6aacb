//! Where frames come from: the simulator, a capture bundle on disk, or a Nimbus 3D sensor's
//! websocket stream. Every source gives raw tap frames in capture order with their time and,
//! where the source tracks it, the pose.

mod bundle;
mod nimbus;
mod sim;

use std::path::PathBuf;

use nirf_tof::{Pose, TapFrame};

pub use bundle::BundleSource;
pub use nimbus::{NimbusHeader, NimbusSource, parse_nimbus_message, switch_to_raw_mode};
pub use sim::SimSource;

/// The sensor as the agent declares it when it opens a scan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorDescription {
    /// Model name.
    pub model: String,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Modulation frequency, Hz.
    pub modulation_hz: f64,
    /// The tap value that means saturated.
    pub full_scale: u32,
    /// Horizontal field of view, degrees.
    pub fov_deg: f64,
    /// The pinhole intrinsics, when the source knows them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<nirf_tof::sensor::Intrinsics>,
}

impl SensorDescription {
    /// The description of a bundle's or the simulator's sensor spec.
    pub fn of_spec(spec: &nirf_tof::SensorSpec) -> Self {
        Self {
            model: spec.model.clone(),
            width: spec.width,
            height: spec.height,
            modulation_hz: spec.modulation_hz,
            full_scale: u32::from(spec.full_scale_counts()),
            fov_deg: (2.0 * (f64::from(spec.width) / (2.0 * spec.intrinsics.fx)).atan())
                .to_degrees(),
            intrinsics: Some(spec.intrinsics),
        }
    }
}

/// One captured frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CapturedFrame {
    /// 0-based index within the scan.
    pub index: u32,
    /// Seconds from the scan's start.
    pub time_s: f64,
    /// Camera-to-world pose, when the source tracks one.
    pub pose: Option<Pose>,
    /// The raw taps.
    pub taps: TapFrame,
}

/// Why a source could not give a frame.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The `--source` text is not one the agent knows.
    #[error(
        "source {0:?}: expected sim:PRESET (axon20, axon30, axon40, mix4, fold4, tv65), bundle:DIR or nimbus:HOST[:PORT[:RPC_PORT]]"
    )]
    Spec(String),
    /// A bundle could not be read.
    #[error(transparent)]
    Bundle(#[from] nirf_tof::BundleError),
    /// A bundle does not hold raw taps.
    #[error(
        "bundle {bundle}: its frames are {encoding}, but the agent uploads raw taps (taps4_u16_png)"
    )]
    NotTaps {
        /// The bundle.
        bundle: String,
        /// Its encoding.
        encoding: String,
    },
    /// The sensor's stream could not be reached or broke.
    #[error("nimbus {url}: {message}")]
    Stream {
        /// The stream's address.
        url: String,
        /// What happened.
        message: String,
    },
    /// A sensor message is not a frame the agent can use.
    #[error("nimbus {url}, message {message_index}: {message}")]
    Message {
        /// The stream's address.
        url: String,
        /// 0-based index of the message in the stream.
        message_index: u64,
        /// What was wrong (field, expected, got).
        message: String,
    },
    /// A blocking capture task failed.
    #[error("capture task: {0}")]
    Task(String),
}

/// What `--source` names.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// `sim:PRESET`: the simulator on a panel preset.
    Sim {
        /// The preset's name.
        preset: String,
    },
    /// `bundle:DIR`: replay of a capture bundle (directory or tar).
    Bundle {
        /// The bundle.
        path: PathBuf,
    },
    /// `nimbus:HOST[:PORT[:RPC_PORT]]`: a Nimbus 3D's stream at `ws://HOST:PORT/stream` (port
    /// 8080 by default), switched to raw mode through its JSON-RPC service at
    /// `http://HOST:RPC_PORT/jsonrpc` (port 8383 by default) first.
    Nimbus {
        /// Host name or address.
        host: String,
        /// Websocket port.
        port: u16,
        /// JSON-RPC port.
        rpc_port: u16,
    },
}

impl SourceSpec {
    /// Parses `sim:PRESET`, `bundle:DIR` or `nimbus:HOST[:PORT[:RPC_PORT]]`.
    pub fn parse(text: &str) -> Result<Self, SourceError> {
        let bad = || SourceError::Spec(text.into());
        let (kind, rest) = text.split_once(':').ok_or_else(bad)?;
        if rest.is_empty() {
            return Err(bad());
        }
        match kind {
            "sim" => {
                nirf_tof::scene::PanelPreset::from_name(rest).ok_or_else(bad)?;
                Ok(Self::Sim {
                    preset: rest.into(),
                })
            }
            "bundle" => Ok(Self::Bundle { path: rest.into() }),
            "nimbus" => {
                let parts: Vec<&str> = rest.split(':').collect();
                let port_at = |k: usize, default: u16| match parts.get(k) {
                    None => Ok(default),
                    Some(p) => match p.parse::<u16>() {
                        Ok(port) if port > 0 => Ok(port),
                        _ => Err(bad()),
                    },
                };
                if parts.len() > 3 || parts[0].is_empty() {
                    return Err(bad());
                }
                Ok(Self::Nimbus {
                    host: parts[0].to_string(),
                    port: port_at(1, 8080)?,
                    rpc_port: port_at(2, 8383)?,
                })
            }
            _ => Err(bad()),
        }
    }

    /// A short description, kept in the spool.
    pub fn describe(&self) -> String {
        match self {
            Self::Sim { preset } => format!("sim:{preset}"),
            Self::Bundle { path } => format!("bundle:{}", path.display()),
            Self::Nimbus {
                host,
                port,
                rpc_port,
            } => format!("nimbus:{host}:{port}:{rpc_port}"),
        }
    }
}

/// How many frames to take and, for the simulator, its seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureLimits {
    /// Frames to capture (a bundle gives at most its own count).
    pub frames: Option<u32>,
    /// The simulator's seed.
    pub seed: u64,
}

/// An opened source.
pub enum Source {
    /// The simulator.
    Sim(SimSource),
    /// A bundle.
    Bundle(BundleSource),
    /// A Nimbus 3D (boxed: it holds the websocket and a frame).
    Nimbus(Box<NimbusSource>),
}

impl Source {
    /// Opens what `spec` names. A Nimbus is connected and its first frame read (it gives the
    /// sensor's size).
    pub async fn open(spec: &SourceSpec, limits: CaptureLimits) -> Result<Self, SourceError> {
        Ok(match spec {
            SourceSpec::Sim { preset } => Self::Sim(SimSource::new(
                preset,
                limits.frames.unwrap_or(120),
                limits.seed,
            )?),
            SourceSpec::Bundle { path } => Self::Bundle(BundleSource::open(path, limits.frames)?),
            SourceSpec::Nimbus {
                host,
                port,
                rpc_port,
            } => {
                let rpc = format!("{host}:{rpc_port}");
                switch_to_raw_mode(&rpc).await;
                Self::Nimbus(Box::new(
                    NimbusSource::connect(&format!("ws://{host}:{port}/stream"), limits.frames)
                        .await?,
                ))
            }
        })
    }

    /// The sensor.
    pub fn sensor(&self) -> SensorDescription {
        match self {
            Self::Sim(s) => s.sensor(),
            Self::Bundle(b) => b.sensor(),
            Self::Nimbus(n) => n.sensor(),
        }
    }

    /// How many frames it will give.
    pub fn frame_count(&self) -> u32 {
        match self {
            Self::Sim(s) => s.frame_count(),
            Self::Bundle(b) => b.frame_count(),
            Self::Nimbus(n) => n.frame_count(),
        }
    }

    /// The next frame, or `None` after the last.
    pub async fn next_frame(&mut self) -> Result<Option<CapturedFrame>, SourceError> {
        match self {
            Self::Sim(s) => s.next_frame().await,
            Self::Bundle(b) => b.next_frame().await,
            Self::Nimbus(n) => n.next_frame().await,
        }
    }
}

/// Runs a blocking capture step off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, SourceError> + Send + 'static,
) -> Result<T, SourceError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| SourceError::Task(e.to_string()))?
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_texts_parse_and_bad_ones_are_refused() {
        assert_eq!(
            SourceSpec::parse("sim:axon40").expect("sim"),
            SourceSpec::Sim {
                preset: "axon40".into()
            }
        );
        assert_eq!(
            SourceSpec::parse("bundle:/data/scan").expect("bundle"),
            SourceSpec::Bundle {
                path: "/data/scan".into()
            }
        );
        assert_eq!(
            SourceSpec::parse("nimbus:10.0.0.7").expect("nimbus"),
            SourceSpec::Nimbus {
                host: "10.0.0.7".into(),
                port: 8080,
                rpc_port: 8383
            }
        );
        assert_eq!(
            SourceSpec::parse("nimbus:pi.local:9000").expect("nimbus port"),
            SourceSpec::Nimbus {
                host: "pi.local".into(),
                port: 9000,
                rpc_port: 8383
            }
        );
        assert_eq!(
            SourceSpec::parse("nimbus:pi.local:9000:9383").expect("nimbus ports"),
            SourceSpec::Nimbus {
                host: "pi.local".into(),
                port: 9000,
                rpc_port: 9383
            }
        );
        for bad in [
            "sim:axon99",
            "webcam:0",
            "bundle:",
            "nimbus:host:0",
            "nimbus:host:8080:0",
            "nimbus:host:1:2:3",
            "nimbus::8080",
            "axon40",
        ] {
            let err = SourceSpec::parse(bad).expect_err(bad);
            assert!(err.to_string().contains(bad), "{err}");
        }
    }
}
