//! `nirf-taps/1`: a lossless codec for tap frames, shaped for ToF data, for the upload from
//! edge agents.
//!
//! Encoding, per pixel and then per plane:
//! 1. the four taps become four planes by two reversible S-transforms (integer Haar steps):
//!    `L = floor((h0 + h2) / 2)`, `H1 = h0 - h2`, `H2 = h1 - h3` and
//!    `D = floor((h1 + h3) / 2) - L`. `L` carries the offset and ambient light, `H1` and `H2`
//!    the phasor (the signal), `D` is nearly zero (both tap pairs see the same offset);
//! 2. each plane is predicted from its left, upper and upper-left neighbours with the median
//!    edge detector of LOCO-I, and the residuals are zigzag-mapped to unsigned integers;
//! 3. each plane is stored in as few bytes per sample as its largest residual needs, byte plane
//!    by byte plane (all low bytes, then all high bytes), so zstd sees runs of alike bytes;
//! 4. zstd compresses the byte planes, with its content checksum, so corrupt data is refused.
//!
//! Layout: a 24-byte header (`NTF1`, version 1, a reserved byte, full scale u16, width u32,
//! height u32, bytes per sample of the four planes, compressed length u32; little-endian), then
//! the zstd frame. Decoding checks every header field against the frame size and a pixel cap
//! before it allocates, and decompresses into exactly the declared size, so a payload cannot
//! expand past it (no decompression bombs).

use crate::frame::TapFrame;

/// The codec's name on the wire.
pub const CODEC_NAME: &str = "nirf-taps/1";

const MAGIC: &[u8; 4] = b"NTF1";
const VERSION: u8 = 1;
const HEADER_LEN: usize = 24;

/// Why a payload could not be decoded (or a frame encoded).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    /// The payload is not a `nirf-taps/1` frame, or its header disagrees with itself.
    #[error("nirf-taps/1 payload: {0}")]
    Malformed(String),
    /// The header declares more than the limits allow.
    #[error("nirf-taps/1 payload: {0}")]
    TooLarge(String),
    /// The compressed data is corrupt.
    #[error("nirf-taps/1 payload: corrupt data: {0}")]
    Corrupt(String),
    /// The frame does not have the shape the caller expects (the sensor's).
    #[error("nirf-taps/1 payload: {0}")]
    WrongShape(String),
}

/// What a decoder accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CodecLimits {
    /// Most pixels a frame may declare.
    pub max_pixels: usize,
}

impl Default for CodecLimits {
    fn default() -> Self {
        // Far above any ToF sensor (the Nimbus 3D has 352 x 286), far below a memory problem.
        CodecLimits {
            max_pixels: 4 << 20,
        }
    }
}

/// The decorrelated planes of a frame, `[4][pixels]`: `L`, `D`, `H1`, `H2`.
fn forward_planes(frame: &TapFrame) -> [Vec<i32>; 4] {
    let l1 = |t: &[u16; 4]| (i32::from(t[0]) + i32::from(t[2])) >> 1;
    let l2 = |t: &[u16; 4]| (i32::from(t[1]) + i32::from(t[3])) >> 1;
    let taps = &frame.taps;
    [
        taps.iter().map(l1).collect(),
        taps.iter().map(|t| l2(t) - l1(t)).collect(),
        taps.iter()
            .map(|t| i32::from(t[0]) - i32::from(t[2]))
            .collect(),
        taps.iter()
            .map(|t| i32::from(t[1]) - i32::from(t[3]))
            .collect(),
    ]
}

/// LOCO-I's median edge detector: the prediction of a sample from its left (`a`), upper (`b`)
/// and upper-left (`c`) neighbours. It is the median of `a`, `b` and `a + b - c`, written
/// without branches (noisy taps would make them unpredictable).
#[inline]
fn med(a: i32, b: i32, c: i32) -> i32 {
    (a + b - c).clamp(a.min(b), a.max(b))
}

/// The zigzagged prediction residuals of a `w`-wide plane, into `out` (same length).
fn residuals_of(plane: &[i32], w: usize, out: &mut [u32]) {
    for (y, (row, res)) in plane
        .chunks_exact(w)
        .zip(out.chunks_exact_mut(w))
        .enumerate()
    {
        if y == 0 {
            res[0] = zigzag(row[0]);
            for ((r, &x), &left) in res[1..].iter_mut().zip(&row[1..]).zip(&row[..w - 1]) {
                *r = zigzag(x - left);
            }
            continue;
        }
        let up = &plane[(y - 1) * w..y * w];
        res[0] = zigzag(row[0] - up[0]);
        let lanes = res[1..]
            .iter_mut()
            .zip(&row[1..])
            .zip(&row[..w - 1])
            .zip(&up[1..])
            .zip(&up[..w - 1]);
        for ((((r, &x), &left), &above), &diag) in lanes {
            *r = zigzag(x - med(left, above, diag));
        }
    }
}

