//! `nirf train` and `nirf render`: fit a field to a bundle, and render frames from it.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use nirf_field::checkpoint;
use nirf_field::device::inference_device;
pub use nirf_field::fit::Fitted;
use nirf_field::host_render::host_field;
use nirf_field::pose_refine::PoseRefineConfig;
use nirf_field::pose_register::RegisterConfig;
use nirf_field::quality::{
    FrameQuality, evaluate, evaluate_frames, render_counts, training_neighbours,
};
use nirf_field::render::RayBatch;
use nirf_field::scan::{LayoutConfig, ScanData};
use nirf_tof::pose_agreement::{screen_agreement_px, view_direction_error_mrad};
use nirf_tof::preview::amplitude_preview;
use nirf_tof::truth::Truth;
use nirf_tof::{Bundle, PhaseFrame};
use serde::Serialize;

use crate::prompt::PromptArgs;

/// Arguments of `nirf train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The bundle: a directory or a .tar.
    bundle: PathBuf,
    /// Where to write the checkpoint (a directory).
    #[arg(long)]
    out: PathBuf,
    /// Compute device: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Optimiser steps.
    #[arg(long, default_value_t = 2000)]
    iters: usize,
    /// Rays per step.
    #[arg(long, default_value_t = 2048)]
    batch_rays: usize,
    /// Adam learning rate (the paper's is 1e-3 for its MLP; the grid learns faster at 2e-2).
    #[arg(long, default_value_t = 0.02)]
    lr: f64,
    /// The learning rate halves every this many steps.
    #[arg(long, default_value_t = 5000)]
    halve_every: usize,
    /// Samples per ray.
    #[arg(long, default_value_t = 64)]
    samples: usize,
    /// Grid cells at most, unless that leaves cells over 1.5 pixels wide on the screen (a TV
    /// seen from metres): then up to `--max-cells-at-pixel-scale`, one pixel a cell.
    #[arg(long, default_value_t = 250_000)]
    max_cells: usize,
    /// The most cells a field grown to pixel scale may have; at or below `--max-cells`, the
    /// field is never grown.
    #[arg(long, default_value_t = LayoutConfig::default().max_cells_at_pixel_scale)]
    max_cells_at_pixel_scale: usize,
    /// Seed of initialisation and batches.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Keep the poses as found (tracked, then aligned to the screen's outline) instead of
    /// refining them with the field.
    #[arg(long)]
    no_pose_refinement: bool,
    /// Use the bundle's poses as given (a precise rig's, or `nirf simulate --exact-poses`)
    /// instead of smoothing them as a device's tracking and turning them onto the screen's
    /// outline; a bundle without poses is then refused.
    #[arg(long)]
    poses_as_given: bool,
    /// After turning tracked poses onto the screen's outline, turn each onto the tilt the
    /// wall behind the screen gives its frame, and align again (off by default: it helped
    /// Fold4 scans and left the other phone panels as they were). Meaningless with poses as
    /// given or without poses, so refused with `--poses-as-given`.
    #[arg(long, conflicts_with = "poses_as_given")]
    level_to_wall: bool,
    /// Learning rate of the pose corrections, milliradians and millimetres per step.
    #[arg(long, default_value_t = PoseRefineConfig::default().learning_rate)]
    pose_lr: f64,
    /// The step at which pose refinement starts (default: a third of the steps, at most
    /// 150). Meaningless without refinement, so refused with `--no-pose-refinement`.
    #[arg(long, conflicts_with = "no_pose_refinement")]
    pose_start: Option<usize>,
    /// Steps of the held-out frames' pose fit, with the field frozen (0: they keep their
    /// poses as found).
    #[arg(long, default_value_t = PoseRefineConfig::default().heldout_steps)]
    heldout_pose_steps: usize,
    /// Gauss-Newton iterations of the held-out frames' registration against the field
    /// after their fit (each renders their rays seven times; 0: no registration).
    #[arg(long, default_value_t = RegisterConfig::default().iterations)]
    heldout_register_iters: usize,
    /// Rays per held-out frame of that registration (the frame's most informative).
    #[arg(long, default_value_t = RegisterConfig::default().rays_per_frame)]
    heldout_register_rays: usize,
    /// Leave out the specular lobe shared by the panel (reflectance from the MLPs alone).
    #[arg(long)]
    no_lobe: bool,
    /// Refit the lobe to every training ray by least squares every this many steps (0:
    /// never; it then learns by gradient steps alone).
    #[arg(long, default_value_t = nirf_field::fit::FitSettings::with_iters(1).lobe_refit_every)]
    lobe_refit_every: usize,
    /// Take each step's gradient from the tensor renderer run back by autodiff instead of
    /// the fused host pass (which the CPU device uses by default; GPU devices always run
    /// the tensors).
    #[arg(long)]
    tensor_gradients: bool,
    /// The truth file, read only for the report (default: <bundle>.truth.json if present).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Print the report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    prompt: PromptArgs,
}

