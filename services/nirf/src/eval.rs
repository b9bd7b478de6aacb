//! `nirf eval`: the evaluation suite of `evaluation.md`. Every row's scans are simulated
//! from their seeds, detected by each method, and only then scored against their truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use nirf_detect::chart::group_chart;
use nirf_detect::evaluation::{
    Condition, FineCellRecord, Group, Method, ScanOutcome, conditions, summarise, table_markdown,
};
use nirf_detect::score::score_scan;
use nirf_detect::{DetectConfig, Stages, TrainedField, detect};
use nirf_field::device::inference_device;
use nirf_tof::truth::{Detections, Truth};
use nirf_tof::{Bundle, SimulationConfig, Simulator};
use serde::Serialize;

use crate::detect::{baseline_detections, read_scan};
use crate::train::{FitSettings, fit};

/// Which methods run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Methods {
    /// NIRF only.
    Nirf,
    /// The combined filter only.
    CombinedFilter,
    /// Both.
    Both,
}

/// Arguments of `nirf eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Where to write `table.md`, `summary.json`, a PNG bar chart per group
    /// (`chart_GROUP.png`) and one JSON per scan.
    #[arg(long)]
    out: PathBuf,
    /// Quick mode: 2 scans per row, 60 frames, small fields (for tests and smoke runs).
    #[arg(long)]
    quick: bool,
    /// Only this group (repeatable): panels, ablation, walls, ambient, protectors, content,
    /// no-camera, field-study.
    #[arg(long = "group")]
    groups: Vec<String>,
    /// Which methods.
    #[arg(long, value_enum, default_value = "both")]
    method: Methods,
    /// Scans per row (default 20, quick 2).
    #[arg(long)]
    scans: Option<usize>,
    /// Frames per scan (default 120, quick 60).
    #[arg(long)]
    frames: Option<usize>,
    /// Training steps per field (default 1500, quick 150).
    #[arg(long)]
    iters: Option<usize>,
    /// Seed of the first scan of every row; scan k uses seed + k.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// NIRF's stages on every row but the ablation's (which sets its own): s1, s2 or s1,s2.
    #[arg(long, default_value = "s1,s2")]
    stages: String,
    /// Give the detector the exact sensor poses instead of tracked ones (an upper bound for
    /// what pose refinement can bring).
    #[arg(long)]
    exact_poses: bool,
    /// Compute device for the fields: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
}

/// One scan's record, written as `scans/<row>-<seed>-<method>.json`.
#[derive(Debug, Serialize)]
struct ScanRecord<'a> {
    outcome: &'a ScanOutcome,
    detections: &'a Detections,
    /// The fine stage's verdict on each suspicious cell, labelled with its distance to the
    /// nearest true camera (empty without the fine stage).
    fine: &'a [FineCellRecord],
}

fn slug(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect()
}

/// Detects with `method` on the bundle at `dir`, with the fine stage's verdicts (unlabelled);
/// the truth is not read here.
fn run_method(
    method: Method,
    condition: &Condition,
    bundle: &Bundle,
    settings: &FitSettings,
    device_name: &str,
) -> anyhow::Result<(Detections, Vec<FineCellRecord>)> {
    let spec = bundle.sensor().clone();
    let (frames, poses) = read_scan(bundle)?;
    let config = DetectConfig {
        stages: condition.stages,
        ..DetectConfig::default()
    };
    match method {
        Method::CombinedFilter => Ok((
            baseline_detections(&spec, &frames, &poses, &config)?.0,
            Vec::new(),
        )),
        Method::Nirf => {
            let device = inference_device(device_name)?;
            let fitted = if condition.stages.s2 {
                Some(fit(bundle, settings)?)
            } else {
                None
            };
            let trained = fitted.as_ref().map(|f| TrainedField {
                field: &f.field,
                meta: &f.meta,
                device: &device,
            });
            let run = detect(&spec, &frames, &poses, trained.as_ref(), &config)?;
            let fine = run.verdicts.iter().map(FineCellRecord::new).collect();
            Ok((run.detections, fine))
        }
    }
}

