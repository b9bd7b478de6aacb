//! The training loss's gradient, fused per ray on the host: the forward render of
//! [`crate::march`] and its backward pass in one sweep over each ray's samples, for every
//! parameter of the field and for each ray's pose offset.
//!
//! It is the same function, and the same derivative, as the tensor renderer run back by
//! autodiff (`nirf-field`'s `render_shifted` with the trainer's loss; the field's tests
//! compare the two), without the tensors autodiff keeps for its way back: a ray's samples
//! are kept in one row of scratch per sample and the gradient is summed straight into
//! per-thread buffers, one per core, added up at the end.
//!
//! For one ray with samples `k` (spacing `delta`, distance `t_k`), the phasor weight is
//! `w_k = scale T_k^2 alpha_k L_k / t_k^2` and `P = sum_k w_k e^{i phi_k}`. With `q_k =
//! dloss/dP1 cos phi_k + dloss/dP2 sin phi_k`:
//! - `dloss/dL_k = q_k w_k / L_k`, and `dloss/dlog_scale = sum_k q_k w_k`;
//! - `dloss/dsigma_j = q_j (w_j / alpha_j) delta e^{-sigma_j delta} - 2 delta sum_{k>j} q_k
//!   w_k` (the sample's own opacity, then the transmittance of every sample behind it),
//!   summed from the ray's far end;
//! - the reflectance's derivative runs back through the blend, both MLPs and the lobe, the
//!   opacity's through its softplus, and both through the trilinear lookup into the 8 cells
//!   around the sample (and, with pose offsets, into the sample's position).

use rayon::prelude::*;

use crate::direction;
use crate::grid::{GridPlacement, grid_cell};
use crate::lanes::{axpy, dot, relu};
use crate::march::{FieldArrays, HostField, Layer, LobeArrays, Sampling, sigmoid};
use crate::rays::{RayBatch, RayOffset};

/// What each ray is fitted to, and how much each term weighs.
#[derive(Debug, Clone, Copy)]
pub struct Targets<'a> {
    /// Measured phase output 1 per ray.
    pub p1: &'a [f32],
    /// Measured phase output 2 per ray.
    pub p2: &'a [f32],
    /// Each ray's weight in the data loss, `w_i` in `sum_i w_i |P_i - y_i|^2` (a mean over
    /// the batch has `1 / rays` in it).
    pub weight: &'a [f32],
    /// The weight of each sample's blend in the loss (a penalty `b mean(blend)` over `r`
    /// rays of `s` samples is `b / (r s)`).
    pub blend_weight: f32,
}

/// Which gradients to compute: the field's parameters' (training) and each ray's pose
/// offset's (pose refinement, and a frozen field's fit of new frames' poses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wanted {
    /// The gradient with respect to every parameter of the field.
    pub field: bool,
    /// The gradient with respect to each ray's offset (only where offsets are given).
    pub offsets: bool,
}

/// A batch's loss and its gradients.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchGradients {
    /// The data term `sum_i w_i |P_i - y_i|^2`.
    pub data_loss: f64,
    /// The blend term, `blend_weight` times the sum of every sample's blend.
    pub blend_loss: f64,
    /// The loss's gradient with respect to each parameter, in the parameters' own layout
    /// ([`FieldArrays`]: raw lobe values and specular strengths, and a bias for every layer);
    /// `None` unless asked for.
    pub field: Option<FieldArrays>,
    /// The loss's gradient with respect to each ray's offset (rotation vector, then
    /// translation), `[rays]`; `None` unless asked for with offsets given.
    pub offsets: Option<Vec<RayOffset>>,
}

/// One sample's forward values, kept for its way back.
#[derive(Debug, Clone, Copy, Default)]
struct SampleState {
    t: f32,
    kept: f32,
    transmittance: f32,
    reflectance: f32,
    strength: f32,
    cos: f32,
    sin: f32,
    /// Static and dynamic reflectance, and the blend weight.
    parts: [f32; 3],
    /// The derivatives of the softplus and sigmoid that give them, and of the opacity's
    /// and the specular strength's softplus: `d l_static`, `d l_dyn`, `d blend`, `d sigma`,
    /// `d strength` over their raw values.
    slopes: [f32; 5],
    base: [usize; 3],
    frac: [f32; 3],
    inside: [bool; 3],
}

/// The gradient summed over one thread's rays, in [`HostField`]'s fused layout.
struct Sums {
    table: Vec<f32>,
    codes: Vec<f32>,
    log_scale: f64,
    w_features: Vec<f32>,
    w_dir: Vec<f32>,
    w_code: Vec<f32>,
    b_hidden: Vec<f32>,
    w_static_out: Vec<f32>,
    w_dyn_out: [Vec<f32>; 2],
    b_out: [f64; 3],
    /// With respect to the lobe's values (softplus of the raw ones).
    lobe: Vec<f32>,
    data_loss: f64,
    blend_loss: f64,
}

