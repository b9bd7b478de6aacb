//! Capture bundles (`nirf-capture/1`): a directory or `.tar` holding `capture.json` and one
//! file per frame.
//!
//! Layout:
//! - [`manifest`]: `capture.json` types, parsing and validation;
//! - [`encoding`]: the three frame encodings;
//! - [`png16`], [`npy`]: the strict file codecs under them;
//! - [`source`]: directory and tar sources;
//! - [`error`]: [`BundleError`], naming file, field and expectation.

pub mod encoding;
pub mod error;
pub mod manifest;
pub mod npy;
pub mod png16;
pub mod source;

use std::path::{Path, PathBuf};

pub use encoding::FrameData;
pub use error::{BundleError, Result};
pub use manifest::{Encoding, FrameEntry, MANIFEST_FILE, Manifest};
pub use source::BundleSource;

use crate::frame::PhaseFrame;
use crate::pose::Pose;
use crate::sensor::SensorSpec;

/// An opened bundle: its validated manifest and access to its frames.
#[derive(Debug)]
pub struct Bundle {
    source: BundleSource,
    manifest: Manifest,
}

impl Bundle {
    /// Opens a bundle directory or `.tar`, reading and validating `capture.json`. Frame
    /// files are read (and checked) when asked for, or all at once by [`Bundle::check_frames`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let source = BundleSource::open(path.as_ref())?;
        let bytes = source
            .read(MANIFEST_FILE, MANIFEST_FILE)
            .map_err(|e| match e {
                BundleError::Invalid { .. } => BundleError::invalid(
                    MANIFEST_FILE,
                    "(file)",
                    format!("not found in bundle {}", source.location()),
                ),
                other => other,
            })?;
        let manifest = Manifest::parse(&bytes)?;
        Ok(Self { source, manifest })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The sensor.
    pub fn sensor(&self) -> &SensorSpec {
        &self.manifest.sensor
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }

    /// Whether the bundle has no frames (never true for a validated bundle).
    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }

    /// Where the bundle is, for messages.
    pub fn location(&self) -> String {
        self.source.location()
    }

    /// Reads and decodes frame `k` (position in the manifest, not its `index`).
    pub fn read_frame(&self, k: usize) -> Result<FrameData> {
        let entry = self.manifest.frames.get(k).ok_or_else(|| {
            BundleError::invalid(
                MANIFEST_FILE,
                "frames",
                format!(
                    "frame {k} asked for, but the bundle has {} frames",
                    self.len()
                ),
            )
        })?;
        let field = format!("frames[{k}].file");
        let bytes = self.source.read(&entry.file, &field)?;
        encoding::decode(
            self.manifest.encoding,
            &bytes,
            &self.manifest.sensor,
            &entry.file,
            &format!("frames[{k}]"),
        )
    }

    /// Reads frame `k` as phase outputs.
    pub fn read_phase_frame(&self, k: usize) -> Result<PhaseFrame> {
        Ok(self.read_frame(k)?.phase_frame())
    }

    /// Reads and checks every frame, returning the first error.
    pub fn check_frames(&self) -> Result<()> {
        for k in 0..self.len() {
            self.read_frame(k)?;
        }
        Ok(())
    }
}

/// Writes a bundle: frames first (from any thread), then the manifest.
///
/// Writing to a path ending in `.tar` builds the directory beside it and packs it at
/// [`BundleWriter::finish`].
#[derive(Debug)]
pub struct BundleWriter {
    dir: PathBuf,
    tar_target: Option<PathBuf>,
    sensor: SensorSpec,
    encoding: Encoding,
    scan_id: Option<String>,
}

impl BundleWriter {
    /// Prepares to write a bundle at `out` (a directory, or a `.tar` file).
    pub fn create(
        out: impl AsRef<Path>,
        sensor: SensorSpec,
        encoding: Encoding,
        scan_id: Option<String>,
    ) -> Result<Self> {
        let out = out.as_ref();
        let (dir, tar_target) = if out.extension().is_some_and(|e| e == "tar") {
            (out.with_extension("tar.parts"), Some(out.to_path_buf()))
        } else {
            (out.to_path_buf(), None)
        };
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames)
            .map_err(|e| BundleError::io(frames.display().to_string(), e))?;
        Ok(Self {
            dir,
            tar_target,
            sensor,
            encoding,
            scan_id,
        })
    }

    /// The file name frame `index` gets.
    pub fn frame_file(&self, index: u64) -> String {
        format!("frames/{index:06}.{}", self.encoding.extension())
    }

    /// Encodes and writes one frame, returning its manifest entry.
    pub fn write_frame(
        &self,
        index: u64,
        time_s: f64,
        pose: Option<Pose>,
        frame: &FrameData,
    ) -> Result<FrameEntry> {
        let bytes = encoding::encode(self.encoding, frame, &self.sensor)?;
        self.write_encoded(index, time_s, pose, &bytes)
    }

    /// Writes one already encoded frame, returning its manifest entry.
    pub fn write_encoded(
        &self,
        index: u64,
        time_s: f64,
        pose: Option<Pose>,
        bytes: &[u8],
    ) -> Result<FrameEntry> {
        let file = self.frame_file(index);
        let path = self.dir.join(&file);
        std::fs::write(&path, bytes).map_err(|e| BundleError::io(path.display().to_string(), e))?;
        Ok(FrameEntry {
            index,
            time_s,
            file,
            pose,
        })
    }

    /// Writes the manifest for `frames` (sorted by index here), validating it first, and
    /// packs the `.tar` if one was asked for. Returns the manifest.
    pub fn finish(self, mut frames: Vec<FrameEntry>) -> Result<Manifest> {
        frames.sort_by_key(|f| f.index);
        let mut manifest = Manifest::new(self.sensor, self.encoding, self.scan_id);
        manifest.frames = frames;
        manifest.validate()?;
        let path = self.dir.join(MANIFEST_FILE);
        std::fs::write(&path, manifest.to_json())
            .map_err(|e| BundleError::io(path.display().to_string(), e))?;
        if let Some(tar_path) = self.tar_target {
            let shown = tar_path.display().to_string();
            let file = std::fs::File::create(&tar_path).map_err(|e| BundleError::io(&shown, e))?;
            let mut builder = tar::Builder::new(file);
            builder.mode(tar::HeaderMode::Deterministic);
            builder
                .append_path_with_name(&path, MANIFEST_FILE)
                .map_err(|e| BundleError::io(&shown, e))?;
            for f in &manifest.frames {
                builder
                    .append_path_with_name(self.dir.join(&f.file), &f.file)
                    .map_err(|e| BundleError::io(&shown, e))?;
            }
            builder.finish().map_err(|e| BundleError::io(&shown, e))?;
            std::fs::remove_dir_all(&self.dir)
                .map_err(|e| BundleError::io(self.dir.display().to_string(), e))?;
        }
        Ok(manifest)
    }
}
