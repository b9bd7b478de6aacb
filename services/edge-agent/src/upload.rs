//! The gRPC side: a connection to ingest with the device token on every call, frames cut
//! into chunks as the contract asks, and which failures are worth retrying.

use std::collections::BTreeMap;
use std::time::Duration;

use nirf_rpc::v1::ingest_client::IngestClient;
use nirf_rpc::v1::{
    CommitScanRequest, CommitScanResponse, FrameChunk, ListFramesRequest, OpenScanRequest,
    OpenScanResponse, Pose as WirePose, SensorInfo, UploadFramesResponse,
};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Code, Request, Status};

use crate::config::{AgentConfig, DeviceToken};
use crate::error::AgentError;
use crate::source::SensorDescription;
use crate::spool::SpooledFrame;

/// The codec name frames are uploaded with.
pub const CODEC: &str = nirf_tof::codec::CODEC_NAME;

/// Whether a failed call may succeed when retried (the service or the network was down or
/// busy), rather than being refused for what it carried.
pub fn is_transient(code: Code) -> bool {
    matches!(
        code,
        Code::Unavailable
            | Code::DeadlineExceeded
            | Code::ResourceExhausted
            | Code::Aborted
            | Code::Internal
            | Code::Unknown
            | Code::Cancelled
    )
}

/// A connection to ingest. It connects lazily: an unreachable service shows as `Unavailable`
/// on the first call, which the agent retries.
#[derive(Clone)]
pub struct IngestConnection {
    client: IngestClient<Channel>,
    token: DeviceToken,
}

impl IngestConnection {
    /// A connection per the settings (TLS for `https`).
    pub fn new(config: &AgentConfig) -> Result<Self, AgentError> {
        let url = &config.ingest_url;
        let endpoint_err = |message: String| AgentError::Endpoint {
            url: url.clone(),
            message,
        };
        let mut endpoint = Endpoint::from_shared(url.clone())
            .map_err(|e| endpoint_err(e.to_string()))?
            .connect_timeout(Duration::from_millis(config.connect_timeout_ms))
            .tcp_nodelay(true)
            .initial_stream_window_size(Some(1 << 20))
            .initial_connection_window_size(Some(4 << 20))
            .http2_keep_alive_interval(Duration::from_secs(10))
            .keep_alive_timeout(Duration::from_secs(20))
            .keep_alive_while_idle(true);
        if url.starts_with("https://") {
            let mut tls = ClientTlsConfig::new();
            tls = match &config.ca_cert_path {
                Some(path) => {
                    let pem = std::fs::read(path).map_err(|e| {
                        endpoint_err(format!(
                            "reading the CA certificate {}: {e}",
                            path.display()
                        ))
                    })?;
                    tls.ca_certificate(Certificate::from_pem(pem))
                }
                None => tls.with_webpki_roots(),
            };
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|e| endpoint_err(format!("TLS: {e}")))?;
        }
        Ok(Self {
            client: IngestClient::new(endpoint.connect_lazy()),
            token: config.token.clone(),
        })
    }

    fn authed<T>(&self, msg: T) -> Result<Request<T>, Status> {
        let mut r = Request::new(msg);
        let value = format!("Bearer {}", self.token.expose())
            .parse()
            .map_err(|_| Status::unauthenticated("the token is not valid header text"))?;
        r.metadata_mut().insert("authorization", value);
        Ok(r)
    }

    /// Opens (or finds again) the scan of `key`.
    pub async fn open_scan(
        &mut self,
        key: &str,
        sensor: &SensorDescription,
    ) -> Result<OpenScanResponse, Status> {
        let req = self.authed(OpenScanRequest {
            idempotency_key: key.into(),
            sensor: Some(sensor_info(sensor)),
        })?;
        Ok(self.client.open_scan(req).await?.into_inner())
    }

    /// The frames ingest holds: index to checksum.
    pub async fn list_frames(&mut self, scan_id: i64) -> Result<BTreeMap<u32, String>, Status> {
        let req = self.authed(ListFramesRequest { scan_id })?;
        let r = self.client.list_frames(req).await?.into_inner();
        Ok(r.frame_indices.into_iter().zip(r.sha256).collect())
    }

    /// Streams chunks; the per-frame results come when the stream ends.
    pub async fn upload(
        &mut self,
        chunks: tokio::sync::mpsc::Receiver<FrameChunk>,
    ) -> Result<UploadFramesResponse, Status> {
        let req = self.authed(tokio_stream::wrappers::ReceiverStream::new(chunks))?;
        Ok(self.client.upload_frames(req).await?.into_inner())
    }

    /// Commits the scan.
    pub async fn commit(
        &mut self,
        scan_id: i64,
        expected_frames: u32,
        digest: String,
    ) -> Result<CommitScanResponse, Status> {
        let req = self.authed(CommitScanRequest {
            scan_id,
            expected_frames,
            digest,
        })?;
        Ok(self.client.commit_scan(req).await?.into_inner())
    }
}

