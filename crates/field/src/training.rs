//! Training: an L2 loss between rendered and measured phase outputs, minimised with Adam
//! (paper, section 6.1: learning rate 1e-3, halved after 5000 iterations, by default).
//!
//! A step's gradient comes, on a CPU device, from the fused host pass
//! ([`nirf_raymarch::HostField::gradients`]), and on a GPU from the tensor renderer run back
//! by autodiff ([`TrainConfig::fused_gradients`]): the same batch, jitter, loss and
//! derivative either way, handed to the same optimiser.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use nirf_tof::seeded_rng::SeededRng;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::host_render::{HostField, RayOffset, host_field};
use crate::lobe_fill;
use crate::model::{FieldConfig, NirfField};
use crate::pose_refine::{PoseOffset, PoseOffsets, PoseRefineConfig, ray_offsets};
use crate::render::{
    GridPlacement, RayBatch, RayShift, RenderedRays, Sampling, render_shifted, turned,
};
use nirf_raymarch::{FieldArrays, Targets, Wanted};

/// Rays with their measured phase outputs, in training units.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingSet {
    /// The rays.
    pub rays: RayBatch,
    /// Measured phase output 1 per ray.
    pub p1: Vec<f32>,
    /// Measured phase output 2 per ray.
    pub p2: Vec<f32>,
    /// Each ray's reference magnitude for the relative loss
    /// ([`crate::scan::FrameRays::scale`]), training units; empty: each ray's own
    /// measurement. Either empty or one per ray.
    pub scale: Vec<f32>,
}

impl TrainingSet {
    /// The magnitude the relative loss weighs ray `i` by: its [`Self::scale`] where the
    /// set has one, else its own measurement's magnitude.
    pub fn weight_magnitude(&self, i: usize) -> f32 {
        match self.scale.get(i) {
            Some(&s) => s,
            None => self.p1[i].hypot(self.p2[i]),
        }
    }

    /// [`Self::weight_magnitude`] of each ray in `idx`.
    pub fn weight_magnitudes(&self, idx: &[usize]) -> Vec<f32> {
        idx.iter().map(|&i| self.weight_magnitude(i)).collect()
    }

    /// Every ray's [`Self::weight_magnitude`], in order.
    pub fn all_weight_magnitudes(&self) -> Vec<f32> {
        (0..self.p1.len())
            .map(|i| self.weight_magnitude(i))
            .collect()
    }

    /// Appends `frame`'s rays (`chosen` of them, or all) with their measurements and scales
    /// over `unit` (the scan's amplitude reference, giving training units). A set whose
    /// rays so far have no scale, or a frame without one, leaves the set with none.
    pub fn extend_frame(
        &mut self,
        frame: &crate::scan::FrameRays,
        chosen: Option<&[usize]>,
        unit: f32,
    ) {
        let all: Vec<usize> = match chosen {
            Some(_) => Vec::new(),
            None => (0..frame.rays.len()).collect(),
        };
        let idx = chosen.unwrap_or(&all);
        let scaled = frame.scale.len() == frame.rays.len() && self.scale.len() == self.p1.len();
        match chosen {
            Some(idx) => self.rays.extend(&frame.rays.select(idx)),
            None => self.rays.extend(&frame.rays),
        }
        self.p1.extend(idx.iter().map(|&j| frame.p1[j] / unit));
        self.p2.extend(idx.iter().map(|&j| frame.p2[j] / unit));
        if scaled {
            self.scale
                .extend(idx.iter().map(|&j| frame.scale[j] / unit));
        } else {
            self.scale.clear();
        }
    }
}