/// What `nirf train --json` prints.
#[derive(Debug, Serialize)]
struct TrainReport {
    seconds: f64,
    iterations: usize,
    final_loss: f32,
    training_rays: usize,
    grid: [usize; 3],
    heldout_frames: usize,
    heldout_pixels: usize,
    heldout_rel_error: f64,
    measurement_rel_error: Option<f64>,
    heldout_rel_error_plain: f64,
    heldout_rel_error_bright: f64,
    bright_share: f64,
    /// The held-out error on the screen's outline (pixels within two of the scored
    /// region's edge) and inside it, the outline's share of the pixels, and its share of
    /// the squared error.
    heldout_rel_error_outline: f64,
    heldout_rel_error_inside: f64,
    outline_share: f64,
    outline_error_share: f64,
    /// Each held-out frame's own error and its share of the total.
    heldout_per_frame: Vec<FrameQuality>,
    /// The same score over the training frame just before each held-out frame: how well the
    /// field fits what it was trained on, next to how well it predicts what it was not.
    training_rel_error: f64,
    /// One measurement's error over those training frames.
    training_measurement_rel_error: Option<f64>,
    /// Each of those training frames' own error.
    training_per_frame: Vec<FrameQuality>,
    pose_error_mm: Option<f64>,
    pose_error_deg: Option<f64>,
    /// How consistently the poses place the screen: the median distance, pixels, of each
    /// frame's misprojection of the true screen centre from the mean misprojection (a
    /// common shift moves the whole field and harms nothing; the spread blurs it). A common
    /// error of every pose still shows in it where the sweep is wide (one offset of the
    /// scene projects differently from either side): `screen_agreement_px` sets it aside.
    screen_reprojection_spread_px: Option<f64>,
    /// The same spread with the poses as found, before refinement.
    screen_reprojection_spread_unrefined_px: Option<f64>,
    /// Whether the poses were refined with the field.
    pose_refined: bool,
    /// Whether the bundle had no poses and they were found from the data (in the screen's
    /// frame, the simulator's world frame too).
    poses_from_data: bool,
    /// How those poses were found (frames placed from their own screen, frames whose tilt
    /// the wall behind it gave); null when the bundle had poses.
    pose_init: Option<nirf_field::pose_init::InitReport>,
    /// Median size of the refinement's corrections over frames: rotation (milliradians) and
    /// translation (millimetres); null without refinement.
    pose_correction_median_mrad: Option<f64>,
    pose_correction_median_mm: Option<f64>,
    /// Each held-out frame's pose fit: its loss at the pose as found and at the fitted pose,
    /// and whether the fitted pose was kept (only where it is lower); empty without
    /// refinement.
    heldout_pose_fits: Vec<nirf_field::pose_refine::HeldoutFit>,
    /// Of `seconds`, the time spent placing the held-out frames after training (their fit,
    /// registration and loss checks).
    heldout_pose_seconds: f64,
    /// How consistently the poses tilt the sensor: the median, over the frames, of how far
    /// each frame's rotation error about the screen's two axes lies from the frames' mean
    /// error, milliradians. A common error turns the whole field and harms nothing; the
    /// spread moves each frame's view of the shared lobe, blurring its spots and streaks.
    tilt_spread_mrad: Option<f64>,
    /// The same spread with the poses as found, before refinement.
    tilt_spread_unrefined_mrad: Option<f64>,
    /// How well the poses agree on where the frames see the screen, with a common rigid
    /// error of every pose set aside: the rms misplacement, pixels, of the screen's centre
    /// and corners, each moved to where the poses agree best
    /// ([`nirf_tof::pose_agreement::screen_agreement_px`]).
    screen_agreement_px: Option<f64>,
    /// The same with the poses as found, before refinement.
    screen_agreement_unrefined_px: Option<f64>,
    /// How far off the direction each frame sees the screen's centre from is, rms over the
    /// frames, milliradians, with a common rigid error set aside
    /// ([`nirf_tof::pose_agreement::view_direction_error_mrad`]): what a view-dependent
    /// panel's streaks and lobe answer to.
    view_direction_error_mrad: Option<f64>,
    /// The same with the poses as found, before refinement.
    view_direction_error_unrefined_mrad: Option<f64>,
    checkpoint: String,
}

