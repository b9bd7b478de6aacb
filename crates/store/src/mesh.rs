//! Meshes as stored: binary glTF (GLB), checked, zstd-compressed and capped in size.

use crate::error::{StoreError, StoreResult};
use crate::model::{MeshKind, StoredMesh};

/// The stored format: a GLB file compressed with zstd.
pub const MESH_FORMAT: &str = "model/gltf-binary+zstd";

/// The zstd level used for meshes.
const LEVEL: i32 = 9;

/// Checks the GLB header: magic `glTF`, version 2, and a declared length equal to the data's.
pub fn check_glb(glb: &[u8]) -> StoreResult<()> {
    let bad = |message: String| StoreError::Invalid {
        field: "mesh",
        message,
    };
    if glb.len() < 12 {
        return Err(bad(format!(
            "{} bytes, too short for a GLB header (12)",
            glb.len()
        )));
    }
    if &glb[0..4] != b"glTF" {
        return Err(bad("not binary glTF: the magic is not \"glTF\"".into()));
    }
    let word = |i: usize| u32::from_le_bytes([glb[i], glb[i + 1], glb[i + 2], glb[i + 3]]);
    if word(4) != 2 {
        return Err(bad(format!("glTF version {}, expected 2", word(4))));
    }
    if word(8) as usize != glb.len() {
        return Err(bad(format!(
            "GLB header declares {} bytes, the data has {}",
            word(8),
            glb.len()
        )));
    }
    Ok(())
}

/// Checks and compresses a GLB for storage; fails with [`StoreError::MeshTooLarge`] when the
/// compressed bytes exceed `cap`.
pub fn compress_mesh(
    scan_id: i64,
    kind: MeshKind,
    glb: &[u8],
    cap: u64,
) -> StoreResult<StoredMesh> {
    check_glb(glb)?;
    let data = zstd::bulk::compress(glb, LEVEL).map_err(|e| StoreError::Invalid {
        field: "mesh",
        message: format!("zstd compression failed: {e}"),
    })?;
    if data.len() as u64 > cap {
        return Err(StoreError::MeshTooLarge {
            kind: kind.as_str().into(),
            scan_id,
            size: data.len() as u64,
            cap,
        });
    }
    Ok(StoredMesh {
        scan_id,
        kind,
        format: MESH_FORMAT.into(),
        size_bytes: data.len() as i64,
        raw_size_bytes: glb.len() as i64,
        data,
    })
}

/// Decompresses a stored mesh back to GLB, refusing more than its recorded raw size.
pub fn decompress_mesh(mesh: &StoredMesh) -> StoreResult<Vec<u8>> {
    let corrupt = |message: String| StoreError::Corrupt {
        table: "meshes",
        message,
    };
    if mesh.format != MESH_FORMAT {
        return Err(corrupt(format!(
            "format {:?}, expected {MESH_FORMAT}",
            mesh.format
        )));
    }
    let limit =
        usize::try_from(mesh.raw_size_bytes).map_err(|_| corrupt("negative raw size".into()))?;
    let glb = zstd::bulk::decompress(&mesh.data, limit)
        .map_err(|e| corrupt(format!("scan {} {}: {e}", mesh.scan_id, mesh.kind.as_str())))?;
    if glb.len() != limit {
        return Err(corrupt(format!(
            "scan {} {}: {} bytes after decompression, {limit} recorded",
            mesh.scan_id,
            mesh.kind.as_str(),
            glb.len()
        )));
    }
    Ok(glb)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn glb(body: usize) -> Vec<u8> {
        let mut v = b"glTF".to_vec();
        v.extend(2u32.to_le_bytes());
        v.extend(((12 + body) as u32).to_le_bytes());
        v.extend(std::iter::repeat_n(7u8, body));
        v
    }

    #[test]
    fn meshes_round_trip_and_bad_ones_are_named() {
        let g = glb(5000);
        let m = compress_mesh(3, MeshKind::ReflectionGrid, &g, 1 << 20).expect("compress");
        assert!(m.size_bytes < m.raw_size_bytes);
        assert_eq!(decompress_mesh(&m).expect("decompress"), g);

        let mut short = g.clone();
        short.pop();
        assert!(
            compress_mesh(3, MeshKind::ReflectionGrid, &short, 1 << 20)
                .expect_err("refused")
                .to_string()
                .contains("declares")
        );
        assert!(
            compress_mesh(3, MeshKind::ReflectionGrid, b"PK\x03\x04........", 1 << 20)
                .expect_err("refused")
                .to_string()
                .contains("magic")
        );
        let err = compress_mesh(3, MeshKind::DensitySurface, &g, 10).expect_err("refused");
        assert!(
            matches!(err, StoreError::MeshTooLarge { cap: 10, .. }),
            "{err}"
        );
    }
}
