//! The field's forward render fused per ray on the host: the grid lookup, both reflectance
//! MLPs and the compositing of the phase rendering equation in one pass over each ray's
//! samples, rays in parallel.
//!
//! A tensor renderer that autodiff can run back through builds every intermediate in
//! memory (`[samples, 8 corners, channels]` for the lookup, `[samples, 2 hidden]` for the
//! MLPs, a dozen `[rays, samples]` passes for compositing). Without gradients none of that
//! has to exist: [`HostField`] holds the field's parameters as plain arrays and renders a
//! ray in registers and one hidden row. Along a ray the samples are evenly spaced, so the
//! phasor turns by a fixed angle from one to the next and the transmittance falls by each
//! sample's own `1 - alpha`: one complex product and one exponential a sample, where the
//! tensor renderer takes a sine, a cosine and two exponentials.

use nirf_tof::phasor::SPEED_OF_LIGHT_M_S;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::direction;
use crate::grid::{GridPlacement, grid_cell};
use crate::lanes::{axpy, dot, relu};
use crate::lobe::LobeConfig;
use crate::rays::{RayBatch, RayOffset, turned};

/// How rays are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    /// Samples per ray.
    pub samples: usize,
    /// Opacity of raw value `softplus(x) = 1`, 1/m.
    pub sigma_scale: f64,
    /// Modulation frequency, Hz.
    pub modulation_hz: f64,
}

impl Sampling {
    /// The round trip's phase per metre of distance to a sample, `4 pi f / c`, radians.
    pub fn phase_per_metre(&self) -> f64 {
        4.0 * std::f64::consts::PI * self.modulation_hz / SPEED_OF_LIGHT_M_S
    }
}

/// Rays rendered per parallel task.
const BLOCK_RAYS: usize = 32;

/// A linear layer's parameters: `weight` `[inputs, outputs]` (row-major: `x W + b`), `bias`
/// `[outputs]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Layer {
    /// `[inputs, outputs]`.
    pub weight: Vec<f32>,
    /// `[outputs]`; `None`: no bias.
    pub bias: Option<Vec<f32>>,
}

/// The shared specular lobe's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct LobeArrays {
    /// Its grid over the slopes.
    pub config: LobeConfig,
    /// Raw values (softplus gives the lobe), `[cells^2]`, x fastest.
    pub raw: Vec<f32>,
    /// Raw specular strength per voxel cell (softplus gives it), `[cells]`.
    pub specular: Vec<f32>,
}

/// A field's parameters as plain arrays, with the shape they have.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldArrays {
    /// Voxel cells along local x, y, z (each at least 2).
    pub grid: [usize; 3],
    /// Features per cell; channel 0 is raw opacity.
    pub features: usize,
    /// Hidden width of each MLP.
    pub hidden: usize,
    /// Length of each frame's time code.
    pub time_code: usize,
    /// Octaves of the direction encoding ([`direction::encode`]).
    pub dir_octaves: usize,
    /// Frames (one time code each).
    pub frames: usize,
    /// Cell features, `[cells, features]`, cells in x-fastest order.
    pub cells: Vec<f32>,
    /// Time codes, `[frames, time_code]`.
    pub codes: Vec<f32>,
    /// Log of the global return scale.
    pub log_scale: f32,
    /// Static MLP's first layer, `[features - 1 + encoding, hidden]`.
    pub static_hidden: Layer,
    /// Static MLP's output (reflectance), `[hidden, 1]`.
    pub static_out: Layer,
    /// Time-dependent MLP's first layer, `[features - 1 + encoding + time_code, hidden]`.
    pub dyn_hidden: Layer,
    /// Time-dependent MLP's output (reflectance, blend weight), `[hidden, 2]`.
    pub dyn_out: Layer,
    /// The shared specular lobe; `None`: reflectance from the MLPs alone.
    pub lobe: Option<LobeArrays>,
}

/// A parameter whose size disagrees with the field's shape.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("field parameter {what}: {got} values, expected {expected} for the field's shape")]
pub struct ShapeError {
    /// Which parameter.
    pub what: &'static str,
    /// Its length.
    pub got: usize,
    /// The length the shape gives.
    pub expected: usize,
}