/// The inverse of [`residuals_of`]: fills `plane` from the zigzagged residuals `z`.
#[inline]
fn unpredict_rows(plane: &mut [i32], w: usize, z: &[u32]) {
    let n = plane.len();
    for y in 0..n / w {
        let (done, rest) = plane.split_at_mut(y * w);
        let row = &mut rest[..w];
        let zr = &z[y * w..(y + 1) * w];
        if y == 0 {
            row[0] = unzigzag(zr[0]);
            for x in 1..w {
                row[x] = row[x - 1].wrapping_add(unzigzag(zr[x]));
            }
            continue;
        }
        let up = &done[(y - 1) * w..];
        row[0] = up[0].wrapping_add(unzigzag(zr[0]));
        for x in 1..w {
            row[x] = med(row[x - 1], up[x], up[x - 1]).wrapping_add(unzigzag(zr[x]));
        }
    }
}

#[inline]
fn zigzag(e: i32) -> u32 {
    ((e << 1) ^ (e >> 31)) as u32
}

#[inline]
fn unzigzag(z: u32) -> i32 {
    ((z >> 1) as i32) ^ -((z & 1) as i32)
}

/// Encodes a frame at zstd `level` (1 is fast and nearly as small as 3 on noisy taps).
pub fn encode(frame: &TapFrame, level: i32) -> Result<Vec<u8>, CodecError> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if w == 0 || h == 0 || frame.taps.len() != w * h {
        return Err(CodecError::WrongShape(format!(
            "{} pixels of taps for a {w} x {h} frame",
            frame.taps.len()
        )));
    }
    let planes = forward_planes(frame);
    let mut residuals: [Vec<u32>; 4] = std::array::from_fn(|_| vec![0u32; w * h]);
    let mut widths = [0u8; 4];
    for (p, plane) in planes.iter().enumerate() {
        residuals_of(plane, w, &mut residuals[p]);
        let bits = residuals[p].iter().fold(0u32, |acc, &z| acc | z);
        widths[p] = match bits {
            0..=0xFF => 1,
            0x100..=0xFFFF => 2,
            0x1_0000..=0xFF_FFFF => 3,
            _ => 4,
        };
    }
    let total: usize = widths.iter().map(|&b| b as usize * w * h).sum();
    let mut shuffled = Vec::with_capacity(total);
    for (p, res) in residuals.iter().enumerate() {
        for byte in 0..widths[p] as u32 {
            let shift = 8 * byte;
            shuffled.extend(res.iter().map(|&z| (z >> shift) as u8));
        }
    }
    let mut compressor = zstd::bulk::Compressor::new(level)
        .map_err(|e| CodecError::Malformed(format!("zstd level {level}: {e}")))?;
    compressor
        .set_parameter(zstd::zstd_safe::CParameter::ChecksumFlag(true))
        .map_err(|e| CodecError::Malformed(format!("zstd checksum flag: {e}")))?;
    let body = compressor
        .compress(&shuffled)
        .map_err(|e| CodecError::Malformed(format!("zstd: {e}")))?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(MAGIC);
    out.push(VERSION);
    out.push(0);
    out.extend_from_slice(&frame.full_scale.to_le_bytes());
    out.extend_from_slice(&frame.width.to_le_bytes());
    out.extend_from_slice(&frame.height.to_le_bytes());
    out.extend_from_slice(&widths);
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// The header of a payload, checked against `limits`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Full scale of the taps.
    pub full_scale: u16,
    /// Bytes per sample of each plane.
    pub widths: [u8; 4],
    /// Length of the zstd frame.
    pub compressed_len: u32,
}

