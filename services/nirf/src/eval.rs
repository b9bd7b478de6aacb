//! `nirf eval`: the evaluation suite of `evaluation.md`. Every row's scans are simulated
//! from their seeds, detected by each method, and only then scored against their truth.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use nirf_detect::baseline::{BaselineConfig, BaselineRun, PointTrace, trace_point};
use nirf_detect::chart::group_chart;
use nirf_detect::evaluation::{
    Condition, FIELD_STUDY_SEED_STRIDE, FineCellRecord, Group, Method, ScanOutcome,
    baseline_losses, conditions, contrast_margins, losses_markdown, margins_markdown, summarise,
    table_markdown,
};
use nirf_detect::score::score_scan;
use nirf_detect::{DetectConfig, Stages, TrainedField, detect};
use nirf_field::NirfField;
use nirf_field::checkpoint::CheckpointMeta;
use nirf_field::device::inference_device;
use nirf_field::fit::PoseSource;
use nirf_tof::truth::{Detections, Truth};
use nirf_tof::{Bundle, PhaseFrame, Pose, SensorSpec, SimulationConfig, Simulator};
use serde::{Deserialize, Serialize};

use crate::detect::{baseline_detections, load_detect_config, read_scan};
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
    /// Only the row with this name within those groups (repeatable), as `table.md` names it:
    /// `fold4`, `wall cement`, `550 lux`, `without S1`, ...
    #[arg(long = "row")]
    rows: Vec<String>,
    /// A TOML file whose `[detect]` section sets the detector's thresholds, as for
    /// `nirf detect --config` (with the `NIRF__DETECT__...` variables over it). Records keep
    /// a digest of the settings when they are not the defaults; fields are trained without
    /// them, so a run with other thresholds on the same `--out` re-uses its fields (use
    /// another `--out` for the records, and copy `fields/` there).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Which methods.
    #[arg(long, value_enum, default_value = "both")]
    method: Methods,
    /// Scans per row (default 20, quick 2).
    #[arg(long)]
    scans: Option<usize>,
    /// Frames per scan (default 120, quick 60).
    #[arg(long)]
    frames: Option<usize>,
    /// Training steps per field (default 500, quick 150). On the AXON30 row 500-step fields
    /// detect as 1500-step ones do (19 of 20 cameras, the same one missed, no false
    /// positive) in a third of the steps, with less room under the fine stage's
    /// threshold for cells off a camera (their highest contrast 1.18 against 1.08).
    #[arg(long)]
    iters: Option<usize>,
    /// Seed of the first scan of every row; scan k uses seed + k (field-study camera `id`:
    /// seed + id x 1,000,000 + k, since some of its cameras are alike).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// NIRF's stages on every row but the ablation's (which sets its own): s1, s2 or s1,s2.
    #[arg(long, default_value = "s1,s2")]
    stages: String,
    /// Give the detector the exact sensor poses instead of tracked ones, used as given
    /// (`nirf train --poses-as-given`): an upper bound for what pose refinement can bring.
    #[arg(long)]
    exact_poses: bool,
    /// Level the tracked poses to the wall behind the screen before training
    /// (`nirf train --level-to-wall`).
    #[arg(long, conflicts_with = "exact_poses")]
    level_to_wall: bool,
    /// Compute device for the fields: flex (CPU), cuda, wgpu.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Run only share K of N of the scans (`K/N`, K from 0): the plan's distinct scans
    /// (rows in order, then seeds; rows that simulate one scan, such as the ablation's and
    /// AXON40's, share it and its field) are numbered in order of first appearance, and scan
    /// j is this run's when j mod N = K. Shards writing into one `--out` (a shared volume,
    /// one Kubernetes Indexed Job pod each) fill in one table, each field trained once.
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Skip the scans whose records are already under `--out` (from an interrupted run or
    /// another shard) and run only the missing ones.
    #[arg(long)]
    resume: bool,
    /// Run nothing: build the table from the records under `--out` (shards' `scans/`
    /// directories copied together).
    #[arg(long, conflicts_with_all = ["shard", "resume"])]
    merge: bool,
    /// Run nothing: print what this run (with `--shard` and `--resume` as given) would do,
    /// row by row: the scans, the records already under `--out`, the records to run, and
    /// the fields to train (rows that simulate one scan share its field; fields already
    /// under `--out/fields/` are read back).
    #[arg(long, conflicts_with = "merge")]
    plan: bool,
}

/// What a scan's record was produced with: records are merged into one table only when
/// this is the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunSettings {
    /// The `nirf` version that ran it.
    version: String,
    quick: bool,
    frames: usize,
    iters: usize,
    /// NIRF's stages on rows other than the ablation's.
    stages: String,
    exact_poses: bool,
    /// Whether tracked poses were levelled to the wall (a record written before the
    /// setting existed was not).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    level_to_wall: bool,
    /// A digest of the detector's settings when they are not its defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    detect: Option<String>,
}