fn truth_beside(bundle: &Path) -> PathBuf {
    nirf_tof::simulate::default_truth_path(bundle)
}

/// How `nirf train`, `nirf detect` and `nirf eval` fit a field: the library's settings and
/// whether to draw a progress bar.
#[derive(Debug, Clone)]
pub struct FitSettings {
    /// The fit itself.
    pub fit: nirf_field::fit::FitSettings,
    /// Whether to show a progress bar.
    pub progress: bool,
}

/// Fits a field to `bundle` with a progress bar.
pub fn fit(bundle: &Bundle, settings: &FitSettings) -> anyhow::Result<Fitted> {
    let bar = crate::progress::bar(settings.fit.iters as u64, "train", "steps, loss");
    if !settings.progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    tracing::info!(bundle = %bundle.location(), iterations = settings.fit.iters, "training");
    let fitted = nirf_field::fit::fit(bundle, &settings.fit, &mut |_, loss| {
        bar.set_message(format!("{loss:.4}"));
        bar.inc(1);
    })
    .with_context(|| format!("fitting a field to {}", bundle.location()));
    bar.finish_and_clear();
    let fitted = fitted?;
    tracing::info!(bundle = %bundle.location(), rays = fitted.training_rays, grid = ?fitted.layout.field.grid, seconds = fitted.seconds, "trained");
    Ok(fitted)
}

/// Refuses a `--pose-start` at or beyond `--iters`, where refinement would never start
/// (`run` names what has the steps: the training, the benchmark).
pub fn check_pose_start(pose_start: Option<usize>, iters: usize, run: &str) -> anyhow::Result<()> {
    if let Some(start) = pose_start.filter(|&k| k >= iters) {
        bail!(
            "--pose-start {start}: the {run} has {iters} steps (--iters), so pose refinement would never start; use --no-pose-refinement to keep the poses as found"
        );
    }
    Ok(())
}

