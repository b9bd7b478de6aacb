//! Triangle meshes and their binary glTF 2.0 encoding.
//!
//! A GLB is a 12-byte header (`glTF`, version 2, total length), a JSON chunk padded with spaces
//! to 4 bytes, and a binary chunk padded with zeros. Positions are `VEC3` floats, colours
//! `VEC4` floats, the optional per-vertex score the custom attribute `_SCORE` (a float), and
//! indices `u32`.

use serde_json::json;

/// Errors building a mesh.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The inputs are inconsistent (counts, sizes, non-finite values).
    #[error("invalid mesh input {field}: {message}")]
    Invalid {
        /// The input that was wrong.
        field: &'static str,
        /// What was wrong.
        message: String,
    },
}

/// An indexed triangle mesh. Lengths: `positions` V, `colors` V or 0, `scores` V or 0,
/// `indices` 3T, each index below V.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions in metres, `[x, y, z]`.
    pub positions: Vec<[f32; 3]>,
    /// Vertex colours, linear RGBA in 0..1 (empty for none).
    pub colors: Vec<[f32; 4]>,
    /// A scalar per vertex, written as `_SCORE` (empty for none).
    pub scores: Vec<f32>,
    /// Triangle corners, three per triangle, counter-clockwise seen from the front.
    pub indices: Vec<u32>,
}

impl TriangleMesh {
    /// The number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// Checks the invariants above.
    pub fn validate(&self) -> Result<(), MeshError> {
        let v = self.positions.len();
        let bad = |field, message: String| Err(MeshError::Invalid { field, message });
        if !self.colors.is_empty() && self.colors.len() != v {
            return bad(
                "colors",
                format!("{} colours for {v} vertices", self.colors.len()),
            );
        }
        if !self.scores.is_empty() && self.scores.len() != v {
            return bad(
                "scores",
                format!("{} scores for {v} vertices", self.scores.len()),
            );
        }
        if !self.indices.len().is_multiple_of(3) {
            return bad(
                "indices",
                format!("{} indices, not a multiple of 3", self.indices.len()),
            );
        }
        if let Some(i) = self.indices.iter().find(|&&i| i as usize >= v) {
            return bad("indices", format!("index {i} with {v} vertices"));
        }
        if self.positions.iter().flatten().any(|x| !x.is_finite()) {
            return bad("positions", "a position is not finite".into());
        }
        Ok(())
    }

