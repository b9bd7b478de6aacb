//! The Neural Infrared Reflectance Field (paper, section 4): a field over the slab around a
//! screen, trained on ToF phase outputs through the phase rendering equation, from which the
//! phase outputs of any pose and time can be rendered and along whose rays opacity,
//! transmittance and reflectance can be read.
//!
//! It knows nothing of services: it reads bundles through `nirf-tof` and computes with burn
//! (the `flex` CPU backend; `cuda` and `wgpu` behind this crate's features).
//!
//! Layout:
//! - [`slab`]: the box around the screen that the field covers, and pixel rays;
//! - [`model`]: the field (voxel features, reflectance MLPs, per-frame time codes);
//! - [`render`]: rays through the field composited into phase outputs;
//! - [`training`]: the loss and the optimiser loop;
//! - [`query`]: the field along any ray, for the detector;
//! - [`scan`]: a bundle made ready for training, and the field's layout over its slab;
//! - [`quality`]: held-out frames scored against the noise-free truth;
//! - [`checkpoint`]: trained fields saved and loaded, with a format version;
//! - [`device`]: compute devices by name;
//! - [`error`]: the errors, [`FieldError`].

pub mod checkpoint;
pub mod device;
pub mod error;
pub mod model;
pub mod quality;
pub mod query;
pub mod render;
pub mod scan;
pub mod slab;
pub mod training;

pub use error::{FieldError, Result};
pub use model::{FieldConfig, NirfField};
pub use slab::ScreenSlab;
