//! Choosing the compute device by name: `flex` (pure-Rust CPU, always built), `cuda` and
//! `wgpu` (built with this crate's features of the same names).

use burn::prelude::*;

use crate::error::{FieldError, Result};

/// The device named `name`, with autodiff on (for training).
pub fn training_device(name: &str) -> Result<Device> {
    Ok(inference_device(name)?.autodiff())
}

/// The device named `name`, without autodiff (for rendering and queries).
pub fn inference_device(name: &str) -> Result<Device> {
    match name {
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(Default::default())),
        "cuda" | "wgpu" => Err(FieldError::Data(format!(
            "device {name}: this build has no {name} backend (build with the `{name}` feature)"
        ))),
        other => Err(FieldError::Data(format!(
            "device {other}: expected flex, cuda or wgpu"
        ))),
    }
}
