//! Pose refinement (paper, end of section 4.4): a small se(3) correction per frame, trained
//! with the field through the renderer, and fitted afterwards for frames the field never saw
//! (the held-out frames) with the field frozen, then registered ([`crate::pose_register`]).
//!
//! A correction is a rotation vector about the sensor's centre and a translation, both in the
//! slab's local frame (`crate::render::RayShift`). Its parameters are in milliradians and
//! millimetres, so that one optimiser step of the order of the learning rate is a fraction
//! of a pixel. During training the corrections are centred over the frames: moving every
//! pose one way and the field the other changes no rendering, so that common part is fixed
//! at zero and the held-out frames, which keep the tracked poses' common error, stay
//! consistent with the field.

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::TensorData;
use nalgebra::{UnitQuaternion, Vector3};
use nirf_tof::Pose;
use nirf_tof::seeded_rng::SeededRng;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::host_render::{RayOffset, ray_offset};
use crate::pose_register::{
    RegisterConfig, mean_row_losses, per_ray, ray_rows, ray_weights, register_frozen,
    registration_set, render_offsets,
};
use crate::render::{RayBatch, RayShift};
use crate::scan::ScanData;
use crate::slab::ScreenSlab;
use crate::training::{Trainer, TrainingSet};
use nirf_raymarch::{Targets, Wanted};

/// A pose correction: rotation vector (radians) then translation (metres), slab-local frame.
pub type PoseOffset = [f64; 6];

/// How poses are refined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PoseRefineConfig {
    /// Adam learning rate of the corrections during training, in milliradians and
    /// millimetres per step.
    pub learning_rate: f64,
    /// The step at which refinement starts: before it the field has not yet learnt what the
    /// frames see, and the poses' gradients point nowhere.
    pub start: usize,
    /// Steps of the held-out frames' fit, with the field frozen.
    pub heldout_steps: usize,
    /// Adam learning rate of that fit, milliradians and millimetres per step.
    pub heldout_learning_rate: f64,
    /// Rays per step of the held-out frames' fit.
    pub heldout_batch_rays: usize,
    /// How the held-out frames are registered against the frozen field after their fit
    /// ([`crate::pose_register`]; no iterations: not at all).
    pub heldout_registration: RegisterConfig,
}

impl Default for PoseRefineConfig {
    fn default() -> Self {
        Self {
            learning_rate: 0.2,
            start: 150,
            heldout_steps: 60,
            heldout_learning_rate: 0.15,
            heldout_batch_rays: 768,
            heldout_registration: RegisterConfig::default(),
        }
    }
}

/// Per-frame pose corrections, trainable.
#[derive(Module, Debug)]
pub struct PoseOffsets {
    /// Rotation vectors about each sensor's centre, slab-local frame, milliradians,
    /// `[frames, 3]`.
    pub rotation_mrad: Param<Tensor<2>>,
    /// Translations, slab-local frame, millimetres, `[frames, 3]`.
    pub translation_mm: Param<Tensor<2>>,
}

impl PoseOffsets {
    /// No correction for `frames` frames.
    pub fn zeros(frames: usize, device: &Device) -> Self {
        let frames = frames.max(1);
        Self {
            rotation_mrad: Param::from_tensor(Tensor::zeros([frames, 3], device)),
            translation_mm: Param::from_tensor(Tensor::zeros([frames, 3], device)),
        }
    }

    /// The corrections in radians and metres, `[frames, 3]` each; `centred` removes their
    /// mean over the frames.
    pub fn effective(&self, centred: bool) -> (Tensor<2>, Tensor<2>) {
        let scale = |t: Tensor<2>| {
            let t = t.mul_scalar(1e-3);
            if centred {
                let mean = t.clone().mean_dim(0);
                t - mean
            } else {
                t
            }
        };
        (
            scale(self.rotation_mrad.val()),
            scale(self.translation_mm.val()),
        )
    }

