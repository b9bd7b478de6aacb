//! The agent's work: capture into the spool and, at the same time, upload from it; retry
//! with backoff through outages; resume from what ingest already holds; commit.

use std::collections::BTreeMap;
use std::time::Instant;

use tokio::sync::{mpsc, watch};
use tonic::Status;
use tracing::Instrument;

use crate::backoff::{Backoff, seed_of};
use crate::config::AgentConfig;
use crate::error::AgentError;
use crate::source::{CapturedFrame, Source};
use crate::spool::{SPOOL_FORMAT, Spool, SpoolManifest, SpooledFrame, SpooledScan};
use crate::upload::{IngestConnection, chunks_of, is_transient};

/// Where a scan stands, for progress bars.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Progress {
    /// The scan's key.
    pub key: String,
    /// Frames the scan has (or is to have).
    pub planned: u32,
    /// Frames in the spool.
    pub captured: u32,
    /// Frames ingest has acknowledged.
    pub uploaded: u32,
    /// Consecutive failures, while waiting to retry.
    pub failures: u32,
    /// True once committed.
    pub committed: bool,
}

/// What uploading one scan did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScanReport {
    /// The scan's idempotency key.
    pub idempotency_key: String,
    /// Its id at ingest.
    pub scan_id: i64,
    /// The queued train job.
    pub job_id: i64,
    /// Frames committed.
    pub frames: u32,
    /// Compressed bytes of those frames.
    pub payload_bytes: u64,
    /// Raw tap bytes of those frames (8 bytes a pixel).
    pub raw_bytes: u64,
    /// Frames ingest already held when sent (resumed uploads).
    pub duplicates: u32,
    /// Failed attempts that were retried.
    pub retries: u32,
    /// Wall time, seconds.
    pub seconds: f64,
    /// True when the capture had been cut short (the scan holds the frames captured).
    pub capture_cut: bool,
}

/// How far the capture of a scan has come.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CaptureState {
    captured: u32,
    done: bool,
}

/// The agent: its settings, spool and progress.
pub struct Agent {
    config: AgentConfig,
    spool: Spool,
    progress: watch::Sender<Progress>,
}

enum Attempt {
    Done(ScanReport),
    Failed { status: Status, progressed: bool },
}

impl Agent {
    /// Validates the settings and opens the spool.
    pub fn new(config: AgentConfig) -> Result<Self, AgentError> {
        config.validate().map_err(AgentError::Config)?;
        let spool = Spool::open(&config.spool_dir)?;
        Ok(Self {
            config,
            spool,
            progress: watch::channel(Progress::default()).0,
        })
    }

    /// Progress of the scan being worked on.
    pub fn progress(&self) -> watch::Receiver<Progress> {
        self.progress.subscribe()
    }

    /// The spool.
    pub fn spool(&self) -> &Spool {
        &self.spool
    }

    /// Uploads and commits every scan the spool still holds, oldest first. A scan whose
    /// capture was cut short is committed with the frames it has.
    pub async fn upload_pending(&self) -> Result<Vec<ScanReport>, AgentError> {
        let mut reports = Vec::new();
        for mut scan in self.spool.pending()? {
            let indices = scan.frame_indices()?;
            let contiguous = indices
                .iter()
                .enumerate()
                .take_while(|(i, k)| *i as u32 == **k)
                .count() as u32;
            let cut = scan.manifest().captured_frames.is_none();
            if cut {
                tracing::warn!(
                    key = %scan.manifest().idempotency_key,
                    frames = contiguous,
                    planned = scan.manifest().planned_frames,
                    "the capture of this scan was cut short; committing the frames it has"
                );
                scan.update(|m| m.captured_frames = Some(contiguous))?;
            }
            let captured = scan.manifest().captured_frames.unwrap_or(contiguous);
            if captured == 0 {
                tracing::warn!(key = %scan.manifest().idempotency_key, "no frames; skipped");
                continue;
            }
            let (_tx, rx) = watch::channel(CaptureState {
                captured,
                done: true,
            });
            let mut report = self.upload_scan(&mut scan, rx).await?;
            report.capture_cut = cut;
            reports.push(report);
        }
        Ok(reports)
    }