impl Sums {
    fn zeros(field: &HostField, with_field: bool) -> Self {
        let z = |n: usize| {
            if with_field {
                vec![0f32; n]
            } else {
                Vec::new()
            }
        };
        let h = field.hidden;
        Self {
            table: z(field.table.len()),
            codes: z(field.codes.len()),
            log_scale: 0.0,
            w_features: z(field.w_features.len()),
            w_dir: z(field.w_dir.len()),
            w_code: z(field.w_code.len()),
            b_hidden: z(2 * h),
            w_static_out: z(h),
            w_dyn_out: [z(h), z(h)],
            b_out: [0.0; 3],
            lobe: z(field.lobe.as_ref().map_or(0, |(_, v)| v.len())),
            data_loss: 0.0,
            blend_loss: 0.0,
        }
    }

    /// Adds `other` in.
    fn add(&mut self, other: &Self) {
        let add = |a: &mut Vec<f32>, b: &Vec<f32>| {
            a.par_chunks_mut(1 << 14)
                .zip(b.par_chunks(1 << 14))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(x, y)| *x += y));
        };
        add(&mut self.table, &other.table);
        add(&mut self.codes, &other.codes);
        add(&mut self.w_features, &other.w_features);
        add(&mut self.w_dir, &other.w_dir);
        add(&mut self.w_code, &other.w_code);
        add(&mut self.b_hidden, &other.b_hidden);
        add(&mut self.w_static_out, &other.w_static_out);
        add(&mut self.w_dyn_out[0], &other.w_dyn_out[0]);
        add(&mut self.w_dyn_out[1], &other.w_dyn_out[1]);
        add(&mut self.lobe, &other.lobe);
        self.log_scale += other.log_scale;
        for a in 0..3 {
            self.b_out[a] += other.b_out[a];
        }
        self.data_loss += other.data_loss;
        self.blend_loss += other.blend_loss;
    }
}

/// One ray's working rows.
struct RayScratch {
    enc: Vec<f32>,
    per_ray: Vec<f32>,
    d_per_ray: Vec<f32>,
    /// `[samples, width]`.
    feat: Vec<f32>,
    /// Hidden pre-activations, `[samples, 2h]`.
    pre: Vec<f32>,
    samples: Vec<SampleState>,
    /// One sample's hidden units after the ReLU, `[2h]`.
    act: Vec<f32>,
    dh: Vec<f32>,
    dfeat: Vec<f32>,
}

/// `softplus(x)` and its derivative `sigmoid(x)`, from one exponential (as the renderer's,
/// the identity above 20).
fn softplus_and_slope(x: f32) -> (f32, f32) {
    if x > 20.0 {
        (x, 1.0)
    } else {
        let e = x.exp();
        (e.ln_1p(), e / (1.0 + e))
    }
}

/// `a x b`.
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

impl HostField {
    /// The loss of `rays` against `targets` and its gradients, as [`HostField::render`]
    /// renders them except for where the samples sit: with `jitter` (`[rays * samples]`,
    /// each in `[0, 1)`) sample `k` of a ray sits at `k + jitter` bins from its entry, as
    /// the trainer's stratified sampling places it; without, at its bin's centre. Each ray
    /// moves by its `offsets` entry when given, as in [`HostField::render`].
    ///
    /// The loss is `sum_i w_i ((P1_i - y1_i)^2 + (P2_i - y2_i)^2) + b sum blend` over the
    /// rays `i` and all their samples ([`Targets`]).
    ///
    /// # Panics
    ///
    /// If `targets`, `jitter` or `offsets` is shorter than the batch says.
    #[allow(clippy::too_many_arguments)]
    pub fn gradients(
        &self,
        grid: &GridPlacement,
        sampling: &Sampling,
        rays: &RayBatch,
        jitter: Option<&[f32]>,
        offsets: Option<&[RayOffset]>,
        targets: &Targets<'_>,
        wanted: Wanted,
    ) -> BatchGradients {
        let r = rays.len();
        let s = sampling.samples.max(1);
        assert!(
            targets.p1.len() >= r && targets.p2.len() >= r && targets.weight.len() >= r,
            "targets for {r} rays"
        );
        assert!(
            jitter.is_none_or(|j| j.len() >= r * s),
            "jitter for {r} rays"
        );
        assert!(offsets.is_none_or(|o| o.len() >= r), "offsets for {r} rays");
        let want_offsets = wanted.offsets && offsets.is_some();
        let threads = rayon::current_num_threads().clamp(1, r.max(1));
        let per_thread = r.div_ceil(threads);
        let parts: Vec<(Sums, Vec<RayOffset>)> = (0..threads)
            .into_par_iter()
            .map(|part| {
                let span = (part * per_thread).min(r)..((part + 1) * per_thread).min(r);
                let mut sums = Sums::zeros(self, wanted.field);
                let mut ray_grads = Vec::with_capacity(if want_offsets { span.len() } else { 0 });
                let h2 = 2 * self.hidden;
                let mut scratch = RayScratch {
                    enc: Vec::with_capacity(direction::encoding_len(self.dir_octaves)),
                    per_ray: vec![0.0; h2],
                    d_per_ray: vec![0.0; h2],
                    feat: vec![0.0; s * self.width],
                    pre: vec![0.0; s * h2],
                    samples: vec![SampleState::default(); s],
                    act: vec![0.0; h2],
                    dh: vec![0.0; h2],
                    dfeat: vec![0.0; self.width],
                };
                for i in span {
                    let ray = RayInput {
                        i,
                        jitter: jitter.map(|j| &j[i * s..(i + 1) * s]),
                        offset: offsets.map(|o| &o[i]),
                    };
                    let g = self.ray_gradient(
                        grid,
                        sampling,
                        rays,
                        &ray,
                        targets,
                        wanted.field,
                        want_offsets,
                        &mut scratch,
                        &mut sums,
                    );
                    if want_offsets {
                        ray_grads.push(g);
                    }
                }
                (sums, ray_grads)
            })
            .collect();
        let mut parts = parts.into_iter();
        let (mut sums, mut ray_grads) = parts
            .next()
            .unwrap_or_else(|| (Sums::zeros(self, wanted.field), Vec::new()));
        for (other, grads) in parts {
            sums.add(&other);
            ray_grads.extend(grads);
        }
        BatchGradients {
            data_loss: sums.data_loss,
            blend_loss: sums.blend_loss,
            field: wanted.field.then(|| self.in_parameter_layout(&sums)),
            offsets: want_offsets.then_some(ray_grads),
        }
    }