impl RunSettings {
    /// The first setting in which `self` and `other` differ, as `name: a, b`.
    fn difference(&self, other: &RunSettings) -> Option<String> {
        let pairs = [
            ("version", self.version.clone(), other.version.clone()),
            ("quick", self.quick.to_string(), other.quick.to_string()),
            ("frames", self.frames.to_string(), other.frames.to_string()),
            ("iters", self.iters.to_string(), other.iters.to_string()),
            ("stages", self.stages.clone(), other.stages.clone()),
            (
                "exact poses",
                self.exact_poses.to_string(),
                other.exact_poses.to_string(),
            ),
            (
                "levelling to the wall",
                self.level_to_wall.to_string(),
                other.level_to_wall.to_string(),
            ),
            (
                "detector settings",
                self.detect.clone().unwrap_or_else(|| "defaults".into()),
                other.detect.clone().unwrap_or_else(|| "defaults".into()),
            ),
        ];
        pairs
            .into_iter()
            .find(|(_, a, b)| a != b)
            .map(|(name, a, b)| format!("{name} {a}, this run's {b}"))
    }
}

/// The rows of `rows` named in `names` (compared without regard to case), in the suite's
/// order; all of them when `names` is empty. A name that matches no row is an error that
/// lists the rows there are.
fn select_rows(rows: Vec<Condition>, names: &[String]) -> anyhow::Result<Vec<Condition>> {
    if names.is_empty() {
        return Ok(rows);
    }
    let matches = |row: &Condition, name: &str| row.name.eq_ignore_ascii_case(name.trim());
    if let Some(unknown) = names.iter().find(|n| !rows.iter().any(|r| matches(r, n))) {
        let known: Vec<String> = rows
            .iter()
            .map(|r| format!("{} ({})", r.name, r.group.name()))
            .collect();
        bail!(
            "--row {unknown:?}: no such row in the chosen groups; the rows are: {}",
            known.join(", ")
        );
    }
    Ok(rows
        .into_iter()
        .filter(|r| names.iter().any(|n| matches(r, n)))
        .collect())
}

/// Share `index` of `count` of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    /// Parses `K/N` with `K < N`.
    fn parse(text: &str) -> anyhow::Result<Shard> {
        let bad = || anyhow::anyhow!("--shard {text:?}: expected K/N with 0 <= K < N, such as 0/4");
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether the plan's distinct scan `i` ([`PlannedScan::scan`]) is this shard's.
    fn owns(self, i: usize) -> bool {
        i % self.count == self.index
    }
}

/// A stored record, as read back for resuming and merging.
#[derive(Debug, Deserialize)]
struct StoredRecord {
    outcome: ScanOutcome,
    run: RunSettings,
    /// The fine stage's labelled cells (records from before they were kept have none).
    #[serde(default)]
    fine: Vec<FineCellRecord>,
    /// The combined filter's trace of each true camera (records from before they were
    /// kept, and NIRF's, have none).
    #[serde(default)]
    baseline_trace: Vec<PointTrace>,
}

/// A scan's outcome with its fine stage's labelled cells and the combined filter's trace of
/// each true camera, as the table is made from them.
type Scored = (ScanOutcome, Vec<FineCellRecord>, Vec<PointTrace>);

/// Reads the record at `path` if there is one, refusing one from a run with other settings.
fn stored_record(path: &Path, run: &RunSettings) -> anyhow::Result<Option<Scored>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let record: StoredRecord = serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a scan record of nirf eval", path.display()))?;
    if let Some(diff) = record.run.difference(run) {
        bail!(
            "{} was written with other settings ({diff}): use another --out, or the same settings",
            path.display()
        );
    }
    Ok(Some((record.outcome, record.fine, record.baseline_trace)))
}

/// One scan's record, written as `scans/<row>-<seed>-<method>.json`.
#[derive(Debug, Serialize)]
struct ScanRecord<'a> {
    outcome: &'a ScanOutcome,
    run: &'a RunSettings,
    detections: &'a Detections,
    /// The fine stage's verdict on each suspicious cell, labelled with its distance to the
    /// nearest true camera (empty without the fine stage).
    fine: &'a [FineCellRecord],
    /// Where the combined filter lost each true camera, in the truth's order (empty for
    /// NIRF).
    #[serde(skip_serializing_if = "<[PointTrace]>::is_empty")]
    baseline_trace: &'a [PointTrace],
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

/// A trained field and its checkpoint's description.
type CachedField = (NirfField, CheckpointMeta);

/// Trained fields kept under `--out/fields/<key>/`, so that rows scoring one scan (the
/// ablation's full and "without S1" rows), an interrupted run and other shards train it once.
/// The key covers everything a field depends on: the simulated scan's settings (scene, seed,
/// frames, tracking), the fit's settings and the `nirf` version.
struct FieldCache {
    dir: PathBuf,
    /// Fields this process trained.
    trained: usize,
    /// Fields this process read back instead of training.
    reused: usize,
}

