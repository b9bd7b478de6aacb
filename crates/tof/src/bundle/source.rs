//! Where a bundle's files come from: a directory, or a `.tar` of one.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Component, Path, PathBuf};

use super::error::{BundleError, Result};

/// The largest file a `.tar` bundle may hold; larger entries are refused rather than read.
pub const MAX_TAR_ENTRY_BYTES: u64 = 512 << 20;

/// A bundle's files.
#[derive(Debug)]
pub enum BundleSource {
    /// Files under a directory.
    Dir(PathBuf),
    /// The files of a tar archive, read into memory, keyed by their path relative to the
    /// directory that holds `capture.json`.
    Tar {
        /// The archive.
        path: PathBuf,
        /// Its regular files.
        files: HashMap<String, Vec<u8>>,
    },
}

/// Checks that `rel` is a relative path that stays inside the bundle.
pub fn check_relative(rel: &str) -> std::result::Result<(), String> {
    if rel.is_empty() {
        return Err("is empty, expected a path relative to the bundle".into());
    }
    let path = Path::new(rel);
    for component in path.components() {
        match component {
            Component::Normal(_) | Component::CurDir => {}
            _ => {
                return Err(format!(
                    "\"{rel}\" leaves the bundle, expected a relative path without '..' or a root"
                ));
            }
        }
    }
    Ok(())
}

impl BundleSource {
    /// Opens a directory or a `.tar` file.
    pub fn open(path: &Path) -> Result<Self> {
        let meta =
            std::fs::metadata(path).map_err(|e| BundleError::io(path.display().to_string(), e))?;
        if meta.is_dir() {
            return Ok(Self::Dir(path.to_path_buf()));
        }
        Self::open_tar(path)
    }

    fn open_tar(path: &Path) -> Result<Self> {
        let shown = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|e| BundleError::io(&shown, e))?;
        let mut archive = tar::Archive::new(file);
        let mut raw: HashMap<String, Vec<u8>> = HashMap::new();
        let entries = archive.entries().map_err(|e| {
            BundleError::invalid(&shown, "tar", format!("not a readable tar archive: {e}"))
        })?;
        for entry in entries {
            let mut entry = entry.map_err(|e| {
                BundleError::invalid(
                    &shown,
                    "tar",
                    format!("corrupt or truncated tar archive: {e}"),
                )
            })?;
            if !entry.header().entry_type().is_file() {
                continue;
            }
            let name = entry
                .path()
                .map_err(|e| {
                    BundleError::invalid(
                        &shown,
                        "tar",
                        format!("entry with an unreadable name: {e}"),
                    )
                })?
                .to_string_lossy()
                .trim_start_matches("./")
                .to_string();
            let size = entry.header().size().unwrap_or(0);
            if size > MAX_TAR_ENTRY_BYTES {
                return Err(BundleError::invalid(
                    &shown,
                    &name,
                    format!("entry of {size} bytes, expected at most {MAX_TAR_ENTRY_BYTES}"),
                ));
            }
            let mut bytes = Vec::with_capacity(size as usize);
            entry.read_to_end(&mut bytes).map_err(|e| {
                BundleError::invalid(&shown, &name, format!("truncated tar entry: {e}"))
            })?;
            raw.insert(name, bytes);
        }
        // The bundle is the directory holding the shallowest capture.json.
        let manifest = raw
            .keys()
            .filter(|k| k.rsplit('/').next() == Some("capture.json"))
            .min_by_key(|k| k.matches('/').count())
            .cloned()
            .ok_or_else(|| {
                BundleError::invalid(&shown, "capture.json", "not found in the tar archive")
            })?;
        let prefix = manifest.trim_end_matches("capture.json").to_string();
        let files = raw
            .into_iter()
            .filter_map(|(k, v)| k.strip_prefix(&prefix).map(|rel| (rel.to_string(), v)))
            .collect();
        Ok(Self::Tar {
            path: path.to_path_buf(),
            files,
        })
    }

    /// The bundle's location, for messages.
    pub fn location(&self) -> String {
        match self {
            Self::Dir(p) | Self::Tar { path: p, .. } => p.display().to_string(),
        }
    }

    /// Whether the file `rel` exists.
    pub fn exists(&self, rel: &str) -> bool {
        match self {
            Self::Dir(root) => root.join(rel).is_file(),
            Self::Tar { files, .. } => files.contains_key(normalise(rel).as_str()),
        }
    }

    /// The bytes of the file `rel`; `field` names what refers to it, for the error.
    pub fn read(&self, rel: &str, field: &str) -> Result<Vec<u8>> {
        check_relative(rel).map_err(|m| BundleError::invalid("capture.json", field, m))?;
        match self {
            Self::Dir(root) => {
                let path = root.join(rel);
                std::fs::read(&path).map_err(|e| {
                    if e.kind() == std::io::ErrorKind::NotFound {
                        BundleError::invalid(
                            "capture.json",
                            field,
                            format!("\"{rel}\" not found in bundle {}", root.display()),
                        )
                    } else {
                        BundleError::io(path.display().to_string(), e)
                    }
                })
            }
            Self::Tar { path, files } => {
                files.get(normalise(rel).as_str()).cloned().ok_or_else(|| {
                    BundleError::invalid(
                        "capture.json",
                        field,
                        format!("\"{rel}\" not found in bundle {}", path.display()),
                    )
                })
            }
        }
    }
}

fn normalise(rel: &str) -> String {
    rel.trim_start_matches("./").replace("/./", "/")
}
