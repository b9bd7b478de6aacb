//! The `nirf.v1.Ingest` service.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use bytes::Bytes;
use futures_util::StreamExt;
use futures_util::stream::FuturesOrdered;
use nirf_rpc::v1::ingest_server::Ingest;
use nirf_rpc::v1::{
    CommitScanRequest, CommitScanResponse, FrameChunk, FrameResult, ListFramesRequest,
    ListFramesResponse, OpenScanRequest, OpenScanResponse, ScanStatusRequest, ScanStatusResponse,
    UploadFramesResponse,
};
use nirf_store::model::{FrameInsert, FrameRecord, NewScan, payload_checksum};
use nirf_store::{
    FrameObjects, Principal, PutOutcome, ScanRepository, SqlStore, Subject, TenancyRepository,
};
use nirf_tof::codec::{self, CODEC_NAME, CodecLimits};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::{Request, Response, Status, Streaming};

use crate::config::{IngestConfig, PayloadCheck};
use crate::metrics::IngestMetrics;
use crate::status::{code_number, codec_status, store_status};

/// Frames of one upload stream checked and stored at once while the next ones arrive.
const FRAMES_IN_FLIGHT: usize = 4;

/// Frame rows recorded per transaction: placed frames wait for this many, so one commit and
/// one advance of the audit chain serve them all. The stream's response, which acknowledges
/// its frames, comes after the last batch anyway.
const ROWS_PER_BATCH: usize = 16;

/// How long a placed frame's row waits for the batch to fill: a client sending faster than
/// frames are stored fills batches; a slower one (a sensor capturing live) gets each row
/// recorded within this time, so a cut connection finds its complete frames listed.
const ROWS_WAIT: std::time::Duration = std::time::Duration::from_millis(5);

/// Devices with no open stream whose entries the stream table keeps before it trims them.
const IDLE_DEVICES_KEPT: usize = 1024;

/// Drops the entries of devices with no open stream (nobody else holds their semaphore) once
/// the table has more than `keep`; a device's next stream starts a fresh entry.
fn trim_idle_devices(map: &mut HashMap<i64, Arc<Semaphore>>, keep: usize) {
    if map.len() > keep {
        map.retain(|_, sem| Arc::strong_count(sem) > 1);
    }
}

/// The service's state, shared by all calls.
pub struct IngestService {
    store: SqlStore,
    objects: FrameObjects,
    config: IngestConfig,
    metrics: Arc<IngestMetrics>,
    device_streams: Mutex<HashMap<i64, Arc<Semaphore>>>,
}

/// The sensor shape frames of a scan must have.
struct SensorShape {
    width: u32,
    height: u32,
    full_scale: u16,
}

fn sensor_shape(scan: &nirf_store::model::Scan) -> Result<SensorShape, Status> {
    let s = &scan.sensor;
    let get = |k: &str| s.get(k).and_then(serde_json::Value::as_u64);
    match (get("width"), get("height"), get("full_scale")) {
        (Some(w), Some(h), Some(f)) => Ok(SensorShape {
            width: w as u32,
            height: h as u32,
            full_scale: f as u16,
        }),
        _ => Err(Status::internal(format!(
            "scan {} has no sensor shape",
            scan.id
        ))),
    }
}

/// One frame being received.
struct PendingFrame {
    index: u32,
    time_s: f64,
    pose: Option<serde_json::Value>,
    codec: String,
    declared: u64,
    data: Vec<u8>,
    /// Set once the frame is known bad; its remaining chunks are skipped.
    refused: Option<Status>,
    started: Instant,
}

/// A frame checked and in the object store, its row not yet recorded.
struct Placed {
    /// Its place among the stream's results.
    slot: usize,
    record: FrameRecord,
    size: u64,
    started: Instant,
}

impl Placed {
    /// The frame's index (checked against the scan's limit when its first chunk came).
    fn index(&self) -> u32 {
        self.record.frame_index as u32
    }
}

impl IngestService {
    /// A service over `store` and `objects`.
    pub fn new(
        store: SqlStore,
        objects: FrameObjects,
        config: IngestConfig,
        metrics: Arc<IngestMetrics>,
    ) -> Self {
        IngestService {
            store,
            objects,
            config,
            metrics,
            device_streams: Mutex::new(HashMap::new()),
        }
    }