/// How training runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Iterations (optimiser steps).
    pub iterations: usize,
    /// Rays per step.
    pub batch_rays: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// The learning rate halves every this many iterations.
    pub halve_every: usize,
    /// Seed of batch sampling and jitter.
    pub seed: u64,
    /// Weight of the penalty on the time-dependent part's blend weight, so that the static
    /// field explains what it can and the time codes only what moves.
    pub blend_penalty: f64,
    /// Each ray's squared error is divided by `|measured|^2 + floor^2` (training units, where
    /// the median amplitude is 1), so that the few pixels near a highlight, 10-100 times the
    /// panel, do not drown the plain panel. `None`: plain squared error.
    pub relative_floor: Option<f64>,
    /// Per-frame pose corrections trained with the field (rays' `frame` is their pose's
    /// row); `None` keeps the poses as given.
    pub pose_refinement: Option<PoseRefineConfig>,
    /// Every this many steps, and at the last of [`Self::iterations`], the shared lobe is set
    /// to its least-squares fit of what the rest of the field leaves unexplained over every
    /// training ray ([`Trainer::refit_lobe`]), so that the field ends fitted to it; 0: the
    /// lobe learns by gradient steps alone.
    pub lobe_refit_every: usize,
    /// On a CPU device, each step's gradient comes from the fused host pass
    /// ([`nirf_raymarch::HostField::gradients`]: the same loss and derivative as the tensor
    /// renderer through autodiff, at a fraction of the memory traffic); with this off, and
    /// on a GPU, from the tensor renderer through autodiff.
    pub fused_gradients: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 2000,
            batch_rays: 4096,
            learning_rate: 1e-3,
            halve_every: 5000,
            seed: 0,
            blend_penalty: 0.01,
            relative_floor: Some(0.3),
            pose_refinement: None,
            lobe_refit_every: 0,
            fused_gradients: true,
        }
    }
}

impl TrainConfig {
    /// The learning rate at iteration `it`.
    pub fn learning_rate_at(&self, it: usize) -> f64 {
        let halvings = it.checked_div(self.halve_every.max(1)).unwrap_or(0);
        self.learning_rate * 0.5f64.powi(halvings.min(60) as i32)
    }
}

/// Where the training steps' time went, summed over the steps so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Drawing the batch and copying its rays and measurements, seconds.
    pub batch_s: f64,
    /// The forward pass: sample placement and grid corners on the host, the lookups, the
    /// MLPs, compositing and the loss, seconds. With fused gradients: the field's read to
    /// the host and the fused pass, forward and backward at once.
    pub forward_s: f64,
    /// The backward pass, seconds. With fused gradients: the gradients' copy into tensors
    /// for the optimiser, and the poses' share run back through their centring.
    pub backward_s: f64,
    /// The optimiser steps (field and poses), seconds; the lobe's refits are not in it.
    pub optimiser_s: f64,
    /// The lobe's least-squares refits, seconds.
    pub lobe_refit_s: f64,
}

/// A lobe cell's refit is shrunk towards its present value as if this many rays, of the
/// cell's own mean weight, said it was right: a cell seen by one or two rays would otherwise
/// copy their noise. (Its own weight, not the scan's: the relative loss weighs a streak's
/// rays a hundred times less than the plain panel's, and a prior in the plain panel's weight
/// would hold the streaks down.)
const REFIT_PRIOR_RAYS: f64 = 2.0;

/// The smallest lobe value a refit leaves (softplus of the raw value is positive).
const REFIT_MIN_VALUE: f64 = 1e-4;

/// What a lobe refit did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LobeRefit {
    /// Rays it weighed: those whose slopes fall inside the lobe's grid.
    pub rays: usize,
    /// Lobe cells that at least one ray reached.
    pub cells_seen: usize,
    /// Lobe cells too little reached to keep their own refit, filled from their
    /// neighbours ([`crate::lobe_fill`]).
    pub cells_filled: usize,
    /// The largest lobe value after it.
    pub max_value: f64,
}

/// A field being trained.
pub struct Trainer {
    /// The field (on an autodiff device).
    pub field: NirfField,
    /// Its shape.
    pub field_config: FieldConfig,
    /// Where its grid sits.
    pub grid: GridPlacement,
    /// How rays are sampled.
    pub sampling: Sampling,
    /// How training runs.
    pub config: TrainConfig,
    optim: ModuleOptimizer,
    /// The pose corrections and their optimiser, with refinement on.
    poses: Option<(PoseOffsets, ModuleOptimizer)>,
    rng: SeededRng,
    iteration: usize,
    device: Device,
    times: StepTimes,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("field_config", &self.field_config)
            .field("iteration", &self.iteration)
            .finish_non_exhaustive()
    }
}

/// The L2 loss between rendered and measured phase outputs, `[1]`.
pub fn phase_loss(p1: Tensor<1>, p2: Tensor<1>, y1: Tensor<1>, y2: Tensor<1>) -> Tensor<1> {
    ((p1 - y1).powf_scalar(2.0) + (p2 - y2).powf_scalar(2.0)).mean()
}