/// Reads and checks a payload's header without decompressing anything.
pub fn read_header(payload: &[u8], limits: &CodecLimits) -> Result<Header, CodecError> {
    if payload.len() < HEADER_LEN {
        return Err(CodecError::Malformed(format!(
            "{} bytes, shorter than the {HEADER_LEN}-byte header",
            payload.len()
        )));
    }
    if &payload[0..4] != MAGIC {
        return Err(CodecError::Malformed("magic is not NTF1".into()));
    }
    if payload[4] != VERSION {
        return Err(CodecError::Malformed(format!(
            "version {}, this build reads version {VERSION}",
            payload[4]
        )));
    }
    let u32_at =
        |i: usize| u32::from_le_bytes([payload[i], payload[i + 1], payload[i + 2], payload[i + 3]]);
    let header = Header {
        full_scale: u16::from_le_bytes([payload[6], payload[7]]),
        width: u32_at(8),
        height: u32_at(12),
        widths: [payload[16], payload[17], payload[18], payload[19]],
        compressed_len: u32_at(20),
    };
    let pixels = header.width as u64 * header.height as u64;
    if pixels == 0 {
        return Err(CodecError::Malformed(format!(
            "declares a {} x {} frame",
            header.width, header.height
        )));
    }
    if pixels > limits.max_pixels as u64 {
        return Err(CodecError::TooLarge(format!(
            "declares {} x {} = {pixels} pixels, over the limit of {}",
            header.width, header.height, limits.max_pixels
        )));
    }
    if let Some(b) = header.widths.iter().find(|&&b| !(1..=4).contains(&b)) {
        return Err(CodecError::Malformed(format!(
            "a plane declares {b} bytes per sample, expected 1 to 4"
        )));
    }
    let body = payload.len() - HEADER_LEN;
    if header.compressed_len as usize != body {
        return Err(CodecError::Malformed(format!(
            "header declares {} compressed bytes, the payload has {body} (truncated?)",
            header.compressed_len
        )));
    }
    Ok(header)
}

/// Decodes a payload.
pub fn decode(payload: &[u8], limits: &CodecLimits) -> Result<TapFrame, CodecError> {
    let header = read_header(payload, limits)?;
    let (w, h) = (header.width as usize, header.height as usize);
    let n = w * h;
    let expected: usize = header.widths.iter().map(|&b| b as usize * n).sum();
    let shuffled = zstd::bulk::decompress(&payload[HEADER_LEN..], expected)
        .map_err(|e| CodecError::Corrupt(format!("{e} (declared {expected} bytes)")))?;
    if shuffled.len() != expected {
        return Err(CodecError::Corrupt(format!(
            "{} bytes after decompression, the header declares {expected}",
            shuffled.len()
        )));
    }
    let mut planes: [Vec<i32>; 4] = std::array::from_fn(|_| vec![0i32; n]);
    let mut offset = 0;
    for (p, plane) in planes.iter_mut().enumerate() {
        let width = header.widths[p] as usize;
        let mut z = vec![0u32; n];
        for byte in 0..width {
            let src = &shuffled[offset..offset + n];
            let shift = 8 * byte as u32;
            for (zi, &b) in z.iter_mut().zip(src) {
                *zi |= u32::from(b) << shift;
            }
            offset += n;
        }
        unpredict_rows(plane, w, &z);
    }
    let mut taps = Vec::with_capacity(n);
    let max = i32::from(header.full_scale);
    let [pl, pd, ph1, ph2] = &planes;
    let quads = pl.iter().zip(pd).zip(ph1).zip(ph2);
    for (i, (((&l1, &d), &h1), &h2)) in quads.enumerate() {
        let h0 = l1 + ((h1 + 1) >> 1);
        let h2v = h0 - h1;
        let l2 = l1 + d;
        let t1 = l2 + ((h2 + 1) >> 1);
        let t3 = t1 - h2;
        let t = [h0, t1, h2v, t3];
        if let Some(v) = t.iter().find(|&&v| !(0..=max).contains(&v)) {
            return Err(CodecError::Corrupt(format!(
                "pixel ({}, {}) decodes to tap {v}, outside 0..={max}",
                i % w,
                i / w
            )));
        }
        taps.push(t.map(|v| v as u16));
    }
    Ok(TapFrame {
        width: header.width,
        height: header.height,
        full_scale: header.full_scale,
        taps,
    })
}

/// Reads a payload's header (as [`read_header`]) and checks that it is a `width x height`
/// frame (the sensor's shape).
fn read_sensor_header(
    payload: &[u8],
    width: u32,
    height: u32,
    limits: &CodecLimits,
) -> Result<Header, CodecError> {
    let header = read_header(payload, limits)?;
    if (header.width, header.height) != (width, height) {
        return Err(CodecError::WrongShape(format!(
            "a {} x {} frame, the sensor gives {width} x {height}",
            header.width, header.height
        )));
    }
    Ok(header)
}

/// Decodes a payload that must be a `width x height` frame (the sensor's shape).
pub fn decode_for_sensor(
    payload: &[u8],
    width: u32,
    height: u32,
    limits: &CodecLimits,
) -> Result<TapFrame, CodecError> {
    read_sensor_header(payload, width, height, limits)?;
    decode(payload, limits)
}