    /// The shift of rays whose frames are `rows` (indices into these corrections).
    pub fn shift(&self, rows: &[i64], centred: bool, device: &Device) -> RayShift {
        let (rotation, translation) = self.effective(centred);
        let idx = Tensor::<1, Int>::from_data(TensorData::new(rows.to_vec(), [rows.len()]), device);
        RayShift {
            rotation: rotation.select(0, idx.clone()),
            translation: translation.select(0, idx),
        }
    }

    /// The gradient with respect to these corrections of a loss whose gradient with respect
    /// to each ray's shift is `per_ray` (rotation vector, then translation, `[rays]`): the
    /// rays' rows are `rows`, and they were shifted as [`Self::shift`] with `centred` shifts
    /// them. It runs back through the selection and centring as tensors (`[rays, 3]`).
    pub fn gradients_from_rays(
        &self,
        rows: &[i64],
        centred: bool,
        per_ray: &[RayOffset],
        device: &Device,
    ) -> GradientsParams {
        let n = rows.len().min(per_ray.len());
        let shift = self.shift(&rows[..n], centred, device);
        let column = |k: usize| -> Tensor<2> {
            let v: Vec<f32> = per_ray[..n]
                .iter()
                .flat_map(|g| [g[k], g[k + 1], g[k + 2]])
                .collect();
            Tensor::from_data(TensorData::new(v, [n, 3]), device)
        };
        let surrogate = (shift.rotation * column(0)).sum() + (shift.translation * column(3)).sum();
        let mut grads = surrogate.backward();
        GradientsParams::from_module(&mut grads, self)
    }

    /// The corrections' values, one per frame.
    pub fn values(&self, centred: bool) -> Vec<PoseOffset> {
        let (rotation, translation) = self.effective(centred);
        let read = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
        let (r, t) = (read(rotation), read(translation));
        r.chunks_exact(3)
            .zip(t.chunks_exact(3))
            .map(|(r, t)| {
                [
                    f64::from(r[0]),
                    f64::from(r[1]),
                    f64::from(r[2]),
                    f64::from(t[0]),
                    f64::from(t[1]),
                    f64::from(t[2]),
                ]
            })
            .collect()
    }
}

/// Each ray's offset as the renderers take it, from its row `rows[i]` into `offsets` (a
/// ray whose row is not there is not moved).
pub fn ray_offsets(rows: &[i64], offsets: &[PoseOffset]) -> Vec<RayOffset> {
    rows.iter()
        .map(|&r| {
            usize::try_from(r)
                .ok()
                .and_then(|r| offsets.get(r))
                .map_or([0.0; 6], ray_offset)
        })
        .collect()
}

/// `pose` moved by `offset`, a correction in `slab`'s local frame: the sensor moves by the
/// translation and turns about its centre by the rotation vector (exactly, where the
/// renderer takes it to first order).
pub fn apply_offset(pose: &Pose, slab: &ScreenSlab, offset: &PoseOffset) -> Pose {
    let frame = slab.local_to_world.isometry().rotation;
    let w = frame * Vector3::new(offset[0], offset[1], offset[2]);
    let t = frame * Vector3::new(offset[3], offset[4], offset[5]);
    let mut iso = pose.isometry();
    iso.translation.vector += t;
    iso.rotation = UnitQuaternion::from_scaled_axis(w) * iso.rotation;
    Pose::from_isometry(&iso)
}

