//! Phase rendering (paper, equation 3): rays through the field, composited into phase
//! outputs.
//!
//! For samples `s_k` along a ray from the sensor, with spacing `delta`:
//! `alpha_k = 1 - exp(-sigma_k delta)`, one-way transmittance
//! `T_k = exp(-sum_{j<k} sigma_j delta)`, and the phasor
//! `P = scale * sum_k T_k^2 alpha_k L_k / s_k^2 * exp(i 4 pi f s_k / c)`:
//! light from the collocated source crosses the medium twice (`T^2`), falls as the inverse
//! square of the distance, and returns in the direction it came from (retro-reflection), its
//! round-trip path `2 s_k` setting the phase. `P1 = Re P`, `P2 = Im P`.

use burn::prelude::*;
use burn::tensor::{TensorData, activation};
use nirf_raymarch::grid::grid_cell;
use nirf_tof::seeded_rng::SeededRng;
use rayon::prelude::*;

use crate::model::{FieldConfig, NirfField};

pub use nirf_raymarch::{GridPlacement, RayBatch, Sampling, turned};

/// Rendered rays, and what the field says along them.
#[derive(Debug, Clone)]
pub struct RenderedRays {
    /// Phase output 1, training units, `[rays]`.
    pub p1: Tensor<1>,
    /// Phase output 2, `[rays]`.
    pub p2: Tensor<1>,
    /// Sample distances from the sensor, metres, `[rays, samples]`.
    pub t: Tensor<2>,
    /// Opacity at the samples, 1/m, `[rays, samples]`.
    pub sigma: Tensor<2>,
    /// One-way transmittance up to each sample, `[rays, samples]`.
    pub transmittance: Tensor<2>,
    /// Reflectance at the samples, `[rays, samples]`.
    pub reflectance: Tensor<2>,
    /// Weight of the time-dependent part at the samples, `[rays, samples]`.
    pub blend: Tensor<2>,
}

/// Small corrections of the rays' poses (pose refinement), one per ray, as tensors that
/// may carry gradients: each ray's origin moves by `translation` and its direction turns by
/// the rotation vector `rotation` about the origin (first order, `d + rotation x d`).
#[derive(Debug, Clone)]
pub struct RayShift {
    /// Rotation vectors, local frame, radians, `[rays, 3]`.
    pub rotation: Tensor<2>,
    /// Translations, local metres, `[rays, 3]`.
    pub translation: Tensor<2>,
}

/// Renders `rays` through `field`. With `jitter`, samples are stratified at random within
/// their bins (training); without, they sit at bin centres.
pub fn render(
    field: &NirfField,
    config: &FieldConfig,
    grid: &GridPlacement,
    sampling: &Sampling,
    rays: &RayBatch,
    jitter: Option<&mut SeededRng>,
    device: &Device,
) -> RenderedRays {
    render_shifted(field, config, grid, sampling, rays, None, jitter, device)
}

/// The host values of a tensor of `f32`s (empty when it holds another type).
fn host_values<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