    /// Captures a scan from `source` into the spool under `key` while uploading it, then
    /// commits it.
    pub async fn capture_and_upload(
        &self,
        mut source: Source,
        source_name: &str,
        key: &str,
    ) -> Result<ScanReport, AgentError> {
        check_key(key)?;
        let planned = source.frame_count();
        let mut scan = self.spool.create_scan(SpoolManifest {
            format: SPOOL_FORMAT.into(),
            idempotency_key: key.into(),
            source: source_name.into(),
            sensor: source.sensor(),
            planned_frames: planned,
            captured_frames: None,
            scan_id: None,
            job_id: None,
        })?;
        let (tx, rx) = watch::channel(CaptureState {
            captured: 0,
            done: false,
        });
        let writer = scan.clone();
        let level = self.config.codec_level;
        let capture = tokio::spawn(
            async move {
                let mut n = 0u32;
                while let Some(frame) = source.next_frame().await? {
                    let w = writer.clone();
                    tokio::task::spawn_blocking(move || spool_frame(&w, frame, level))
                        .await
                        .map_err(|e| AgentError::Task(e.to_string()))??;
                    n += 1;
                    tx.send_replace(CaptureState {
                        captured: n,
                        done: false,
                    });
                }
                // The manifest has one writer, the upload: it records the count.
                tx.send_replace(CaptureState {
                    captured: n,
                    done: true,
                });
                Ok::<u32, AgentError>(n)
            }
            .instrument(tracing::info_span!("capture", key = %key)),
        );
        let uploaded = self.upload_scan(&mut scan, rx).await;
        let captured = capture.await.map_err(|e| AgentError::Task(e.to_string()))?;
        // A capture failure is the first thing to report: the upload stopped because of it,
        // and the scan stays in the spool as a capture cut short.
        let n = captured?;
        if scan.manifest().captured_frames.is_none() {
            // The upload gave up before the commit: the spool keeps the whole capture.
            scan.update(|m| m.captured_frames = Some(n))?;
        }
        uploaded
    }

    /// Uploads a spooled scan as its capture proceeds and commits it.
    async fn upload_scan(
        &self,
        scan: &mut SpooledScan,
        mut capture: watch::Receiver<CaptureState>,
    ) -> Result<ScanReport, AgentError> {
        let key = scan.manifest().idempotency_key.clone();
        let span = tracing::info_span!("upload", key = %key, scan_id = tracing::field::Empty);
        let started = Instant::now();
        let mut conn = IngestConnection::new(&self.config)?;
        let mut backoff = Backoff::new(self.config.retry.clone(), seed_of(&key));
        let mut retries = 0u32;
        let mut duplicates = 0u32;
        loop {
            let attempt = self
                .attempt(scan, &mut conn, &mut capture, &mut duplicates)
                .instrument(span.clone())
                .await?;
            match attempt {
                Attempt::Done(mut report) => {
                    report.retries = retries;
                    report.duplicates = duplicates;
                    report.seconds = started.elapsed().as_secs_f64();
                    return Ok(report);
                }
                Attempt::Failed { status, progressed } => {
                    if progressed {
                        backoff.succeeded();
                    }
                    retries += 1;
                    let Some(wait) = backoff.failed() else {
                        return Err(AgentError::GaveUp {
                            url: self.config.ingest_url.clone(),
                            key,
                            attempts: backoff.failures(),
                            last: format!("{:?}: {}", status.code(), status.message()),
                            spool: self.spool.dir().display().to_string(),
                        });
                    };
                    tracing::warn!(
                        parent: &span,
                        code = ?status.code(),
                        message = status.message(),
                        failures = backoff.failures(),
                        wait_ms = wait.as_millis() as u64,
                        "upload failed; retrying"
                    );
                    self.progress
                        .send_modify(|p| p.failures = backoff.failures());
                    tokio::time::sleep(wait).await;
                }
            }
        }
    }

