//! NumPy `.npy` files (format versions 1, 2 and 3): little-endian `float32`/`float64` arrays
//! in C order, which the `phasor_f32_npy` encoding and the noise-free truth use.

use super::error::{BundleError, Result};

const MAGIC: &[u8] = b"\x93NUMPY";

/// A decoded array: its shape and its values in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values, C order.
    pub data: Vec<f32>,
}

/// Encodes a little-endian `float32` array of `shape` (format version 1.0).
pub fn write_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64.
    let unpadded = MAGIC.len() + 4 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + header.len() + data.len() * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Decodes a `.npy` file holding a little-endian `float32` or `float64` array in C order.
pub fn read(bytes: &[u8], file: &str, field: &str) -> Result<NpyArray> {
    let bad = |m: String| BundleError::invalid(file, field, m);
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad(
            "not a NumPy .npy file (missing the \\x93NUMPY magic)".into()
        ));
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("truncated .npy header".into()));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(bad(format!(".npy format version {v}, expected 1, 2 or 3"))),
    };
    let end = start + header_len;
    if bytes.len() < end {
        return Err(bad(format!(
            "truncated .npy header: {} bytes, expected {end}",
            bytes.len()
        )));
    }
    let header = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| bad(".npy header is not text".into()))?;
    let descr =
        dict_value(header, "descr").ok_or_else(|| bad("no 'descr' in the .npy header".into()))?;
    let fortran = dict_value(header, "fortran_order")
        .ok_or_else(|| bad("no 'fortran_order' in the .npy header".into()))?;
    let shape_text =
        dict_value(header, "shape").ok_or_else(|| bad("no 'shape' in the .npy header".into()))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let item = match descr {
        "<f4" => 4,
        "<f8" => 8,
        other => {
            return Err(bad(format!(
                "dtype '{other}', expected little-endian float32 ('<f4') or float64 ('<f8')"
            )));
        }
    };
    if fortran != "False" {
        return Err(bad(format!(
            "fortran_order is {fortran}, expected False (C order)"
        )));
    }
    let shape = parse_shape(shape_text)
        .ok_or_else(|| bad(format!("shape {shape_text} is not a tuple of sizes")))?;
    let count: usize = shape.iter().product();
    let payload = &bytes[end..];
    if payload.len() != count * item {
        return Err(bad(format!(
            "{} bytes of data, expected {} for shape {shape:?} of {descr} (truncated or padded file)",
            payload.len(),
            count * item
        )));
    }
    let data = if item == 4 {
        payload
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    } else {
        payload
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect()
    };
    Ok(NpyArray { shape, data })
}

/// The text of the value of `key` in a Python dict literal such as the .npy header.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = &header[at + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else if let Some(q) = rest.chars().next().filter(|c| *c == '\'' || *c == '"') {
        rest[1..].find(q)? + 2
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

fn parse_shape(text: &str) -> Option<Vec<usize>> {
    let inner = text.strip_prefix('(')?.strip_suffix(')')?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        let bytes = write_f32(&[2, 4, 3], &data);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let back = read(&bytes, "a.npy", "frames[0]").expect("reads back");
        assert_eq!(back.shape, vec![2, 4, 3]);
        assert_eq!(back.data, data);
    }

    #[test]
    fn float64_and_version_2_are_read() {
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }\n";
        let mut bytes = b"\x93NUMPY\x02\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u32).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&1.5f64.to_le_bytes());
        bytes.extend_from_slice(&(-2.0f64).to_le_bytes());
        let back = read(&bytes, "a.npy", "f").expect("reads");
        assert_eq!(back.shape, vec![2]);
        assert_eq!(back.data, vec![1.5, -2.0]);
    }

    #[test]
    fn wrong_dtype_order_and_truncation_are_named() {
        let good = write_f32(&[2, 2], &[1.0, 2.0, 3.0, 4.0]);
        let err = read(&good[..good.len() - 3], "a.npy", "f").expect_err("truncated");
        assert!(
            err.to_string().contains("13 bytes of data, expected 16"),
            "{err}"
        );
        let swap = |from: &[u8], to: &[u8]| {
            let at = good
                .windows(from.len())
                .position(|w| w == from)
                .expect("present");
            let mut b = good.clone();
            b[at..at + to.len()].copy_from_slice(to);
            b
        };
        let err = read(&swap(b"<f4", b"<i4"), "a.npy", "f").expect_err("int");
        assert!(err.to_string().contains("dtype '<i4'"), "{err}");
        let err = read(&swap(b"False", b"True "), "a.npy", "f").expect_err("fortran");
        assert!(err.to_string().contains("fortran_order is True"), "{err}");
        let err = read(b"PK\x03\x04zipzipzip", "a.npy", "f").expect_err("magic");
        assert!(err.to_string().contains("magic"), "{err}");
    }
}