/// [`render`] with each ray moved by `shift`: the samples' grid coordinates then carry the
/// gradient of the loss with respect to the shift, so that poses can be refined with the
/// field. The sample distances, and so the phase and the inverse-square falloff, stay those
/// of the unshifted ray (millimetres of shift change them by parts in a thousand).
#[allow(clippy::too_many_arguments)]
pub fn render_shifted(
    field: &NirfField,
    config: &FieldConfig,
    grid: &GridPlacement,
    sampling: &Sampling,
    rays: &RayBatch,
    shift: Option<&RayShift>,
    jitter: Option<&mut SeededRng>,
    device: &Device,
) -> RenderedRays {
    let r = rays.len();
    let s = sampling.samples;
    let n = r * s;
    // Sample distances on the host: they carry no gradient.
    let mut t = Vec::with_capacity(n);
    let mut delta = Vec::with_capacity(r);
    let mut jitter = jitter;
    for i in 0..r {
        let (t0, t1) = (rays.t_near[i], rays.t_far[i]);
        let step = (t1 - t0) / s as f32;
        delta.push(step);
        for k in 0..s {
            let u = match jitter.as_deref_mut() {
                Some(rng) => rng.uniform() as f32,
                None => 0.5,
            };
            t.push(t0 + (k as f32 + u) * step);
        }
    }
    // The rays as shifted (their host values; the tensors come back below for gradients).
    // Unshifted rays are read where they are; shifted ones are copied and moved.
    let (origins, ray_dirs): (std::borrow::Cow<[f32]>, std::borrow::Cow<[f32]>) = match shift {
        None => (
            std::borrow::Cow::Borrowed(&rays.origins),
            std::borrow::Cow::Borrowed(&rays.dirs),
        ),
        Some(sh) => {
            let (w, tr) = (host_values(&sh.rotation), host_values(&sh.translation));
            let mut o = rays.origins.clone();
            let mut d = rays.dirs.clone();
            if w.len() == 3 * r && tr.len() == 3 * r {
                for i in 0..r {
                    let wi = [w[3 * i], w[3 * i + 1], w[3 * i + 2]];
                    let di = [rays.dirs[3 * i], rays.dirs[3 * i + 1], rays.dirs[3 * i + 2]];
                    let turned = turned(wi, di);
                    for a in 0..3 {
                        o[3 * i + a] += tr[3 * i + a];
                        d[3 * i + a] = turned[a];
                    }
                }
            }
            (o.into(), d.into())
        }
    };
    // Each sample's grid corners, on both cores: blocks of rays in order.
    let shifted = shift.is_some();
    let blocks: Vec<SampleCorners> = (0..r.div_ceil(CORNER_BLOCK_RAYS))
        .into_par_iter()
        .map(|b| {
            let rays = b * CORNER_BLOCK_RAYS..((b + 1) * CORNER_BLOCK_RAYS).min(r);
            SampleCorners::of(rays, &origins, &ray_dirs, &t, s, config, grid, shifted)
        })
        .collect();
    let SampleCorners {
        index: corner_index,
        weight: corner_weight,
        fracs,
        positions,
        inv_cell,
    } = SampleCorners::joined(blocks);
    // The shifted rays as tensors, for the grid's and the lobe's weights.
    let moved = shift.map(|sh| shifted_rays(sh, rays, device));
    let weight = match &moved {
        None => Tensor::<3>::from_data(TensorData::new(corner_weight, [n, 8, 1]), device),
        Some(moved) => {
            shifted_corner_weights(moved, &t, (fracs, positions, inv_cell), [r, s], device)
        }
    };
    let c = config.features;
    let index = Tensor::<1, Int>::from_data(TensorData::new(corner_index, [n * 8]), device);
    // With a lobe, the specular strength rides along as one more channel of the one lookup.
    let (table, width) = match config.lobe {
        Some(_) => (
            Tensor::cat(vec![field.grid.val(), field.specular.val()], 1),
            c + 1,
        ),
        None => (field.grid.val(), c),
    };
    let looked_up = (table.select(0, index).reshape([n, 8, width]) * weight)
        .sum_dim(1)
        .reshape([n, width]);
    let (features, strength) = match config.lobe {
        Some(_) => (
            looked_up.clone().narrow(1, 0, c),
            Some(looked_up.narrow(1, c, 1).reshape([n])),
        ),
        None => (looked_up, None),
    };
    // View directions and time codes, per ray (the decoder adds them to each sample).
    let e = config.dir_encoding_len();
    let mut enc = Vec::with_capacity(r * e);
    for i in 0..r {
        config.encode_dir(
            [ray_dirs[3 * i], ray_dirs[3 * i + 1], ray_dirs[3 * i + 2]],
            &mut enc,
        );
    }
    let dirs = Tensor::<2>::from_data(TensorData::new(enc, [r, e]), device);
    let frames = Tensor::<1, Int>::from_data(TensorData::new(rays.frame.clone(), [r]), device);
    let codes = field.time_codes.val().select(0, frames);
    let out = field.decode(features, dirs, codes, sampling.sigma_scale);
    let sigma = out.sigma.reshape([r, s]);
    let mut reflectance = out.reflectance.reshape([r, s]);
    if let (Some(lobe), Some(strength)) = (config.lobe, strength) {
        // The lobe at each ray's slope (one bilinear lookup per ray), times each sample's
        // specular strength. With a shift, the bilinear weights follow the shifted
        // directions' slopes as tensors, so that the lobe's sharp streaks and spots, which
        // move by a cell for a few tenths of a degree, pull the rotations too.
        let mut lobe_index = Vec::with_capacity(r * 4);
        let mut lobe_weight = Vec::with_capacity(r * 4);
        let mut lobe_frac = Vec::with_capacity(if shifted { r * 2 } else { 0 });
        let mut lobe_slope = Vec::with_capacity(if shifted { r * 2 } else { 0 });
        let mut lobe_inside = Vec::with_capacity(if shifted { r * 2 } else { 0 });
        let mut dz_sign = Vec::with_capacity(if shifted { r } else { 0 });
        let inv_step = (1.0 / lobe.step()) as f32;
        for i in 0..r {
            let d = [ray_dirs[3 * i], ray_dirs[3 * i + 1], ray_dirs[3 * i + 2]];
            let slope = FieldConfig::slopes(d);
            for (idx, w) in lobe.corners(slope) {
                lobe_index.push(idx as i64);
                lobe_weight.push(w);
            }
            if shifted {
                let (_, frac, inside) = lobe.cell_of(slope);
                lobe_frac.extend_from_slice(&frac);
                lobe_slope.extend_from_slice(&slope);
                // Where |d_z| is under the slopes' floor of 0.05 the slope is held there.
                let free = d[2].abs() > 0.05;
                lobe_inside.extend(inside.map(|k| if k && free { inv_step } else { 0.0 }));
                dz_sign.push(if d[2] < 0.0 { -1.0f32 } else { 1.0 });
            }
        }
        let index = Tensor::<1, Int>::from_data(TensorData::new(lobe_index, [r * 4]), device);
        let weight = match &moved {
            None => Tensor::<2>::from_data(TensorData::new(lobe_weight, [r, 4]), device),
            Some((_, dir)) => {
                let dir = dir.clone();
                let sign = Tensor::<2>::from_data(TensorData::new(dz_sign, [r, 1]), device);
                let dz = (dir.clone().narrow(1, 2, 1) * sign).clamp_min(0.05);
                let slope_t = dir.narrow(1, 0, 2).neg() / dz;
                let host = Tensor::<2>::from_data(TensorData::new(lobe_slope, [r, 2]), device);
                let per_cell = Tensor::<2>::from_data(TensorData::new(lobe_inside, [r, 2]), device);
                let frac = Tensor::<2>::from_data(TensorData::new(lobe_frac, [r, 2]), device)
                    + (slope_t - host) * per_cell;
                let fx = frac.clone().narrow(1, 0, 1);
                let fy = frac.narrow(1, 1, 1);
                let (gx, gy) = (
                    fx.clone().neg().add_scalar(1.0),
                    fy.clone().neg().add_scalar(1.0),
                );
                Tensor::cat(
                    vec![
                        gx.clone() * gy.clone(),
                        fx.clone() * gy,
                        gx * fy.clone(),
                        fx * fy,
                    ],
                    1,
                )
            }
        };
        let at_ray = (activation::softplus(field.lobe.val().select(0, index).reshape([r, 4]), 1.0)
            * weight)
            .sum_dim(1);
        let per_sample = activation::softplus(strength.reshape([r, s]), 1.0);
        reflectance = reflectance + per_sample * at_ray;
    }
    let blend = out.blend.reshape([r, s]);

    let delta_t = Tensor::<2>::from_data(TensorData::new(delta, [r, 1]), device);
    let optical = sigma.clone() * delta_t;
    let tau_before = optical.clone().cumsum(1) - optical.clone();
    let transmittance = tau_before.neg().exp();
    let alpha = optical.neg().exp().neg().add_scalar(1.0);
    let k_phase = sampling.phase_per_metre();
    let (cos, sin): (Vec<f32>, Vec<f32>) = t
        .par_iter()
        .map(|&tk| {
            let (sin, cos) = (k_phase * f64::from(tk)).sin_cos();
            (cos as f32, sin as f32)
        })
        .unzip();
    let inv_t2: Vec<f32> = t.par_iter().map(|&tk| 1.0 / (tk * tk).max(1e-6)).collect();
    let t_tensor = Tensor::<2>::from_data(TensorData::new(t, [r, s]), device);
    let inv_t2 = Tensor::<2>::from_data(TensorData::new(inv_t2, [r, s]), device);
    let cos = Tensor::<2>::from_data(TensorData::new(cos, [r, s]), device);
    let sin = Tensor::<2>::from_data(TensorData::new(sin, [r, s]), device);
    let scale = field.log_scale.val().exp().reshape([1, 1]);
    let weight = transmittance.clone().powf_scalar(2.0)
        * alpha.clone()
        * reflectance.clone()
        * inv_t2.clone()
        * scale.clone();
    let p1 = (weight.clone() * cos).sum_dim(1).reshape([r]);
    let p2 = (weight * sin).sum_dim(1).reshape([r]);
    RenderedRays {
        p1,
        p2,
        t: t_tensor,
        sigma,
        transmittance,
        reflectance,
        blend,
    }
}

