//! `nirf bench train`: wall time to train a field to the quality target on a scan, and where
//! the time goes.
//!
//! Training runs as `nirf train` does. At each checkpoint (every `--every` steps) the clock
//! stops, the held-out frames' poses are fitted with the field frozen (timed on its own) and
//! the held-out frames are scored against the noise-free truth; the first checkpoint whose
//! held-out error is below the error of one measurement is the time to quality.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use nirf_field::device::training_device;
use nirf_field::fit::{FitSettings, PoseSource};
use nirf_field::pose_refine::refined_poses;
use nirf_field::quality::evaluate;
use nirf_field::scan::{FieldLayout, ScanData};
use nirf_field::training::Trainer;
use nirf_tof::Bundle;
use nirf_tof::truth::Truth;

/// Arguments of `nirf bench train`.
#[derive(Debug, Args)]
pub struct BenchTrainArgs {
    /// The bundle, with its truth file beside it (`nirf simulate` writes both).
    bundle: PathBuf,
    /// Steps at most.
    #[arg(long, default_value_t = 600)]
    iters: usize,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 100)]
    every: usize,
    /// Rays per step.
    #[arg(long, default_value_t = 2048)]
    batch_rays: usize,
    /// Adam learning rate of the field.
    #[arg(long, default_value_t = 0.02)]
    lr: f64,
    /// Keep the poses as found instead of refining them.
    #[arg(long)]
    no_pose_refinement: bool,
    /// Use the bundle's poses as given, as `nirf train --poses-as-given` does.
    #[arg(long)]
    poses_as_given: bool,
    /// Level tracked poses to the wall behind the screen, as `nirf train --level-to-wall`
    /// does.
    #[arg(long, conflicts_with = "poses_as_given")]
    level_to_wall: bool,
    /// The step at which pose refinement starts (default: as `nirf train --iters N` starts
    /// it, a third of `--iters`, at most 150; a benchmark stopped at step K therefore
    /// trains as `nirf train --iters K` does only where both give the same start).
    #[arg(long, conflicts_with = "no_pose_refinement")]
    pose_start: Option<usize>,
    /// Seed of initialisation and batches, as `nirf train --seed`: fields trained from
    /// different seeds differ, and so do their held-out errors.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Go on to `--iters` after the target is reached.
    #[arg(long)]
    full: bool,
    /// Compute device: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Take each step's gradient from the tensor renderer run back by autodiff, as `nirf
    /// train --tensor-gradients` does.
    #[arg(long)]
    tensor_gradients: bool,
}

