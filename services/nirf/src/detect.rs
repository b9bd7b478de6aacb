//! `nirf detect`: find hidden cameras in a scan, with NIRF's two stages or LAPD's combined
//! filter.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use nirf_detect::baseline::{BaselineRun, combined_filter};
use nirf_detect::detector::check_field_matches;
use nirf_detect::report::run_report;
use nirf_detect::screen::Screen;
use nirf_detect::{DetectConfig, Stages, TrainedField, detect};
use nirf_field::checkpoint;
use nirf_field::device::inference_device;
use nirf_field::fit::{PoseSource, frames_and_poses, scan_name};
use nirf_field::screen_prompt::ScreenPrompt;
use nirf_tof::truth::{DetectedCamera, Detections, Votes};
use nirf_tof::{Bundle, PhaseFrame, Pose};

use crate::prompt::PromptArgs;
use crate::train::{FitSettings, fit};

/// Which detector runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// NIRF: the coarse stage on the views, the fine stage through the field.
    Nirf,
    /// LAPD's combined filter on the captured frames (the baseline).
    CombinedFilter,
}

/// Arguments of `nirf detect`.
#[derive(Debug, Args)]
pub struct DetectArgs {
    /// The bundle: a directory or a .tar.
    bundle: PathBuf,
    /// A field trained on this bundle (`nirf train --out`); without it one is trained first.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Which detector.
    #[arg(long, value_enum, default_value = "nirf")]
    method: Method,
    /// Stages of NIRF to run: s1 (coarse), s2 (fine), or s1,s2.
    #[arg(long, default_value = "s1,s2")]
    stages: String,
    /// Optimiser steps when training first.
    #[arg(long, default_value_t = 2000)]
    iters: usize,
    /// Rays per step when training first.
    #[arg(long, default_value_t = 2048)]
    batch_rays: usize,
    /// Grid cells at most when training first, unless that leaves cells over 1.5 pixels
    /// wide on the screen (a TV seen from metres): then up to 1 000 000, one pixel a cell.
    #[arg(long, default_value_t = 250_000)]
    max_cells: usize,
    /// Compute device: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Print the result (`nirf-detections/1`) as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Write a PNG report: the screen with the grid, suspicious cells and cameras, the
    /// coarse stage's votes, and the field along a ray through each camera (NIRF only).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Also write everything the detector found on the way (screen, coarse reflections,
    /// suspicious cells, every ray's verdict) as JSON to this file.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// A TOML file whose `[detect]` section sets the detector's thresholds (its fields as
    /// `nirf_detect::DetectConfig` names them: `[detect.pattern] min_contrast = 1.3`);
    /// `NIRF__DETECT__...` variables override it, and `--stages` and the prompt flags
    /// override both.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Use the bundle's poses as given (a precise rig's, or `nirf simulate --exact-poses`)
    /// instead of smoothing them as a device's tracking and turning them onto the screen's
    /// outline, here and when training first.
    #[arg(long)]
    poses_as_given: bool,
    #[command(flatten)]
    prompt: PromptArgs,
}

/// The detector's settings: its defaults, then the `[detect]` section of `file`, then the
/// `NIRF__DETECT__` variables among `env`. An unknown key or a value of the wrong type is an
/// error naming the file key or variable, and so is an aim search the detector would
/// refuse ([`DetectConfig::check_aim`]), before any scan is read.
pub fn load_detect_config(
    file: Option<&Path>,
    env: impl IntoIterator<Item = (String, String)>,
) -> anyhow::Result<DetectConfig> {
    let config: DetectConfig = nirf_settings::Layers::new(&[("detect", "")])
        .load(file, env, &[])
        .context("loading the detector's settings")?;
    config
        .check_aim()
        .context("checking the detector's settings")?;
    config
        .baseline
        .check()
        .context("checking the detector's settings")?;
    Ok(config)
}

