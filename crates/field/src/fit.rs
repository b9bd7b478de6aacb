//! A field fitted to a bundle, start to finish: the scan prepared (slab, poses), the field
//! laid out over its slab, trained with pose refinement, and the held-out frames' poses fitted
//! with the field frozen. `nirf train`, `nirf detect`, `nirf eval` and the worker's train
//! stage all fit through [`fit`].

use std::time::Instant;

use nirf_tof::{Bundle, PhaseFrame, Pose};

use crate::checkpoint::{CHECKPOINT_FORMAT, CheckpointMeta};
use crate::device::training_device;
use crate::error::{FieldError, Result};
use crate::pose_init::initial_poses;
use crate::pose_refine::{HeldoutFit, PoseRefineConfig, refined_poses};
use crate::pose_register::RegisterConfig;
use crate::pose_smooth::tracked_poses;
use crate::scan::{FieldLayout, LayoutConfig, ScanData};
use crate::screen_prompt::ScreenPrompt;
use crate::slab::SlabConfig;
use crate::training::{TrainConfig, Trainer};

/// How a field is fitted to a bundle.
#[derive(Debug, Clone)]
pub struct FitSettings {
    /// Compute device name (`flex`, `cuda`, `wgpu`).
    pub device: String,
    /// Optimiser steps (at least 1).
    pub iters: usize,
    /// Rays per step.
    pub batch_rays: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Halving period of the learning rate, steps.
    pub halve_every: usize,
    /// Samples per ray.
    pub samples: usize,
    /// Grid cells at most, unless that leaves cells over 1.5 pixels wide on the screen (a TV
    /// seen from metres): then up to `max_cells_at_pixel_scale`, one pixel a cell.
    pub max_cells: usize,
    /// The most cells a field grown to pixel scale may have
    /// ([`LayoutConfig::max_cells_at_pixel_scale`]); at or below `max_cells`, never grown.
    pub max_cells_at_pixel_scale: usize,
    /// Seed of every random choice in training.
    pub seed: u64,
    /// The operator's prompt for where the screen is.
    pub prompt: Option<ScreenPrompt>,
    /// Whether the bundle's poses are used as given ([`PoseSource::AsGiven`]) or taken as a
    /// device's tracking, to be smoothed and turned onto the screen's outline
    /// ([`PoseSource::Tracked`]).
    pub pose_source: PoseSource,
    /// Whether tracked poses are levelled to the wall behind the screen after the outline's
    /// alignment ([`SlabConfig::level_to_wall`]).
    pub level_to_wall: bool,
    /// Whether poses are refined with the field.
    pub refine_poses: bool,
    /// Learning rate of the pose corrections (milliradians and millimetres per step).
    pub pose_lr: f64,
    /// The step at which pose refinement starts; `None`: a third of the steps, at most
    /// [`PoseRefineConfig::default`]'s.
    pub pose_start: Option<usize>,
    /// Steps of the held-out frames' pose fit with the field frozen (0: they keep their
    /// poses as found).
    pub heldout_pose_steps: usize,
    /// How the held-out frames are registered against the field after their fit
    /// ([`crate::pose_register`]; no iterations: not at all).
    pub heldout_registration: RegisterConfig,
    /// Whether the field carries the specular lobe shared by the panel.
    pub specular_lobe: bool,
    /// Steps between least-squares refits of the lobe ([`TrainConfig::lobe_refit_every`]).
    pub lobe_refit_every: usize,
    /// Whether a CPU device's steps take the fused host gradient
    /// ([`TrainConfig::fused_gradients`]); off, they run the tensor renderer back by autodiff.
    pub fused_gradients: bool,
}