impl FieldCache {
    /// The field stored under `key`, read onto `device`; `None` when there is none. A stored
    /// field that cannot be read is an error naming it (not a scan's failure: the run stops).
    fn cached(
        &mut self,
        key: &str,
        device: &burn::prelude::Device,
    ) -> anyhow::Result<Option<CachedField>> {
        let dir = self.dir.join(key);
        if !dir.is_dir() {
            return Ok(None);
        }
        let loaded = nirf_field::checkpoint::load(&dir, device).with_context(|| {
            format!(
                "reading the cached field {} (delete it to train it again)",
                dir.display()
            )
        })?;
        self.reused += 1;
        Ok(Some(loaded))
    }

    /// Trains the field for `bundle` and stores it under `key` (written beside its place and
    /// renamed, so that a reader never sees half of one).
    fn train(
        &mut self,
        key: &str,
        bundle: &Bundle,
        settings: &FitSettings,
    ) -> anyhow::Result<CachedField> {
        let fitted = fit(bundle, settings)?;
        let staging = self
            .dir
            .join(format!(".{key}.{}.partial", std::process::id()));
        nirf_field::checkpoint::save(&staging, &fitted.field, &fitted.meta)
            .with_context(|| format!("caching the field in {}", staging.display()))?;
        if std::fs::rename(&staging, self.dir.join(key)).is_err() {
            // Another shard stored the same field first: theirs is kept.
            std::fs::remove_dir_all(&staging).ok();
        }
        self.trained += 1;
        Ok((fitted.field, fitted.meta))
    }
}

/// Where [`run_method`] takes its field from (NIRF with the fine stage).
enum FieldSource<'a> {
    /// Read back from the cache.
    Cached(Box<CachedField>),
    /// Trained, and stored in the cache under `key`.
    Train {
        cache: &'a mut FieldCache,
        key: &'a str,
    },
}

/// A short hex key over `parts`.
fn cache_key(parts: &[&str]) -> String {
    let joined = parts.join("\n");
    nirf_tof::checksum::payload_checksum(joined.as_bytes())[..16].to_string()
}

/// What the combined filter ran on and found, kept to trace the true cameras through it once
/// the truth may be read.
struct BaselineEvidence {
    frames: Vec<PhaseFrame>,
    poses: Vec<Pose>,
    spec: SensorSpec,
    run: BaselineRun,
}

impl BaselineEvidence {
    /// The filter's trace (with the settings it ran with) of each camera of `truth`.
    fn trace(&self, truth: &Truth, config: &BaselineConfig) -> Vec<PointTrace> {
        truth
            .cameras
            .iter()
            .map(|c| {
                trace_point(
                    c.position_m,
                    &self.frames,
                    &self.poses,
                    &self.spec,
                    config,
                    &self.run,
                )
            })
            .collect()
    }
}

/// What one method made of a scan: its detections, the fine stage's verdicts (unlabelled;
/// NIRF's) and what the combined filter ran on (its own).
type MethodRun = (Detections, Vec<FineCellRecord>, Option<BaselineEvidence>);

/// Detects with `method` on the bundle at `dir`, with the fine stage's verdicts (unlabelled);
/// the truth is not read here.
fn run_method(
    method: Method,
    base: &DetectConfig,
    condition: &Condition,
    bundle: &Bundle,
    settings: &FitSettings,
    device: &burn::prelude::Device,
    field: Option<FieldSource<'_>>,
) -> anyhow::Result<MethodRun> {
    let spec = bundle.sensor().clone();
    let (frames, poses) = read_scan(
        bundle,
        settings.fit.prompt.as_ref(),
        settings.fit.pose_source,
    )?;
    let config = DetectConfig {
        stages: condition.stages,
        ..base.clone()
    };
    match method {
        Method::CombinedFilter => {
            let (detections, _, run) = baseline_detections(&spec, &frames, &poses, &config)?;
            let evidence = BaselineEvidence {
                frames,
                poses,
                spec,
                run,
            };
            Ok((detections, Vec::new(), Some(evidence)))
        }
        Method::Nirf => {
            // The fine stage (S2) is the one that needs a field.
            let fitted = match field.filter(|_| condition.stages.s2) {
                None => None,
                Some(FieldSource::Cached(f)) => Some(*f),
                Some(FieldSource::Train { cache, key }) => {
                    Some(cache.train(key, bundle, settings)?)
                }
            };
            let trained = fitted
                .as_ref()
                .map(|(field, meta)| TrainedField::new(field, meta, device))
                .transpose()?;
            let run = detect(&spec, &frames, &poses, trained.as_ref(), &config)?;
            let fine = run.verdicts.iter().map(FineCellRecord::new).collect();
            Ok((run.detections, fine, None))
        }
    }
}

