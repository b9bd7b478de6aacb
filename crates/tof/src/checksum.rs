//! Checksums of uploaded frames, as the wire contract (`proto/nirf/v1/ingest.proto`) defines
//! them: a frame is named by the hex SHA-256 of its payload, and a scan by the hex SHA-256
//! over its frames' hex checksums in index order, each followed by a newline.

use sha2::{Digest, Sha256};

/// Hex SHA-256 of a frame payload (lower case, 64 characters).
pub fn payload_checksum(payload: &[u8]) -> String {
    hex::encode(Sha256::digest(payload))
}

/// The digest a device declares when it commits a scan: hex SHA-256 over the frames' hex
/// checksums in index order, each followed by a newline.
pub fn scan_digest<'a>(checksums: impl IntoIterator<Item = &'a str>) -> String {
    let mut h = Sha256::new();
    for c in checksums {
        h.update(c.as_bytes());
        h.update(b"\n");
    }
    hex::encode(h.finalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksums_match_known_sha256_values() {
        // SHA-256 of "abc" (FIPS 180-2, appendix B.1).
        assert_eq!(
            payload_checksum(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        // The digest hashes "<sum>\n" per frame: for one frame it is SHA-256 of "abc\n".
        assert_eq!(
            scan_digest(["abc"]),
            "edeaaff3f1774ad2888673770c6d64097e391bc362d7d6fb34982ddf0efd18cb"
        );
        assert_ne!(scan_digest(["a", "b"]), scan_digest(["b", "a"]));
    }
}