impl FitSettings {
    /// `nirf train`'s defaults with `iters` steps.
    pub fn with_iters(iters: usize) -> Self {
        Self {
            device: "flex".into(),
            iters,
            batch_rays: 2048,
            lr: 0.02,
            halve_every: 5000,
            samples: 64,
            max_cells: 250_000,
            max_cells_at_pixel_scale: LayoutConfig::default().max_cells_at_pixel_scale,
            seed: 0,
            prompt: None,
            pose_source: PoseSource::Tracked,
            level_to_wall: SlabConfig::default().level_to_wall,
            refine_poses: true,
            pose_lr: PoseRefineConfig::default().learning_rate,
            pose_start: None,
            heldout_pose_steps: PoseRefineConfig::default().heldout_steps,
            heldout_registration: RegisterConfig::default(),
            specular_lobe: true,
            lobe_refit_every: 50,
            fused_gradients: true,
        }
    }
}

/// What a bundle's poses are, and so what is done with them before training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseSource {
    /// A device's tracking (the capture format's poses): off by millimetres and tenths of
    /// a degree, so their positions are smoothed over the scan
    /// ([`SlabConfig::smooth_share`]) and each is turned so that the screen's projection
    /// meets the frame's outline ([`SlabConfig::align_rounds`]).
    #[default]
    Tracked,
    /// Poses as good as the data (a motorised rig's, the simulator's exact ones): used as
    /// given. Smoothing and the outline's turn are fitted to tracking noise and put errors
    /// into exact poses: on a simulated Fold4 scan with exact poses they left 1.2 mm and
    /// 0.17 degrees of error, and a field trained on them without refinement scored a
    /// held-out ratio of 2.53, against 0.89 with the poses as given (0.91 refined).
    AsGiven,
}

impl PoseSource {
    /// [`PoseSource::AsGiven`] when `as_given`, else [`PoseSource::Tracked`] (a command's
    /// `--poses-as-given`).
    pub fn as_given_if(as_given: bool) -> Self {
        if as_given {
            Self::AsGiven
        } else {
            Self::Tracked
        }
    }

    /// `config` as poses from this source are prepared with: as given, neither smoothed
    /// nor turned onto the outline or the wall; tracked, as `config` says.
    pub fn slab_config(self, config: SlabConfig) -> SlabConfig {
        match self {
            Self::Tracked => config,
            Self::AsGiven => SlabConfig {
                align_rounds: 0,
                smooth_share: 0.0,
                level_to_wall: false,
                ..config
            },
        }
    }
}

impl FitSettings {
    /// How the slab is found and the bundle's poses prepared with these settings.
    pub fn slab_config(&self) -> SlabConfig {
        self.pose_source.slab_config(SlabConfig {
            prompt: self.prompt.clone(),
            level_to_wall: self.level_to_wall,
            ..SlabConfig::default()
        })
    }

    /// Refuses `bundle` when these settings use its poses as given and it has none.
    pub fn check_pose_source(&self, bundle: &Bundle) -> Result<()> {
        if self.pose_source == PoseSource::AsGiven && !bundle.manifest().has_poses() {
            return Err(no_poses_to_use(bundle));
        }
        Ok(())
    }

    /// The layout these settings give the field over a slab.
    pub fn layout_config(&self) -> LayoutConfig {
        LayoutConfig {
            max_cells: self.max_cells,
            max_cells_at_pixel_scale: self.max_cells_at_pixel_scale,
            samples: self.samples,
            lobe: if self.specular_lobe {
                LayoutConfig::default().lobe
            } else {
                None
            },
            ..LayoutConfig::default()
        }
    }

    /// The training loop's settings.
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            iterations: self.iters,
            batch_rays: self.batch_rays,
            learning_rate: self.lr,
            halve_every: self.halve_every,
            seed: self.seed,
            lobe_refit_every: self.lobe_refit_every,
            fused_gradients: self.fused_gradients,
            // The field first learns what the frames see, then the poses follow its gradients.
            pose_refinement: self.refine_poses.then(|| PoseRefineConfig {
                start: self
                    .pose_start
                    .unwrap_or((self.iters / 3).min(PoseRefineConfig::default().start)),
                learning_rate: self.pose_lr,
                heldout_steps: self.heldout_pose_steps,
                heldout_registration: self.heldout_registration,
                ..PoseRefineConfig::default()
            }),
            ..TrainConfig::default()
        }
    }
}