    /// The principal of a call's bearer token.
    async fn principal<T>(&self, req: &Request<T>) -> Result<Principal, Status> {
        let refuse = |m: &str| {
            IngestMetrics::inc(&self.metrics.auth_refused);
            Status::unauthenticated(m.to_string())
        };
        let header = req
            .metadata()
            .get("authorization")
            .ok_or_else(|| refuse("missing authorization metadata: expected Bearer <token>"))?;
        let text = header
            .to_str()
            .map_err(|_| refuse("authorization metadata is not ASCII"))?;
        let token = text
            .strip_prefix("Bearer ")
            .ok_or_else(|| refuse("authorization metadata: expected Bearer <token>"))?;
        self.store.authenticate(token).await.map_err(|e| {
            IngestMetrics::inc(&self.metrics.auth_refused);
            store_status(e)
        })
    }

    fn device_permit(&self, p: &Principal) -> Result<OwnedSemaphorePermit, Status> {
        let Subject::Device { device_id, .. } = p.subject else {
            return Err(Status::permission_denied(format!(
                "{} is not a device",
                p.actor()
            )));
        };
        let sem = {
            let mut map = self
                .device_streams
                .lock()
                .map_err(|_| Status::internal("stream table poisoned"))?;
            trim_idle_devices(&mut map, IDLE_DEVICES_KEPT);
            map.entry(device_id)
                .or_insert_with(|| Arc::new(Semaphore::new(self.config.streams_per_device)))
                .clone()
        };
        sem.try_acquire_owned().map_err(|_| {
            IngestMetrics::inc(&self.metrics.streams_refused);
            Status::resource_exhausted(format!(
                "device {device_id} already has {} upload streams open",
                self.config.streams_per_device
            ))
        })
    }

    /// The result of a refused frame, counted and logged.
    fn refused(&self, scan_id: i64, index: u32, status: &Status) -> FrameResult {
        IngestMetrics::inc(&self.metrics.frames_refused);
        tracing::warn!(scan_id, frame = index, code = ?status.code(), message = status.message(), "frame refused");
        FrameResult {
            frame_index: index,
            code: code_number(status.code()),
            message: status.message().to_string(),
            duplicate: false,
        }
    }

    /// Takes a finished frame: a refused one gets its result now, a placed one joins the
    /// batch of rows to record.
    fn take_placed(
        &self,
        scan_id: i64,
        placed: Result<(FrameRecord, u64, Instant), (u32, Status)>,
        results: &mut Vec<Option<FrameResult>>,
        batch: &mut Vec<Placed>,
    ) {
        let slot = results.len();
        match placed {
            Ok((record, size, started)) => {
                results.push(None);
                batch.push(Placed {
                    slot,
                    record,
                    size,
                    started,
                });
            }
            Err((index, status)) => results.push(Some(self.refused(scan_id, index, &status))),
        }
    }

    /// Records the rows of placed frames in one transaction and fills in their results.
    async fn record_rows(
        &self,
        p: &Principal,
        scan_id: i64,
        batch: &mut Vec<Placed>,
        results: &mut [Option<FrameResult>],
    ) {
        if batch.is_empty() {
            return;
        }
        let placed = std::mem::take(batch);
        let records: Vec<FrameRecord> = placed.iter().map(|f| f.record.clone()).collect();
        let outcomes = match self.store.record_frames(p, &records).await {
            Ok(outcomes) => outcomes,
            Err(e) => {
                let status = store_status(e);
                for f in &placed {
                    results[f.slot] = Some(self.refused(scan_id, f.index(), &status));
                }
                return;
            }
        };
        let m = &self.metrics;
        for (f, outcome) in placed.into_iter().zip(outcomes) {
            let result = match outcome {
                Ok(insert) => {
                    let duplicate = insert == FrameInsert::Duplicate;
                    if duplicate {
                        IngestMetrics::inc(&m.frames_duplicate);
                    } else {
                        IngestMetrics::inc(&m.frames_stored);
                        m.bytes_stored
                            .fetch_add(f.size, std::sync::atomic::Ordering::Relaxed);
                        m.frame_latency_us_sum.fetch_add(
                            f.started.elapsed().as_micros() as u64,
                            std::sync::atomic::Ordering::Relaxed,
                        );
                    }
                    FrameResult {
                        frame_index: f.index(),
                        code: 0,
                        message: String::new(),
                        duplicate,
                    }
                }
                Err(nirf_store::StoreError::Conflict(msg)) => self.refused(
                    scan_id,
                    f.index(),
                    &Status::already_exists(format!("frame {}: {msg}", f.index())),
                ),
                Err(e) => self.refused(scan_id, f.index(), &store_status(e)),
            };
            results[f.slot] = Some(result);
        }
    }