impl Trainer {
    /// A trainer for a fresh field. `device` must have autodiff on.
    pub fn new(
        field_config: FieldConfig,
        grid: GridPlacement,
        sampling: Sampling,
        config: TrainConfig,
        device: Device,
    ) -> Self {
        let field = field_config.init(&device, config.seed);
        let poses = config.pose_refinement.map(|_| {
            (
                PoseOffsets::zeros(field_config.frames, &device),
                AdamConfig::new().init(),
            )
        });
        Self {
            field,
            poses,
            field_config,
            grid,
            sampling,
            optim: AdamConfig::new().init(),
            rng: SeededRng::new(config.seed, &[0x7A1]),
            iteration: 0,
            config,
            device,
            times: StepTimes::default(),
        }
    }

    /// Iterations done.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// The device training runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The data term of the loss for rendered `p1`, `p2` against measured `y1`, `y2`
    /// (training units), `[1]`: plain or relative squared error, as configured, the
    /// relative one weighing each ray by its `magnitudes` entry
    /// ([`TrainingSet::weight_magnitude`]).
    pub fn data_loss(
        &self,
        p1: Tensor<1>,
        p2: Tensor<1>,
        y1: Vec<f32>,
        y2: Vec<f32>,
        magnitudes: &[f32],
    ) -> Tensor<1> {
        let b = y1.len();
        let y1 = Tensor::<1>::from_data(TensorData::new(y1, [b]), &self.device);
        let y2 = Tensor::<1>::from_data(TensorData::new(y2, [b]), &self.device);
        match self.config.relative_floor {
            None => phase_loss(p1, p2, y1, y2),
            Some(_) => {
                let weight: Vec<f32> = magnitudes
                    .iter()
                    .map(|&m| self.loss_weight(f64::from(m)) as f32)
                    .collect();
                let weight = Tensor::<1>::from_data(TensorData::new(weight, [b]), &self.device);
                (((p1 - y1).powf_scalar(2.0) + (p2 - y2).powf_scalar(2.0)) * weight).mean()
            }
        }
    }

    /// Renders `rays` moved by `shift` through `field` (this trainer's field, or a copy of
    /// it without autodiff or gradients) with this trainer's layout and sampling
    /// ([`render_shifted`]).
    pub fn render_through(
        &self,
        field: &NirfField,
        rays: &RayBatch,
        shift: Option<&RayShift>,
        jitter: Option<&mut SeededRng>,
        device: &Device,
    ) -> RenderedRays {
        render_shifted(
            field,
            &self.field_config,
            &self.grid,
            &self.sampling,
            rays,
            shift,
            jitter,
            device,
        )
    }

    /// The data loss's weight of a ray weighed by `magnitude`
    /// ([`TrainingSet::weight_magnitude`], training units): 1 for plain squared error,
    /// `1 / (magnitude^2 + floor^2)` for relative error.
    pub fn loss_weight(&self, magnitude: f64) -> f64 {
        self.config
            .relative_floor
            .map_or(1.0, |f| 1.0 / (magnitude * magnitude + f * f))
    }

    /// Each ray's weight in a batch's mean data loss, for rays weighed by `magnitudes`:
    /// its [`Self::loss_weight`] over the batch's size.
    pub fn batch_weights(&self, magnitudes: &[f32]) -> Vec<f32> {
        let b = magnitudes.len().max(1) as f64;
        magnitudes
            .iter()
            .map(|&m| (self.loss_weight(f64::from(m)) / b) as f32)
            .collect()
    }

    /// The field's parameters on the host, for renders without gradients
    /// ([`HostField`]).
    pub fn host_field(&self) -> Result<HostField> {
        host_field(&self.field.valid(), &self.field_config)
    }