/// Runs `nirf train`.
pub fn run_train(args: TrainArgs) -> anyhow::Result<()> {
    check_pose_start(args.pose_start, args.iters, "training")?;
    let bundle = Bundle::open(&args.bundle)
        .with_context(|| format!("opening bundle {}", args.bundle.display()))?;
    let Fitted {
        field,
        meta,
        data,
        layout,
        final_loss: last,
        seconds: train_seconds,
        training_rays,
        unrefined_poses,
        heldout_fits,
        heldout_pose_seconds,
    } = fit(
        &bundle,
        &FitSettings {
            fit: nirf_field::fit::FitSettings {
                device: args.device.clone(),
                iters: args.iters,
                batch_rays: args.batch_rays,
                lr: args.lr,
                halve_every: args.halve_every,
                samples: args.samples,
                max_cells: args.max_cells,
                max_cells_at_pixel_scale: args.max_cells_at_pixel_scale,
                seed: args.seed,
                prompt: args.prompt.prompt(bundle.len())?,
                pose_source: nirf_field::fit::PoseSource::as_given_if(args.poses_as_given),
                level_to_wall: args.level_to_wall,
                refine_poses: !args.no_pose_refinement,
                pose_lr: args.pose_lr,
                pose_start: args.pose_start,
                heldout_pose_steps: args.heldout_pose_steps,
                heldout_registration: RegisterConfig {
                    rays_per_frame: args.heldout_register_rays,
                    iterations: args.heldout_register_iters,
                    ..RegisterConfig::default()
                },
                specular_lobe: !args.no_lobe,
                lobe_refit_every: args.lobe_refit_every,
                fused_gradients: !args.tensor_gradients,
            },
            progress: true,
        },
    )?;
    let truth_path = args
        .truth
        .clone()
        .unwrap_or_else(|| truth_beside(&args.bundle));
    let truth = if truth_path.is_file() {
        Some(
            Truth::read(&truth_path)
                .with_context(|| format!("reading {}", truth_path.display()))?,
        )
    } else {
        None
    };
    let noise_free = truth
        .as_ref()
        .and_then(|t| t.noise_free.as_ref())
        .map(|nf| truth_path.parent().unwrap_or(Path::new("")).join(nf));
    let quality = evaluate(&field, &layout, &data, noise_free.as_deref())
        .context("scoring the held-out frames")?;
    let fit_quality = evaluate_frames(
        &field,
        &layout,
        &data,
        &training_neighbours(&data),
        noise_free.as_deref(),
    )
    .context("scoring the training frames beside the held-out ones")?;
    // Poses found from the data live in the screen's frame (centred on the dark outline, x
    // along it, z away from the sensor), which is the simulator's world frame too: they
    // are compared as they are.
    let truth = truth.filter(|t| t.true_poses.len() == data.poses.len());
    let true_poses: Vec<nirf_tof::Pose> = truth
        .iter()
        .flat_map(|t| t.true_poses.iter().map(|p| p.pose))
        .collect();
    // Pose error of the poses training used, against the simulator's exact ones.
    let pose_error = truth.as_ref().map(|_| {
        let n = data.poses.len() as f64;
        let (mut dt, mut dr) = (0.0, 0.0);
        for (p, tp) in data.poses.iter().zip(&true_poses) {
            let (a, b) = p.difference(tp);
            dt += a;
            dr += b;
        }
        (1000.0 * dt / n, dr / n)
    });
    let spread = truth
        .as_ref()
        .and_then(|t| reprojection_spread(&data.sensor, &data.poses, t));
    let spread_unrefined = truth
        .as_ref()
        .and_then(|t| reprojection_spread(&data.sensor, &unrefined_poses, t));
    let agreement = |poses: &[nirf_tof::Pose]| {
        truth.as_ref().map(|t| {
            let mut points = t.screen.corners_m.to_vec();
            points.push(screen_centre(t));
            (
                screen_agreement_px(&data.sensor.intrinsics, poses, &true_poses, &points),
                view_direction_error_mrad(poses, &true_poses, screen_centre(t)),
            )
        })
    };
    let (agreement_refined, agreement_unrefined) =
        (agreement(&data.poses), agreement(&unrefined_poses));
    let refined = !args.no_pose_refinement;
    let corrections = refined.then(|| correction_medians(&data, &unrefined_poses));
    checkpoint::save(&args.out, &field, &meta)
        .with_context(|| format!("writing the checkpoint to {}", args.out.display()))?;
    let report = TrainReport {
        seconds: train_seconds,
        iterations: meta.iterations,
        final_loss: last,
        training_rays,
        grid: layout.field.grid,
        heldout_frames: quality.frames,
        heldout_pixels: quality.pixels,
        heldout_rel_error: quality.heldout_rel_error,
        measurement_rel_error: quality.measurement_rel_error,
        heldout_rel_error_plain: quality.heldout_rel_error_plain,
        heldout_rel_error_bright: quality.heldout_rel_error_bright,
        heldout_rel_error_outline: quality.heldout_rel_error_outline,
        heldout_rel_error_inside: quality.heldout_rel_error_inside,
        outline_share: quality.outline_share,
        outline_error_share: quality.outline_error_share,
        bright_share: quality.bright_share,
        heldout_per_frame: quality.per_frame,
        training_rel_error: fit_quality.heldout_rel_error,
        training_measurement_rel_error: fit_quality.measurement_rel_error,
        training_per_frame: fit_quality.per_frame,
        pose_error_mm: pose_error.map(|p| p.0),
        pose_error_deg: pose_error.map(|p| p.1),
        screen_reprojection_spread_px: spread,
        screen_reprojection_spread_unrefined_px: spread_unrefined,
        pose_refined: refined,
        poses_from_data: data.pose_init.is_some(),
        pose_init: data.pose_init.clone(),
        pose_correction_median_mrad: corrections.map(|c| c.0),
        pose_correction_median_mm: corrections.map(|c| c.1),
        heldout_pose_fits: heldout_fits,
        heldout_pose_seconds,
        tilt_spread_mrad: truth
            .as_ref()
            .and_then(|t| tilt_spread(&data.slab, &data.poses, t)),
        tilt_spread_unrefined_mrad: truth
            .as_ref()
            .and_then(|t| tilt_spread(&data.slab, &unrefined_poses, t)),
        screen_agreement_px: agreement_refined.and_then(|a| a.0),
        screen_agreement_unrefined_px: agreement_unrefined.and_then(|a| a.0),
        view_direction_error_mrad: agreement_refined.and_then(|a| a.1),
        view_direction_error_unrefined_mrad: agreement_unrefined.and_then(|a| a.1),
        checkpoint: args.out.display().to_string(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "trained {} steps in {:.1} s; held-out error {:.3}{}; checkpoint {}",
            report.iterations,
            report.seconds,
            report.heldout_rel_error,
            report
                .measurement_rel_error
                .map(|m| format!(" (one measurement: {m:.3})"))
                .unwrap_or_default(),
            report.checkpoint
        );
    }
    Ok(())
}