/// Runs `nirf eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let groups: Vec<Group> = if args.groups.is_empty() {
        Group::ALL.to_vec()
    } else {
        args.groups
            .iter()
            .map(|g| Group::from_name(g).with_context(|| format!("--group {g}")))
            .collect::<anyhow::Result<_>>()?
    };
    let methods: Vec<Method> = match args.method {
        Methods::Nirf => vec![Method::Nirf],
        Methods::CombinedFilter => vec![Method::CombinedFilter],
        Methods::Both => vec![Method::Nirf, Method::CombinedFilter],
    };
    let scans = args.scans.unwrap_or(if args.quick { 2 } else { 20 });
    let frames = args.frames.unwrap_or(if args.quick { 60 } else { 120 });
    let iters = args.iters.unwrap_or(if args.quick { 150 } else { 1500 });
    if scans == 0 || frames < 12 {
        bail!("--scans must be at least 1 and --frames at least 12 (got {scans} and {frames})");
    }
    let settings = FitSettings {
        fit: nirf_field::fit::FitSettings {
            device: args.device.clone(),
            batch_rays: if args.quick { 1024 } else { 2048 },
            max_cells: if args.quick { 60_000 } else { 250_000 },
            ..nirf_field::fit::FitSettings::with_iters(iters)
        },
        progress: false,
    };
    let stages = Stages::parse(&args.stages).context("--stages")?;
    let rows: Vec<Condition> = groups
        .iter()
        .flat_map(|g| conditions(*g))
        .map(|mut c| {
            if c.group != Group::Ablation {
                c.stages = stages;
            }
            c
        })
        .collect();
    let scans_dir = args.out.join("scans");
    std::fs::create_dir_all(&scans_dir)
        .with_context(|| format!("creating {}", scans_dir.display()))?;
    let work = tempfile::tempdir().context("creating a scratch directory")?;
    let total = (rows.len() * scans * methods.len()) as u64;
    let bar = crate::progress::bar(total, "eval", "scans");
    let mut outcomes = Vec::new();
    for row in &rows {
        for k in 0..scans {
            let seed = args.seed + k as u64;
            let name = format!("{}-{}-{seed}", row.group.name(), slug(&row.name));
            bar.set_message(name.clone());
            let bundle_dir = work.path().join(&name);
            let truth_path = work.path().join(format!("{name}.truth.json"));
            let sim = Simulator::new(SimulationConfig {
                scene: row.scene.clone(),
                seed,
                frames,
                write_noise_free: false,
                scan_id: Some(name.clone()),
                tracking: if args.exact_poses {
                    crate::simulate::exact_tracking()
                } else {
                    nirf_tof::trajectory::TrackingNoise::default()
                },
                ..SimulationConfig::default()
            });
            sim.write(&bundle_dir, Some(&truth_path), &|| {})
                .with_context(|| format!("simulating {name}"))?;
            let bundle = Bundle::open(&bundle_dir)
                .with_context(|| format!("opening {}", bundle_dir.display()))?;
            for &method in &methods {
                let t0 = Instant::now();
                // A scan the detector cannot handle (no screen found, say) raises nothing; the
                // suite records why and goes on.
                let (detections, mut fine, error) = match run_method(
                    method,
                    row,
                    &bundle,
                    &settings,
                    &args.device,
                ) {
                    Ok((d, fine)) => (d, fine, None),
                    Err(e) => {
                        tracing::warn!(scan = %name, method = method.name(), error = format!("{e:#}"), "detection failed");
                        (no_detections(), Vec::new(), Some(format!("{e:#}")))
                    }
                };
                let seconds = t0.elapsed().as_secs_f64();
                // Scoring reads the truth only now, after detection has finished.
                let truth = Truth::read(&truth_path)
                    .with_context(|| format!("reading {}", truth_path.display()))?;
                for cell in &mut fine {
                    cell.label(&truth);
                }
                let outcome = ScanOutcome {
                    group: row.group,
                    condition: row.name.clone(),
                    seed,
                    method,
                    score: score_scan(&detections, &truth),
                    seconds,
                    error,
                };
                tracing::info!(scan = %name, method = method.name(), matched = outcome.score.matched, cameras = outcome.score.cameras, false_positives = outcome.score.false_positives, seconds, "scored");
                write_json(
                    &scans_dir.join(format!("{name}-{}.json", method.name())),
                    &ScanRecord {
                        outcome: &outcome,
                        detections: &detections,
                        fine: &fine,
                    },
                )?;
                outcomes.push(outcome);
                bar.inc(1);
            }
            std::fs::remove_dir_all(&bundle_dir).ok();
        }
    }
    bar.finish_and_clear();
    let summary = summarise(&outcomes);
    let table = table_markdown(&summary);
    let table_path = args.out.join("table.md");
    std::fs::write(
        &table_path,
        format!(
            "# nirf eval{}\n\n{scans} scans per row, {frames} frames, {iters} training steps, NIRF stages {}, {} poses, seeds from {}; {:.0} s.\n\n{table}",
            if args.quick { " --quick" } else { "" },
            args.stages,
            if args.exact_poses { "exact" } else { "tracked" },
            args.seed,
            start.elapsed().as_secs_f64()
        ),
    )
    .with_context(|| format!("writing {}", table_path.display()))?;
    write_json(&args.out.join("summary.json"), &summary)?;
    let mut charts = Vec::new();
    for group in Group::ALL {
        if let Some(image) = group_chart(group, &summary) {
            let path = args.out.join(format!("chart_{}.png", group.name()));
            std::fs::write(&path, image.to_png())
                .with_context(|| format!("writing {}", path.display()))?;
            charts.push(path.display().to_string());
        }
    }
    println!("{table}");
    println!("charts: {}", charts.join(", "));
    println!(
        "{} scans in {:.0} s; table in {}",
        outcomes.len(),
        start.elapsed().as_secs_f64(),
        table_path.display()
    );
    Ok(())
}

fn no_detections() -> Detections {
    Detections {
        format: nirf_tof::truth::DETECTIONS_FORMAT.into(),
        screen: nirf_tof::truth::DetectedScreen {
            corners_m: [[0.0; 3]; 4],
            grid: nirf_tof::truth::GridSize { rows: 0, cols: 0 },
        },
        cameras: Vec::new(),
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))
}