    /// One optimiser step on a random batch of `set`; returns the batch's phase loss. An
    /// error comes only from reading the field to the host (for the fused gradient, or a
    /// lobe refit).
    pub fn step(&mut self, set: &TrainingSet) -> Result<f32> {
        let start = std::time::Instant::now();
        let n = set.rays.len();
        let b = self.config.batch_rays.min(n).max(1);
        let idx: Vec<usize> = (0..b)
            .map(|_| (self.rng.uniform() * n as f64) as usize % n)
            .collect();
        let rays = set.rays.select(&idx);
        let y1: Vec<f32> = idx.iter().map(|&i| set.p1[i]).collect();
        let y2: Vec<f32> = idx.iter().map(|&i| set.p2[i]).collect();
        let magnitudes = set.weight_magnitudes(&idx);
        let refining = self
            .config
            .pose_refinement
            .is_some_and(|p| self.iteration >= p.start);
        let batched = std::time::Instant::now();
        let (value, forward, backward) = if self.fused_gradients() {
            self.fused_update(&rays, &y1, &y2, &magnitudes, refining)?
        } else {
            self.tensor_update(&rays, y1, y2, &magnitudes, refining)
        };
        self.iteration += 1;
        let optimised = std::time::Instant::now();
        let every = self.config.lobe_refit_every;
        if every > 0
            && (self.iteration.is_multiple_of(every) || self.iteration == self.config.iterations)
        {
            let t0 = std::time::Instant::now();
            self.refit_lobe(set)?;
            self.times.lobe_refit_s += t0.elapsed().as_secs_f64();
        }
        self.times.batch_s += (batched - start).as_secs_f64();
        self.times.forward_s += (forward - batched).as_secs_f64();
        self.times.backward_s += (backward - forward).as_secs_f64();
        self.times.optimiser_s += (optimised - backward).as_secs_f64();
        Ok(value)
    }

    /// Whether steps take their gradient from the fused host pass: with
    /// [`TrainConfig::fused_gradients`] on a CPU device.
    pub fn fused_gradients(&self) -> bool {
        self.config.fused_gradients && self.device == Device::flex()
    }

    /// One optimiser step on `rays` (measuring `y1`, `y2`) through the tensor renderer and
    /// autodiff; returns the data loss and when the forward and backward passes ended.
    fn tensor_update(
        &mut self,
        rays: &RayBatch,
        y1: Vec<f32>,
        y2: Vec<f32>,
        magnitudes: &[f32],
        refining: bool,
    ) -> (f32, std::time::Instant, std::time::Instant) {
        let shift = match (&self.poses, refining) {
            (Some((offsets, _)), true) => Some(offsets.shift(&rays.frame, true, &self.device)),
            _ => None,
        };
        let out = render_shifted(
            &self.field,
            &self.field_config,
            &self.grid,
            &self.sampling,
            rays,
            shift.as_ref(),
            Some(&mut self.rng),
            &self.device,
        );
        let data = self.data_loss(out.p1, out.p2, y1, y2, magnitudes);
        let loss = data.clone() + out.blend.mean().mul_scalar(self.config.blend_penalty);
        let forward = std::time::Instant::now();
        let mut grads = loss.backward();
        let backward = std::time::Instant::now();
        let field_grads = GradientsParams::from_module(&mut grads, &self.field);
        let lr = self.config.learning_rate_at(self.iteration);
        self.field = self.optim.step(lr, self.field.clone(), field_grads);
        if let (Some((offsets, optim)), Some(p), true) =
            (self.poses.as_mut(), self.config.pose_refinement, refining)
        {
            let pose_grads = GradientsParams::from_module(&mut grads, &*offsets);
            *offsets = optim.step(p.learning_rate, offsets.clone(), pose_grads);
        }
        (data.into_scalar::<f32>(), forward, backward)
    }

    /// One optimiser step on `rays` (measuring `y1`, `y2`) with the gradient of the fused
    /// host pass: the same batch, jitter and loss as [`Self::tensor_update`]. The poses'
    /// share comes back per ray and runs back through their centring and selection as
    /// tensors (`[rays, 3]`, cheap); returns as [`Self::tensor_update`] does.
    fn fused_update(
        &mut self,
        rays: &RayBatch,
        y1: &[f32],
        y2: &[f32],
        magnitudes: &[f32],
        refining: bool,
    ) -> Result<(f32, std::time::Instant, std::time::Instant)> {
        let b = rays.len();
        let s = self.sampling.samples.max(1);
        // The jitter drawn as the tensor renderer draws it: ray by ray, sample by sample.
        let jitter: Vec<f32> = (0..b * s).map(|_| self.rng.uniform() as f32).collect();
        let per_ray = if refining {
            self.pose_offsets().map(|o| ray_offsets(&rays.frame, &o))
        } else {
            None
        };
        let weight = self.batch_weights(magnitudes);
        let targets = Targets {
            p1: y1,
            p2: y2,
            weight: &weight,
            blend_weight: (self.config.blend_penalty / (b * s) as f64) as f32,
        };
        let host = self.host_field()?;
        let grads = host.gradients(
            &self.grid,
            &self.sampling,
            rays,
            Some(&jitter),
            per_ray.as_deref(),
            &targets,
            Wanted {
                field: true,
                offsets: per_ray.is_some(),
            },
        );
        let forward = std::time::Instant::now();
        let field_grads = grads
            .field
            .as_ref()
            .map(|g| self.gradient_params(g))
            .unwrap_or_default();
        let pose_grads = match (&self.poses, &grads.offsets) {
            (Some((offsets, _)), Some(ray_grads)) => {
                Some(offsets.gradients_from_rays(&rays.frame, true, ray_grads, &self.device))
            }
            _ => None,
        };
        let backward = std::time::Instant::now();
        let lr = self.config.learning_rate_at(self.iteration);
        self.field = self.optim.step(lr, self.field.clone(), field_grads);
        if let (Some((offsets, optim)), Some(p), Some(pose_grads)) =
            (self.poses.as_mut(), self.config.pose_refinement, pose_grads)
        {
            *offsets = optim.step(p.learning_rate, offsets.clone(), pose_grads);
        }
        Ok((grads.data_loss as f32, forward, backward))
    }

