//! The local spool: every captured frame is written to disk (and synced) before it is
//! uploaded, so a power cut or an outage of ingest loses nothing. A later run of the agent
//! finds the scans the spool still holds and uploads them first.
//!
//! Layout of a spool directory:
//! - `<key>/scan.json`: the scan's [`SpoolManifest`] (format `nirf-spool/1`);
//! - `<key>/frames/<index:08>.frame`: one frame, `NIRFSPF1`, then the index (`u32`), the time
//!   (`f64`), a pose flag (`u8`) and, when set, the position and quaternion (7 `f64`), the hex
//!   SHA-256 of the payload (64 bytes), the payload's length (`u32`) and the `nirf-taps/1`
//!   payload; all little-endian.
//!
//! Files are written to a temporary name, synced and renamed, so a frame file is whole or
//! absent; reading checks the checksum, so a damaged one is named rather than uploaded.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use nirf_tof::Pose;
use serde::{Deserialize, Serialize};

use crate::source::SensorDescription;

/// The spool manifest's format name.
pub const SPOOL_FORMAT: &str = "nirf-spool/1";

const FRAME_MAGIC: &[u8; 8] = b"NIRFSPF1";

/// Why the spool could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    /// A file could not be read or written.
    #[error("spool {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A scan key is already in the spool.
    #[error("spool {path}: scan key {key:?} was already used here; choose another key")]
    Exists {
        /// The key.
        key: String,
        /// Its directory.
        path: String,
    },
    /// A spool file is damaged.
    #[error("spool {path}: {message}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SpoolError + '_ {
    move |source| SpoolError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A scan as the spool keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpoolManifest {
    /// Always [`SPOOL_FORMAT`].
    pub format: String,
    /// The idempotency key the scan is opened with (also the directory's name).
    pub idempotency_key: String,
    /// The source it was captured from.
    pub source: String,
    /// The sensor.
    pub sensor: SensorDescription,
    /// Frames the capture was to take.
    pub planned_frames: u32,
    /// Frames captured, once the capture has ended (cleanly or not).
    pub captured_frames: Option<u32>,
    /// The scan's id at ingest, once opened.
    pub scan_id: Option<i64>,
    /// The train job queued by the commit, once committed.
    pub job_id: Option<i64>,
}

/// One spooled frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SpooledFrame {
    /// 0-based index.
    pub index: u32,
    /// Seconds from the scan's start.
    pub time_s: f64,
    /// The pose, when tracked.
    pub pose: Option<Pose>,
    /// Hex SHA-256 of `payload`.
    pub sha256: String,
    /// The `nirf-taps/1` payload.
    pub payload: Vec<u8>,
}

/// A spool directory.
#[derive(Debug, Clone)]
pub struct Spool {
    dir: PathBuf,
}

/// One scan in the spool.
#[derive(Debug, Clone)]
pub struct SpooledScan {
    dir: PathBuf,
    manifest: SpoolManifest,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SpoolError> {
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    // A name of its own per write, so no two writes share a temporary file.
    let tmp = path.with_extension(format!("tmp-{}-{n}", std::process::id()));
    let mut f = fs::File::create(&tmp).map_err(io(&tmp))?;
    f.write_all(bytes).map_err(io(&tmp))?;
    f.sync_all().map_err(io(&tmp))?;
    drop(f);
    fs::rename(&tmp, path).map_err(io(path))?;
    if let Some(parent) = path.parent()
        && let Ok(d) = fs::File::open(parent)
    {
        // Makes the rename durable; not every platform can sync a directory.
        let _ = d.sync_all();
    }
    Ok(())
}

impl Spool {
    /// Opens (creating) a spool directory.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, SpoolError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(Self { dir })
    }

