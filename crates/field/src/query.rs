//! Ray queries for the detector: what the field holds along any ray.

use burn::prelude::*;

use crate::model::{FieldConfig, NirfField};
use crate::render::{GridPlacement, RayBatch, Sampling, render};

/// The field along one ray.
#[derive(Debug, Clone, PartialEq)]
pub struct RayProfile {
    /// Sample distances from the ray's origin, metres.
    pub t: Vec<f32>,
    /// Opacity, 1/m.
    pub sigma: Vec<f32>,
    /// One-way transmittance up to each sample.
    pub transmittance: Vec<f32>,
    /// Reflectance.
    pub reflectance: Vec<f32>,
    /// The rendered phase outputs of the ray, training units.
    pub p1: f32,
    /// Phase output 2.
    pub p2: f32,
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// The profiles of `rays` (local frame), sampled at bin centres.
pub fn query_rays(
    field: &NirfField,
    config: &FieldConfig,
    grid: &GridPlacement,
    sampling: &Sampling,
    rays: &RayBatch,
    device: &Device,
) -> Vec<RayProfile> {
    let out = render(field, config, grid, sampling, rays, None, device);
    let s = sampling.samples;
    let (t, sigma, tr, refl) = (
        to_vec(out.t),
        to_vec(out.sigma),
        to_vec(out.transmittance),
        to_vec(out.reflectance),
    );
    let (p1, p2) = (to_vec(out.p1), to_vec(out.p2));
    (0..rays.len())
        .map(|i| RayProfile {
            t: t[i * s..(i + 1) * s].to_vec(),
            sigma: sigma[i * s..(i + 1) * s].to_vec(),
            transmittance: tr[i * s..(i + 1) * s].to_vec(),
            reflectance: refl[i * s..(i + 1) * s].to_vec(),
            p1: p1[i],
            p2: p2[i],
        })
        .collect()
}