/// The sensor as the wire carries it.
pub fn sensor_info(sensor: &SensorDescription) -> SensorInfo {
    SensorInfo {
        model: sensor.model.clone(),
        width: sensor.width,
        height: sensor.height,
        modulation_hz: sensor.modulation_hz,
        full_scale: sensor.full_scale,
        fov_deg: sensor.fov_deg,
        intrinsics: sensor.intrinsics.map(|k| nirf_rpc::v1::Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }),
    }
}

/// The pose as the wire carries it: a row-major rotation and a translation.
pub fn wire_pose(pose: &nirf_tof::Pose) -> WirePose {
    let r = pose.isometry().rotation.to_rotation_matrix();
    let m = r.matrix();
    WirePose {
        rotation: (0..3)
            .flat_map(|i| (0..3).map(move |j| m[(i, j)]))
            .collect(),
        translation: pose.position_m.to_vec(),
    }
}

/// A frame's chunks: metadata on the first, the checksum on the last, at most `chunk_bytes`
/// of payload each.
pub fn chunks_of(scan_id: i64, frame: &SpooledFrame, chunk_bytes: usize) -> Vec<FrameChunk> {
    let pieces: Vec<&[u8]> = if frame.payload.is_empty() {
        vec![&[]]
    } else {
        frame.payload.chunks(chunk_bytes.max(1)).collect()
    };
    let n = pieces.len();
    pieces
        .into_iter()
        .enumerate()
        .map(|(i, data)| {
            let first = i == 0;
            let last = i + 1 == n;
            FrameChunk {
                scan_id,
                frame_index: frame.index,
                time_s: if first { frame.time_s } else { 0.0 },
                pose: if first {
                    frame.pose.as_ref().map(wire_pose)
                } else {
                    None
                },
                codec: if first { CODEC.into() } else { String::new() },
                frame_size: if first { frame.payload.len() as u64 } else { 0 },
                data: data.to_vec(),
                last,
                sha256: if last {
                    frame.sha256.clone()
                } else {
                    String::new()
                },
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_cut_into_chunks_with_metadata_first_and_checksum_last() {
        let payload: Vec<u8> = (0..2500u32).map(|i| i as u8).collect();
        let frame = SpooledFrame {
            index: 4,
            time_s: 0.25,
            pose: Some(nirf_tof::Pose::at([0.0, 0.1, 0.5])),
            sha256: nirf_tof::checksum::payload_checksum(&payload),
            payload: payload.clone(),
        };
        let c = chunks_of(7, &frame, 1024);
        assert_eq!(c.len(), 3);
        assert_eq!((c[0].frame_size, c[0].codec.as_str()), (2500, CODEC));
        assert_eq!(c[0].time_s, 0.25);
        let pose = c[0].pose.as_ref().expect("pose");
        assert_eq!(pose.translation, vec![0.0, 0.1, 0.5]);
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        for (a, b) in pose.rotation.iter().zip(identity) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(c[1].pose.is_none() && c[1].frame_size == 0 && !c[1].last);
        assert!(c[2].last && c[2].sha256 == frame.sha256);
        let joined: Vec<u8> = c.iter().flat_map(|x| x.data.clone()).collect();
        assert_eq!(joined, payload);
        assert!(c.iter().all(|x| x.scan_id == 7 && x.frame_index == 4));
    }

    #[test]
    fn only_outages_are_retried() {
        assert!(is_transient(Code::Unavailable));
        assert!(is_transient(Code::ResourceExhausted));
        assert!(!is_transient(Code::Unauthenticated));
        assert!(!is_transient(Code::InvalidArgument));
        assert!(!is_transient(Code::NotFound));
    }
}