    /// Checks one complete frame and puts its payload in the object store; its row is
    /// recorded with the next batch ([`IngestService::record_rows`]).
    async fn place_frame(
        &self,
        p: &Principal,
        scan_id: i64,
        shape: &SensorShape,
        mut frame: PendingFrame,
        sha256: String,
    ) -> Result<(FrameRecord, u64, Instant), (u32, Status)> {
        let index = frame.index;
        let refuse = |status: Status| (index, status);
        if let Some(status) = frame.refused {
            return Err(refuse(status));
        }
        if frame.data.len() as u64 != frame.declared {
            return Err(refuse(Status::invalid_argument(format!(
                "frame {index}: received {} bytes, frame_size declares {}",
                frame.data.len(),
                frame.declared
            ))));
        }
        // Checksum and payload check (CPU work, about 2 ms a frame to decode) off the async
        // threads.
        let (width, height, full_scale) = (shape.width, shape.height, shape.full_scale);
        let check = self.config.payload_check;
        let data = std::mem::take(&mut frame.data);
        let (data, actual) = tokio::task::spawn_blocking(move || {
            let actual = payload_checksum(&data);
            if !actual.eq_ignore_ascii_case(&sha256) {
                return Err(Status::data_loss(format!(
                    "frame {index}: sha256 is {actual}, the upload declares {sha256}"
                )));
            }
            let limits = CodecLimits::default();
            let refused = |e: codec::CodecError| {
                let s = codec_status(&e);
                Status::new(s.code(), format!("frame {index}: {}", s.message()))
            };
            let frame_scale = match check {
                PayloadCheck::Decode => {
                    codec::decode_for_sensor(&data, width, height, &limits)
                        .map_err(refused)?
                        .full_scale
                }
                PayloadCheck::Header => {
                    codec::check_for_sensor(&data, width, height, &limits)
                        .map_err(refused)?
                        .full_scale
                }
            };
            if frame_scale != full_scale {
                return Err(Status::invalid_argument(format!(
                    "frame {index}: full scale {frame_scale}, the sensor's is {full_scale}"
                )));
            }
            Ok((data, actual))
        })
        .await
        .map_err(|e| refuse(Status::internal(format!("frame {index}: check task: {e}"))))?
        .map_err(refuse)?;
        let size = data.len() as u64;
        let key = FrameObjects::frame_key(p.tenant_id, scan_id, i64::from(index));
        // The payload moves into the object store; it is not copied.
        match self.objects.put_once(&key, Bytes::from(data)).await {
            Ok(PutOutcome::Created | PutOutcome::AlreadyPresent) => {}
            Err(nirf_store::StoreError::Conflict(m)) => {
                return Err(refuse(Status::already_exists(format!(
                    "frame {index}: {m}"
                ))));
            }
            Err(e) => return Err(refuse(store_status(e))),
        }
        let record = FrameRecord {
            scan_id,
            frame_index: i64::from(index),
            time_s: frame.time_s,
            pose: frame.pose,
            object_key: key,
            size_bytes: size as i64,
            checksum: actual,
            codec: frame.codec,
        };
        Ok((record, size, frame.started))
    }

    /// The scan a stream's first chunk names: visible to the device and still open.
    async fn scan_for_upload(
        &self,
        p: &Principal,
        scan_id: i64,
    ) -> Result<(i64, SensorShape), Status> {
        let s = self.store.scan(p, scan_id).await.map_err(store_status)?;
        if s.state != nirf_store::model::ScanState::Open {
            return Err(Status::failed_precondition(format!(
                "scan {} is {}: frames are accepted only while it is open",
                s.id,
                s.state.as_str()
            )));
        }
        Ok((s.id, sensor_shape(&s)?))
    }