    /// Encodes the mesh as GLB. `name` names the mesh and its node.
    pub fn to_glb(&self, name: &str) -> Result<Vec<u8>, MeshError> {
        self.validate()?;
        let mut bin: Vec<u8> = Vec::new();
        let mut views = Vec::new();
        let mut accessors = Vec::new();
        let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| -> usize {
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            let offset = bin.len();
            bin.extend_from_slice(bytes);
            views.push(json!({ "buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target }));
            views.len() - 1
        };
        const ARRAY_BUFFER: u32 = 34962;
        const ELEMENT_ARRAY_BUFFER: u32 = 34963;
        const FLOAT: u32 = 5126;
        const UNSIGNED_INT: u32 = 5125;

        let mut attributes = serde_json::Map::new();
        let pos_bytes: Vec<u8> = self
            .positions
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let view = push_view(&mut bin, &pos_bytes, ARRAY_BUFFER);
        let (min, max) = bounds(&self.positions);
        accessors.push(json!({
            "bufferView": view, "componentType": FLOAT, "count": self.positions.len(),
            "type": "VEC3", "min": min, "max": max,
        }));
        attributes.insert("POSITION".into(), json!(accessors.len() - 1));
        if !self.colors.is_empty() {
            let bytes: Vec<u8> = self
                .colors
                .iter()
                .flatten()
                .flat_map(|x| x.to_le_bytes())
                .collect();
            let view = push_view(&mut bin, &bytes, ARRAY_BUFFER);
            accessors.push(json!({ "bufferView": view, "componentType": FLOAT, "count": self.colors.len(), "type": "VEC4" }));
            attributes.insert("COLOR_0".into(), json!(accessors.len() - 1));
        }
        if !self.scores.is_empty() {
            let bytes: Vec<u8> = self.scores.iter().flat_map(|x| x.to_le_bytes()).collect();
            let view = push_view(&mut bin, &bytes, ARRAY_BUFFER);
            accessors.push(json!({ "bufferView": view, "componentType": FLOAT, "count": self.scores.len(), "type": "SCALAR" }));
            attributes.insert("_SCORE".into(), json!(accessors.len() - 1));
        }
        let idx_bytes: Vec<u8> = self.indices.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = push_view(&mut bin, &idx_bytes, ELEMENT_ARRAY_BUFFER);
        accessors.push(json!({ "bufferView": view, "componentType": UNSIGNED_INT, "count": self.indices.len(), "type": "SCALAR" }));
        let indices_accessor = accessors.len() - 1;
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let doc = json!({
            "asset": { "version": "2.0", "generator": "nirf-mesh" },
            "scene": 0,
            "scenes": [{ "nodes": [0] }],
            "nodes": [{ "mesh": 0, "name": name }],
            "meshes": [{ "name": name, "primitives": [{ "attributes": attributes, "indices": indices_accessor, "mode": 4 }] }],
            "buffers": [{ "byteLength": bin.len() }],
            "bufferViews": views,
            "accessors": accessors,
        });
        let mut json_bytes = doc.to_string().into_bytes();
        while !json_bytes.len().is_multiple_of(4) {
            json_bytes.push(b' ');
        }
        let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
        let total32 = u32::try_from(total).map_err(|_| MeshError::Invalid {
            field: "mesh",
            message: format!("{total} bytes, over the 4 GiB a GLB can hold"),
        })?;
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&total32.to_le_bytes());
        out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&json_bytes);
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
        Ok(out)
    }
}

fn bounds(points: &[[f32; 3]]) -> (Vec<f32>, Vec<f32>) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    if points.is_empty() {
        return (vec![0.0; 3], vec![0.0; 3]);
    }
    (min.to_vec(), max.to_vec())
}

/// A GLB's parts, read back (for tests and for services that inspect stored meshes).
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedGlb {
    /// The JSON document.
    pub json: serde_json::Value,
    /// The binary chunk.
    pub bin: Vec<u8>,
}

/// Reads a GLB's header and chunks, checking every length.
pub fn parse_glb(data: &[u8]) -> Result<ParsedGlb, MeshError> {
    let bad = |message: String| MeshError::Invalid {
        field: "glb",
        message,
    };
    let word = |i: usize| -> Result<u32, MeshError> {
        data.get(i..i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| bad(format!("truncated at byte {i} of {}", data.len())))
    };
    if data.get(0..4) != Some(b"glTF".as_slice()) {
        return Err(bad("magic is not glTF".into()));
    }
    if word(4)? != 2 || word(8)? as usize != data.len() {
        return Err(bad(format!(
            "version {} / length {} for {} bytes",
            word(4)?,
            word(8)?,
            data.len()
        )));
    }
    let json_len = word(12)? as usize;
    if data.get(16..20) != Some(b"JSON".as_slice()) {
        return Err(bad("first chunk is not JSON".into()));
    }
    let json_end = 20 + json_len;
    let json_bytes = data
        .get(20..json_end)
        .ok_or_else(|| bad("JSON chunk truncated".into()))?;
    let json: serde_json::Value =
        serde_json::from_slice(json_bytes).map_err(|e| bad(format!("JSON chunk: {e}")))?;
    let bin_len = word(json_end)? as usize;
    if data.get(json_end + 4..json_end + 8) != Some(b"BIN\0".as_slice()) {
        return Err(bad("second chunk is not BIN".into()));
    }
    let bin = data
        .get(json_end + 8..json_end + 8 + bin_len)
        .ok_or_else(|| bad("BIN chunk truncated".into()))?
        .to_vec();
    Ok(ParsedGlb { json, bin })
}