/// One scan of the plan: a row's scene at one seed.
struct PlannedScan<'a> {
    /// Its row.
    row: &'a Condition,
    /// Its seed.
    seed: u64,
    /// Its records' and bundle's name, `<group>-<row>-<seed>`.
    name: String,
    /// The scan it simulates (with a scan id from its settings).
    sim: SimulationConfig,
    /// The key of its field in the cache.
    field_key: String,
    /// Which of the plan's distinct scans it is, counted in order of first appearance:
    /// rows that simulate the same scene (the default one is AXON40's panel row, the
    /// ablation's three rows, the paper wall, 150 lux and content off) share it, and with
    /// it one field.
    scan: usize,
}

/// The plan of `nirf eval`: every row's `scans` scans in order, seeds from `seed`.
fn plan_scans<'a>(
    rows: &'a [Condition],
    scans: usize,
    seed: u64,
    frames: usize,
    exact_poses: bool,
    settings: &FitSettings,
) -> anyhow::Result<Vec<PlannedScan<'a>>> {
    let mut distinct: HashMap<String, usize> = HashMap::new();
    let mut plan = Vec::with_capacity(rows.len() * scans);
    for row in rows {
        for k in 0..scans {
            let seed = seed + row.seed_offset + k as u64;
            let mut sim = SimulationConfig {
                scene: row.scene.clone(),
                seed,
                frames,
                write_noise_free: false,
                scan_id: None,
                tracking: if exact_poses {
                    crate::simulate::exact_tracking()
                } else {
                    nirf_tof::trajectory::TrackingNoise::default()
                },
                ..SimulationConfig::default()
            };
            // Rows that simulate the same scan get the same scan id, so that a field trained
            // for one passes the detector's check that it was trained on this scan.
            let scan_key =
                cache_key(
                    &[&serde_json::to_string(&sim).context("describing the simulated scan")?],
                );
            sim.scan_id = Some(format!("eval-{scan_key}"));
            let field_key = cache_key(&[
                &scan_key,
                &format!("{:?}", settings.fit),
                env!("CARGO_PKG_VERSION"),
            ]);
            let next = distinct.len();
            let scan = *distinct.entry(scan_key).or_insert(next);
            plan.push(PlannedScan {
                row,
                seed,
                name: format!("{}-{}-{seed}", row.group.name(), slug(&row.name)),
                sim,
                field_key,
                scan,
            });
        }
    }
    Ok(plan)
}

/// One row's line of [`plan_markdown`].
struct RowPlan<'a> {
    row: &'a Condition,
    scans: usize,
    /// Records already under `--out`.
    there: usize,
    /// Records this run would write.
    to_run: usize,
    /// Fields first needed in this row.
    fields: usize,
    /// Of those, the ones not stored yet.
    to_train: usize,
}