    /// Starts a frame from its first chunk.
    fn begin_frame(&self, c: &FrameChunk) -> PendingFrame {
        let mut refused = None;
        if c.frame_index >= self.config.max_frames {
            refused = Some(Status::invalid_argument(format!(
                "frame {}: index is at or above the limit of {}",
                c.frame_index, self.config.max_frames
            )));
        } else if c.codec != CODEC_NAME {
            refused = Some(Status::invalid_argument(format!(
                "frame {}: codec {:?}, expected {CODEC_NAME}",
                c.frame_index, c.codec
            )));
        } else if c.frame_size == 0 || c.frame_size > self.config.max_frame_bytes {
            refused = Some(Status::invalid_argument(format!(
                "frame {}: frame_size {} bytes, expected 1 to {}",
                c.frame_index, c.frame_size, self.config.max_frame_bytes
            )));
        } else if !c.time_s.is_finite() {
            refused = Some(Status::invalid_argument(format!(
                "frame {}: time_s is not finite",
                c.frame_index
            )));
        }
        let pose = match &c.pose {
            Some(p) if p.rotation.len() == 9 && p.translation.len() == 3 => {
                Some(serde_json::json!({ "rotation": p.rotation, "translation": p.translation }))
            }
            Some(p) => {
                refused = refused.or(Some(Status::invalid_argument(format!(
                    "frame {}: pose has {} rotation and {} translation values, expected 9 and 3",
                    c.frame_index,
                    p.rotation.len(),
                    p.translation.len()
                ))));
                None
            }
            None => None,
        };
        PendingFrame {
            index: c.frame_index,
            time_s: c.time_s,
            pose,
            codec: c.codec.clone(),
            declared: c.frame_size,
            data: Vec::with_capacity(if refused.is_none() {
                c.frame_size as usize
            } else {
                0
            }),
            refused,
            started: Instant::now(),
        }
    }
}