    /// One attempt: open, list, stream what is missing, commit. Transient failures come back
    /// as [`Attempt::Failed`]; refusals as errors.
    async fn attempt(
        &self,
        scan: &mut SpooledScan,
        conn: &mut IngestConnection,
        capture: &mut watch::Receiver<CaptureState>,
        duplicates: &mut u32,
    ) -> Result<Attempt, AgentError> {
        let key = scan.manifest().idempotency_key.clone();
        let refused = |call: &'static str, s: Status| AgentError::Refused {
            call,
            key: key.clone(),
            code: s.code(),
            message: s.message().into(),
        };
        macro_rules! call {
            ($name:literal, $fut:expr, $progressed:expr) => {
                match $fut.await {
                    Ok(v) => v,
                    Err(s) if is_transient(s.code()) => {
                        return Ok(Attempt::Failed {
                            status: s,
                            progressed: $progressed,
                        });
                    }
                    Err(s) => return Err(refused($name, s)),
                }
            };
        }
        let scan_id = match scan.manifest().scan_id {
            Some(id) => id,
            None => {
                let sensor = scan.manifest().sensor.clone();
                let opened = call!("OpenScan", conn.open_scan(&key, &sensor), false);
                scan.update(|m| m.scan_id = Some(opened.scan_id))?;
                tracing::info!(
                    scan_id = opened.scan_id,
                    created = opened.created,
                    "scan opened"
                );
                opened.scan_id
            }
        };
        tracing::Span::current().record("scan_id", scan_id);
        let mut stored: BTreeMap<u32, String> =
            call!("ListFrames", conn.list_frames(scan_id), false);
        self.publish(scan, &capture.borrow(), stored.len() as u32);
        let mut progressed = false;
        loop {
            let state = *capture.borrow();
            if state.done && scan.manifest().captured_frames.is_none() {
                // The capture is whole: a restart from here is not a capture cut short.
                scan.update(|m| m.captured_frames = Some(state.captured))?;
            }
            let end = if state.done {
                state.captured
            } else {
                scan.manifest().planned_frames
            };
            let batch: Vec<u32> = (0..end)
                .filter(|i| !stored.contains_key(i))
                .take(self.config.frames_per_stream as usize)
                .collect();
            if batch.is_empty() {
                if state.done {
                    break;
                }
                // Everything captured so far is stored: wait for the next frame.
                if capture.changed().await.is_err() {
                    // The capture task ended without saying it was done: it failed.
                    return Err(AgentError::Task("the capture stopped".into()));
                }
                continue;
            }
            let (tx, rx) = mpsc::channel(4);
            let producer = tokio::spawn(send_frames(
                scan.clone(),
                scan_id,
                batch,
                capture.clone(),
                self.config.chunk_bytes,
                tx,
            ));
            let result = conn.upload(rx).await;
            let sent = producer
                .await
                .map_err(|e| AgentError::Task(e.to_string()))??;
            let response = match result {
                Ok(r) => r,
                Err(s) if is_transient(s.code()) => {
                    return Ok(Attempt::Failed {
                        status: s,
                        progressed,
                    });
                }
                Err(s) => return Err(refused("UploadFrames", s)),
            };
            for r in &response.frames {
                if r.code != 0 {
                    return Err(AgentError::FrameRefused {
                        key: key.clone(),
                        index: r.frame_index,
                        code: tonic::Code::from_i32(r.code),
                        message: r.message.clone(),
                    });
                }
                if let Some(sum) = sent.get(&r.frame_index) {
                    stored.insert(r.frame_index, sum.clone());
                }
                if r.duplicate {
                    *duplicates += 1;
                }
                progressed = true;
            }
            self.publish(scan, &capture.borrow(), stored.len() as u32);
        }
        // Everything is stored: check it is what the spool holds, then commit.
        let n = capture.borrow().captured;
        if scan.manifest().captured_frames.is_none() {
            scan.update(|m| m.captured_frames = Some(n))?;
        }
        let mut sums = Vec::with_capacity(n as usize);
        let mut payload_bytes = 0u64;
        for i in 0..n {
            // Headers only: payloads were checked when read to be sent, and ingest's checksums
            // are compared with the recorded ones.
            let (sha256, size) = scan.frame_checksum(i)?;
            if let Some(server) = stored.get(&i)
                && *server != sha256
            {
                return Err(AgentError::Mismatch {
                    key: key.clone(),
                    index: i,
                    server: server.clone(),
                    spooled: sha256,
                });
            }
            payload_bytes += size;
            sums.push(sha256);
        }
        let digest = nirf_tof::checksum::scan_digest(sums.iter().map(String::as_str));
        let committed = call!("CommitScan", conn.commit(scan_id, n, digest), progressed);
        scan.update(|m| m.job_id = Some(committed.job_id))?;
        tracing::info!(
            scan_id,
            job_id = committed.job_id,
            frames = n,
            "scan committed"
        );
        if !self.config.keep_spool {
            scan.remove_frames()?;
        }
        self.progress.send_modify(|p| p.committed = true);
        let sensor = &scan.manifest().sensor;
        Ok(Attempt::Done(ScanReport {
            idempotency_key: key,
            scan_id,
            job_id: committed.job_id,
            frames: n,
            payload_bytes,
            raw_bytes: u64::from(n) * u64::from(sensor.width) * u64::from(sensor.height) * 8,
            duplicates: 0,
            retries: 0,
            seconds: 0.0,
            capture_cut: false,
        }))
    }

    fn publish(&self, scan: &SpooledScan, state: &CaptureState, uploaded: u32) {
        let m = scan.manifest();
        self.progress.send_replace(Progress {
            key: m.idempotency_key.clone(),
            planned: if state.done {
                state.captured
            } else {
                m.planned_frames
            },
            captured: state.captured,
            uploaded,
            failures: 0,
            committed: false,
        });
    }
}