/// What a run would do, as Markdown: a line per row (its scans, the records already there,
/// the records to run, and the fields first needed in it, with how many of those are to be
/// trained), then the totals. `to_run` holds (plan entry, method) pairs; `needs_field` says
/// which of them detect with a field, and `cached` whether the field of a key is stored.
fn plan_markdown(
    plan: &[PlannedScan<'_>],
    methods: &[Method],
    found: &[Vec<Option<Scored>>],
    to_run: &[(usize, Method)],
    needs_field: &dyn Fn(&(usize, Method)) -> bool,
    cached: &dyn Fn(&str) -> bool,
) -> String {
    // The fields this run needs, each counted in the row where it is first needed.
    let mut seen: HashSet<&str> = HashSet::new();
    let mut rows: Vec<RowPlan<'_>> = Vec::new();
    for (i, entry) in plan.iter().enumerate() {
        let runs: Vec<&(usize, Method)> = to_run.iter().filter(|(k, _)| *k == i).collect();
        let new_field = runs.iter().any(|r| needs_field(r)) && seen.insert(&entry.field_key);
        let line = RowPlan {
            row: entry.row,
            scans: 1,
            there: found[i].iter().filter(|r| r.is_some()).count(),
            to_run: runs.len(),
            fields: usize::from(new_field),
            to_train: usize::from(new_field && !cached(&entry.field_key)),
        };
        match rows.last_mut() {
            Some(last) if std::ptr::eq(last.row, entry.row) => {
                last.scans += line.scans;
                last.there += line.there;
                last.to_run += line.to_run;
                last.fields += line.fields;
                last.to_train += line.to_train;
            }
            _ => rows.push(line),
        }
    }
    let mut text = String::from(
        "| group | row | scans | records there | records to run | fields first needed | to train |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in &rows {
        text.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.row.group.name(),
            r.row.name,
            r.scans,
            r.there,
            r.to_run,
            r.fields,
            r.to_train
        ));
    }
    let fields: usize = rows.iter().map(|r| r.fields).sum();
    let to_train: usize = rows.iter().map(|r| r.to_train).sum();
    text.push_str(&format!(
        "\n{} rows, {} scans ({} distinct), {} methods: {} records, {} already there, {} to run; fields: {fields} needed, {} read back, {to_train} to train\n",
        rows.len(),
        plan.len(),
        plan.iter().map(|p| p.scan + 1).max().unwrap_or(0),
        methods.len(),
        plan.len() * methods.len(),
        rows.iter().map(|r| r.there).sum::<usize>(),
        to_run.len(),
        fields - to_train,
    ));
    text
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
    let iters = args.iters.unwrap_or(if args.quick { 150 } else { 500 });
    if scans == 0 || frames < 12 {
        bail!("--scans must be at least 1 and --frames at least 12 (got {scans} and {frames})");
    }
    let settings = FitSettings {
        fit: nirf_field::fit::FitSettings {
            device: args.device.clone(),
            batch_rays: if args.quick { 1024 } else { 2048 },
            max_cells: if args.quick { 60_000 } else { 250_000 },
            // Exact poses are used as they are: smoothing and the outline's turn, made for
            // tracking noise, would put errors into them.
            pose_source: PoseSource::as_given_if(args.exact_poses),
            level_to_wall: args.level_to_wall,
            ..nirf_field::fit::FitSettings::with_iters(iters)
        },
        progress: false,
    };
    let stages = Stages::parse(&args.stages).context("--stages")?;
    let mut detect_config = load_detect_config(args.config.as_deref(), std::env::vars())?;
    let detect_digest = (detect_config != DetectConfig::default())
        .then(|| serde_json::to_string(&detect_config).map(|j| cache_key(&[&j])))
        .transpose()
        .context("describing the detector's settings")?;
    // Exact poses are not turned onto the outline either, where the coarse stage runs
    // without a field (the records say the poses were exact).
    detect_config.screen.slab = settings
        .fit
        .pose_source
        .slab_config(detect_config.screen.slab);
    let rows: Vec<Condition> = select_rows(
        groups.iter().flat_map(|g| conditions(*g)).collect(),
        &args.rows,
    )?
    .into_iter()
    .map(|mut c| {
        if c.group != Group::Ablation {
            c.stages = stages;
        }
        c
    })
    .collect();
    let shard = match &args.shard {
        Some(text) => Shard::parse(text)?,
        None => Shard { index: 0, count: 1 },
    };
    let run_settings = RunSettings {
        version: env!("CARGO_PKG_VERSION").into(),
        quick: args.quick,
        frames,
        iters,
        stages: args.stages.clone(),
        exact_poses: args.exact_poses,
        level_to_wall: args.level_to_wall,
        detect: detect_digest,
    };
    let scans_dir = args.out.join("scans");
    // The plan: every row's scans in order, each with its methods' record paths. Records
    // already there are read first, so that one from other settings stops the run before
    // anything is computed.
    let plan = plan_scans(&rows, scans, args.seed, frames, args.exact_poses, &settings)?;
    let record_path =
        |name: &str, method: Method| scans_dir.join(format!("{name}-{}.json", method.name()));
    let mut found: Vec<Vec<Option<Scored>>> = Vec::with_capacity(plan.len());
    for PlannedScan { name, .. } in &plan {
        found.push(
            methods
                .iter()
                .map(|&m| stored_record(&record_path(name, m), &run_settings))
                .collect::<anyhow::Result<_>>()?,
        );
    }
    let to_run: Vec<(usize, Method)> = if args.merge {
        Vec::new()
    } else {
        plan.iter()
            .enumerate()
            .filter(|(_, p)| shard.owns(p.scan))
            .flat_map(|(i, _)| methods.iter().enumerate().map(move |(j, &m)| (i, j, m)))
            .filter(|&(i, j, _)| !(args.resume && found[i][j].is_some()))
            .map(|(i, _, m)| (i, m))
            .collect()
    };
    let fields_dir = args.out.join("fields");
    if args.plan {
        let needs_field = |&(i, m): &(usize, Method)| m == Method::Nirf && plan[i].row.stages.s2;
        print!(
            "{}",
            plan_markdown(&plan, &methods, &found, &to_run, &needs_field, &|key| {
                fields_dir.join(key).is_dir()
            })
        );
        return Ok(());
    }
    std::fs::create_dir_all(&scans_dir)
        .with_context(|| format!("creating {}", scans_dir.display()))?;
    let work = tempfile::tempdir().context("creating a scratch directory")?;
    let mut fields = FieldCache {
        dir: fields_dir,
        trained: 0,
        reused: 0,
    };
    std::fs::create_dir_all(&fields.dir)
        .with_context(|| format!("creating {}", fields.dir.display()))?;
    let device = inference_device(&args.device)?;
    let bar = crate::progress::bar(to_run.len() as u64, "eval", "scans");
    let mut ran = 0usize;
    for (i, planned) in plan.iter().enumerate() {
        let mine: Vec<Method> = to_run
            .iter()
            .filter(|(k, _)| *k == i)
            .map(|(_, m)| *m)
            .collect();
        if mine.is_empty() {
            continue;
        }
        let PlannedScan {
            row,
            seed,
            name,
            field_key,
            ..
        } = planned;
        let seed = *seed;
        bar.set_message(name.clone());
        let bundle_dir = work.path().join(name);
        let truth_path = work.path().join(format!("{name}.truth.json"));
        let sim = Simulator::new(planned.sim.clone());
        sim.write(&bundle_dir, Some(&truth_path), &|| {})
            .with_context(|| format!("simulating {name}"))?;
        let bundle = Bundle::open(&bundle_dir)
            .with_context(|| format!("opening {}", bundle_dir.display()))?;
        for method in mine {
            let t0 = Instant::now();
            // Read back here, outside the scan's own failures: a damaged cache stops the run.
            let field = if method == Method::Nirf && row.stages.s2 {
                Some(match fields.cached(field_key, &device)? {
                    Some(f) => FieldSource::Cached(Box::new(f)),
                    None => FieldSource::Train {
                        cache: &mut fields,
                        key: field_key,
                    },
                })
            } else {
                None
            };
            // A scan the detector cannot handle (no screen found, say) raises nothing; the
            // suite records why and goes on.
            let (detections, mut fine, evidence, error) = match run_method(
                method,
                &detect_config,
                row,
                &bundle,
                &settings,
                &device,
                field,
            ) {
                Ok((d, fine, evidence)) => (d, fine, evidence, None),
                Err(e) => {
                    tracing::warn!(scan = %name, method = method.name(), error = format!("{e:#}"), "detection failed");
                    (no_detections(), Vec::new(), None, Some(format!("{e:#}")))
                }
            };
            let seconds = t0.elapsed().as_secs_f64();
            // Scoring reads the truth only now, after detection has finished.
            let truth = Truth::read(&truth_path)
                .with_context(|| format!("reading {}", truth_path.display()))?;
            for cell in &mut fine {
                cell.label(&truth);
            }
            let baseline_trace = evidence
                .map(|e| e.trace(&truth, &detect_config.baseline))
                .unwrap_or_default();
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
                &record_path(name, method),
                &ScanRecord {
                    outcome: &outcome,
                    run: &run_settings,
                    detections: &detections,
                    fine: &fine,
                    baseline_trace: &baseline_trace,
                },
            )?;
            let j = methods.iter().position(|&m| m == method).unwrap_or(0);
            found[i][j] = Some((outcome, fine, baseline_trace));
            ran += 1;
            bar.inc(1);
        }
        std::fs::remove_dir_all(&bundle_dir).ok();
    }
    // The table holds every record of the plan there is: this run's, an earlier run's and
    // other shards' (records written by a shard since this run began are read now).
    for (i, PlannedScan { name, .. }) in plan.iter().enumerate() {
        for (j, &m) in methods.iter().enumerate() {
            if found[i][j].is_none() {
                found[i][j] = stored_record(&record_path(name, m), &run_settings)?;
            }
        }
    }
    let planned = plan.len() * methods.len();
    let scored: Vec<Scored> = found.into_iter().flatten().flatten().collect();
    let outcomes: Vec<ScanOutcome> = scored.iter().map(|(o, _, _)| o.clone()).collect();
    let missing = planned - outcomes.len();
    bar.finish_and_clear();
    let summary = summarise(&outcomes);
    let mut table = table_markdown(&summary);
    // How much room the fine stage's threshold had, from every NIRF record in the table.
    let (nirf, filter): (Vec<_>, Vec<_>) = scored
        .into_iter()
        .partition(|(o, _, _)| o.method == Method::Nirf);
    let fine_cells: Vec<_> = nirf
        .into_iter()
        .map(|(o, fine, _)| (o.group, o.condition, fine))
        .collect();
    if fine_cells.iter().any(|(_, _, cells)| !cells.is_empty()) {
        table.push('\n');
        table.push_str(&margins_markdown(
            &contrast_margins(&fine_cells),
            detect_config.pattern.min_contrast,
        ));
    }
    // Where the combined filter lost the cameras, from every trace in its records.
    let traces: Vec<_> = filter
        .into_iter()
        .map(|(o, _, traces)| (o.group, o.condition, traces))
        .collect();
    if traces.iter().any(|(_, _, t)| !t.is_empty()) {
        table.push('\n');
        table.push_str(&losses_markdown(&baseline_losses(&traces)));
    }
    let table_path = args.out.join("table.md");
    std::fs::write(
        &table_path,
        format!(
            "# nirf eval{}\n\n{scans} scans per row, {frames} frames, {iters} training steps, NIRF stages {}, {} poses, detector settings {}, seeds from {}{}; {} of {planned} records ({ran} run by this process in {:.0} s){}.\n\n{table}",
            if args.quick { " --quick" } else { "" },
            args.stages,
            if args.exact_poses {
                "exact"
            } else if args.level_to_wall {
                "tracked (levelled to the wall)"
            } else {
                "tracked"
            },
            run_settings.detect.as_deref().unwrap_or("default"),
            args.seed,
            if rows.iter().any(|r| r.seed_offset > 0) {
                format!(" (field-study camera id: from seed + id x {FIELD_STUDY_SEED_STRIDE})")
            } else {
                String::new()
            },
            outcomes.len(),
            start.elapsed().as_secs_f64(),
            if missing > 0 {
                format!("; **incomplete: {missing} records missing** (other shards, or an interrupted run: `--resume`)")
            } else {
                String::new()
            }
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
        "{ran} scans run in {:.0} s; {} of {planned} records in the table{}; table in {}",
        start.elapsed().as_secs_f64(),
        outcomes.len(),
        if missing > 0 { " (incomplete)" } else { "" },
        table_path.display()
    );
    println!(
        "fields: {} trained, {} read back from {}",
        fields.trained,
        fields.reused,
        fields.dir.display()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn names(rows: &[Condition]) -> Vec<String> {
        rows.iter().map(|r| r.name.clone()).collect()
    }

    #[test]
    fn rows_are_chosen_by_name_in_the_suites_order() {
        let panels = conditions(Group::Panels);
        let all = names(&panels);
        assert_eq!(
            names(&select_rows(panels.clone(), &[]).expect("no filter")),
            all
        );
        // Case and spaces around the name do not matter; the suite's order is kept.
        let chosen =
            select_rows(panels.clone(), &[" FOLD4 ".into(), "axon20".into()]).expect("known rows");
        let want: Vec<String> = all
            .iter()
            .filter(|n| *n == "fold4" || *n == "axon20")
            .cloned()
            .collect();
        assert_eq!(names(&chosen), want);
        assert_eq!(want.len(), 2);
    }

    #[test]
    fn records_of_other_detector_settings_are_told_apart_and_old_records_read_as_defaults() {
        let run = RunSettings {
            version: "0.1.0".into(),
            quick: true,
            frames: 60,
            iters: 150,
            stages: "s1,s2".into(),
            exact_poses: false,
            level_to_wall: false,
            detect: None,
        };
        assert_eq!(run.difference(&run.clone()), None);
        let levelled = RunSettings {
            level_to_wall: true,
            ..run.clone()
        };
        assert_eq!(
            run.difference(&levelled).as_deref(),
            Some("levelling to the wall false, this run's true")
        );
        // Written only when on, so that records without it read as they were made.
        let json = |r: &RunSettings| serde_json::to_string(r).expect("settings JSON");
        assert!(
            json(&levelled).contains("\"level_to_wall\":true"),
            "{}",
            json(&levelled)
        );
        assert!(!json(&run).contains("level_to_wall"), "{}", json(&run));
        let tuned = RunSettings {
            detect: Some("0123abcd".into()),
            ..run.clone()
        };
        assert_eq!(
            run.difference(&tuned).as_deref(),
            Some("detector settings defaults, this run's 0123abcd")
        );
        // A record written before the setting existed has no such key: the defaults.
        let old = r#"{"version":"0.1.0","quick":true,"frames":60,"iters":150,"stages":"s1,s2","exact_poses":false}"#;
        let read: RunSettings = serde_json::from_str(old).expect("an old record's settings");
        assert_eq!(read.difference(&run), None);
        assert!(read.difference(&tuned).is_some());
    }

    #[test]
    fn an_unknown_row_names_itself_and_the_rows_there_are() {
        let error = select_rows(conditions(Group::Panels), &["fold5".into()])
            .expect_err("no such row")
            .to_string();
        assert!(error.contains("\"fold5\""), "{error}");
        assert!(error.contains("fold4 (panels)"), "{error}");
    }

    fn quick_settings() -> FitSettings {
        FitSettings {
            fit: nirf_field::fit::FitSettings::with_iters(10),
            progress: false,
        }
    }

    fn row(group: Group, name: &str) -> Condition {
        select_rows(conditions(group), &[name.into()])
            .expect("a row of the suite")
            .remove(0)
    }

    #[test]
    fn rows_that_simulate_one_scan_share_it_and_its_field_and_one_shard_runs_it() {
        let rows = vec![
            row(Group::Panels, "axon40"),
            row(Group::Ablation, "without S1"),
            row(Group::Walls, "wall steel"),
            row(Group::Ambient, "150 lux"),
        ];
        let plan = plan_scans(&rows, 2, 1000, 60, false, &quick_settings()).expect("a plan");
        let scans: Vec<usize> = plan.iter().map(|p| p.scan).collect();
        // AXON40's row, the ablation's and 150 lux are the default scene; the steel wall is not.
        assert_eq!(scans, [0, 1, 0, 1, 2, 3, 0, 1]);
        for (a, b) in [(0, 2), (0, 6), (1, 3)] {
            assert_eq!(plan[a].field_key, plan[b].field_key);
            assert_eq!(plan[a].sim.scan_id, plan[b].sim.scan_id);
            assert_ne!(plan[a].name, plan[b].name);
        }
        assert_ne!(plan[0].field_key, plan[1].field_key);
        assert_ne!(plan[0].field_key, plan[4].field_key);
        // Another fit gives other field keys for the same scans.
        let other = FitSettings {
            fit: nirf_field::fit::FitSettings::with_iters(11),
            progress: false,
        };
        let replanned = plan_scans(&rows, 2, 1000, 60, false, &other).expect("a plan");
        assert_eq!(replanned[0].sim.scan_id, plan[0].sim.scan_id);
        assert_ne!(replanned[0].field_key, plan[0].field_key);
        // Each scan, with every row that shares it, belongs to exactly one of two shards.
        let shards = [Shard { index: 0, count: 2 }, Shard { index: 1, count: 2 }];
        for entry in &plan {
            let owners = shards.iter().filter(|s| s.owns(entry.scan)).count();
            assert_eq!(owners, 1, "{}", entry.name);
        }
        let first: Vec<&str> = plan
            .iter()
            .filter(|p| shards[0].owns(p.scan))
            .map(|p| p.name.as_str())
            .collect();
        assert_eq!(
            first,
            [
                "panels-axon40-1000",
                "ablation-without-s1-1000",
                "walls-wall-steel-1000",
                "ambient-150-lux-1000"
            ]
        );
    }

    #[test]
    fn no_two_field_study_cameras_simulate_the_same_scans() {
        let rows = conditions(Group::FieldStudy);
        assert_eq!(rows.len(), 18);
        let plan = plan_scans(&rows, 3, 1000, 60, false, &quick_settings()).expect("a plan");
        let distinct: HashSet<&str> = plan.iter().map(|p| p.field_key.as_str()).collect();
        assert_eq!(distinct.len(), 18 * 3);
        // Cameras 9 and 10 are alike (1 mm lens, 60 degrees): only the seeds tell them apart.
        let nine = &rows[8];
        let ten = &rows[9];
        assert_eq!(nine.scene.placements, ten.scene.placements);
        let seeds = |name: &str| -> Vec<u64> {
            plan.iter()
                .filter(|p| p.row.name == name)
                .map(|p| p.seed)
                .collect()
        };
        assert_eq!(seeds("tv65 camera 9"), [9_001_000, 9_001_001, 9_001_002]);
        assert_eq!(
            seeds("tv65 camera 10"),
            [10_001_000, 10_001_001, 10_001_002]
        );
        // Other groups keep the run's seeds.
        let panels = conditions(Group::Panels);
        let plan = plan_scans(&panels[..1], 2, 1000, 60, false, &quick_settings()).expect("plan");
        assert_eq!(
            plan.iter().map(|p| p.seed).collect::<Vec<_>>(),
            [1000, 1001]
        );
    }

    #[test]
    fn the_plan_counts_each_field_once_where_it_is_first_needed() {
        let rows = vec![
            row(Group::Panels, "axon40"),
            row(Group::Ablation, "full"),
            row(Group::Ablation, "without S2"),
            row(Group::Walls, "wall steel"),
        ];
        let plan = plan_scans(&rows, 2, 1000, 60, false, &quick_settings()).expect("a plan");
        let methods = [Method::Nirf, Method::CombinedFilter];
        // One record is there already (AXON40's first scan by the combined filter): it is
        // not run again, as with --resume.
        let mut found: Vec<Vec<Option<Scored>>> = vec![vec![None, None]; plan.len()];
        let outcome = ScanOutcome {
            group: Group::Panels,
            condition: "axon40".into(),
            seed: 1000,
            method: Method::CombinedFilter,
            score: nirf_detect::score::ScanScore {
                cameras: 1,
                matched: 0,
                detections: 0,
                false_positives: 0,
            },
            seconds: 1.0,
            error: None,
        };
        found[0][1] = Some((outcome, Vec::new(), Vec::new()));
        let to_run: Vec<(usize, Method)> = (0..plan.len())
            .flat_map(|i| methods.map(|m| (i, m)))
            .filter(|&(i, m)| !(i == 0 && m == Method::CombinedFilter))
            .collect();
        let needs_field = |&(i, m): &(usize, Method)| m == Method::Nirf && plan[i].row.stages.s2;
        // The steel wall's second field is stored already.
        let stored = plan[7].field_key.clone();
        let text = plan_markdown(&plan, &methods, &found, &to_run, &needs_field, &|key| {
            key == stored
        });
        assert!(
            text.contains("| panels | axon40 | 2 | 1 | 3 | 2 | 2 |"),
            "{text}"
        );
        assert!(
            text.contains("| ablation | full | 2 | 0 | 4 | 0 | 0 |"),
            "{text}"
        );
        assert!(
            text.contains("| ablation | without S2 | 2 | 0 | 4 | 0 | 0 |"),
            "{text}"
        );
        assert!(
            text.contains("| walls | wall steel | 2 | 0 | 4 | 2 | 1 |"),
            "{text}"
        );
        assert!(
            text.contains("4 rows, 8 scans (4 distinct), 2 methods: 16 records, 1 already there, 15 to run; fields: 4 needed, 1 read back, 3 to train"),
            "{text}"
        );
    }
}