    /// Its directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Starts a scan in the spool.
    pub fn create_scan(&self, manifest: SpoolManifest) -> Result<SpooledScan, SpoolError> {
        let dir = self.dir.join(&manifest.idempotency_key);
        if dir.join("scan.json").exists() {
            return Err(SpoolError::Exists {
                key: manifest.idempotency_key,
                path: dir.display().to_string(),
            });
        }
        let frames = dir.join("frames");
        fs::create_dir_all(&frames).map_err(io(&frames))?;
        let scan = SpooledScan { dir, manifest };
        scan.save()?;
        Ok(scan)
    }

    /// The scans not yet committed, oldest key first.
    pub fn pending(&self) -> Result<Vec<SpooledScan>, SpoolError> {
        let mut out = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let entry = entry.map_err(io(&self.dir))?;
            let path = entry.path();
            if path.join("scan.json").is_file() {
                let scan = SpooledScan::open(&path)?;
                if scan.manifest.job_id.is_none() {
                    out.push(scan);
                }
            }
        }
        out.sort_by(|a, b| a.manifest.idempotency_key.cmp(&b.manifest.idempotency_key));
        Ok(out)
    }
}

impl SpooledScan {
    /// Opens a scan directory.
    pub fn open(dir: &Path) -> Result<Self, SpoolError> {
        let path = dir.join("scan.json");
        let bytes = fs::read(&path).map_err(io(&path))?;
        let manifest: SpoolManifest =
            serde_json::from_slice(&bytes).map_err(|e| SpoolError::Corrupt {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        if manifest.format != SPOOL_FORMAT {
            return Err(SpoolError::Corrupt {
                path: path.display().to_string(),
                message: format!("format {:?}, expected {SPOOL_FORMAT:?}", manifest.format),
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// Its manifest.
    pub fn manifest(&self) -> &SpoolManifest {
        &self.manifest
    }

    /// Its directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Changes the manifest and writes it.
    pub fn update(&mut self, f: impl FnOnce(&mut SpoolManifest)) -> Result<(), SpoolError> {
        f(&mut self.manifest);
        self.save()
    }

    fn save(&self) -> Result<(), SpoolError> {
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| SpoolError::Corrupt {
            path: self.dir.display().to_string(),
            message: e.to_string(),
        })?;
        write_atomic(&self.dir.join("scan.json"), &json)
    }

    fn frame_path(&self, index: u32) -> PathBuf {
        self.dir.join("frames").join(format!("{index:08}.frame"))
    }

    /// Writes a frame (whole or not at all) and syncs it.
    pub fn write_frame(&self, frame: &SpooledFrame) -> Result<(), SpoolError> {
        let mut b = Vec::with_capacity(frame.payload.len() + 160);
        b.extend_from_slice(FRAME_MAGIC);
        b.extend_from_slice(&frame.index.to_le_bytes());
        b.extend_from_slice(&frame.time_s.to_le_bytes());
        match &frame.pose {
            Some(p) => {
                b.push(1);
                for v in p.position_m.iter().chain(&p.orientation_xyzw) {
                    b.extend_from_slice(&v.to_le_bytes());
                }
            }
            None => b.push(0),
        }
        b.extend_from_slice(frame.sha256.as_bytes());
        let len = u32::try_from(frame.payload.len()).map_err(|_| SpoolError::Corrupt {
            path: self.frame_path(frame.index).display().to_string(),
            message: format!("payload of {} bytes exceeds 4 GiB", frame.payload.len()),
        })?;
        b.extend_from_slice(&len.to_le_bytes());
        b.extend_from_slice(&frame.payload);
        write_atomic(&self.frame_path(frame.index), &b)
    }

    /// Reads a frame back, checking its layout and checksum.
    pub fn read_frame(&self, index: u32) -> Result<SpooledFrame, SpoolError> {
        let path = self.frame_path(index);
        let b = fs::read(&path).map_err(io(&path))?;
        let corrupt = corrupt_at(&path);
        let h = parse_header(&b, b.len() as u64, index, &corrupt)?;
        let payload = b[h.header_len..].to_vec();
        let actual = nirf_tof::checksum::payload_checksum(&payload);
        if actual != h.sha256 {
            return Err(corrupt(format!(
                "payload checksum {actual}, the file records {}",
                h.sha256
            )));
        }
        Ok(SpooledFrame {
            index,
            time_s: h.time_s,
            pose: h.pose,
            sha256: h.sha256,
            payload,
        })
    }

    /// A frame's recorded checksum and payload size, from its header alone (the payload is
    /// not read; [`read_frame`](Self::read_frame) checks it when the frame is sent).
    pub fn frame_checksum(&self, index: u32) -> Result<(String, u64), SpoolError> {
        use std::io::Read;
        let path = self.frame_path(index);
        let f = fs::File::open(&path).map_err(io(&path))?;
        let file_len = f.metadata().map_err(io(&path))?.len();
        let mut head = Vec::with_capacity(MAX_HEADER_BYTES);
        f.take(MAX_HEADER_BYTES as u64)
            .read_to_end(&mut head)
            .map_err(io(&path))?;
        let h = parse_header(&head, file_len, index, &corrupt_at(&path))?;
        Ok((h.sha256, file_len - h.header_len as u64))
    }

    /// Indices of the frames on disk, ascending.
    pub fn frame_indices(&self) -> Result<Vec<u32>, SpoolError> {
        let dir = self.dir.join("frames");
        let mut out = Vec::new();
        for entry in fs::read_dir(&dir).map_err(io(&dir))? {
            let name = entry.map_err(io(&dir))?.file_name();
            let name = name.to_string_lossy();
            if let Some(i) = name
                .strip_suffix(".frame")
                .and_then(|s| s.parse::<u32>().ok())
            {
                out.push(i);
            }
        }
        out.sort_unstable();
        Ok(out)
    }

    /// Deletes the frame files (after the commit, when the spool is not kept).
    pub fn remove_frames(&self) -> Result<(), SpoolError> {
        let dir = self.dir.join("frames");
        fs::remove_dir_all(&dir).map_err(io(&dir))
    }
}

/// The longest frame header: magic, index, time, pose flag, pose, checksum, length.
const MAX_HEADER_BYTES: usize = 8 + 4 + 8 + 1 + 7 * 8 + 64 + 4;

/// A frame file's header.
struct FrameHeader {
    time_s: f64,
    pose: Option<Pose>,
    sha256: String,
    header_len: usize,
}

fn corrupt_at(path: &Path) -> impl Fn(String) -> SpoolError + '_ {
    move |message| SpoolError::Corrupt {
        path: path.display().to_string(),
        message,
    }
}

/// Parses the header at the start of `b` (a file of `file_len` bytes) and checks that the
/// payload it declares fills the rest of the file exactly.
fn parse_header(
    b: &[u8],
    file_len: u64,
    index: u32,
    corrupt: &dyn Fn(String) -> SpoolError,
) -> Result<FrameHeader, SpoolError> {
    let mut r = Reader { b, at: 0 };
    let short = || corrupt(format!("truncated at {file_len} bytes"));
    if r.take(8).ok_or_else(short)? != FRAME_MAGIC {
        return Err(corrupt("not a spooled frame (bad magic)".into()));
    }
    let got_index = u32::from_le_bytes(r.array().ok_or_else(short)?);
    if got_index != index {
        return Err(corrupt(format!(
            "holds frame {got_index}, expected {index}"
        )));
    }
    let time_s = f64::from_le_bytes(r.array().ok_or_else(short)?);
    let pose = match r.take(1).ok_or_else(short)?[0] {
        0 => None,
        1 => {
            let mut v = [0f64; 7];
            for x in &mut v {
                *x = f64::from_le_bytes(r.array().ok_or_else(short)?);
            }
            Some(Pose {
                position_m: [v[0], v[1], v[2]],
                orientation_xyzw: [v[3], v[4], v[5], v[6]],
            })
        }
        f => return Err(corrupt(format!("pose flag {f}, expected 0 or 1"))),
    };
    let sha256 = String::from_utf8(r.take(64).ok_or_else(short)?.to_vec())
        .map_err(|_| corrupt("checksum is not text".into()))?;
    let len = u64::from(u32::from_le_bytes(r.array().ok_or_else(short)?));
    let end = r.at as u64 + len;
    if end > file_len {
        return Err(short());
    }
    if end < file_len {
        return Err(corrupt(format!(
            "{} bytes after the payload",
            file_len - end
        )));
    }
    Ok(FrameHeader {
        time_s,
        pose,
        sha256,
        header_len: r.at,
    })
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }

    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N).and_then(|s| s.try_into().ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(key: &str) -> SpoolManifest {
        SpoolManifest {
            format: SPOOL_FORMAT.into(),
            idempotency_key: key.into(),
            source: "sim:axon40".into(),
            sensor: SensorDescription::of_spec(&nirf_tof::SensorSpec::nimbus_3d()),
            planned_frames: 2,
            captured_frames: None,
            scan_id: None,
            job_id: None,
        }
    }

    fn frame(index: u32, pose: bool) -> SpooledFrame {
        let payload: Vec<u8> = (0..1000u32).map(|i| (i * 7 + index) as u8).collect();
        SpooledFrame {
            index,
            time_s: f64::from(index) / 30.0,
            pose: pose.then(|| Pose {
                position_m: [0.1, -0.2, 0.5],
                orientation_xyzw: [0.0, 0.0, 0.6, 0.8],
            }),
            sha256: nirf_tof::checksum::payload_checksum(&payload),
            payload,
        }
    }

    #[test]
    fn frames_round_trip_and_damage_is_named() {
        let dir = tempfile::tempdir().expect("tmp");
        let spool = Spool::open(dir.path()).expect("spool");
        let mut scan = spool.create_scan(manifest("k1")).expect("scan");
        let again = spool
            .create_scan(manifest("k1"))
            .expect_err("a key is used once");
        assert!(again.to_string().contains("already used"), "{again}");
        scan.write_frame(&frame(0, true)).expect("write");
        scan.write_frame(&frame(1, false)).expect("write");
        assert_eq!(scan.read_frame(0).expect("read"), frame(0, true));
        assert_eq!(scan.read_frame(1).expect("read"), frame(1, false));
        assert_eq!(scan.frame_indices().expect("list"), vec![0, 1]);
        let f0 = frame(0, true);
        assert_eq!(
            scan.frame_checksum(0).expect("header"),
            (f0.sha256.clone(), f0.payload.len() as u64)
        );

        let path = scan.frame_path(1);
        let mut bytes = fs::read(&path).expect("bytes");
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        fs::write(&path, &bytes).expect("damage");
        let err = scan.read_frame(1).expect_err("flipped bit");
        assert!(err.to_string().contains("payload checksum"), "{err}");
        bytes.truncate(40);
        fs::write(&path, &bytes).expect("truncate");
        let err = scan.read_frame(1).expect_err("truncated");
        assert!(err.to_string().contains("truncated at 40 bytes"), "{err}");
        let err = scan.frame_checksum(1).expect_err("truncated header");
        assert!(err.to_string().contains("truncated at 40 bytes"), "{err}");
        let err = scan.read_frame(5).expect_err("missing");
        assert!(err.to_string().contains("00000005.frame"), "{err}");

        // Pending until committed; a reopened spool sees the same scan.
        assert_eq!(spool.pending().expect("pending").len(), 1);
        scan.update(|m| m.job_id = Some(9)).expect("commit");
        let reopened = Spool::open(dir.path()).expect("reopen");
        assert!(reopened.pending().expect("pending").is_empty());
        assert_eq!(
            SpooledScan::open(scan.dir())
                .expect("open")
                .manifest()
                .job_id,
            Some(9)
        );
    }
}