/// Fits one correction per row to the rays of `set` with `trainer`'s field frozen: ray `i`
/// belongs to row `rows[i]` (of `row_count`). Returns the corrections (not centred: each
/// row is fitted on its own). This is how frames the field was not trained on get their
/// poses: their measurements place the sensor, the field stays as trained. Where the
/// trainer takes fused gradients ([`Trainer::fused_gradients`]) so does this fit, and an
/// error then comes only from reading the field to the host.
pub fn fit_frozen(
    trainer: &Trainer,
    set: &TrainingSet,
    rows: &[i64],
    row_count: usize,
    config: &PoseRefineConfig,
    seed: u64,
) -> Result<Vec<PoseOffset>> {
    let device = trainer.device().clone();
    let mut offsets = PoseOffsets::zeros(row_count, &device);
    let n = set.rays.len();
    if n == 0 || config.heldout_steps == 0 {
        return Ok(offsets.values(false));
    }
    // The frozen field: read to the host once for fused gradients, else without gradients.
    let frozen = if trainer.fused_gradients() {
        Frozen::Host(Box::new(trainer.host_field()?))
    } else {
        Frozen::Tensors(Box::new(trainer.field.clone().no_grad()))
    };
    let mut optim = AdamConfig::new().init();
    let mut rng = SeededRng::new(seed, &[0x9057]);
    let b = config.heldout_batch_rays.min(n).max(1);
    let samples = trainer.sampling.samples.max(1);
    for _ in 0..config.heldout_steps {
        let idx: Vec<usize> = (0..b)
            .map(|_| (rng.uniform() * n as f64) as usize % n)
            .collect();
        let rays: RayBatch = set.rays.select(&idx);
        let batch_rows: Vec<i64> = idx.iter().map(|&i| rows[i]).collect();
        let y1: Vec<f32> = idx.iter().map(|&i| set.p1[i]).collect();
        let y2: Vec<f32> = idx.iter().map(|&i| set.p2[i]).collect();
        let g = match &frozen {
            Frozen::Host(host) => {
                // The jitter drawn as the tensor renderer draws it.
                let jitter: Vec<f32> = (0..b * samples).map(|_| rng.uniform() as f32).collect();
                let per_ray = ray_offsets(&batch_rows, &offsets.values(false));
                let weight = trainer.batch_weights(&set.weight_magnitudes(&idx));
                let targets = Targets {
                    p1: &y1,
                    p2: &y2,
                    weight: &weight,
                    blend_weight: 0.0,
                };
                let grads = host.gradients(
                    &trainer.grid,
                    &trainer.sampling,
                    &rays,
                    Some(&jitter),
                    Some(&per_ray),
                    &targets,
                    Wanted {
                        field: false,
                        offsets: true,
                    },
                );
                let ray_grads = grads.offsets.unwrap_or_default();
                offsets.gradients_from_rays(&batch_rows, false, &ray_grads, &device)
            }
            Frozen::Tensors(field) => {
                let shift = offsets.shift(&batch_rows, false, &device);
                let out =
                    trainer.render_through(field, &rays, Some(&shift), Some(&mut rng), &device);
                let loss = trainer.data_loss(out.p1, out.p2, y1, y2, &set.weight_magnitudes(&idx));
                let mut grads = loss.backward();
                GradientsParams::from_module(&mut grads, &offsets)
            }
        };
        offsets = optim.step(config.heldout_learning_rate, offsets, g);
    }
    Ok(offsets.values(false))
}

/// A frozen field as [`fit_frozen`] renders it.
enum Frozen {
    /// Read to the host, for fused gradients.
    Host(Box<crate::host_render::HostField>),
    /// As tensors without gradients of its own.
    Tensors(Box<crate::NirfField>),
}

/// Each row's mean data loss over its rays of `set` (ray `i` belongs to row `rows[i]`, of
/// `offsets.len()`), with that row's correction `offsets[row]` applied, through `trainer`'s
/// field. Samples sit at their bins' centres, so that two sets of corrections are compared
/// on the same samples. A row with no rays has a loss of zero. An error comes only from
/// reading the field to the host.
pub fn row_losses(
    trainer: &Trainer,
    set: &TrainingSet,
    rows: &[i64],
    offsets: &[PoseOffset],
) -> Result<Vec<f64>> {
    let row_of = ray_rows(set, rows, offsets.len());
    let field = trainer.host_field()?;
    let (p1, p2) = render_offsets(trainer, &field, &set.rays, &per_ray(&row_of, offsets));
    let weight = ray_weights(trainer, set, &row_of);
    Ok(mean_row_losses(
        set,
        &row_of,
        &weight,
        (&p1, &p2),
        offsets.len(),
    ))
}