fn check(what: &'static str, v: &[f32], expected: usize) -> Result<(), ShapeError> {
    if v.len() == expected {
        Ok(())
    } else {
        Err(ShapeError {
            what,
            got: v.len(),
            expected,
        })
    }
}

/// A field's parameters, laid out to render.
#[derive(Debug, Clone)]
pub struct HostField {
    pub(crate) grid: [usize; 3],
    pub(crate) features: usize,
    pub(crate) time_code: usize,
    pub(crate) frames: usize,
    pub(crate) dir_octaves: usize,
    /// Channels per cell of `table`: the features, then the raw specular strength with a lobe.
    pub(crate) width: usize,
    /// `[cells, width]`.
    pub(crate) table: Vec<f32>,
    /// `[frames, time_code]`.
    pub(crate) codes: Vec<f32>,
    /// The lobe's grid and values (softplus of its raw values), `[cells^2]`.
    pub(crate) lobe: Option<(LobeConfig, Vec<f32>)>,
    /// The global return scale.
    pub(crate) scale: f32,
    /// Hidden width `h` of each MLP.
    pub(crate) hidden: usize,
    /// The features' rows of both first layers, `[features - 1, 2h]` (static then dynamic).
    pub(crate) w_features: Vec<f32>,
    /// The direction encoding's rows of both first layers, `[encoding, 2h]`.
    pub(crate) w_dir: Vec<f32>,
    /// The time code's rows of the dynamic first layer, `[time_code, h]`.
    pub(crate) w_code: Vec<f32>,
    /// Both first layers' biases, `[2h]`.
    pub(crate) b_hidden: Vec<f32>,
    /// The static output layer, `[h]`.
    pub(crate) w_static_out: Vec<f32>,
    /// The dynamic output layer's reflectance and blend columns, `[h]` each.
    pub(crate) w_dyn_out: [Vec<f32>; 2],
    /// The output layers' biases: static reflectance, dynamic reflectance, blend.
    pub(crate) b_out: [f32; 3],
}

/// What a host render gives, per ray.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HostRays {
    /// Phase output 1, training units, `[rays]`.
    pub p1: Vec<f32>,
    /// Phase output 2, `[rays]`.
    pub p2: Vec<f32>,
    /// With a lobe: how much P1 and P2 grow per unit of the lobe's value at each ray's slope
    /// (the phasors are linear in it), `[rays]` each.
    pub lobe_gain: Option<[Vec<f32>; 2]>,
    /// With profiles asked for: the samples along every ray.
    pub profiles: Option<SampleProfiles>,
}

/// The samples along rendered rays, ray by ray, `[rays * samples]` each.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleProfiles {
    /// Sample distances from the ray's origin, metres.
    pub t: Vec<f32>,
    /// Opacity, 1/m.
    pub sigma: Vec<f32>,
    /// One-way transmittance up to each sample.
    pub transmittance: Vec<f32>,
    /// Reflectance.
    pub reflectance: Vec<f32>,
}

impl SampleProfiles {
    fn with_capacity(n: usize) -> Self {
        Self {
            t: Vec::with_capacity(n),
            sigma: Vec::with_capacity(n),
            transmittance: Vec::with_capacity(n),
            reflectance: Vec::with_capacity(n),
        }
    }

    fn extend(&mut self, other: Self) {
        self.t.extend(other.t);
        self.sigma.extend(other.sigma);
        self.transmittance.extend(other.transmittance);
        self.reflectance.extend(other.reflectance);
    }
}

/// `softplus(x) = ln(1 + e^x)`, the identity above 20 (as burn's).
pub(crate) fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// One block's working rows.
struct Scratch {
    /// Both MLPs' hidden units of one sample, `[2h]`.
    hidden: Vec<f32>,
    /// The ray's own part of both first layers, `[2h]`.
    per_ray: Vec<f32>,
    /// The ray's direction encoding.
    enc: Vec<f32>,
    /// One sample's looked-up channels, `[width]`.
    feat: Vec<f32>,
}