/// The medians over frames of how far refinement turned (milliradians) and moved
/// (millimetres) each pose.
fn correction_medians(data: &ScanData, before: &[nirf_tof::Pose]) -> (f64, f64) {
    let (mut turns, mut moves): (Vec<f64>, Vec<f64>) = data
        .poses
        .iter()
        .zip(before)
        .map(|(a, b)| {
            let (dt, deg) = a.difference(b);
            (deg.to_radians() * 1e3, dt * 1e3)
        })
        .unzip();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    (median(&mut turns), median(&mut moves))
}

/// The centre of the truth's screen, world metres.
fn screen_centre(truth: &Truth) -> [f64; 3] {
    truth.screen.corners_m.iter().fold([0.0; 3], |a, p| {
        [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0, a[2] + p[2] / 4.0]
    })
}

/// The median, over frames, of how far each frame's misprojection of the true screen centre
/// lies from the mean misprojection, pixels.
fn reprojection_spread(
    spec: &nirf_tof::SensorSpec,
    poses: &[nirf_tof::Pose],
    truth: &Truth,
) -> Option<f64> {
    let centre = nalgebra::Vector3::from(screen_centre(truth));
    let project = |p: &nirf_tof::Pose| {
        let q = p.world_to_camera(&centre);
        spec.intrinsics.project([q.x, q.y, q.z])
    };
    let d: Vec<(f64, f64)> = poses
        .iter()
        .zip(&truth.true_poses)
        .filter_map(|(p, t)| {
            let (a, b) = (project(p)?, project(&t.pose)?);
            Some((a.0 - b.0, a.1 - b.1))
        })
        .collect();
    median_spread(&d)
}

/// The median distance of `points` from their mean; `None` for no points.
fn median_spread(points: &[(f64, f64)]) -> Option<f64> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let mean = (
        points.iter().map(|x| x.0).sum::<f64>() / n,
        points.iter().map(|x| x.1).sum::<f64>() / n,
    );
    let mut r: Vec<f64> = points
        .iter()
        .map(|x| (x.0 - mean.0).hypot(x.1 - mean.1))
        .collect();
    r.sort_by(f64::total_cmp);
    Some(r[r.len() / 2])
}

/// The median, over the frames, of how far each frame's rotation error (against the
/// truth's pose, as a rotation vector in `slab`'s local frame) about the screen's x and y
/// axes lies from the mean error, milliradians; `None` without matching truth poses.
fn tilt_spread(
    slab: &nirf_field::ScreenSlab,
    poses: &[nirf_tof::Pose],
    truth: &Truth,
) -> Option<f64> {
    if poses.len() != truth.true_poses.len() {
        return None;
    }
    let to_local = slab.local_to_world.isometry().rotation.inverse();
    let errors: Vec<(f64, f64)> = poses
        .iter()
        .zip(&truth.true_poses)
        .map(|(p, t)| {
            let e = p.isometry().rotation * t.pose.isometry().rotation.inverse();
            let e = to_local * e.scaled_axis();
            (1e3 * e.x, 1e3 * e.y)
        })
        .collect();
    median_spread(&errors)
}