/// Reads every frame and pose of a bundle, its poses smoothed as tracking or as given
/// (`source`, as training takes them). A bundle without poses gets them from the
/// screen's plane and outline in each frame (`nirf_field::pose_init`), sought where the
/// operator's `prompt` points when there is one, as training does.
pub fn read_scan(
    bundle: &Bundle,
    prompt: Option<&ScreenPrompt>,
    source: PoseSource,
) -> anyhow::Result<(Vec<PhaseFrame>, Vec<Pose>)> {
    let (frames, poses, placed) = frames_and_poses(bundle, prompt, source)
        .with_context(|| format!("reading the frames of {}", bundle.location()))?;
    if let Some(report) = placed {
        tracing::info!(scan = %bundle.location(), placed = report.placed, borrowed = report.borrowed, "poses found from the screen");
    }
    Ok((frames, poses))
}

/// LAPD's combined filter on a scan, as `nirf-detections/1`, with the screen it was placed
/// on and the filter's own run (every anchor, reported or not).
pub fn baseline_detections(
    spec: &nirf_tof::SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    config: &DetectConfig,
) -> anyhow::Result<(Detections, Screen, BaselineRun)> {
    let screen = Screen::find(spec, frames, poses, &config.screen).context("finding the screen")?;
    let filter = &config.baseline;
    let baseline = combined_filter(frames, poses, spec, filter);
    let eye = poses
        .iter()
        .map(Pose::position)
        .sum::<nalgebra::Vector3<f64>>()
        / poses.len().max(1) as f64;
    // LAPD's valid region: the object the operator framed (the screen) and a margin.
    let margin = [
        filter.screen_margin_m / screen.width_m(),
        filter.screen_margin_m / screen.height_m(),
    ];
    let cameras = baseline
        .anchors
        .iter()
        .filter_map(|a| {
            // LAPD reports a point in the room; on the screen it is where the line from the
            // mean sensor position through the anchor meets the screen's plane.
            let local = screen.slab.to_local(&a.position_m.into());
            let eye_local = screen.slab.to_local(&eye);
            let along = local - eye_local;
            let on_plane = (along.z.abs() > 1e-9)
                .then(|| eye_local + along * (-eye_local.z / along.z))
                .filter(|p| {
                    let uv = screen.uv_of_local(p);
                    (0.0..=1.0).contains(&uv[0]) && (0.0..=1.0).contains(&uv[1])
                });
            let (position, uv) = match on_plane {
                Some(p) => {
                    let w = screen.slab.to_world(&p);
                    ([w.x, w.y, w.z], screen.uv_of_local(&p))
                }
                None => (a.position_m, screen.uv_of_local(&local)),
            };
            let in_region = (0..2).all(|i| (-margin[i]..=1.0 + margin[i]).contains(&uv[i]));
            in_region.then(|| DetectedCamera {
                position_m: position,
                screen_uv: Some(uv),
                cell: screen.grid.cell_of(uv).unwrap_or([0, 0]),
                // Half at the score cut, towards 1 as new positions keep seeing it.
                confidence: (a.score / (a.score + filter.min_score)).clamp(0.0, 1.0),
                votes: Votes {
                    time_slots: a.in_view as u32,
                    agreeing: a.sightings as u32,
                },
            })
        })
        .collect();
    let detections = screen.detections(cameras);
    Ok((detections, screen, baseline))
}

/// Draws the report of `run` into `path` (`nirf_detect::report::run_report`).
fn write_report(
    path: &std::path::Path,
    run: &nirf_detect::DetectionRun,
    spec: &nirf_tof::SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    trained: Option<&TrainedField<'_>>,
) -> anyhow::Result<()> {
    let image = run_report(run, spec, frames, poses, trained);
    std::fs::write(path, image.to_png()).with_context(|| format!("writing {}", path.display()))
}