impl HostField {
    /// The field of `arrays`; a parameter whose size disagrees with the shape is an error.
    pub fn new(arrays: FieldArrays) -> Result<Self, ShapeError> {
        let FieldArrays {
            grid,
            features: c,
            hidden: h,
            time_code: tc,
            dir_octaves,
            frames,
            cells,
            codes,
            log_scale,
            static_hidden,
            static_out,
            dyn_hidden,
            dyn_out,
            lobe,
        } = arrays;
        let n_cells: usize = grid.iter().product();
        let e = direction::encoding_len(dir_octaves);
        let f = c.saturating_sub(1);
        let frames = frames.max(1);
        check("grid", &cells, n_cells * c)?;
        check("time codes", &codes, frames * tc)?;
        check("static first layer", &static_hidden.weight, (f + e) * h)?;
        check("dynamic first layer", &dyn_hidden.weight, (f + e + tc) * h)?;
        check("static output layer", &static_out.weight, h)?;
        check("dynamic output layer", &dyn_out.weight, 2 * h)?;
        let bias = |layer: &Layer, what: &'static str, len: usize| match &layer.bias {
            Some(b) => check(what, b, len).map(|()| b.clone()),
            None => Ok(vec![0.0; len]),
        };
        let mut b_hidden = bias(&static_hidden, "static first bias", h)?;
        b_hidden.extend(bias(&dyn_hidden, "dynamic first bias", h)?);
        let b_static = bias(&static_out, "static output bias", 1)?;
        let b_dyn = bias(&dyn_out, "dynamic output bias", 2)?;
        let (width, table, lobe) = match lobe {
            Some(l) => {
                check("specular", &l.specular, n_cells)?;
                check("lobe", &l.raw, l.config.cells.max(2).pow(2))?;
                let mut table = Vec::with_capacity(n_cells * (c + 1));
                for (row, s) in cells.chunks_exact(c.max(1)).zip(&l.specular) {
                    table.extend_from_slice(row);
                    table.push(*s);
                }
                let values = l.raw.into_iter().map(softplus).collect();
                (c + 1, table, Some((l.config, values)))
            }
            None => (c, cells, None),
        };
        let (ws, wd) = (&static_hidden.weight, &dyn_hidden.weight);
        // Rows `rows` of both first layers side by side, `[rows, 2h]`.
        let both = |rows: std::ops::Range<usize>| {
            let mut out = Vec::with_capacity(rows.len() * 2 * h);
            for k in rows {
                out.extend_from_slice(&ws[k * h..(k + 1) * h]);
                out.extend_from_slice(&wd[k * h..(k + 1) * h]);
            }
            out
        };
        Ok(Self {
            grid,
            features: c,
            time_code: tc,
            frames,
            dir_octaves,
            width,
            table,
            codes,
            lobe,
            scale: log_scale.exp(),
            hidden: h,
            w_features: both(0..f),
            w_dir: both(f..f + e),
            w_code: wd[(f + e) * h..].to_vec(),
            b_hidden,
            w_static_out: static_out.weight,
            w_dyn_out: [
                dyn_out.weight.iter().step_by(2).copied().collect(),
                dyn_out.weight.iter().skip(1).step_by(2).copied().collect(),
            ],
            b_out: [b_static[0], b_dyn[0], b_dyn[1]],
        })
    }

    /// Renders `rays` laid out on `grid` with samples at their bins' centres, each ray
    /// moved by its `offsets` entry when given (the origin by the translation, the
    /// direction turned to first order, [`turned`]; the sample distances those of the ray as
    /// given). With `profiles`, every sample's distance, opacity, transmittance and
    /// reflectance comes back too. A ray without an `offsets` entry is not moved; a ray
    /// whose frame index lies outside the field's frames takes the nearest frame's code.
    pub fn render(
        &self,
        grid: &GridPlacement,
        sampling: &Sampling,
        rays: &RayBatch,
        offsets: Option<&[RayOffset]>,
        profiles: bool,
    ) -> HostRays {
        let r = rays.len();
        let s = sampling.samples.max(1);
        let empty = |n: usize| HostRays {
            p1: Vec::with_capacity(n),
            p2: Vec::with_capacity(n),
            lobe_gain: self
                .lobe
                .as_ref()
                .map(|_| [Vec::with_capacity(n), Vec::with_capacity(n)]),
            profiles: profiles.then(|| SampleProfiles::with_capacity(n * s)),
        };
        let blocks: Vec<HostRays> = (0..r.div_ceil(BLOCK_RAYS))
            .into_par_iter()
            .map(|b| {
                let span = b * BLOCK_RAYS..((b + 1) * BLOCK_RAYS).min(r);
                let mut out = empty(span.len());
                let mut scratch = Scratch {
                    hidden: vec![0f32; 2 * self.hidden],
                    per_ray: vec![0f32; 2 * self.hidden],
                    enc: Vec::with_capacity(direction::encoding_len(self.dir_octaves)),
                    feat: vec![0f32; self.width],
                };
                for i in span {
                    let offset = offsets.and_then(|o| o.get(i));
                    self.render_ray(grid, sampling, rays, i, offset, &mut scratch, &mut out);
                }
                out
            })
            .collect();
        let mut joined = empty(r);
        for b in blocks {
            joined.p1.extend(b.p1);
            joined.p2.extend(b.p2);
            if let (Some([j1, j2]), Some([b1, b2])) = (joined.lobe_gain.as_mut(), b.lobe_gain) {
                j1.extend(b1);
                j2.extend(b2);
            }
            if let (Some(j), Some(b)) = (joined.profiles.as_mut(), b.profiles) {
                j.extend(b);
            }
        }
        joined
    }

    /// Ray `i` of `rays` moved by `offset` (the origin by the translation, the direction
    /// turned to first order): its origin, direction and frame (the nearest of the field's),
    /// with its direction encoding left in `enc` and its own part of both first layers
    /// (direction, time code, biases) in `per_ray`, `[2h]`.
    pub(crate) fn ray_start(
        &self,
        rays: &RayBatch,
        i: usize,
        offset: Option<&RayOffset>,
        enc: &mut Vec<f32>,
        per_ray: &mut [f32],
    ) -> ([f32; 3], [f32; 3], usize) {
        let h = self.hidden;
        let mut o = [
            rays.origins[3 * i],
            rays.origins[3 * i + 1],
            rays.origins[3 * i + 2],
        ];
        let mut d = [rays.dirs[3 * i], rays.dirs[3 * i + 1], rays.dirs[3 * i + 2]];
        if let Some(off) = offset {
            d = turned([off[0], off[1], off[2]], d);
            for a in 0..3 {
                o[a] += off[3 + a];
            }
        }
        enc.clear();
        direction::encode(d, self.dir_octaves, enc);
        per_ray.copy_from_slice(&self.b_hidden);
        for (row, &x) in self.w_dir.chunks_exact(2 * h).zip(enc.iter()) {
            axpy(per_ray, x, row);
        }
        let tc = self.time_code;
        let frame = usize::try_from(rays.frame[i])
            .unwrap_or(0)
            .min(self.frames - 1);
        for (row, &x) in self
            .w_code
            .chunks_exact(h.max(1))
            .zip(&self.codes[frame * tc..(frame + 1) * tc])
        {
            axpy(&mut per_ray[h..], x, row);
        }
        (o, d, frame)
    }

    /// Ray `i` of `rays`, moved by `offset`, rendered and appended to `out`.
    #[allow(clippy::too_many_arguments)]
    fn render_ray(
        &self,
        grid: &GridPlacement,
        sampling: &Sampling,
        rays: &RayBatch,
        i: usize,
        offset: Option<&RayOffset>,
        scratch: &mut Scratch,
        out: &mut HostRays,
    ) {
        let Scratch {
            hidden,
            per_ray,
            enc,
            feat,
        } = scratch;
        let h = self.hidden;
        let h2 = 2 * h;
        let c = self.features;
        let s = sampling.samples.max(1);
        let (o, d, _) = self.ray_start(rays, i, offset, enc, per_ray);
        let lobe_at_ray = self.lobe.as_ref().map(|(lobe, values)| {
            lobe.corners(direction::slopes(d))
                .iter()
                .map(|&(idx, w)| values[idx] * w)
                .sum::<f32>()
        });
        let (t0, t1) = (rays.t_near[i], rays.t_far[i]);
        let step = (t1 - t0) / s as f32;
        let [nx, ny, _] = self.grid;
        let wd = self.width;
        let sigma_scale = sampling.sigma_scale as f32;
        // The phasor at the first sample, and its turn from one sample to the next, in f64.
        let k_phase = sampling.phase_per_metre();
        let first = f64::from(t0 + 0.5 * step);
        let (mut sin, mut cos) = (k_phase * first).sin_cos();
        let (turn_sin, turn_cos) = (k_phase * f64::from(step)).sin_cos();
        let (mut acc1, mut acc2, mut gain1, mut gain2) = (0f32, 0f32, 0f32, 0f32);
        let mut transmittance = 1f32;
        for k in 0..s {
            let tk = t0 + (k as f32 + 0.5) * step;
            let p = [o[0] + d[0] * tk, o[1] + d[1] * tk, o[2] + d[2] * tk];
            let (base, frac, _) = grid_cell(p, self.grid, grid);
            feat.fill(0.0);
            for corner in 0..8 {
                let (cx, cy, cz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
                let idx = (base[0] + cx) + nx * ((base[1] + cy) + ny * (base[2] + cz));
                let w = |f: f32, c: usize| if c == 1 { f } else { 1.0 - f };
                let weight = w(frac[0], cx) * w(frac[1], cy) * w(frac[2], cz);
                let row = &self.table[idx * wd..(idx + 1) * wd];
                for (acc, &v) in feat.iter_mut().zip(row) {
                    *acc += weight * v;
                }
            }
            let sigma = softplus(feat[0]) * sigma_scale;
            hidden.copy_from_slice(per_ray);
            for (row, &x) in self.w_features.chunks_exact(h2).zip(&feat[1..c.max(1)]) {
                for (acc, &w) in hidden.iter_mut().zip(row) {
                    *acc += x * w;
                }
            }
            relu(hidden);
            let o_static = self.b_out[0] + dot(&hidden[..h], &self.w_static_out);
            let o_dyn = self.b_out[1] + dot(&hidden[h..], &self.w_dyn_out[0]);
            let o_blend = self.b_out[2] + dot(&hidden[h..], &self.w_dyn_out[1]);
            let l_static = softplus(o_static);
            let blend = sigmoid(o_blend);
            let mut reflectance = l_static + (softplus(o_dyn) - l_static) * blend;
            let mut strength = 0.0;
            if let Some(at_ray) = lobe_at_ray {
                strength = softplus(feat[c]);
                reflectance += strength * at_ray;
            }
            // Compositing: light crosses the medium twice, falls as the inverse square.
            let kept = (-sigma * step).exp();
            let alpha = 1.0 - kept;
            let inv_t2 = 1.0 / (tk * tk).max(1e-6);
            let common = transmittance * transmittance * alpha * inv_t2 * self.scale;
            let (c32, s32) = (cos as f32, sin as f32);
            let w = common * reflectance;
            acc1 += w * c32;
            acc2 += w * s32;
            let g = common * strength;
            gain1 += g * c32;
            gain2 += g * s32;
            if let Some(p) = out.profiles.as_mut() {
                p.t.push(tk);
                p.sigma.push(sigma);
                p.transmittance.push(transmittance);
                p.reflectance.push(reflectance);
            }
            transmittance *= kept;
            (sin, cos) = (
                sin * turn_cos + cos * turn_sin,
                cos * turn_cos - sin * turn_sin,
            );
        }
        out.p1.push(acc1);
        out.p2.push(acc2);
        if let Some([g1, g2]) = out.lobe_gain.as_mut() {
            g1.push(gain1);
            g2.push(gain2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field of uniform opacity `raw` and reflectance `softplus(1)` everywhere (every
    /// weight zero, only the biases set), over a 3 x 3 x 3 grid.
    fn uniform(raw: f32) -> FieldArrays {
        let (c, h, tc, octaves) = (2usize, 1usize, 1usize, 0usize);
        let e = direction::encoding_len(octaves);
        let zeros = |n: usize| vec![0f32; n];
        FieldArrays {
            grid: [3, 3, 3],
            features: c,
            hidden: h,
            time_code: tc,
            dir_octaves: octaves,
            frames: 1,
            cells: (0..27).flat_map(|_| [raw, 0.0]).collect(),
            codes: zeros(tc),
            log_scale: 0.5,
            static_hidden: Layer {
                weight: zeros((c - 1 + e) * h),
                bias: None,
            },
            static_out: Layer {
                weight: zeros(h),
                bias: Some(vec![1.0]),
            },
            dyn_hidden: Layer {
                weight: zeros((c - 1 + e + tc) * h),
                bias: None,
            },
            // The blend's bias far below zero: the static part alone.
            dyn_out: Layer {
                weight: zeros(2 * h),
                bias: Some(vec![0.0, -40.0]),
            },
            lobe: None,
        }
    }

    /// The rendering equation summed directly: each sample's own sine, cosine and
    /// transmittance from the sum of the opacity before it.
    fn direct(sigma: f64, refl: f64, scale: f64, t0: f64, t1: f64, s: usize, k: f64) -> [f64; 2] {
        let step = (t1 - t0) / s as f64;
        let mut p = [0f64; 2];
        for i in 0..s {
            let t = t0 + (i as f64 + 0.5) * step;
            let tr = (-sigma * step * i as f64).exp();
            let alpha = 1.0 - (-sigma * step).exp();
            let w = tr * tr * alpha * refl * scale / (t * t);
            p[0] += w * (k * t).cos();
            p[1] += w * (k * t).sin();
        }
        p
    }

    #[test]
    fn a_uniform_field_renders_as_the_equation_summed_sample_by_sample() {
        let raw = 0.3f32;
        let field = HostField::new(uniform(raw)).expect("consistent arrays");
        let grid = GridPlacement {
            min: [-0.03, -0.03, 0.0],
            cell: [0.02, 0.02, 0.02],
        };
        let sampling = Sampling {
            samples: 64,
            sigma_scale: 40.0,
            modulation_hz: 20e6,
        };
        let mut rays = RayBatch::default();
        rays.push([0.0, 0.0, -0.5], [0.0, 0.0, 1.0], 0.5, 0.56, 0);
        rays.push([0.01, 0.0, -0.8], [0.0, 0.0, 1.0], 0.8, 0.86, 0);
        let out = field.render(&grid, &sampling, &rays, None, true);
        let sigma = f64::from(raw).exp().ln_1p() * sampling.sigma_scale;
        let refl = 1f64.exp().ln_1p();
        let k = sampling.phase_per_metre();
        for (i, (t0, t1)) in [(0.5, 0.56), (0.8, 0.86)].into_iter().enumerate() {
            let want = direct(sigma, refl, 0.5f64.exp(), t0, t1, 64, k);
            let got = [f64::from(out.p1[i]), f64::from(out.p2[i])];
            let norm = want[0].hypot(want[1]);
            assert!(norm > 1.0, "a return to compare: {want:?}");
            for a in 0..2 {
                assert!(
                    (got[a] - want[a]).abs() < 1e-5 * norm,
                    "ray {i}, output {a}: {} against {}",
                    got[a],
                    want[a]
                );
            }
        }
        // The profile's last transmittance is the product of every sample's before it.
        let p = out.profiles.expect("asked for");
        let step = 0.06 / 64.0;
        let last = p.transmittance[63];
        let want = (-sigma * step * 63.0).exp();
        assert!(
            (f64::from(last) - want).abs() < 1e-5,
            "{last} against {want}"
        );
    }

    #[test]
    fn arrays_of_another_shape_are_refused_by_name() {
        let mut arrays = uniform(0.0);
        arrays.dyn_out.bias = Some(vec![0.0]);
        let err = HostField::new(arrays).expect_err("a bias too short");
        assert_eq!(
            err,
            ShapeError {
                what: "dynamic output bias",
                got: 1,
                expected: 2
            }
        );
        assert!(
            err.to_string()
                .contains("dynamic output bias: 1 values, expected 2")
        );
    }
}