/// A field fitted to a bundle, with what a checkpoint records.
pub struct Fitted {
    /// The trained field, on the inference device.
    pub field: crate::NirfField,
    /// The checkpoint's description.
    pub meta: CheckpointMeta,
    /// The prepared scan, its poses refined when refinement ran.
    pub data: ScanData,
    /// The field's layout.
    pub layout: FieldLayout,
    /// The last step's loss.
    pub final_loss: f32,
    /// Seconds spent, preparation and training.
    pub seconds: f64,
    /// Rays trained on.
    pub training_rays: usize,
    /// The poses as found (tracked, then aligned to the outline), before refinement.
    pub unrefined_poses: Vec<Pose>,
    /// How the held-out frames' pose fits fared; empty without refinement.
    pub heldout_fits: Vec<HeldoutFit>,
    /// Time spent placing the held-out frames after training (their fit, registration and
    /// loss checks), seconds, within [`Self::seconds`].
    pub heldout_pose_seconds: f64,
}

/// Fits a field to `bundle`. `on_step(step, loss)` is called after every optimiser step
/// (`step` from 1 to `settings.iters`), for progress bars and job progress.
pub fn fit(
    bundle: &Bundle,
    settings: &FitSettings,
    on_step: &mut dyn FnMut(usize, f32),
) -> Result<Fitted> {
    let start = Instant::now();
    if settings.iters == 0 {
        return Err(FieldError::Data(
            "iterations: 0, expected at least one step".into(),
        ));
    }
    let device = training_device(&settings.device)?;
    settings.check_pose_source(bundle)?;
    let slab_config = settings.slab_config();
    let data = ScanData::from_bundle(bundle, &slab_config).map_err(|e| match e {
        FieldError::Data(m) => FieldError::Data(format!("preparing {}: {m}", bundle.location())),
        other => other,
    })?;
    let layout = FieldLayout::for_scan(&data, &settings.layout_config());
    let set = data.training_set();
    let config = settings.train_config();
    let mut trainer = Trainer::new(
        layout.field.clone(),
        layout.grid,
        layout.sampling,
        config,
        device,
    );
    let mut last = f32::NAN;
    for step in 1..=settings.iters {
        last = trainer.step(&set)?;
        on_step(step, last);
    }
    // The held-out frames' poses are fitted with the field frozen; every frame's rays then
    // follow its refined pose.
    let unrefined_poses = data.poses.clone();
    let posed = Instant::now();
    let (data, heldout_fits) = if settings.refine_poses {
        let refined = refined_poses(&trainer, &data, settings.seed)?;
        (data.with_poses(refined.poses), refined.heldout)
    } else {
        (data, Vec::new())
    };
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT.into(),
        sensor: data.sensor.clone(),
        layout: layout.clone(),
        slab: data.slab.clone(),
        poses: data.poses.clone(),
        amplitude_ref: data.amplitude_ref,
        iterations: trainer.iteration(),
        scan: scan_name(bundle),
    };
    Ok(Fitted {
        field: trainer.inference_field(),
        meta,
        data,
        layout,
        final_loss: last,
        seconds: start.elapsed().as_secs_f64(),
        training_rays: set.rays.len(),
        unrefined_poses,
        heldout_fits,
        heldout_pose_seconds: posed.elapsed().as_secs_f64(),
    })
}

/// The error for poses as given asked of a bundle that has none.
fn no_poses_to_use(bundle: &Bundle) -> FieldError {
    FieldError::Data(format!(
        "{}: poses as given were asked for, but the bundle has none",
        bundle.location()
    ))
}

/// The name a checkpoint records for the scan it was trained on: the bundle's scan id, or
/// its location when it has none.
pub fn scan_name(bundle: &Bundle) -> String {
    bundle
        .manifest()
        .scan_id
        .clone()
        .unwrap_or_else(|| bundle.location())
}

