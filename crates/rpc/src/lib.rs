//! The gRPC contract between edge agents and the ingest service, generated from
//! `proto/nirf/v1/ingest.proto` at build time (protox: no system protoc needed).
//!
//! # Layout
//! - [`v1`]: the generated messages, the `Ingest` client and server.
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptors, for gRPC reflection.

/// `nirf.v1`: messages and the `Ingest` service.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("nirf.v1");
}

/// The encoded `FileDescriptorSet` of `nirf.v1`, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/nirf_v1_descriptor.bin"));

#[cfg(test)]
mod tests {
    use prost::Message;

    use super::v1::{FrameChunk, Pose};

    #[test]
    fn messages_round_trip_and_descriptors_name_the_service() {
        let chunk = FrameChunk {
            scan_id: 7,
            frame_index: 3,
            time_s: 0.1,
            pose: Some(Pose {
                rotation: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                translation: vec![0.0, 0.0, 0.6],
            }),
            codec: "nirf-taps/1".into(),
            frame_size: 4,
            data: vec![1, 2, 3, 4],
            last: true,
            sha256: "ab".into(),
        };
        let back = FrameChunk::decode(chunk.encode_to_vec().as_slice()).expect("decode");
        assert_eq!(back, chunk);
        let fds = prost_types_names(super::FILE_DESCRIPTOR_SET);
        assert!(
            fds.contains("nirf.v1") && fds.contains("Ingest") && fds.contains("UploadFrames"),
            "{fds}"
        );
    }

    /// The descriptor bytes hold the package, service and method names as strings.
    fn prost_types_names(bytes: &[u8]) -> String {
        String::from_utf8_lossy(bytes).into_owned()
    }
}