    /// The summed gradient in the parameters' own layout.
    fn in_parameter_layout(&self, sums: &Sums) -> FieldArrays {
        let (c, h, tc) = (self.features, self.hidden, self.time_code);
        let wd = self.width;
        let f = c.saturating_sub(1);
        let e = direction::encoding_len(self.dir_octaves);
        let n_cells = self.table.len() / wd.max(1);
        let mut cells = Vec::with_capacity(n_cells * c);
        let mut specular = Vec::with_capacity(if wd > c { n_cells } else { 0 });
        for row in sums.table.chunks_exact(wd.max(1)) {
            cells.extend_from_slice(&row[..c]);
            if wd > c {
                specular.push(row[c]);
            }
        }
        // The fused first layers `[rows, 2h]` (static, then dynamic) split back.
        let half = |m: &[f32], upper: bool| -> Vec<f32> {
            m.chunks_exact(2 * h)
                .flat_map(|row| if upper { &row[h..] } else { &row[..h] })
                .copied()
                .collect()
        };
        let mut static_w = half(&sums.w_features, false);
        static_w.extend(half(&sums.w_dir, false));
        let mut dyn_w = half(&sums.w_features, true);
        dyn_w.extend(half(&sums.w_dir, true));
        dyn_w.extend_from_slice(&sums.w_code);
        debug_assert_eq!(static_w.len(), (f + e) * h);
        let dyn_out: Vec<f32> = sums.w_dyn_out[0]
            .iter()
            .zip(&sums.w_dyn_out[1])
            .flat_map(|(&a, &b)| [a, b])
            .collect();
        let lobe = self.lobe.as_ref().map(|(config, values)| LobeArrays {
            config: *config,
            // d softplus(x) / dx = sigmoid(x) = 1 - e^{-softplus(x)}.
            raw: values
                .iter()
                .zip(&sums.lobe)
                .map(|(&v, &g)| g * (1.0 - (-v).exp()))
                .collect(),
            specular,
        });
        FieldArrays {
            grid: self.grid,
            features: c,
            hidden: h,
            time_code: tc,
            dir_octaves: self.dir_octaves,
            frames: self.frames,
            cells,
            codes: sums.codes.clone(),
            log_scale: sums.log_scale as f32,
            static_hidden: Layer {
                weight: static_w,
                bias: Some(sums.b_hidden[..h].to_vec()),
            },
            static_out: Layer {
                weight: sums.w_static_out.clone(),
                bias: Some(vec![sums.b_out[0] as f32]),
            },
            dyn_hidden: Layer {
                weight: dyn_w,
                bias: Some(sums.b_hidden[h..].to_vec()),
            },
            dyn_out: Layer {
                weight: dyn_out,
                bias: Some(vec![sums.b_out[1] as f32, sums.b_out[2] as f32]),
            },
            lobe,
        }
    }

