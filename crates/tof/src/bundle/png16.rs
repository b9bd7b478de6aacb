//! Strict 16-bit PNG reading and writing for the PNG frame encodings.

use std::io::Cursor;

use super::error::{BundleError, Result};

/// The channel layouts the encodings use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channels {
    /// Grey and alpha (`depth_amplitude_u16_png`).
    GreyAlpha,
    /// Red, green, blue, alpha (`taps4_u16_png`).
    Rgba,
}

impl Channels {
    fn count(self) -> usize {
        match self {
            Self::GreyAlpha => 2,
            Self::Rgba => 4,
        }
    }

    fn color_type(self) -> png::ColorType {
        match self {
            Self::GreyAlpha => png::ColorType::GrayscaleAlpha,
            Self::Rgba => png::ColorType::Rgba,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::GreyAlpha => "grey+alpha",
            Self::Rgba => "RGBA",
        }
    }
}

fn color_name(c: png::ColorType) -> &'static str {
    match c {
        png::ColorType::Grayscale => "grey",
        png::ColorType::Rgb => "RGB",
        png::ColorType::Indexed => "palette",
        png::ColorType::GrayscaleAlpha => "grey+alpha",
        png::ColorType::Rgba => "RGBA",
    }
}

/// Decodes a 16-bit PNG of the given layout and size into native `u16` samples, interleaved.
///
/// `file` and `field` name the frame in errors; `encoding` is the encoding's name.
pub fn read(
    bytes: &[u8],
    channels: Channels,
    width: u32,
    height: u32,
    file: &str,
    field: &str,
    encoding: &str,
) -> Result<Vec<u16>> {
    let bad = |m: String| BundleError::invalid(file, field, m);
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let info = reader.info();
    let (got_w, got_h, depth, color) = (info.width, info.height, info.bit_depth, info.color_type);
    if depth != png::BitDepth::Sixteen || color != channels.color_type() {
        return Err(bad(format!(
            "{}-bit {} PNG, expected 16-bit {} for encoding {encoding}",
            depth as u8,
            color_name(color),
            channels.name()
        )));
    }
    if (got_w, got_h) != (width, height) {
        return Err(bad(format!(
            "image is {got_w}x{got_h}, expected {width}x{height} (sensor width x height)"
        )));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("image too large to decode".into()))?;
    let mut buf = vec![0u8; size];
    reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("corrupt or truncated PNG: {e}")))?;
    let expected = width as usize * height as usize * channels.count();
    let samples: Vec<u16> = buf
        .chunks_exact(2)
        .take(expected)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    if samples.len() != expected {
        return Err(bad(format!(
            "corrupt or truncated PNG: {} samples, expected {expected}",
            samples.len()
        )));
    }
    Ok(samples)
}

/// Encodes interleaved `u16` samples as a 16-bit PNG (fast deflate, Sub filter: the taps of
/// neighbouring pixels are close).
pub fn write(samples: &[u16], channels: Channels, width: u32, height: u32) -> Vec<u8> {
    let mut be = Vec::with_capacity(samples.len() * 2);
    for s in samples {
        be.extend_from_slice(&s.to_be_bytes());
    }
    let mut out = Vec::with_capacity(be.len() / 2);
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(channels.color_type());
        encoder.set_depth(png::BitDepth::Sixteen);
        encoder.set_compression(png::Compression::Fast);
        encoder.set_filter(png::Filter::Sub);
        // Writing into a Vec cannot fail for a well-formed header and a buffer of the right
        // size, which this function always builds.
        let mut writer = match encoder.write_header() {
            Ok(w) => w,
            Err(e) => unreachable!("PNG header for {width}x{height}: {e}"),
        };
        if let Err(e) = writer.write_image_data(&be) {
            unreachable!("PNG data of {width}x{height}: {e}");
        }
    }
    out
}
