//! Ray queries for the detector: what the field holds along any ray.

use crate::host_render::HostField;
use crate::render::{GridPlacement, RayBatch, Sampling};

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

/// The profiles of `rays` (local frame) through `field` (on the host) laid out on `grid`,
/// sampled at bin centres.
pub fn query_rays(
    field: &HostField,
    grid: &GridPlacement,
    sampling: &Sampling,
    rays: &RayBatch,
) -> Vec<RayProfile> {
    let out = field.render(grid, sampling, rays, None, true);
    let s = sampling.samples.max(1);
    let profiles = out.profiles.unwrap_or_default();
    (0..rays.len())
        .map(|i| {
            let span = i * s..(i + 1) * s;
            let part = |v: &[f32]| v.get(span.clone()).map(<[f32]>::to_vec).unwrap_or_default();
            RayProfile {
                t: part(&profiles.t),
                sigma: part(&profiles.sigma),
                transmittance: part(&profiles.transmittance),
                reflectance: part(&profiles.reflectance),
                p1: out.p1[i],
                p2: out.p2[i],
            }
        })
        .collect()
}