/// Every frame and pose of a bundle. A bundle's tracked poses come with their positions
/// smoothed ([`tracked_poses`]), as training uses them, or as they are with
/// [`PoseSource::AsGiven`] (a bundle without poses is then an error); a bundle without
/// poses gets them from the screen's plane and outline in each frame ([`initial_poses`],
/// sought where `prompt` points when there is one), as training does with the same prompt
/// ([`FitSettings::prompt`]), and the report of that placement comes back with them.
pub fn frames_and_poses(
    bundle: &Bundle,
    prompt: Option<&ScreenPrompt>,
    source: PoseSource,
) -> Result<(
    Vec<PhaseFrame>,
    Vec<Pose>,
    Option<crate::pose_init::InitReport>,
)> {
    let m = bundle.manifest();
    let frames = (0..bundle.len())
        .map(|k| bundle.read_phase_frame(k))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    if m.has_poses() {
        let poses: Vec<Pose> = m.frames.iter().filter_map(|f| f.pose).collect();
        let times: Vec<f64> = m.frames.iter().map(|f| f.time_s).collect();
        let poses = match source {
            PoseSource::Tracked => tracked_poses(&poses, &times, &SlabConfig::default()),
            PoseSource::AsGiven => poses,
        };
        Ok((frames, poses, None))
    } else if source == PoseSource::AsGiven {
        Err(no_poses_to_use(bundle))
    } else {
        let slab = SlabConfig {
            prompt: prompt.cloned(),
            ..SlabConfig::default()
        };
        let (poses, report) =
            initial_poses(bundle.sensor(), &frames, &slab).map_err(|e| match e {
                FieldError::Data(m) => {
                    FieldError::Data(format!("placing the sensor in {}: {m}", bundle.location()))
                }
                other => other,
            })?;
        Ok((frames, poses, Some(report)))
    }
}

#[cfg(test)]
mod tests {
    use super::{FitSettings, PoseSource};
    use crate::slab::SlabConfig;

    fn start(settings: &FitSettings) -> Option<usize> {
        settings.train_config().pose_refinement.map(|p| p.start)
    }

    #[test]
    fn pose_refinement_starts_a_third_of_the_way_in_at_most_at_step_150() {
        assert_eq!(start(&FitSettings::with_iters(300)), Some(100));
        assert_eq!(start(&FitSettings::with_iters(60)), Some(20));
        assert_eq!(start(&FitSettings::with_iters(1500)), Some(150));
        let chosen = FitSettings {
            pose_start: Some(40),
            ..FitSettings::with_iters(300)
        };
        assert_eq!(start(&chosen), Some(40));
        let kept = FitSettings {
            refine_poses: false,
            ..FitSettings::with_iters(300)
        };
        assert_eq!(start(&kept), None);
    }

    #[test]
    fn poses_as_given_are_neither_smoothed_nor_turned_and_tracked_ones_are() {
        let defaults = SlabConfig::default();
        assert!(defaults.align_rounds > 0 && defaults.smooth_share > 0.0);
        assert_eq!(PoseSource::as_given_if(false), PoseSource::Tracked);
        assert_eq!(PoseSource::as_given_if(true), PoseSource::AsGiven);
        assert_eq!(PoseSource::Tracked.slab_config(defaults.clone()), defaults);
        let given = PoseSource::AsGiven.slab_config(SlabConfig {
            margin_m: 0.02,
            level_to_wall: true,
            ..defaults.clone()
        });
        assert_eq!(given.align_rounds, 0);
        assert!(!given.level_to_wall);
        assert!(given.smooth_share.abs() < 1e-12, "{}", given.smooth_share);
        // The rest of the configuration is kept.
        assert_eq!(given.margin_m, 0.02);
        assert_eq!(given.back_m, defaults.back_m);
        let settings = FitSettings {
            pose_source: PoseSource::AsGiven,
            ..FitSettings::with_iters(1)
        };
        assert_eq!(
            settings.slab_config(),
            PoseSource::AsGiven.slab_config(defaults)
        );
    }
}