    /// One ray's forward and backward pass: its loss and the field's gradient summed into
    /// `sums` (the field's only with `with_field`), and its offset's gradient returned
    /// (zero unless `with_offsets`).
    #[allow(clippy::too_many_arguments)]
    fn ray_gradient(
        &self,
        grid: &GridPlacement,
        sampling: &Sampling,
        rays: &RayBatch,
        ray: &RayInput<'_>,
        targets: &Targets<'_>,
        with_field: bool,
        with_offsets: bool,
        scratch: &mut RayScratch,
        sums: &mut Sums,
    ) -> RayOffset {
        let RayScratch {
            enc,
            per_ray,
            d_per_ray,
            feat,
            pre,
            samples,
            act,
            dh,
            dfeat,
        } = scratch;
        let i = ray.i;
        let h = self.hidden;
        let h2 = 2 * h;
        let c = self.features;
        let f = c.saturating_sub(1);
        let wd = self.width;
        let s = sampling.samples.max(1);
        let d0 = [rays.dirs[3 * i], rays.dirs[3 * i + 1], rays.dirs[3 * i + 2]];
        let (o, d, frame) = self.ray_start(rays, i, ray.offset, enc, per_ray);
        let tc = self.time_code;
        let code = &self.codes[frame * tc..(frame + 1) * tc];
        let slope = direction::slopes(d);
        let lobe_corners = self.lobe.as_ref().map(|(lobe, _)| lobe.corners(slope));
        let at_ray = match (&self.lobe, &lobe_corners) {
            (Some((_, values)), Some(corners)) => {
                corners.iter().map(|&(idx, w)| values[idx] * w).sum::<f32>()
            }
            _ => 0.0,
        };
        let (t0, t1) = (rays.t_near[i], rays.t_far[i]);
        let step = (t1 - t0) / s as f32;
        let [nx, ny, _] = self.grid;
        let sigma_scale = sampling.sigma_scale as f32;
        let k_phase = sampling.phase_per_metre();
        // Forward: every sample's state, and the phasor.
        let (mut p1, mut p2) = (0f32, 0f32);
        let mut transmittance = 1f32;
        for k in 0..s {
            let u = ray.jitter.map_or(0.5, |j| j[k]);
            let tk = t0 + (k as f32 + u) * step;
            let p = [o[0] + d[0] * tk, o[1] + d[1] * tk, o[2] + d[2] * tk];
            let (base, frac, inside) = grid_cell(p, self.grid, grid);
            let fk = &mut feat[k * wd..(k + 1) * wd];
            fk.fill(0.0);
            for corner in 0..8 {
                let (idx, weight) = corner_of(corner, base, frac, nx, ny);
                axpy(fk, weight, &self.table[idx * wd..(idx + 1) * wd]);
            }
            let (raw_sigma, d_raw_sigma) = softplus_and_slope(fk[0]);
            let sigma = raw_sigma * sigma_scale;
            let hk = &mut pre[k * h2..(k + 1) * h2];
            hk.copy_from_slice(per_ray);
            for (row, &x) in self.w_features.chunks_exact(h2).zip(&fk[1..=f]) {
                axpy(hk, x, row);
            }
            act.copy_from_slice(hk);
            relu(act);
            let out = [
                self.b_out[0] + dot(&act[..h], &self.w_static_out),
                self.b_out[1] + dot(&act[h..], &self.w_dyn_out[0]),
                self.b_out[2] + dot(&act[h..], &self.w_dyn_out[1]),
            ];
            let (l_static, d_static) = softplus_and_slope(out[0]);
            let (l_dyn, d_dyn) = softplus_and_slope(out[1]);
            let blend = sigmoid(out[2]);
            let mut reflectance = l_static + (l_dyn - l_static) * blend;
            let (mut strength, mut d_strength) = (0.0, 0.0);
            if self.lobe.is_some() {
                (strength, d_strength) = softplus_and_slope(fk[c]);
                reflectance += strength * at_ray;
            }
            let kept = (-sigma * step).exp();
            let inv_t2 = 1.0 / (tk * tk).max(1e-6);
            let (sin, cos) = (k_phase * f64::from(tk)).sin_cos();
            let (cos, sin) = (cos as f32, sin as f32);
            let w =
                transmittance * transmittance * (1.0 - kept) * inv_t2 * self.scale * reflectance;
            p1 += w * cos;
            p2 += w * sin;
            sums.blend_loss += f64::from(targets.blend_weight * blend);
            samples[k] = SampleState {
                t: tk,
                kept,
                transmittance,
                reflectance,
                strength,
                cos,
                sin,
                parts: [l_static, l_dyn, blend],
                slopes: [
                    d_static,
                    d_dyn,
                    blend * (1.0 - blend),
                    d_raw_sigma,
                    d_strength,
                ],
                base,
                frac,
                inside,
            };
            transmittance *= kept;
        }
        let weight = targets.weight[i];
        let (r1, r2) = (p1 - targets.p1[i], p2 - targets.p2[i]);
        sums.data_loss += f64::from(weight) * f64::from(r1 * r1 + r2 * r2);
        let (g1, g2) = (2.0 * weight * r1, 2.0 * weight * r2);
        // Backward, from the ray's far end.
        d_per_ray.fill(0.0);
        let (mut d_at_ray, mut behind, mut d_log_scale) = (0f32, 0f32, 0f32);
        let mut g_origin = [0f32; 3];
        let mut g_dir = [0f32; 3];
        for k in (0..s).rev() {
            let st = samples[k];
            let inv_t2 = 1.0 / (st.t * st.t).max(1e-6);
            let q = g1 * st.cos + g2 * st.sin;
            // `w / (alpha L)`: what the sample's weight is per unit of opacity and reflectance.
            let base_w = st.transmittance * st.transmittance * inv_t2 * self.scale;
            let alpha = 1.0 - st.kept;
            let w = base_w * alpha * st.reflectance;
            let d_refl = q * base_w * alpha;
            d_log_scale += q * w;
            let d_sigma = q * base_w * st.reflectance * step * st.kept - 2.0 * step * behind;
            behind += q * w;
            // The blend and both MLPs' outputs.
            let [ls, ld, b] = st.parts;
            let d_blend = d_refl * (ld - ls) + targets.blend_weight;
            let dos = d_refl * (1.0 - b) * st.slopes[0];
            let dod = d_refl * b * st.slopes[1];
            let dob = d_blend * st.slopes[2];
            let hk = &pre[k * h2..(k + 1) * h2];
            for u in 0..h {
                let (x, y) = (hk[u], hk[h + u]);
                dh[u] = if x > 0.0 {
                    dos * self.w_static_out[u]
                } else {
                    0.0
                };
                dh[h + u] = if y > 0.0 {
                    dod * self.w_dyn_out[0][u] + dob * self.w_dyn_out[1][u]
                } else {
                    0.0
                };
            }
            if with_field {
                for u in 0..h {
                    let (x, y) = (hk[u].max(0.0), hk[h + u].max(0.0));
                    sums.w_static_out[u] += dos * x;
                    sums.w_dyn_out[0][u] += dod * y;
                    sums.w_dyn_out[1][u] += dob * y;
                }
                sums.b_out[0] += f64::from(dos);
                sums.b_out[1] += f64::from(dod);
                sums.b_out[2] += f64::from(dob);
            }
            axpy(d_per_ray, 1.0, dh);
            let fk = &feat[k * wd..(k + 1) * wd];
            for (j, row) in self.w_features.chunks_exact(h2).enumerate().take(f) {
                dfeat[1 + j] = dot(row, dh);
                if with_field {
                    axpy(&mut sums.w_features[j * h2..(j + 1) * h2], fk[1 + j], dh);
                }
            }
            dfeat[0] = d_sigma * st.slopes[3] * sigma_scale;
            if self.lobe.is_some() {
                dfeat[c] = d_refl * at_ray * st.slopes[4];
                d_at_ray += d_refl * st.strength;
            }
            // The trilinear lookup: into the cells, and into the sample's position.
            let mut d_frac = [0f32; 3];
            for corner in 0..8 {
                let (idx, weight) = corner_of(corner, st.base, st.frac, nx, ny);
                let row = idx * wd..(idx + 1) * wd;
                if with_field {
                    axpy(&mut sums.table[row.clone()], weight, dfeat);
                }
                if with_offsets {
                    let d_weight = dot(dfeat, &self.table[row]);
                    for (a, d) in d_frac.iter_mut().enumerate() {
                        *d += d_weight * corner_slope(corner, st.frac, a);
                    }
                }
            }
            if with_offsets {
                for a in 0..3 {
                    if st.inside[a] {
                        let dp = d_frac[a] / grid.cell[a] as f32;
                        g_origin[a] += dp;
                        g_dir[a] += st.t * dp;
                    }
                }
            }
        }
        if with_field {
            sums.log_scale += f64::from(d_log_scale);
            axpy(&mut sums.b_hidden, 1.0, d_per_ray);
            for (row, &x) in sums.w_dir.chunks_exact_mut(h2).zip(enc.iter()) {
                axpy(row, x, d_per_ray);
            }
            for (j, row) in self.w_code.chunks_exact(h.max(1)).enumerate() {
                axpy(
                    &mut sums.w_code[j * h..(j + 1) * h],
                    code[j],
                    &d_per_ray[h..],
                );
                sums.codes[frame * tc + j] += dot(row, &d_per_ray[h..]);
            }
            if let Some(corners) = &lobe_corners {
                for &(idx, b) in corners {
                    sums.lobe[idx] += d_at_ray * b;
                }
            }
        }
        if !with_offsets {
            return [0.0; 6];
        }
        // The lobe's bilinear weights follow the turned direction's slopes.
        if let Some((lobe, values)) = &self.lobe {
            let (_, frac, inside) = lobe.cell_of(slope);
            let free = d[2].abs() > 0.05;
            if free {
                let [(i00, _), (i10, _), (i01, _), (i11, _)] = lobe.corners(slope);
                let (v00, v10, v01, v11) = (values[i00], values[i10], values[i01], values[i11]);
                let (fx, fy) = (frac[0], frac[1]);
                let inv_step = (1.0 / lobe.step()) as f32;
                let d_fx = (1.0 - fy) * (v10 - v00) + fy * (v11 - v01);
                let d_fy = (1.0 - fx) * (v01 - v00) + fx * (v11 - v10);
                let d_slope = [
                    if inside[0] {
                        d_at_ray * d_fx * inv_step
                    } else {
                        0.0
                    },
                    if inside[1] {
                        d_at_ray * d_fy * inv_step
                    } else {
                        0.0
                    },
                ];
                let dz = d[2].abs();
                let sign = if d[2] < 0.0 { -1.0 } else { 1.0 };
                g_dir[0] -= d_slope[0] / dz;
                g_dir[1] -= d_slope[1] / dz;
                g_dir[2] += sign * (d_slope[0] * d[0] + d_slope[1] * d[1]) / (dz * dz);
            }
        }
        let g_rot = cross(d0, g_dir);
        [
            g_rot[0],
            g_rot[1],
            g_rot[2],
            g_origin[0],
            g_origin[1],
            g_origin[2],
        ]
    }
}