/// The rays moved by `shift`, as tensors that carry its gradient: origins and directions,
/// `[rays, 3]` each (the direction turned to first order, `d + w x d`).
fn shifted_rays(shift: &RayShift, rays: &RayBatch, device: &Device) -> (Tensor<2>, Tensor<2>) {
    let r = rays.len();
    let o = Tensor::<2>::from_data(TensorData::new(rays.origins.clone(), [r, 3]), device);
    let d = Tensor::<2>::from_data(TensorData::new(rays.dirs.clone(), [r, 3]), device);
    // w x d, with the columns rolled: (w_y d_z - w_z d_y, w_z d_x - w_x d_z, w_x d_y - w_y d_x).
    let roll = |k: [i64; 3]| Tensor::<1, Int>::from_data(TensorData::new(k.to_vec(), [3]), device);
    let w = shift.rotation.clone();
    let cross = w.clone().select(1, roll([1, 2, 0])) * d.clone().select(1, roll([2, 0, 1]))
        - w.select(1, roll([2, 0, 1])) * d.clone().select(1, roll([1, 2, 0]));
    (o + shift.translation.clone(), d + cross)
}

/// The trilinear corner weights of shifted samples (`moved`: the shifted rays' origins and
/// directions, [`shifted_rays`]), `[rays * samples, 8, 1]`, as tensors
/// through which the loss reaches the shift: each fractional coordinate is its host value
/// plus `(p - p_host) / cell`, which is zero in value and carries `d p / d shift`.
///
/// `host` holds, per sample and axis (`[rays * samples * 3]` each): the fractional
/// coordinate, the shifted position, and `1 / cell` (0 where the coordinate was clamped).
fn shifted_corner_weights(
    (origin, dir): &(Tensor<2>, Tensor<2>),
    t: &[f32],
    host: (Vec<f32>, Vec<f32>, Vec<f32>),
    [r, s]: [usize; 2],
    device: &Device,
) -> Tensor<3> {
    let n = r * s;
    let (fracs, positions, inv_cell) = host;
    let origin = origin.clone().reshape([r, 1, 3]);
    let dir = dir.clone().reshape([r, 1, 3]);
    let t = Tensor::<3>::from_data(TensorData::new(t.to_vec(), [r, s, 1]), device);
    let p = (origin + t * dir).reshape([n, 3]);
    let p_host = Tensor::<2>::from_data(TensorData::new(positions, [n, 3]), device);
    let inv_cell = Tensor::<2>::from_data(TensorData::new(inv_cell, [n, 3]), device);
    let frac =
        Tensor::<2>::from_data(TensorData::new(fracs, [n, 3]), device) + (p - p_host) * inv_cell;
    // Corner c's weight along axis a is f_a when bit a of c is set, else 1 - f_a:
    // (1 - bit) + (2 bit - 1) f_a.
    let mut weight: Option<Tensor<2>> = None;
    for a in 0..3 {
        let bits: Vec<f32> = (0..8).map(|c| ((c >> a) & 1) as f32).collect();
        let offset: Vec<f32> = bits.iter().map(|b| 1.0 - b).collect();
        let slope: Vec<f32> = bits.iter().map(|b| 2.0 * b - 1.0).collect();
        let offset = Tensor::<2>::from_data(TensorData::new(offset, [1, 8]), device);
        let slope = Tensor::<2>::from_data(TensorData::new(slope, [1, 8]), device);
        let f = frac.clone().narrow(1, a, 1);
        let axis = offset + f * slope;
        weight = Some(match weight {
            None => axis,
            Some(w) => w * axis,
        });
    }
    weight
        .unwrap_or_else(|| Tensor::ones([n, 8], device))
        .reshape([n, 8, 1])
}

