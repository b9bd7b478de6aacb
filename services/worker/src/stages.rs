//! What each stage computes and writes. A stage reads the scan through the store as the
//! worker's service principal of the scan's tenant, works in its own scratch directory, and
//! returns what the job's completion writes: the train stage keeps the trained field (and
//! its report) in the object store under the scan's artefacts; the detect stage returns the
//! `nirf-detections/1` document and its figures; the mesh stage returns the meshes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use bytes::Bytes;
use nirf_detect::detector::check_field_matches;
use nirf_detect::report::run_report;
use nirf_detect::{DetectConfig, Stages, TrainedField, detect};
use nirf_field::checkpoint::{self, META_FILE, WEIGHTS_FILE};
use nirf_field::density::density_grid;
use nirf_field::device::inference_device;
use nirf_field::fit::{FitSettings, PoseSource, fit, frames_and_poses, scan_name};
use nirf_mesh::{GridMeshSpec, ScalarGrid, iso_surface, reflection_grid_mesh};
use nirf_store::model::{MeshKind, Scan};
use nirf_store::{FrameObjects, Principal, SqlStore, StageOutput};
use nirf_store::{ScanRepository, StoreError};
use nirf_tof::truth::Detections;
use tokio::sync::watch;

use crate::cell_scores::CellScores;
use crate::config::WorkerConfig;
use crate::scan_bundle::materialise;

/// The artefact names of the trained field's files, under the scan's artefacts.
pub const MODEL_FILES: [&str; 2] = [WEIGHTS_FILE, META_FILE];

/// The artefact holding the train stage's report.
pub const TRAIN_REPORT: &str = "train.json";

/// The artefact holding the detect stage's PNG report: the screen with its grid, the
/// suspicious cells and cameras, and the field along a ray through each camera.
pub const DETECT_REPORT: &str = "report.png";

/// The artefact directory of the trained field's checkpoint files.
pub const MODEL_DIR: &str = "model";

/// The artefact name of a model file.
pub fn model_artefact(file: &str) -> String {
    format!("{MODEL_DIR}/{file}")
}

/// A stage's progress, 0 to 1, read by the lease keeper and reported to the store.
#[derive(Debug, Clone)]
pub struct Progress(Arc<watch::Sender<f64>>);

impl Progress {
    /// A progress at 0 and its receiver.
    pub fn new() -> (Progress, watch::Receiver<f64>) {
        let (tx, rx) = watch::channel(0.0);
        (Progress(Arc::new(tx)), rx)
    }

    /// Sets the progress (clamped to 0..1).
    pub fn set(&self, fraction: f64) {
        self.0.send_replace(fraction.clamp(0.0, 1.0));
    }
}

/// What a stage needs: the store, the objects, the settings, the principal it acts as, the
/// scan, scratch space and where to report progress.
pub struct StageContext<'a> {
    /// The database.
    pub store: &'a SqlStore,
    /// Frames and artefacts.
    pub objects: &'a FrameObjects,
    /// The worker's settings.
    pub config: &'a WorkerConfig,
    /// The worker acting for the scan's tenant.
    pub principal: &'a Principal,
    /// The scan.
    pub scan: &'a Scan,
    /// Scratch space of this job, removed when it ends.
    pub work: &'a Path,
    /// The stage's progress.
    pub progress: Progress,
}

impl StageContext<'_> {
    fn artefact_key(&self, name: &str) -> String {
        FrameObjects::artefact_key(self.scan.tenant_id, self.scan.id, name)
    }

    /// The scan as a local bundle; its frames fill progress from `from` to `to`.
    async fn bundle(&self, from: f64, to: f64) -> anyhow::Result<nirf_tof::Bundle> {
        let progress = self.progress.clone();
        materialise(
            self.store,
            self.objects,
            self.principal,
            self.scan,
            &self.work.join("bundle"),
            Arc::new(move |done, total| {
                progress.set(from + (to - from) * done as f64 / total.max(1) as f64)
            }),
        )
        .await
    }

    /// Fetches the trained field's files into a local checkpoint directory.
    async fn fetch_model(&self) -> anyhow::Result<PathBuf> {
        let dir = self.work.join("model");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for file in MODEL_FILES {
            let key = self.artefact_key(&model_artefact(file));
            let bytes = match self.objects.get(&key).await {
                Ok(b) => b,
                Err(StoreError::NotFound { .. }) => bail!(
                    "scan {} has no trained field ({key} is missing): its train stage has not run",
                    self.scan.id
                ),
                Err(e) => return Err(e).with_context(|| format!("reading {key}")),
            };
            std::fs::write(dir.join(file), &bytes)
                .with_context(|| format!("writing {}", dir.join(file).display()))?;
        }
        Ok(dir)
    }
}