/// Encodes a frame and writes it to the spool.
fn spool_frame(scan: &SpooledScan, frame: CapturedFrame, level: i32) -> Result<(), AgentError> {
    let payload = nirf_tof::codec::encode(&frame.taps, level).map_err(|e| AgentError::Encode {
        index: frame.index,
        message: e.to_string(),
    })?;
    scan.write_frame(&SpooledFrame {
        index: frame.index,
        time_s: frame.time_s,
        pose: frame.pose,
        sha256: nirf_tof::checksum::payload_checksum(&payload),
        payload,
    })?;
    Ok(())
}

/// Streams the frames of `batch` from the spool as they are captured; returns the checksums
/// of the frames sent. Stops early when the capture ends before a frame of the batch.
async fn send_frames(
    scan: SpooledScan,
    scan_id: i64,
    batch: Vec<u32>,
    mut capture: watch::Receiver<CaptureState>,
    chunk_bytes: usize,
    tx: mpsc::Sender<nirf_rpc::v1::FrameChunk>,
) -> Result<BTreeMap<u32, String>, AgentError> {
    let mut sent = BTreeMap::new();
    for index in batch {
        loop {
            let s = *capture.borrow();
            if s.captured > index {
                break;
            }
            if s.done || capture.changed().await.is_err() {
                return Ok(sent);
            }
        }
        let s = scan.clone();
        let frame = tokio::task::spawn_blocking(move || s.read_frame(index))
            .await
            .map_err(|e| AgentError::Task(e.to_string()))??;
        for chunk in chunks_of(scan_id, &frame, chunk_bytes) {
            if tx.send(chunk).await.is_err() {
                // The call ended (the connection broke); the caller sees its status.
                return Ok(sent);
            }
        }
        sent.insert(index, frame.sha256);
    }
    Ok(sent)
}

/// Checks an idempotency key: 1 to 128 characters of letters, digits, `-`, `_` and `.`
/// (it names a spool directory too).
pub fn check_key(key: &str) -> Result<(), AgentError> {
    let ok = (1..=128).contains(&key.len())
        && key
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
        && !key.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(AgentError::Config(format!(
            "scan key {key:?}: expected 1 to 128 letters, digits, '-', '_' or '.', not starting with '.'"
        )))
    }
}
