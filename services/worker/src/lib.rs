//! Queue workers: each claims a scan's job from the store's queue and runs its stage, the
//! train stage (the field fitted to the scan's frames, its checkpoint kept in the object
//! store), the detect stage (the coarse and fine stages through that field, the result
//! written to the database) and the mesh stage (the reflection grid and the field's density
//! surface as binary glTF). Completing a stage queues the next in the same transaction, so
//! any number of workers, on any machines, share the work.
//!
//! # Layout
//! - [`config`]: the settings, [`WorkerConfig`].
//! - [`app`]: [`build`] and [`Worker`] (`run_one()`, `run_until(shutdown)`), leases kept
//!   alive and progress reported while a stage runs.
//! - [`scan_bundle`]: a stored scan (rows and frame objects, each checked) made into a
//!   capture bundle on local disk, the form the numerics read.
//! - [`stages`]: what each stage computes and writes.
//! - [`cli`]: the command line of `nirf-worker` and `nirf worker`.
//! - [`cell_scores`]: one score per reflection-grid cell from a detection run, for the grid
//!   mesh.

pub mod app;
pub mod cell_scores;
pub mod cli;
pub mod config;
pub mod scan_bundle;
pub mod stages;

pub use app::{JobOutcome, JobReport, Worker, WorkerProgress, build};
pub use config::WorkerConfig;