/// The train stage: the scan as a bundle, a field fitted to it, its checkpoint and report
/// stored as the scan's artefacts.
pub async fn train(ctx: &StageContext<'_>) -> anyhow::Result<StageOutput> {
    let bundle = ctx.bundle(0.0, 0.05).await?;
    let t = &ctx.config.train;
    let settings = FitSettings {
        device: t.device.clone(),
        batch_rays: t.batch_rays,
        max_cells: t.max_cells,
        seed: t.seed,
        refine_poses: t.refine_poses,
        ..FitSettings::with_iters(t.iters)
    };
    let progress = ctx.progress.clone();
    let out = ctx.work.join("model");
    let iters = t.iters;
    tracing::info!(
        scan_id = ctx.scan.id,
        frames = bundle.len(),
        iterations = iters,
        "training"
    );
    let (report, files) = tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
        let fitted = fit(&bundle, &settings, &mut |step, _| {
            progress.set(0.05 + 0.9 * step as f64 / iters as f64)
        })?;
        checkpoint::save(&out, &fitted.field, &fitted.meta)?;
        let report = serde_json::json!({
            "seconds": fitted.seconds,
            "iterations": fitted.meta.iterations,
            "final_loss": fitted.final_loss,
            "training_rays": fitted.training_rays,
            "grid": fitted.layout.field.grid,
            "frames": fitted.data.frames.len(),
            "pose_refined": settings.refine_poses,
            "poses_from_data": fitted.data.pose_init.is_some(),
            "device": settings.device,
        });
        let files = MODEL_FILES
            .iter()
            .map(|f| {
                std::fs::read(out.join(f))
                    .map(|b| (*f, Bytes::from(b)))
                    .with_context(|| format!("reading back {}", out.join(f).display()))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok((report, files))
    })
    .await
    .context("training stopped")??;
    for (file, bytes) in files {
        let key = ctx.artefact_key(&model_artefact(file));
        ctx.objects
            .put(&key, bytes)
            .await
            .with_context(|| format!("storing {key}"))?;
    }
    let key = ctx.artefact_key(TRAIN_REPORT);
    ctx.objects
        .put(&key, Bytes::from(serde_json::to_vec(&report)?))
        .await
        .with_context(|| format!("storing {key}"))?;
    ctx.progress.set(1.0);
    tracing::info!(
        scan_id = ctx.scan.id,
        seconds = report["seconds"].as_f64(),
        "trained"
    );
    Ok(StageOutput::Nothing)
}

