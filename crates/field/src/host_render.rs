//! A trained field read to the host for renders that need no gradient (held-out scoring,
//! lobe refits, pose registration, frame renders, the detector's ray queries): its
//! parameters as the plain arrays of [`nirf_raymarch::HostField`], which renders each ray
//! in one fused pass over its samples, the same function as [`crate::render::render_shifted`]
//! (the tests compare the two).

use burn::prelude::*;
use nirf_raymarch::{FieldArrays, Layer, LobeArrays};

use crate::error::{FieldError, Result};
use crate::model::{FieldConfig, NirfField};

pub use nirf_raymarch::{HostField, HostRays, RayOffset, SampleProfiles, ray_offset};

/// A tensor's values on the host.
fn read<const D: usize>(t: Tensor<D>, what: &str) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| FieldError::Data(format!("field parameter {what}: {e:?}")))
}

fn layer(l: &burn::nn::Linear, what: &str) -> Result<Layer> {
    Ok(Layer {
        weight: read(l.weight.val(), what)?,
        bias: l.bias.as_ref().map(|b| read(b.val(), what)).transpose()?,
    })
}

/// `field`, of shape `config`, on the host; a parameter whose size disagrees with `config`
/// is an error that names it.
pub fn host_field(field: &NirfField, config: &FieldConfig) -> Result<HostField> {
    let lobe = match config.lobe {
        Some(l) => Some(LobeArrays {
            config: l,
            raw: read(field.lobe.val(), "lobe")?,
            specular: read(field.specular.val(), "specular")?,
        }),
        None => None,
    };
    let arrays = FieldArrays {
        grid: config.grid,
        features: config.features,
        hidden: field.static_hidden.weight.val().dims()[1],
        time_code: config.time_code,
        dir_octaves: config.dir_octaves,
        frames: config.frames,
        cells: read(field.grid.val(), "grid")?,
        codes: read(field.time_codes.val(), "time codes")?,
        log_scale: read(field.log_scale.val(), "log scale")?
            .first()
            .copied()
            .ok_or_else(|| FieldError::Data("field parameter log scale: empty".into()))?,
        static_hidden: layer(&field.static_hidden, "static first layer")?,
        static_out: layer(&field.static_out, "static output layer")?,
        dyn_hidden: layer(&field.dyn_hidden, "dynamic first layer")?,
        dyn_out: layer(&field.dyn_out, "dynamic output layer")?,
        lobe,
    };
    HostField::new(arrays).map_err(|e| FieldError::Data(e.to_string()))
}