/// Runs `nirf detect`.
pub fn run(args: DetectArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let bundle = Bundle::open(&args.bundle)
        .with_context(|| format!("opening bundle {}", args.bundle.display()))?;
    let spec = bundle.sensor().clone();
    let mut config = DetectConfig {
        stages: Stages::parse(&args.stages).context("--stages")?,
        ..load_detect_config(args.config.as_deref(), std::env::vars())?
    };
    if let Some(prompt) = args.prompt.prompt(bundle.len())? {
        config.screen.slab.prompt = Some(prompt);
    }
    // A bundle without poses is placed by its screen: the prompt says where that is.
    let source = PoseSource::as_given_if(args.poses_as_given);
    // Nor are poses as given turned onto the outline where the coarse stage runs without a
    // field.
    config.screen.slab = source.slab_config(config.screen.slab);
    let (frames, poses) = read_scan(&bundle, config.screen.slab.prompt.as_ref(), source)?;
    if args.report.is_some() && args.method != Method::Nirf {
        bail!("--report draws NIRF's stages: it needs --method nirf");
    }
    let (detections, trace) = match args.method {
        Method::CombinedFilter => {
            let (detections, screen, baseline) =
                baseline_detections(&spec, &frames, &poses, &config).with_context(|| {
                    format!("running the combined filter on {}", bundle.location())
                })?;
            let trace = serde_json::json!({ "screen": screen, "baseline": baseline });
            (detections, trace)
        }
        Method::Nirf => {
            let device = inference_device(&args.device)?;
            let fitted;
            let loaded;
            let (field, meta) = if !config.stages.s2 {
                (None, None)
            } else if let Some(dir) = &args.model {
                loaded = checkpoint::load(dir, &device)
                    .with_context(|| format!("loading the field {}", dir.display()))?;
                check_field_matches(&loaded.1, &spec, frames.len(), &scan_name(&bundle))
                    .with_context(|| format!("--model {}", dir.display()))?;
                (Some(&loaded.0), Some(&loaded.1))
            } else {
                let settings = FitSettings {
                    fit: nirf_field::fit::FitSettings {
                        device: args.device.clone(),
                        batch_rays: args.batch_rays,
                        max_cells: args.max_cells,
                        prompt: config.screen.slab.prompt.clone(),
                        pose_source: source,
                        ..nirf_field::fit::FitSettings::with_iters(args.iters)
                    },
                    progress: true,
                };
                fitted = fit(&bundle, &settings)?;
                (Some(&fitted.field), Some(&fitted.meta))
            };
            let trained = field
                .zip(meta)
                .map(|(field, meta)| TrainedField::new(field, meta, &device))
                .transpose()
                .with_context(|| format!("reading the field for {}", bundle.location()))?;
            let run = detect(&spec, &frames, &poses, trained.as_ref(), &config)
                .with_context(|| format!("detecting in {}", bundle.location()))?;
            if let Some(path) = &args.report {
                write_report(path, &run, &spec, &frames, &poses, trained.as_ref())?;
            }
            let trace = serde_json::to_value(&run)?;
            (run.detections, trace)
        }
    };
    if let Some(path) = &args.trace {
        std::fs::write(path, serde_json::to_string_pretty(&trace)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    tracing::info!(scan = %bundle.location(), cameras = detections.cameras.len(), seconds = start.elapsed().as_secs_f64(), "detected");
    if args.json {
        println!("{}", serde_json::to_string_pretty(&detections)?);
    } else {
        println!(
            "screen {} x {} cells; {} camera(s) found in {:.1} s",
            detections.screen.grid.rows,
            detections.screen.grid.cols,
            detections.cameras.len(),
            start.elapsed().as_secs_f64()
        );
        for c in &detections.cameras {
            let uv = c.screen_uv.unwrap_or_default();
            println!(
                "  cell {:?} at u {:.3} v {:.3}: confidence {:.2} ({} of {} slots)",
                c.cell, uv[0], uv[1], c.confidence, c.votes.agreeing, c.votes.time_slots
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::load_detect_config;

    #[test]
    fn an_aim_search_the_detector_would_refuse_is_refused_at_loading() {
        let env = |k: &str, v: &str| vec![(k.to_string(), v.to_string())];
        let ok = load_detect_config(None, env("NIRF__DETECT__AIM_SEARCH_M", "0.002"))
            .expect("a 2 mm search loads");
        assert!((ok.aim_search_m - 0.002).abs() < 1e-12);
        let err = load_detect_config(None, env("NIRF__DETECT__AIM_STEP_M", "0.00001"))
            .expect_err("a step giving 300 steps is refused");
        let text = format!("{err:#}");
        assert!(
            text.contains("aim_step_m") && text.contains("0.00001"),
            "{text}"
        );
    }
}