fn sensor_json(s: &nirf_rpc::v1::SensorInfo) -> Result<serde_json::Value, Status> {
    let bad = |m: String| Err(Status::invalid_argument(format!("sensor: {m}")));
    if !(1..=4096).contains(&s.width) || !(1..=4096).contains(&s.height) {
        return bad(format!(
            "{} x {} pixels, expected 1 to 4096 each",
            s.width, s.height
        ));
    }
    if !(1..=u32::from(u16::MAX)).contains(&s.full_scale) {
        return bad(format!("full_scale {}, expected 1 to 65535", s.full_scale));
    }
    if !(s.modulation_hz.is_finite() && s.modulation_hz > 0.0) {
        return bad(format!(
            "modulation_hz {}, expected a positive frequency",
            s.modulation_hz
        ));
    }
    if s.model.is_empty() || s.model.len() > 64 {
        return bad("model: expected 1 to 64 characters".into());
    }
    let mut sensor = serde_json::json!({
        "model": s.model,
        "width": s.width,
        "height": s.height,
        "modulation_hz": s.modulation_hz,
        "full_scale": s.full_scale,
        "fov_deg": s.fov_deg,
    });
    if let Some(k) = &s.intrinsics {
        let focal = |v: f64| v.is_finite() && v > 0.0;
        if !focal(k.fx) || !focal(k.fy) {
            return bad(format!(
                "intrinsics: focal lengths fx {} and fy {}, expected positive pixels",
                k.fx, k.fy
            ));
        }
        let inside = |v: f64, size: u32| v.is_finite() && (0.0..=f64::from(size)).contains(&v);
        if !inside(k.cx, s.width) || !inside(k.cy, s.height) {
            return bad(format!(
                "intrinsics: principal point ({}, {}), expected inside the {} x {} image",
                k.cx, k.cy, s.width, s.height
            ));
        }
        sensor["intrinsics"] =
            serde_json::json!({ "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy });
    } else if !(s.fov_deg.is_finite() && s.fov_deg > 0.0 && s.fov_deg < 180.0) {
        return bad(format!(
            "fov_deg {}, expected 0 to 180 degrees when no intrinsics are given",
            s.fov_deg
        ));
    }
    Ok(sensor)
}

#[tonic::async_trait]
impl Ingest for IngestService {
    async fn open_scan(
        &self,
        req: Request<OpenScanRequest>,
    ) -> Result<Response<OpenScanResponse>, Status> {
        let p = self.principal(&req).await?;
        let r = req.into_inner();
        let sensor = sensor_json(
            r.sensor
                .as_ref()
                .ok_or_else(|| Status::invalid_argument("sensor: missing"))?,
        )?;
        let (scan, created) = self
            .store
            .open_scan(
                &p,
                &NewScan {
                    idempotency_key: r.idempotency_key,
                    sensor,
                },
            )
            .await
            .map_err(store_status)?;
        tracing::info!(scan_id = scan.id, created, actor = %p.actor(), "scan opened");
        Ok(Response::new(OpenScanResponse {
            scan_id: scan.id,
            created,
        }))
    }

    async fn upload_frames(
        &self,
        req: Request<Streaming<FrameChunk>>,
    ) -> Result<Response<UploadFramesResponse>, Status> {
        let p = self.principal(&req).await?;
        let _permit = self.device_permit(&p)?;
        let mut stream = req.into_inner();
        let Some(first) = stream.message().await? else {
            return Ok(Response::new(UploadFramesResponse::default()));
        };
        let (scan_id, shape) = self.scan_for_upload(&p, first.scan_id).await?;
        let mut results: Vec<Option<FrameResult>> = Vec::new();
        let mut batch: Vec<Placed> = Vec::new();
        // When the rows waiting in `batch` are recorded even if it is not full.
        let mut flush_at: Option<tokio::time::Instant> = None;
        // Frames are checked and placed in the object store while the next ones arrive, a
        // few at a time; their rows are recorded in batches; all are reported in the order
        // they came.
        let mut in_flight = FuturesOrdered::new();
        let mut pending: Option<PendingFrame> = None;
        let mut next = Some(first);
        let outcome: Result<(), Status> = loop {
            let chunk = match next.take() {
                Some(c) => c,
                None => {
                    tokio::select! {
                        Some(r) = in_flight.next(), if !in_flight.is_empty() => {
                            self.take_placed(scan_id, r, &mut results, &mut batch);
                            if batch.len() >= ROWS_PER_BATCH {
                                self.record_rows(&p, scan_id, &mut batch, &mut results).await;
                                flush_at = None;
                            } else if !batch.is_empty() && flush_at.is_none() {
                                flush_at = Some(tokio::time::Instant::now() + ROWS_WAIT);
                            }
                            continue;
                        }
                        _ = tokio::time::sleep_until(flush_at.unwrap_or_else(tokio::time::Instant::now)), if flush_at.is_some() => {
                            self.record_rows(&p, scan_id, &mut batch, &mut results).await;
                            flush_at = None;
                            continue;
                        }
                        m = stream.message(), if in_flight.len() < FRAMES_IN_FLIGHT => match m {
                            Ok(Some(c)) => c,
                            Ok(None) => break Ok(()),
                            Err(e) => break Err(e),
                        },
                    }
                }
            };
            if scan_id != chunk.scan_id {
                break Err(Status::invalid_argument(format!(
                    "chunk of scan {} in a stream of scan {scan_id}: one scan per stream",
                    chunk.scan_id
                )));
            }
            let frame = match pending.as_mut() {
                Some(f) if f.index != chunk.frame_index => {
                    break Err(Status::invalid_argument(format!(
                        "chunk of frame {} before the last chunk of frame {}: frames may not interleave",
                        chunk.frame_index, f.index
                    )));
                }
                Some(f) => f,
                None => pending.insert(self.begin_frame(&chunk)),
            };
            if frame.refused.is_none() {
                if frame.data.len() as u64 + chunk.data.len() as u64 > frame.declared {
                    frame.refused = Some(Status::invalid_argument(format!(
                        "frame {}: more than the {} bytes frame_size declares",
                        frame.index, frame.declared
                    )));
                    frame.data = Vec::new();
                } else {
                    frame.data.extend_from_slice(&chunk.data);
                }
            }
            if chunk.last
                && let Some(done) = pending.take()
            {
                in_flight.push_back(self.place_frame(&p, scan_id, &shape, done, chunk.sha256));
            }
        };
        // Frames completed before a broken stream are stored all the same.
        while let Some(r) = in_flight.next().await {
            self.take_placed(scan_id, r, &mut results, &mut batch);
        }
        self.record_rows(&p, scan_id, &mut batch, &mut results)
            .await;
        outcome?;
        let results: Vec<FrameResult> = results.into_iter().flatten().collect();
        if let Some(f) = pending {
            return Err(Status::invalid_argument(format!(
                "the stream ended inside frame {} (no last chunk); frames before it are stored",
                f.index
            )));
        }
        let stored = results.iter().filter(|r| r.code == 0).count() as u32;
        let refused = results.len() as u32 - stored;
        Ok(Response::new(UploadFramesResponse {
            frames: results,
            stored,
            refused,
        }))
    }

    async fn list_frames(
        &self,
        req: Request<ListFramesRequest>,
    ) -> Result<Response<ListFramesResponse>, Status> {
        let p = self.principal(&req).await?;
        let frames = self
            .store
            .frames(&p, req.get_ref().scan_id)
            .await
            .map_err(store_status)?;
        Ok(Response::new(ListFramesResponse {
            frame_indices: frames.iter().map(|f| f.frame_index as u32).collect(),
            sha256: frames.into_iter().map(|f| f.checksum).collect(),
        }))
    }

    async fn commit_scan(
        &self,
        req: Request<CommitScanRequest>,
    ) -> Result<Response<CommitScanResponse>, Status> {
        let p = self.principal(&req).await?;
        let r = req.into_inner();
        let job = self
            .store
            .commit_scan(&p, r.scan_id, i64::from(r.expected_frames), &r.digest)
            .await
            .map_err(store_status)?;
        tracing::info!(scan_id = r.scan_id, job_id = job.id(), "scan committed");
        Ok(Response::new(CommitScanResponse {
            job_id: job.id(),
            created: matches!(job, nirf_store::Enqueued::New(_)),
        }))
    }

    async fn scan_status(
        &self,
        req: Request<ScanStatusRequest>,
    ) -> Result<Response<ScanStatusResponse>, Status> {
        let p = self.principal(&req).await?;
        let id = req.get_ref().scan_id;
        let scan = self.store.scan(&p, id).await.map_err(store_status)?;
        let frames = self.store.frames(&p, id).await.map_err(store_status)?;
        Ok(Response::new(ScanStatusResponse {
            scan_id: scan.id,
            state: scan.state.as_str().into(),
            progress: scan.progress,
            frames_stored: frames.len() as u32,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_intrinsics_are_kept_when_sound_and_refused_by_name_when_not() {
        let good = nirf_rpc::v1::SensorInfo {
            model: "nimbus3d".into(),
            width: 352,
            height: 286,
            modulation_hz: 11.78e6,
            full_scale: 4095,
            fov_deg: 66.0,
            intrinsics: Some(nirf_rpc::v1::Intrinsics {
                fx: 271.0,
                fy: 280.6,
                cx: 175.5,
                cy: 142.5,
            }),
        };
        let json = sensor_json(&good).expect("sound");
        assert_eq!(json["intrinsics"]["fy"], 280.6);
        let bad_focal = nirf_rpc::v1::SensorInfo {
            intrinsics: Some(nirf_rpc::v1::Intrinsics {
                fx: -1.0,
                ..good.intrinsics.expect("some")
            }),
            ..good.clone()
        };
        let outside = nirf_rpc::v1::SensorInfo {
            intrinsics: Some(nirf_rpc::v1::Intrinsics {
                cx: 400.0,
                ..good.intrinsics.expect("some")
            }),
            ..good.clone()
        };
        let no_fov = nirf_rpc::v1::SensorInfo {
            intrinsics: None,
            fov_deg: 0.0,
            ..good.clone()
        };
        for (sensor, named) in [
            (bad_focal, "focal lengths"),
            (outside, "principal point"),
            (no_fov, "fov_deg"),
        ] {
            let status = sensor_json(&sensor).expect_err(named);
            assert_eq!(status.code(), tonic::Code::InvalidArgument);
            assert!(status.message().contains(named), "{}", status.message());
        }
    }

    #[test]
    fn the_stream_table_forgets_idle_devices_but_not_open_streams() {
        let mut map: HashMap<i64, Arc<Semaphore>> = HashMap::new();
        for d in 0..10 {
            map.insert(d, Arc::new(Semaphore::new(2)));
        }
        let open = map[&3].clone().try_acquire_owned().expect("permit");
        trim_idle_devices(&mut map, 20);
        assert_eq!(map.len(), 10, "under the limit nothing goes");
        trim_idle_devices(&mut map, 5);
        assert_eq!(map.keys().copied().collect::<Vec<_>>(), vec![3]);
        assert_eq!(
            map[&3].available_permits(),
            1,
            "the open stream still counts"
        );
        drop(open);
    }
}