/// The detect stage: the coarse and fine stages on the scan through its trained field. The
/// figures hold the train stage's report, the detector's timings and counts, and the cell
/// scores the grid mesh shows.
pub async fn detect_cameras(ctx: &StageContext<'_>) -> anyhow::Result<StageOutput> {
    let bundle = ctx.bundle(0.0, 0.2).await?;
    let stages = Stages::parse(&ctx.config.detect.stages).context("worker.detect.stages")?;
    let model = if stages.s2 {
        Some(ctx.fetch_model().await?)
    } else {
        None
    };
    let train_report = match ctx.objects.get(&ctx.artefact_key(TRAIN_REPORT)).await {
        Ok(b) => serde_json::from_slice(&b).unwrap_or(serde_json::Value::Null),
        Err(_) => serde_json::Value::Null,
    };
    ctx.progress.set(0.3);
    let device_name = ctx.config.detect.device.clone();
    let (detections, figures, report) =
        tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
            let device = inference_device(&device_name)?;
            let (frames, poses, _) = frames_and_poses(&bundle, None, PoseSource::Tracked)?;
            let spec = bundle.sensor().clone();
            let loaded = match &model {
                Some(dir) => {
                    let (field, meta) = checkpoint::load(dir, &device)?;
                    check_field_matches(&meta, &spec, frames.len(), &scan_name(&bundle))?;
                    Some((field, meta))
                }
                None => None,
            };
            let trained = loaded
                .as_ref()
                .map(|(field, meta)| TrainedField::new(field, meta, &device))
                .transpose()?;
            let config = DetectConfig {
                stages,
                ..DetectConfig::default()
            };
            let run = detect(&spec, &frames, &poses, trained.as_ref(), &config)?;
            let scores = CellScores::of_run(&run, frames.len());
            let figures = serde_json::json!({
                "detect": {
                    "seconds": run.seconds,
                    "frames": frames.len(),
                    "reflections": run.coarse.reflections.len(),
                    "suspicious_cells": run.coarse.suspicious.len(),
                    "cells_traced": run.verdicts.len(),
                    "cameras": run.detections.cameras.len(),
                    "stages": { "s1": stages.s1, "s2": stages.s2 },
                },
                "cell_scores": scores,
            });
            let report = run_report(&run, &spec, &frames, &poses, trained.as_ref()).to_png();
            Ok((run.detections, figures, report))
        })
        .await
        .context("detection stopped")??;
    let key = ctx.artefact_key(DETECT_REPORT);
    ctx.objects
        .put(&key, Bytes::from(report))
        .await
        .with_context(|| format!("storing {key}"))?;
    let mut figures = figures;
    figures["train"] = train_report;
    ctx.progress.set(1.0);
    tracing::info!(
        scan_id = ctx.scan.id,
        cameras = detections.cameras.len(),
        "detected"
    );
    Ok(StageOutput::Detections {
        detections: serde_json::to_value(&detections)?,
        figures,
    })
}

/// The mesh stage: the reflection grid in the world with its cell scores, and the field's
/// density surface, moved from the slab's frame into the world.
pub async fn mesh(ctx: &StageContext<'_>) -> anyhow::Result<StageOutput> {
    let result = ctx
        .store
        .result(ctx.principal, ctx.scan.id)
        .await
        .with_context(|| format!("reading the detections of scan {}", ctx.scan.id))?;
    let detections: Detections = serde_json::from_value(result.detections.clone())
        .context("the stored detections are not nirf-detections/1")?;
    let scores: CellScores = serde_json::from_value(result.figures["cell_scores"].clone())
        .context("the stored figures have no cell_scores")?;
    let model = ctx.fetch_model().await?;
    ctx.progress.set(0.2);
    tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
        let [tl, tr, _, bl] = detections.screen.corners_m;
        let f = |v: [f64; 3]| v.map(|x| x as f32);
        let axis = |to: [f64; 3]| f(std::array::from_fn(|k| to[k] - tl[k]));
        let spec = GridMeshSpec {
            origin: f(tl),
            u_axis: axis(tr),
            v_axis: axis(bl),
            columns: scores.cols as usize,
            rows: scores.rows as usize,
            gap: 0.08,
        };
        let grid = reflection_grid_mesh(&spec, &scores.scores)?.to_glb("reflection grid")?;
        let device = inference_device("flex")?;
        let (field, meta) = checkpoint::load(&model, &device)?;
        let density = density_grid(&field, &meta.layout)?;
        let level = 0.5 * (density.quantile(0.5) + density.quantile(0.995));
        let mut surface = iso_surface(
            &ScalarGrid {
                dims: density.dims,
                origin: density.origin.map(|v| v as f32),
                spacing: density.spacing.map(|v| v as f32),
                values: density.sigma.clone(),
            },
            level,
        )?;
        for p in &mut surface.positions {
            let w = meta.slab.to_world(&nalgebra::Vector3::new(
                p[0] as f64,
                p[1] as f64,
                p[2] as f64,
            ));
            *p = [w.x as f32, w.y as f32, w.z as f32];
        }
        let surface = surface.to_glb("field density")?;
        Ok(StageOutput::Meshes(vec![
            (MeshKind::ReflectionGrid, grid),
            (MeshKind::DensitySurface, surface),
        ]))
    })
    .await
    .context("meshing stopped")?
}