/// Runs `nirf bench train`.
pub fn run(args: BenchTrainArgs) -> anyhow::Result<()> {
    if args.iters == 0 || args.every == 0 {
        bail!("--iters and --every must be at least 1");
    }
    crate::train::check_pose_start(args.pose_start, args.iters, "benchmark")?;
    let total = Instant::now();
    let bundle = Bundle::open(&args.bundle)
        .with_context(|| format!("opening bundle {}", args.bundle.display()))?;
    let truth_path = nirf_tof::simulate::default_truth_path(&args.bundle);
    let truth = Truth::read(&truth_path)
        .with_context(|| format!("reading the truth {}", truth_path.display()))?;
    let noise_free = truth
        .noise_free
        .as_ref()
        .map(|nf| truth_path.parent().unwrap_or(Path::new("")).join(nf))
        .context("the truth has no noise-free outputs to score against")?;
    // The settings `nirf train` fits with, so the benchmark times what it runs.
    let settings = FitSettings {
        device: args.device.clone(),
        batch_rays: args.batch_rays,
        lr: args.lr,
        pose_source: PoseSource::as_given_if(args.poses_as_given),
        level_to_wall: args.level_to_wall,
        refine_poses: !args.no_pose_refinement,
        pose_start: args.pose_start,
        seed: args.seed,
        fused_gradients: !args.tensor_gradients,
        ..FitSettings::with_iters(args.iters)
    };
    settings.check_pose_source(&bundle)?;
    let prepare = Instant::now();
    let data = ScanData::from_bundle(&bundle, &settings.slab_config())
        .with_context(|| format!("preparing {}", bundle.location()))?;
    let layout = FieldLayout::for_scan(&data, &settings.layout_config());
    let set = data.training_set();
    let prepare_s = prepare.elapsed().as_secs_f64();
    let config = settings.train_config();
    let mut trainer = Trainer::new(
        layout.field.clone(),
        layout.grid,
        layout.sampling,
        config,
        training_device(&args.device)?,
    );
    println!(
        "nirf bench train: {}, {} frames ({} held out), {} training rays, grid {:?}, {} samples per ray, {} rays per step, seed {}, device {}{}, {} threads",
        bundle.location(),
        data.frames.len(),
        data.heldout.len(),
        set.rays.len(),
        layout.field.grid,
        layout.sampling.samples,
        args.batch_rays,
        args.seed,
        args.device,
        if trainer.fused_gradients() {
            " (fused host gradients)"
        } else {
            " (tensor gradients through autodiff)"
        },
        std::thread::available_parallelism().map_or(1, |n| n.get()),
    );
    println!(
        "  preparing the scan (frames read, poses, slab, rays): {prepare_s:.1} s{}",
        if data.pose_init.is_some() {
            " (poses found from the data)"
        } else {
            ""
        }
    );
    let (mut train_s, mut reached) = (0.0, None);
    while trainer.iteration() < args.iters {
        let clock = Instant::now();
        let stop = (trainer.iteration() + args.every).min(args.iters);
        while trainer.iteration() < stop {
            trainer.step(&set).context("training step")?;
        }
        train_s += clock.elapsed().as_secs_f64();
        let fit = Instant::now();
        let refined =
            refined_poses(&trainer, &data, 0).context("fitting the held-out frames' poses")?;
        let scored = data.with_poses(refined.poses);
        let fit_s = fit.elapsed().as_secs_f64();
        let field = trainer.inference_field();
        let score = Instant::now();
        let q = evaluate(&field, &layout, &scored, Some(&noise_free))
            .context("scoring the held-out frames")?;
        let score_s = score.elapsed().as_secs_f64();
        let measurement = q.measurement_rel_error.unwrap_or(f64::NAN);
        let ratio = q.heldout_rel_error / measurement;
        println!(
            "  step {:>5}: trained {train_s:7.1} s, held-out poses {fit_s:5.1} s, scoring {score_s:4.1} s; held-out error {:.4} (plain {:.4}, bright {:.4}; outline {:.4}, {:.0}% of the squared error), one measurement {measurement:.4}, ratio {ratio:.2}",
            trainer.iteration(),
            q.heldout_rel_error,
            q.heldout_rel_error_plain,
            q.heldout_rel_error_bright,
            q.heldout_rel_error_outline,
            100.0 * q.outline_error_share,
        );
        if ratio < 1.0 && reached.is_none() {
            reached = Some((trainer.iteration(), train_s + fit_s));
            if !args.full {
                break;
            }
        }
    }
    let t = trainer.step_times();
    let steps = trainer.iteration().max(1) as f64;
    let per = |s: f64| 1000.0 * s / steps;
    println!(
        "  per step: {:.0} ms (batch {:.1} ms, forward {:.0} ms, backward {:.0} ms, optimiser {:.0} ms, lobe refits {:.0} ms)",
        per(t.batch_s + t.forward_s + t.backward_s + t.optimiser_s + t.lobe_refit_s),
        per(t.batch_s),
        per(t.forward_s),
        per(t.backward_s),
        per(t.optimiser_s),
        per(t.lobe_refit_s),
    );
    match reached {
        Some((step, seconds)) => println!(
            "  time to quality (held-out error below one measurement's): {seconds:.1} s of training and held-out pose fitting, at step {step} ({:.1} s with preparing the scan)",
            seconds + prepare_s
        ),
        None => println!(
            "  the target (held-out error below one measurement's) was not reached in {} steps",
            trainer.iteration()
        ),
    }
    println!(
        "  wall time of the benchmark: {:.1} s",
        total.elapsed().as_secs_f64()
    );
    Ok(())
}