/// Arguments of `nirf render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A checkpoint directory from `nirf train`.
    model: PathBuf,
    /// The frame whose pose (and time code) to render.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// The PNG to write (amplitude preview of the rendered phase outputs).
    #[arg(long)]
    out: PathBuf,
    /// Also write the rendered phase outputs as an `.npy` array of shape (height, width, 3),
    /// float32: P1 and P2 in counts (the first two channels, as in the simulator's noise-free
    /// files), NaN where a pixel's ray misses the field's slab, and 1 where the ray meets the
    /// screen itself (the pixels training and scoring use), else 0.
    #[arg(long)]
    npy: Option<PathBuf>,
    /// Compute device: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
}

/// Runs `nirf render`.
pub fn run_render(args: RenderArgs) -> anyhow::Result<()> {
    let device = inference_device(&args.device)?;
    let (field, meta) = checkpoint::load(&args.model, &device)
        .with_context(|| format!("loading {}", args.model.display()))?;
    let Some(pose) = meta.poses.get(args.frame) else {
        bail!(
            "--frame {}: the field was trained on {} frames (0..{})",
            args.frame,
            meta.poses.len(),
            meta.poses.len().saturating_sub(1)
        );
    };
    let spec = &meta.sensor;
    let (w, h) = (spec.width as usize, spec.height as usize);
    // A frame trained on uses its own time code; a held-out one its nearest trained frame's.
    let heldout = nirf_field::scan::heldout_frames(meta.poses.len());
    let code = nirf_field::scan::time_code_frame(args.frame, &heldout, meta.poses.len()) as i64;
    let mut rays = RayBatch::default();
    let mut pixels = Vec::new();
    let mut on_screen = vec![false; w * h];
    let margin = nirf_field::slab::SlabConfig::default().margin_m;
    for (i, on) in on_screen.iter_mut().enumerate() {
        if let Some(ray) = meta.slab.pixel_ray_local(spec, pose, i) {
            *on = meta.slab.meets_screen(&ray, margin);
            ray.push_into(&mut rays, code);
            pixels.push(i);
        }
    }
    let host = host_field(&field, &meta.layout.field)
        .with_context(|| format!("reading the field {}", args.model.display()))?;
    let (p1, p2) = render_counts(&host, &meta.layout, &rays, meta.amplitude_ref);
    let mut frame = PhaseFrame::zeros(spec.width, spec.height);
    frame.valid.iter_mut().for_each(|v| *v = false);
    for (j, &i) in pixels.iter().enumerate() {
        frame.p1[i] = p1[j];
        frame.p2[i] = p2[j];
        frame.amplitude[i] = p1[j].hypot(p2[j]);
        frame.valid[i] = true;
    }
    std::fs::write(&args.out, amplitude_preview(&frame).upscaled(2).to_png())
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(npy) = &args.npy {
        let mut data = vec![f32::NAN; w * h * 3];
        for (i, &on) in on_screen.iter().enumerate() {
            data[3 * i + 2] = if on { 1.0 } else { 0.0 };
        }
        for (j, &i) in pixels.iter().enumerate() {
            data[3 * i] = p1[j];
            data[3 * i + 1] = p2[j];
        }
        std::fs::write(npy, nirf_tof::bundle::npy::write_f32(&[h, w, 3], &data))
            .with_context(|| format!("writing {}", npy.display()))?;
    }
    println!(
        "rendered frame {} ({} screen pixels) to {}",
        args.frame,
        pixels.len(),
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::median_spread;

    #[test]
    fn the_spread_is_the_median_distance_from_the_mean_and_a_common_shift_is_none_of_it() {
        // Mean (2, 1); distances sqrt(5), 1 and 2: the median is 2.
        let points = [(0.0, 0.0), (2.0, 2.0), (4.0, 1.0)];
        let spread = median_spread(&points).expect("points");
        assert!((spread - 2.0).abs() < 1e-12, "{spread}");
        let shifted: Vec<(f64, f64)> = points.iter().map(|p| (p.0 + 7.0, p.1 - 3.0)).collect();
        let moved = median_spread(&shifted).expect("points");
        assert!((moved - spread).abs() < 1e-9, "{moved} against {spread}");
        assert_eq!(median_spread(&[]), None);
    }
}
