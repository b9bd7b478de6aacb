//! Camera detection (paper, section 5): the screen found in the data, the reflection grid
//! over it, the coarse stage (small phase-output anomalies that keep landing in one cell
//! over time slots), the fine stage (rays through the trained field showing two transmittance
//! drops and a small then a larger reflectance peak, voted over the slots), and LAPD's
//! combined filter as the baseline.
//!
//! It reads scans through `nirf-tof` and fields through `nirf-field`; it knows nothing of
//! services.
//!
//! Layout:
//! - [`homography`]: plane-to-plane maps, each view's screen onto the grid;
//! - [`blob`]: 4-connected components of pixel masks;
//! - [`grid`]: the reflection grid and the one-cell rule;
//! - [`screen`]: the screen's plane, active rectangle and per-view homographies;
//! - [`coarse`]: the coarse stage;
//! - [`fine`]: the fine stage's pattern test on ray profiles;
//! - [`detector`]: both stages, the votes, and the `nirf-detections/1` result;
//! - [`report`]: the PNG report of a run;
//! - [`chart`]: the evaluation's PNG bar charts;
//! - `canvas`: lines, boxes and a 5 x 7 font for the report and the charts;
//! - [`score`]: detections matched against the truth, rates with Wilson intervals;
//! - [`evaluation`]: the suite's rows and the summary table;
//! - [`baseline`]: LAPD's combined filter;
//! - [`error`]: the errors, [`DetectError`].

pub mod baseline;
pub mod blob;
mod canvas;
pub mod chart;
pub mod coarse;
pub mod detector;
pub mod error;
pub mod evaluation;
pub mod fine;
pub mod grid;
pub mod homography;
pub mod report;
pub mod score;
pub mod screen;

pub use detector::{DetectConfig, DetectionRun, Stages, TrainedField, detect};
pub use error::{DetectError, Result};