/// Which ray to differentiate, with its jitter and offset.
struct RayInput<'a> {
    i: usize,
    jitter: Option<&'a [f32]>,
    offset: Option<&'a RayOffset>,
}

/// Corner `corner` of the cell at `base` (offset by bit `a` of `corner` along axis `a`):
/// its index in a grid `nx` by `ny` across, and its trilinear weight for `frac`.
fn corner_of(
    corner: usize,
    base: [usize; 3],
    frac: [f32; 3],
    nx: usize,
    ny: usize,
) -> (usize, f32) {
    let (cx, cy, cz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
    let idx = (base[0] + cx) + nx * ((base[1] + cy) + ny * (base[2] + cz));
    let w = |f: f32, c: usize| if c == 1 { f } else { 1.0 - f };
    (idx, w(frac[0], cx) * w(frac[1], cy) * w(frac[2], cz))
}

/// The derivative of corner `corner`'s trilinear weight with respect to `frac[axis]`.
fn corner_slope(corner: usize, frac: [f32; 3], axis: usize) -> f32 {
    let mut out = 1.0;
    for (a, &f) in frac.iter().enumerate() {
        let bit = (corner >> a) & 1;
        out *= match (a == axis, bit) {
            (true, 1) => 1.0,
            (true, _) => -1.0,
            (false, 1) => f,
            (false, _) => 1.0 - f,
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lobe::LobeConfig;
    use nirf_tof::seeded_rng::SeededRng;

    const FRAMES: usize = 2;

    /// A small field with every parameter drawn at random, and a lobe.
    fn random_arrays(seed: u64) -> FieldArrays {
        let mut rng = SeededRng::new(seed, &[0x6AD]);
        let mut draw = |n: usize, scale: f64, offset: f64| -> Vec<f32> {
            (0..n)
                .map(|_| (offset + scale * rng.normal()) as f32)
                .collect()
        };
        let (c, h, tc, octaves) = (3usize, 4usize, 2usize, 1usize);
        let e = direction::encoding_len(octaves);
        let cells = 4 * 4 * 4;
        let lobe = LobeConfig {
            cells: 6,
            max_slope: 0.5,
        };
        let mut grid_values = draw(cells * c, 0.5, 0.0);
        for row in grid_values.chunks_exact_mut(c) {
            row[0] = row[0] * 2.0 - 1.0;
        }
        FieldArrays {
            grid: [4, 4, 4],
            features: c,
            hidden: h,
            time_code: tc,
            dir_octaves: octaves,
            frames: FRAMES,
            cells: grid_values,
            codes: draw(FRAMES * tc, 0.5, 0.0),
            log_scale: 0.3,
            static_hidden: Layer {
                weight: draw((c - 1 + e) * h, 0.6, 0.0),
                bias: Some(draw(h, 0.3, 0.2)),
            },
            static_out: Layer {
                weight: draw(h, 0.6, 0.0),
                bias: Some(vec![0.1]),
            },
            dyn_hidden: Layer {
                weight: draw((c - 1 + e + tc) * h, 0.6, 0.0),
                bias: Some(draw(h, 0.3, 0.2)),
            },
            dyn_out: Layer {
                weight: draw(2 * h, 0.6, 0.0),
                bias: Some(vec![0.2, -0.3]),
            },
            lobe: Some(LobeArrays {
                config: lobe,
                raw: draw(36, 1.0, 0.0),
                specular: draw(cells, 0.5, -0.5),
            }),
        }
    }

    fn placement() -> GridPlacement {
        GridPlacement {
            min: [-0.02, -0.02, 0.0],
            cell: [0.01, 0.01, 0.005],
        }
    }

    fn sampling() -> Sampling {
        Sampling {
            samples: 12,
            sigma_scale: 60.0,
            modulation_hz: 100e6,
        }
    }

    /// Rays through the grid from a little in front of it, at slopes inside the lobe's.
    fn rays() -> RayBatch {
        let mut rays = RayBatch::default();
        let mut rng = SeededRng::new(3, &[0x4A]);
        for k in 0..7 {
            let (sx, sy) = (rng.range(-0.35, 0.35), rng.range(-0.35, 0.35));
            let norm = (sx * sx + sy * sy + 1.0f64).sqrt();
            let d = [
                (-sx / norm) as f32,
                (-sy / norm) as f32,
                (1.0 / norm) as f32,
            ];
            let o = [
                rng.range(-0.006, 0.006) as f32 - d[0] * 0.3,
                rng.range(-0.006, 0.006) as f32 - d[1] * 0.3,
                -d[2] * 0.3,
            ];
            rays.push(o, d, 0.3, 0.3 + 0.02 / d[2], k % FRAMES as i64);
        }
        rays
    }

    /// The data loss as the forward render gives it.
    fn loss(arrays: &FieldArrays, rays: &RayBatch, offsets: &[RayOffset], t: &Targets) -> f64 {
        let field = HostField::new(arrays.clone()).expect("consistent arrays");
        let out = field.render(&placement(), &sampling(), rays, Some(offsets), false);
        (0..rays.len())
            .map(|i| {
                let (r1, r2) = (
                    f64::from(out.p1[i]) - f64::from(t.p1[i]),
                    f64::from(out.p2[i]) - f64::from(t.p2[i]),
                );
                f64::from(t.weight[i]) * (r1 * r1 + r2 * r2)
            })
            .sum()
    }

    /// Every parameter of `arrays`, mutably, with its gradient in `grads`, by name.
    fn entries<'a>(
        arrays: &'a mut FieldArrays,
        grads: &'a FieldArrays,
    ) -> Vec<(&'static str, &'a mut [f32], &'a [f32])> {
        let lobe = arrays.lobe.as_mut().expect("a lobe");
        let g_lobe = grads.lobe.as_ref().expect("a lobe's gradient");
        vec![
            ("grid", &mut arrays.cells[..], &grads.cells[..]),
            ("codes", &mut arrays.codes[..], &grads.codes[..]),
            (
                "static first",
                &mut arrays.static_hidden.weight[..],
                &grads.static_hidden.weight[..],
            ),
            (
                "static first bias",
                arrays.static_hidden.bias.as_deref_mut().expect("bias"),
                grads.static_hidden.bias.as_deref().expect("bias"),
            ),
            (
                "static out",
                &mut arrays.static_out.weight[..],
                &grads.static_out.weight[..],
            ),
            (
                "dynamic first",
                &mut arrays.dyn_hidden.weight[..],
                &grads.dyn_hidden.weight[..],
            ),
            (
                "dynamic out",
                &mut arrays.dyn_out.weight[..],
                &grads.dyn_out.weight[..],
            ),
            (
                "dynamic out bias",
                arrays.dyn_out.bias.as_deref_mut().expect("bias"),
                grads.dyn_out.bias.as_deref().expect("bias"),
            ),
            ("lobe", &mut lobe.raw[..], &g_lobe.raw[..]),
            ("specular", &mut lobe.specular[..], &g_lobe.specular[..]),
            (
                "log scale",
                std::slice::from_mut(&mut arrays.log_scale),
                std::slice::from_ref(&grads.log_scale),
            ),
        ]
    }

    #[test]
    fn the_fused_gradient_matches_finite_differences_of_the_render() {
        // (Seed 6: no sample's hidden unit sits within the differences' step of its ReLU's kink.)
        let arrays = random_arrays(6);
        let rays = rays();
        let n = rays.len();
        let field = HostField::new(arrays.clone()).expect("consistent arrays");
        // Targets off the field's own render, so that the residuals are of its size.
        let offsets: Vec<RayOffset> = (0..n)
            .map(|i| {
                let v = 0.002 * (i as f32 + 1.0);
                [v, -0.5 * v, 0.3 * v, 0.4 * v, -0.2 * v, 0.1 * v]
            })
            .collect();
        let plain = field.render(&placement(), &sampling(), &rays, Some(&offsets), false);
        let p1: Vec<f32> = plain.p1.iter().map(|p| 0.7 * p + 0.05).collect();
        let p2: Vec<f32> = plain.p2.iter().map(|p| 1.2 * p - 0.05).collect();
        let weight: Vec<f32> = (0..n).map(|i| 1.0 / (1.0 + i as f32)).collect();
        let targets = Targets {
            p1: &p1,
            p2: &p2,
            weight: &weight,
            blend_weight: 0.0,
        };
        let wanted = Wanted {
            field: true,
            offsets: true,
        };
        let g = field.gradients(
            &placement(),
            &sampling(),
            &rays,
            None,
            Some(&offsets),
            &targets,
            wanted,
        );
        let base = loss(&arrays, &rays, &offsets, &targets);
        assert!(
            (g.data_loss - base).abs() < 1e-5 * base.max(1e-3),
            "the loss: {} against the render's {base}",
            g.data_loss
        );
        let grads = g.field.clone().expect("asked for");
        // Central differences of every parameter whose gradient is not negligible, and a
        // sample of the rest (which must then be negligible too).
        let eps = 1e-3f32;
        let mut checked = 0;
        let mut probe = arrays.clone();
        let names: Vec<&str> = entries(&mut probe, &grads).iter().map(|e| e.0).collect();
        for (which, name) in names.iter().enumerate() {
            let len = entries(&mut probe, &grads)[which].1.len();
            for k in 0..len {
                let analytic = f64::from(entries(&mut probe, &grads)[which].2[k]);
                if analytic.abs() < 1e-4 && k % 7 != 0 {
                    continue;
                }
                let mut up = arrays.clone();
                entries(&mut up, &grads)[which].1[k] += eps;
                let mut down = arrays.clone();
                entries(&mut down, &grads)[which].1[k] -= eps;
                let numeric = (loss(&up, &rays, &offsets, &targets)
                    - loss(&down, &rays, &offsets, &targets))
                    / (2.0 * f64::from(eps));
                assert!(
                    (numeric - analytic).abs() < 2e-3 + 0.03 * analytic.abs(),
                    "{name}[{k}]: analytic {analytic}, finite differences {numeric}"
                );
                checked += 1;
            }
        }
        assert!(checked > 100, "{checked} parameters checked");
        // Each ray's offset. The renderer takes the view direction's encoding as it is,
        // without its derivative (a turn of a few milliradians changes it by as little),
        // so the encoding's rows of the first layers are zeroed for this comparison.
        let mut still = arrays.clone();
        let e = direction::encoding_len(still.dir_octaves);
        let (f, h) = (still.features - 1, still.hidden);
        still.static_hidden.weight[f * h..(f + e) * h].fill(0.0);
        still.dyn_hidden.weight[f * h..(f + e) * h].fill(0.0);
        let ray_grads = HostField::new(still.clone())
            .expect("consistent arrays")
            .gradients(
                &placement(),
                &sampling(),
                &rays,
                None,
                Some(&offsets),
                &targets,
                wanted,
            )
            .offsets
            .expect("asked for");
        let mut moved = 0;
        for i in 0..n {
            for a in 0..6 {
                let eps = if a < 3 { 3e-5f32 } else { 1e-5 };
                let mut up = offsets.clone();
                up[i][a] += eps;
                let mut down = offsets.clone();
                down[i][a] -= eps;
                let numeric = (loss(&still, &rays, &up, &targets)
                    - loss(&still, &rays, &down, &targets))
                    / (2.0 * f64::from(eps));
                let analytic = f64::from(ray_grads[i][a]);
                assert!(
                    (numeric - analytic).abs() < 0.02 + 0.05 * analytic.abs(),
                    "ray {i}, offset {a}: analytic {analytic}, finite differences {numeric}"
                );
                if analytic.abs() > 0.1 {
                    moved += 1;
                }
            }
        }
        assert!(moved > n, "{moved} offsets with a gradient to check");
    }

    #[test]
    fn the_blend_penalty_and_the_split_over_threads_add_up() {
        let arrays = random_arrays(9);
        let field = HostField::new(arrays).expect("consistent arrays");
        let rays = rays();
        let n = rays.len();
        let zeros = vec![0f32; n];
        let ones = vec![1f32; n];
        let targets = |blend_weight| Targets {
            p1: &zeros,
            p2: &zeros,
            weight: &ones,
            blend_weight,
        };
        let wanted = Wanted {
            field: true,
            offsets: false,
        };
        let run = |t: &Targets, threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool")
                .install(|| {
                    field.gradients(&placement(), &sampling(), &rays, None, None, t, wanted)
                })
        };
        let plain = run(&targets(0.0), 1);
        let penalised = run(&targets(0.5), 1);
        let split = run(&targets(0.5), 3);
        assert!(plain.offsets.is_none() && plain.blend_loss == 0.0);
        assert!(penalised.blend_loss > 0.0);
        assert!((penalised.data_loss - plain.data_loss).abs() < 1e-9);
        // The blend's share moves only what feeds the blend: the dynamic output's bias.
        let bias = |g: &BatchGradients| {
            g.field
                .as_ref()
                .expect("asked for")
                .dyn_out
                .bias
                .clone()
                .expect("bias")
        };
        assert!((bias(&penalised)[1] - bias(&plain)[1]).abs() > 1e-3);
        assert!((bias(&penalised)[0] - bias(&plain)[0]).abs() < 1e-6);
        let (a, b) = (
            penalised.field.expect("asked for"),
            split.field.expect("asked for"),
        );
        assert!((penalised.data_loss - split.data_loss).abs() < 1e-9 * penalised.data_loss);
        for (x, y) in a.cells.iter().zip(&b.cells) {
            assert!((x - y).abs() < 1e-5 * (1.0 + x.abs()), "{x} against {y}");
        }
        assert_eq!(a.dyn_hidden.weight.len(), b.dyn_hidden.weight.len());
    }
}