/// Checks a payload that must be a `width x height` frame without decompressing it: the
/// header (as [`read_header`]), the shape, and the zstd frame's own header and block
/// structure (one frame, exactly the body, declaring the size the planes need, so a
/// decompression bomb is refused here). What it cannot see is corrupt data inside a block:
/// the payload's checksum guards its transport, and [`decode`] finds the rest.
pub fn check_for_sensor(
    payload: &[u8],
    width: u32,
    height: u32,
    limits: &CodecLimits,
) -> Result<Header, CodecError> {
    let header = read_sensor_header(payload, width, height, limits)?;
    let n = header.width as u64 * header.height as u64;
    let expected: u64 = header.widths.iter().map(|&b| u64::from(b) * n).sum();
    let body = &payload[HEADER_LEN..];
    match zstd::zstd_safe::get_frame_content_size(body) {
        Ok(Some(size)) if size == expected => {}
        Ok(Some(size)) => {
            return Err(CodecError::Corrupt(format!(
                "the zstd frame declares {size} bytes, the header's planes need {expected}"
            )));
        }
        Ok(None) => {
            return Err(CodecError::Corrupt(
                "the zstd frame does not declare its decompressed size".into(),
            ));
        }
        Err(_) => {
            return Err(CodecError::Corrupt("no zstd frame header".into()));
        }
    }
    match zstd::zstd_safe::find_frame_compressed_size(body) {
        Ok(len) if len == body.len() => Ok(header),
        Ok(len) => Err(CodecError::Corrupt(format!(
            "the zstd frame takes {len} of the body's {} bytes",
            body.len()
        ))),
        Err(code) => Err(CodecError::Corrupt(format!(
            "the zstd frame's blocks do not parse ({})",
            zstd::zstd_safe::get_error_name(code)
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_check_refuses_bombs_and_bad_frames_without_decompressing() {
        let limits = CodecLimits::default();
        let payload = encode(&frame(64, 48, 3), 3).expect("encode");
        let header = check_for_sensor(&payload, 64, 48, &limits).expect("a good frame");
        assert_eq!((header.width, header.height), (64, 48));
        let err = check_for_sensor(&payload, 352, 286, &limits).expect_err("shape");
        assert!(matches!(err, CodecError::WrongShape(_)), "{err}");
        // A body that decompresses to 32 MiB behind a header of a 64 x 48 frame.
        let mut bomb = payload[..HEADER_LEN].to_vec();
        let body = zstd::bulk::compress(&vec![0u8; 32 << 20], 19).expect("bomb");
        bomb[20..24].copy_from_slice(&(body.len() as u32).to_le_bytes());
        bomb.extend_from_slice(&body);
        let err = check_for_sensor(&bomb, 64, 48, &limits).expect_err("bomb");
        assert!(err.to_string().contains("declares 33554432 bytes"), "{err}");
        // Two frames where one belongs.
        let mut doubled = payload.clone();
        doubled.extend_from_slice(&payload[HEADER_LEN..]);
        let len = (doubled.len() - HEADER_LEN) as u32;
        doubled[20..24].copy_from_slice(&len.to_le_bytes());
        let err = check_for_sensor(&doubled, 64, 48, &limits).expect_err("two frames");
        assert!(err.to_string().contains("of the body's"), "{err}");
        // A truncated block.
        let mut cut = payload[..payload.len() - 7].to_vec();
        let len = (cut.len() - HEADER_LEN) as u32;
        cut[20..24].copy_from_slice(&len.to_le_bytes());
        let err = check_for_sensor(&cut, 64, 48, &limits).expect_err("cut");
        assert!(matches!(err, CodecError::Corrupt(_)), "{err}");
    }

    fn frame(w: u32, h: u32, seed: u64) -> TapFrame {
        let mut rng = crate::seeded_rng::SeededRng::new(seed, &[1]);
        let taps = (0..w * h)
            .map(|i| {
                let base = 800.0 + 300.0 * ((i % w) as f64 / w as f64);
                std::array::from_fn(|k| {
                    (base + 200.0 * (k as f64 * 1.3).cos() + 12.0 * rng.normal()).clamp(0.0, 4095.0)
                        as u16
                })
            })
            .collect();
        TapFrame {
            width: w,
            height: h,
            full_scale: 4095,
            taps,
        }
    }

    #[test]
    fn transform_and_prediction_invert_exactly_on_extremes() {
        let mut f = frame(17, 9, 3);
        f.full_scale = u16::MAX;
        f.taps[0] = [0, u16::MAX, u16::MAX, 0];
        f.taps[5] = [u16::MAX, 0, 0, u16::MAX];
        f.taps[40] = [u16::MAX; 4];
        f.taps[41] = [0; 4];
        let bytes = encode(&f, 1).expect("encode");
        assert_eq!(decode(&bytes, &CodecLimits::default()).expect("decode"), f);
        for e in [-70000, -1, 0, 1, 65535, 131071] {
            assert_eq!(unzigzag(zigzag(e)), e);
        }
    }
}