/// Rays per block of [`SampleCorners::of`], the unit of the corner search's parallel work.
const CORNER_BLOCK_RAYS: usize = 128;

/// The grid corners of a run of rays' samples, as the renderer looks them up.
#[derive(Debug, Default)]
struct SampleCorners {
    /// Each sample's 8 corner cells, corner `c` offset by bit `a` of `c` along axis `a`,
    /// `[samples * 8]`.
    index: Vec<i64>,
    /// Their trilinear weights, `[samples * 8]` (unshifted rays only; shifted rays' weights
    /// are tensors, from the three following).
    weight: Vec<f32>,
    /// Shifted rays: each sample's fractional position in its cell per axis, `[samples * 3]`.
    fracs: Vec<f32>,
    /// Shifted rays: each sample's position, `[samples * 3]`.
    positions: Vec<f32>,
    /// Shifted rays: per axis `1 / cell` where the coordinate was not clamped to the grid,
    /// else 0 (no gradient there), `[samples * 3]`.
    inv_cell: Vec<f32>,
}

impl SampleCorners {
    /// The corners of the `s` samples at distances `t` (`[rays * s]`, all rays) of each ray
    /// in `rays`, whose origins and directions are `origins` and `dirs` (`[rays * 3]`).
    #[allow(clippy::too_many_arguments)]
    fn of(
        rays: std::ops::Range<usize>,
        origins: &[f32],
        dirs: &[f32],
        t: &[f32],
        s: usize,
        config: &FieldConfig,
        grid: &GridPlacement,
        shifted: bool,
    ) -> Self {
        let [nx, ny, nz] = config.grid;
        let n = rays.len() * s;
        let per_axis = if shifted { n * 3 } else { 0 };
        let mut out = Self {
            index: Vec::with_capacity(n * 8),
            weight: Vec::with_capacity(if shifted { 0 } else { n * 8 }),
            fracs: Vec::with_capacity(per_axis),
            positions: Vec::with_capacity(per_axis),
            inv_cell: Vec::with_capacity(per_axis),
        };
        for i in rays {
            let o = &origins[3 * i..3 * i + 3];
            let d = &dirs[3 * i..3 * i + 3];
            for &tk in &t[i * s..(i + 1) * s] {
                let p = [o[0] + d[0] * tk, o[1] + d[1] * tk, o[2] + d[2] * tk];
                let (base, frac, inside) = grid_cell(p, config.grid, grid);
                if shifted {
                    for a in 0..3 {
                        out.fracs.push(frac[a]);
                        out.positions.push(p[a]);
                        out.inv_cell.push(if inside[a] {
                            (1.0 / grid.cell[a]) as f32
                        } else {
                            0.0
                        });
                    }
                }
                for corner in 0..8 {
                    let (cx, cy, cz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
                    let idx = (base[0] + cx) + nx * ((base[1] + cy) + ny * (base[2] + cz));
                    debug_assert!(idx < nx * ny * nz);
                    let w = |f: f32, c: usize| if c == 1 { f } else { 1.0 - f };
                    out.index.push(idx as i64);
                    if !shifted {
                        out.weight
                            .push(w(frac[0], cx) * w(frac[1], cy) * w(frac[2], cz));
                    }
                }
            }
        }
        out
    }

    /// Blocks of consecutive rays joined in order.
    fn joined(blocks: Vec<Self>) -> Self {
        let mut blocks = blocks.into_iter();
        let mut out = blocks.next().unwrap_or_default();
        for b in blocks {
            out.index.extend_from_slice(&b.index);
            out.weight.extend_from_slice(&b.weight);
            out.fracs.extend_from_slice(&b.fracs);
            out.positions.extend_from_slice(&b.positions);
            out.inv_cell.extend_from_slice(&b.inv_cell);
        }
        out
    }
}
