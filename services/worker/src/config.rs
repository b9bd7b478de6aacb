//! The worker's settings: `[worker]` (with `[worker.train]` and `[worker.detect]`), the
//! store and the object store it reads and writes.

use std::path::PathBuf;

use anyhow::{Context, ensure};
use nirf_store::{ObjectStoreConfig, Stage, StoreConfig};
use serde::{Deserialize, Serialize};

/// `[worker]` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkerConfig {
    /// The lease owner's name (unique per worker); empty for `worker-<host>-<pid>`.
    pub id: String,
    /// The stages this worker claims.
    pub stages: Vec<Stage>,
    /// Scratch space for bundles and checkpoints while a stage runs; empty for the system's
    /// temporary directory. Each job's files are removed when it ends.
    pub work_dir: PathBuf,
    /// How often a running job's lease is renewed and its progress reported, milliseconds
    /// (well below the store's `queue.lease_ms`).
    pub heartbeat_ms: u64,
    /// The train stage.
    pub train: TrainStageConfig,
    /// The detect stage.
    pub detect: DetectStageConfig,
    /// The database.
    pub store: StoreConfig,
    /// Where frames are read and artefacts written.
    pub objects: ObjectStoreConfig,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        WorkerConfig {
            id: String::new(),
            stages: Stage::ALL.to_vec(),
            work_dir: PathBuf::new(),
            heartbeat_ms: 10_000,
            train: TrainStageConfig::default(),
            detect: DetectStageConfig::default(),
            store: StoreConfig::default(),
            objects: ObjectStoreConfig::default(),
        }
    }
}

/// `[worker.train]`: how the field is fitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainStageConfig {
    /// Compute device: `flex` (CPU), `cuda`, `wgpu` (the last two need the build features).
    pub device: String,
    /// Optimiser steps.
    pub iters: usize,
    /// Rays per step.
    pub batch_rays: usize,
    /// Grid cells at most.
    pub max_cells: usize,
    /// Seed of training's random choices.
    pub seed: u64,
    /// Whether each frame's pose is refined with the field.
    pub refine_poses: bool,
}

impl Default for TrainStageConfig {
    fn default() -> Self {
        TrainStageConfig {
            device: "flex".into(),
            iters: 2000,
            batch_rays: 2048,
            max_cells: 250_000,
            seed: 0,
            refine_poses: true,
        }
    }
}

/// `[worker.detect]`: how cameras are found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectStageConfig {
    /// Compute device of the fine stage's ray queries.
    pub device: String,
    /// Stages of NIRF to run: `s1`, `s2` or `s1,s2`.
    pub stages: String,
}

impl Default for DetectStageConfig {
    fn default() -> Self {
        DetectStageConfig {
            device: "flex".into(),
            stages: "s1,s2".into(),
        }
    }
}

impl WorkerConfig {
    /// Loads the settings in layers: the defaults, then `file` (TOML; `[worker]`, `[store]`
    /// and `[objects]` are read, other components' sections are left alone), then the
    /// `NIRF__` variables among `env`, then `flags`. Not yet validated.
    pub fn load(
        file: Option<&std::path::Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[nirf_settings::FlagValue],
    ) -> Result<Self, nirf_settings::SettingsError> {
        nirf_settings::Layers::new(&[("worker", ""), ("store", "store"), ("objects", "objects")])
            .load(file, env, flags)
    }

    /// Checks the settings, naming the one that is wrong.
    pub fn validate(&self) -> anyhow::Result<()> {
        ensure!(
            !self.stages.is_empty(),
            "worker.stages is empty, expected some of train, detect, mesh"
        );
        ensure!(self.heartbeat_ms > 0, "worker.heartbeat_ms is 0");
        ensure!(
            (self.heartbeat_ms as i64) < self.store.queue.lease_ms,
            "worker.heartbeat_ms is {}, expected below the lease of store.queue.lease_ms = {}",
            self.heartbeat_ms,
            self.store.queue.lease_ms
        );
        ensure!(
            self.train.iters > 0,
            "worker.train.iters is 0, expected at least 1"
        );
        ensure!(
            self.train.batch_rays > 0,
            "worker.train.batch_rays is 0, expected at least 1"
        );
        ensure!(
            self.train.max_cells >= 1000,
            "worker.train.max_cells is {}, expected at least 1000",
            self.train.max_cells
        );
        nirf_field::device::inference_device(&self.train.device).context("worker.train.device")?;
        nirf_field::device::inference_device(&self.detect.device)
            .context("worker.detect.device")?;
        nirf_detect::Stages::parse(&self.detect.stages).context("worker.detect.stages")?;
        self.store.queue.validate().context("store.queue")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Change = Box<dyn Fn(&mut WorkerConfig)>;

    #[test]
    fn bad_settings_are_named() {
        let cases: Vec<(Change, &str)> = vec![
            (Box::new(|c| c.stages.clear()), "worker.stages"),
            (Box::new(|c| c.heartbeat_ms = 60_000), "worker.heartbeat_ms"),
            (Box::new(|c| c.train.iters = 0), "worker.train.iters"),
            (
                Box::new(|c| c.train.device = "tpu".into()),
                "worker.train.device",
            ),
            (
                Box::new(|c| c.detect.stages = "s3".into()),
                "worker.detect.stages",
            ),
        ];
        for (change, named) in cases {
            let mut c = WorkerConfig::default();
            change(&mut c);
            let err = format!("{:#}", c.validate().expect_err(named));
            assert!(err.contains(named), "{named}: {err}");
        }
        WorkerConfig::default()
            .validate()
            .expect("defaults are valid");
    }
}
