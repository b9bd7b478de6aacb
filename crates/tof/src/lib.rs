//! Time-of-Flight physics and data for NIRF: what a ToF sensor measures, how scans are stored,
//! and a simulator that makes scans of screens with hidden cameras and known truth.
//!
//! This crate depends on no other crate of the project and on no service crate: it can be used
//! alone from a script.
//!
//! Layout:
//! - [`phasor`]: taps, phase outputs, depth and amplitude, wrapping, saturation;
//! - [`sensor`]: the sensor spec of a bundle and the sensor model with its noise terms;
//! - [`frame`]: in-memory frames (raw taps, phase outputs);
//! - [`pose`]: camera-to-world poses;
//! - [`pose_agreement`]: how a scan's poses agree with exact ones, up to a common rigid error;
//! - [`codec`]: `nirf-taps/1`, the lossless upload codec for tap frames;
//! - [`checksum`]: frame checksums and the scan digest of the upload contract;
//! - [`bundle`]: capture bundles (`nirf-capture/1`) in their three encodings, directory or tar;
//! - [`truth`]: `nirf-truth/1` and `nirf-detections/1`;
//! - [`scene`]: panels, translucent regions, hidden cameras, walls, protectors, content;
//! - [`render`]: the analytic renderer and its switchable phenomena;
//! - [`trajectory`]: hand-held sweeps and tracking noise;
//! - [`simulate`]: simulated scans written as bundles with truth and noise-free outputs;
//! - [`preview`]: false-colour PNG previews of frames;
//! - [`seeded_rng`]: the generator behind every random draw.

pub mod bundle;
pub mod checksum;
pub mod codec;
pub mod frame;
pub mod phasor;
pub mod pose;
pub mod pose_agreement;
pub mod preview;
pub mod render;
pub mod scene;
pub mod seeded_rng;
pub mod sensor;
pub mod simulate;
pub mod trajectory;
pub mod truth;

pub use bundle::{Bundle, BundleError, BundleWriter, Encoding, FrameData, Manifest};
pub use frame::{PhaseFrame, TapFrame};
pub use pose::Pose;
pub use sensor::{SensorModel, SensorSpec};
pub use simulate::{SimulationConfig, Simulator};
