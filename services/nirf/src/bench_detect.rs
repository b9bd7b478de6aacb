//! `nirf bench detect`: detection time per scan given a trained field, stage by stage.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use nirf_detect::detector::check_field_matches;
use nirf_detect::{DetectConfig, TrainedField, detect};
use nirf_field::checkpoint;
use nirf_field::device::inference_device;
use nirf_tof::Bundle;

use crate::detect::read_scan;
use nirf_field::fit::scan_name;

/// Arguments of `nirf bench detect`.
#[derive(Debug, Args)]
pub struct BenchDetectArgs {
    /// The bundle.
    bundle: PathBuf,
    /// A field trained on it (`nirf train --out`).
    #[arg(long)]
    model: PathBuf,
    /// Runs (the best and the mean are printed).
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// Compute device: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
}

/// Runs `nirf bench detect`.
pub fn run(args: BenchDetectArgs) -> anyhow::Result<()> {
    let bundle = Bundle::open(&args.bundle)
        .with_context(|| format!("opening bundle {}", args.bundle.display()))?;
    let spec = bundle.sensor().clone();
    let (frames, poses) = read_scan(&bundle, None, nirf_field::fit::PoseSource::Tracked)?;
    let device = inference_device(&args.device)?;
    let (field, meta) = checkpoint::load(&args.model, &device)
        .with_context(|| format!("loading the field {}", args.model.display()))?;
    check_field_matches(&meta, &spec, frames.len(), &scan_name(&bundle))?;
    let trained = TrainedField::new(&field, &meta, &device)
        .with_context(|| format!("reading the field {}", args.model.display()))?;
    let config = DetectConfig::default();
    let mut totals = Vec::new();
    println!(
        "nirf bench detect: {} frames of {}x{}, device {}",
        frames.len(),
        spec.width,
        spec.height,
        args.device
    );
    for k in 0..args.repeat.max(1) {
        let run = detect(&spec, &frames, &poses, Some(&trained), &config)?;
        let s = run.seconds;
        let total = s.screen + s.coarse + s.fine;
        println!(
            "run {k}: screen {:.3} s, coarse {:.3} s, fine {:.3} s ({} cells, {} rays), total {:.3} s, {} camera(s)",
            s.screen,
            s.coarse,
            s.fine,
            run.verdicts.len(),
            run.verdicts.iter().map(|v| v.rays.len() * 5).sum::<usize>(),
            total,
            run.detections.cameras.len()
        );
        totals.push(total);
    }
    let best = totals.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = totals.iter().sum::<f64>() / totals.len() as f64;
    println!("detection per scan: best {best:.3} s, mean {mean:.3} s");
    Ok(())
}
