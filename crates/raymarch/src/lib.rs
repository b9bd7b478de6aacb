//! The field's host-side geometry, its forward render and its training gradient fused per
//! ray, without tensors:
//! what the trainer's tensor renderer (`nirf-field`) and every render that needs no
//! gradient share. It is a small crate of plain loops, so that it can be optimised in full
//! even in the dev and test profiles.
//!
//! Layout:
//! - [`rays`]: rays in the slab's local frame, and the small pose corrections that move them;
//! - [`grid`]: where the voxel grid sits, and where a point falls on it;
//! - [`lobe`]: the shared specular lobe's grid over the view direction's slopes;
//! - [`direction`]: a view direction's slopes and their sine encoding;
//! - [`march`]: sampling, and the fused render of a field's parameters ([`HostField`]);
//! - [`gradient`]: the training loss's gradient fused the same way, for every parameter
//!   and each ray's pose offset ([`HostField::gradients`]);
//! - `lanes` (private): the dense kernels both passes share, kept in SIMD lanes.

pub mod direction;
pub mod gradient;
pub mod grid;
mod lanes;
pub mod lobe;
pub mod march;
pub mod rays;

pub use gradient::{BatchGradients, Targets, Wanted};
pub use grid::GridPlacement;
pub use lobe::LobeConfig;
pub use march::{
    FieldArrays, HostField, HostRays, Layer, LobeArrays, SampleProfiles, Sampling, ShapeError,
};
pub use rays::{RayBatch, RayOffset, ray_offset, turned};