    /// The fused pass's gradient `g` as the optimiser takes it: one tensor per parameter of
    /// the field, on the training device without autodiff.
    fn gradient_params(&self, g: &FieldArrays) -> GradientsParams {
        let device = self.device.clone().inner();
        let matrix = |values: &[f32], shape: [usize; 2]| -> Tensor<2> {
            Tensor::from_data(TensorData::new(values.to_vec(), shape), &device)
        };
        let vector = |values: &[f32]| -> Tensor<1> {
            Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), &device)
        };
        let mut out = GradientsParams::new();
        let cells = self.field_config.cells();
        let field = &self.field;
        out.register(
            field.grid.id,
            matrix(&g.cells, [cells, self.field_config.features]),
        );
        out.register(
            field.time_codes.id,
            matrix(
                &g.codes,
                [self.field_config.frames.max(1), self.field_config.time_code],
            ),
        );
        for (layer, grad) in [
            (&field.static_hidden, &g.static_hidden),
            (&field.static_out, &g.static_out),
            (&field.dyn_hidden, &g.dyn_hidden),
            (&field.dyn_out, &g.dyn_out),
        ] {
            out.register(
                layer.weight.id,
                matrix(&grad.weight, layer.weight.val().dims()),
            );
            if let (Some(bias), Some(values)) = (&layer.bias, &grad.bias) {
                out.register(bias.id, vector(values));
            }
        }
        if let Some(lobe) = &g.lobe {
            out.register(field.lobe.id, matrix(&lobe.raw, [lobe.raw.len(), 1]));
            out.register(field.specular.id, matrix(&lobe.specular, [cells, 1]));
        }
        out.register(field.log_scale.id, vector(&[g.log_scale]));
        out
    }

    /// Sets the shared lobe to its least-squares fit over the rays of `set` whose slopes
    /// fall inside its grid, the rest of the field held as it is; `None` without a lobe.
    ///
    /// The phasors are linear in the lobe's value at a ray's slope: `P = P_rest + g v`, with
    /// `g` the ray's lobe gain ([`crate::host_render::HostRays::lobe_gain`]). Each cell `c`
    /// moves by `s_c sum_i w_i b_ic g_i . r_i / sum_i w_i b_ic |g_i|^2`, over the rays `i`
    /// with bilinear weight `b_ic` on it, their residuals `r_i = y_i - P_i` and the data
    /// loss's weights `w_i`, shrunk by `s_c = n_c / (n_c + k)` where `n_c = sum_i b_ic` and
    /// `k` is [`REFIT_PRIOR_RAYS`]. Gradient steps cannot do this: a lobe cell is reached by a few rays of a
    /// batch, and Adam's epsilon swallows gradients that small.
    pub fn refit_lobe(&mut self, set: &TrainingSet) -> Result<Option<LobeRefit>> {
        let Some(lobe) = self.field_config.lobe else {
            return Ok(None);
        };
        let host = self.host_field()?;
        let refining = self
            .config
            .pose_refinement
            .is_some_and(|p| self.iteration >= p.start);
        // The corrections as training applies them (centred), per frame.
        let frame_offsets = if refining { self.pose_offsets() } else { None };
        let cells = lobe.cells.max(2).pow(2);
        let (mut num, mut den, mut reach) =
            (vec![0f64; cells], vec![0f64; cells], vec![0f64; cells]);
        // Only rays whose slopes fall inside the lobe's grid: beyond it the lobe is its edge
        // value, which a sweep's far-off views would otherwise all pile into.
        let limit = (lobe.max_slope - lobe.step()) as f32;
        let inside: Vec<usize> = (0..set.rays.len())
            .filter(|&i| {
                let d = &set.rays.dirs[3 * i..3 * i + 3];
                let [ax, ay] = FieldConfig::slopes([d[0], d[1], d[2]]);
                ax.abs() < limit && ay.abs() < limit
            })
            .collect();
        let n = inside.len();
        let rays = set.rays.select(&inside);
        let per_ray: Option<Vec<RayOffset>> = frame_offsets.map(|o| ray_offsets(&rays.frame, &o));
        let out = host.render(&self.grid, &self.sampling, &rays, per_ray.as_deref(), false);
        let Some([g1, g2]) = out.lobe_gain else {
            return Ok(None);
        };
        for (k, &i) in inside.iter().enumerate() {
            let (y1, y2) = (f64::from(set.p1[i]), f64::from(set.p2[i]));
            let w = self.loss_weight(f64::from(set.weight_magnitude(i)));
            let (g1, g2) = (f64::from(g1[k]), f64::from(g2[k]));
            let gr = g1 * (y1 - f64::from(out.p1[k])) + g2 * (y2 - f64::from(out.p2[k]));
            let gg = g1 * g1 + g2 * g2;
            // The direction the lobe was looked up at: turned where refinement runs.
            let mut d = [rays.dirs[3 * k], rays.dirs[3 * k + 1], rays.dirs[3 * k + 2]];
            if let Some(o) = per_ray.as_ref().and_then(|p| p.get(k)) {
                d = turned([o[0], o[1], o[2]], d);
            }
            for (c, b) in lobe.corners(FieldConfig::slopes(d)) {
                let b = f64::from(b);
                num[c] += w * b * gr;
                den[c] += w * b * gg;
                reach[c] += b;
            }
        }
        let cells_seen = (0..cells)
            .filter(|&c| reach[c] > 0.0 && den[c] > 0.0)
            .count();
        let raw = self
            .field
            .lobe
            .val()
            .reshape([cells])
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| crate::FieldError::Data(format!("the lobe's values: {e:?}")))?;
        let softplus = |x: f64| if x > 20.0 { x } else { x.exp().ln_1p() };
        let inverse = |v: f64| if v > 20.0 { v } else { v.exp_m1().ln() };
        let mut values: Vec<f64> = raw
            .iter()
            .enumerate()
            .map(|(c, &x)| {
                let v = softplus(f64::from(x));
                if reach[c] > 0.0 && den[c] > 0.0 {
                    let shrink = reach[c] / (reach[c] + REFIT_PRIOR_RAYS);
                    (v + shrink * num[c] / den[c]).max(REFIT_MIN_VALUE)
                } else {
                    v
                }
            })
            .collect();
        // A cell no ray saw (rays that saturate are not trained on) is otherwise left at
        // the dark value the lobe starts from.
        let cells_filled = lobe_fill::fill_unreached(
            &mut values,
            &reach,
            lobe.cells.max(2),
            lobe_fill::FILL_SWEEPS,
        );
        let max_value = values.iter().fold(0f64, |m, &v| m.max(v));
        let updated: Vec<f32> = values
            .iter()
            .map(|&v| inverse(v.max(REFIT_MIN_VALUE)) as f32)
            .collect();
        let train_device = self.device.clone();
        self.field.lobe = self.field.lobe.clone().map(|_| {
            Tensor::<2>::from_data(TensorData::new(updated, [cells, 1]), &train_device)
                .require_grad()
        });
        Ok(Some(LobeRefit {
            rays: n,
            cells_seen,
            cells_filled,
            max_value,
        }))
    }

    /// Where the steps' time went so far.
    pub fn step_times(&self) -> StepTimes {
        self.times
    }

    /// The trained pose corrections, one per frame (centred, as training applies them);
    /// `None` without refinement.
    pub fn pose_offsets(&self) -> Option<Vec<PoseOffset>> {
        self.poses.as_ref().map(|(o, _)| o.values(true))
    }

    /// The field without autodiff, for rendering and queries.
    pub fn inference_field(&self) -> NirfField {
        self.field.valid()
    }
}