/// How a held-out frame's fitted correction fared against its pose as found, measured by
/// its own data loss over all of its rays ([`row_losses`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HeldoutFit {
    /// The frame.
    pub frame: usize,
    /// Its data loss at the pose as found.
    pub loss_found: f64,
    /// Its data loss at the fitted pose.
    pub loss_fitted: f64,
    /// Whether the fitted pose was kept: only where it lowers the loss.
    pub kept: bool,
}

/// Every frame's refined pose, and how the held-out frames' fits fared.
#[derive(Debug, Clone, PartialEq)]
pub struct RefinedPoses {
    /// One pose per frame.
    pub poses: Vec<Pose>,
    /// One entry per held-out frame with rays; empty without refinement.
    pub heldout: Vec<HeldoutFit>,
}

/// Every frame's refined pose: the training frames' from `trainer`'s corrections, the
/// held-out frames' fitted to their own measurements with the field frozen
/// ([`fit_frozen`]), then registered from there by Gauss-Newton on their most informative
/// rays ([`crate::pose_register`], unless its iterations are 0). A held-out frame keeps its
/// pose as found unless the fitted one lowers its loss over all of its rays: a fit on a few
/// dozen rays a step, or on a frame's few hundred sharpest, can drift along a direction the
/// rest of the frame's measurement says is wrong. Without refinement the poses are
/// `data`'s. An error comes only from reading the field to the host.
pub fn refined_poses(trainer: &Trainer, data: &ScanData, seed: u64) -> Result<RefinedPoses> {
    let (Some(offsets), Some(config)) = (trainer.pose_offsets(), trainer.config.pose_refinement)
    else {
        return Ok(RefinedPoses {
            poses: data.poses.clone(),
            heldout: Vec::new(),
        });
    };
    let mut poses: Vec<Pose> = data
        .poses
        .iter()
        .enumerate()
        .map(|(k, p)| match offsets.get(k) {
            Some(o) if !data.heldout.contains(&k) => apply_offset(p, &data.slab, o),
            _ => *p,
        })
        .collect();
    let mut set = TrainingSet::default();
    let mut rows = Vec::new();
    for (row, &k) in data.heldout.iter().enumerate() {
        let Some(f) = data.frames.get(k) else {
            continue;
        };
        set.extend_frame(f, None, data.amplitude_ref);
        rows.extend(std::iter::repeat_n(row as i64, f.rays.len()));
    }
    let mut fitted = fit_frozen(trainer, &set, &rows, data.heldout.len(), &config, seed)?;
    if config.heldout_registration.iterations > 0 {
        let floor = trainer.config.relative_floor.unwrap_or(0.0);
        let (chosen, chosen_rows) = registration_set(
            data,
            &data.heldout,
            floor,
            config.heldout_registration.rays_per_frame,
        );
        fitted = register_frozen(
            trainer,
            &chosen,
            &chosen_rows,
            &fitted,
            &config.heldout_registration,
        )?
        .offsets;
    }
    let found = row_losses(trainer, &set, &rows, &vec![[0.0; 6]; data.heldout.len()])?;
    let after = row_losses(trainer, &set, &rows, &fitted)?;
    let mut heldout = Vec::new();
    for (row, (&k, o)) in data.heldout.iter().zip(&fitted).enumerate() {
        if data.frames.get(k).is_none_or(|f| f.rays.is_empty()) {
            continue;
        }
        let kept = after[row] < found[row];
        if kept && let Some(p) = poses.get_mut(k) {
            *p = apply_offset(p, &data.slab, o);
        }
        heldout.push(HeldoutFit {
            frame: k,
            loss_found: found[row],
            loss_fitted: after[row],
            kept,
        });
    }
    Ok(RefinedPoses { poses, heldout })
}
