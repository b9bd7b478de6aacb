//! False-colour PNG previews of frames, for people to look at: amplitude on a perceptual
//! map whose brightness follows the value, with saturated pixels marked, signed phase outputs on a diverging map.

use crate::frame::PhaseFrame;

/// An 8-bit RGB image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

/// Colour of saturated pixels in amplitude previews (cyan, which the ramp never takes).
pub const SATURATED_RGB: [u8; 3] = [0, 255, 255];

/// Control points of a perceptual ramp from black through purple, red and orange to pale
/// yellow (close to matplotlib's inferno): brightness rises monotonically with the value.
const RAMP: [[f64; 3]; 8] = [
    [0.0, 0.0, 4.0],
    [40.0, 11.0, 84.0],
    [101.0, 21.0, 110.0],
    [159.0, 42.0, 99.0],
    [212.0, 72.0, 66.0],
    [245.0, 125.0, 21.0],
    [250.0, 193.0, 39.0],
    [252.0, 255.0, 164.0],
];

/// The sequential colour map at `x` in `[0, 1]`: dark for low values, bright for high.
pub fn sequential(x: f64) -> [u8; 3] {
    let x = x.clamp(0.0, 1.0) * (RAMP.len() - 1) as f64;
    let k = (x.floor() as usize).min(RAMP.len() - 2);
    let t = x - k as f64;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (RAMP[k][c] + (RAMP[k + 1][c] - RAMP[k][c]) * t).round() as u8;
    }
    out
}

/// A blue-white-red diverging map at `x` in `[-1, 1]`.
pub fn diverging(x: f64) -> [u8; 3] {
    let x = x.clamp(-1.0, 1.0);
    let white = [0.97, 0.97, 0.97];
    let end = if x < 0.0 {
        [0.23, 0.30, 0.75]
    } else {
        [0.71, 0.02, 0.15]
    };
    let t = x.abs();
    let mut out = [0u8; 3];
    for k in 0..3 {
        out[k] = ((white[k] + (end[k] - white[k]) * t) * 255.0).round() as u8;
    }
    out
}

fn percentile(values: impl Iterator<Item = f64>, q: f64) -> f64 {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Amplitude on a log scale up to its 99.5th percentile; saturated pixels magenta, invalid
/// ones black.
pub fn amplitude_preview(frame: &PhaseFrame) -> RgbImage {
    let top = percentile(frame.amplitude.iter().map(|&a| f64::from(a)), 0.995).max(1.0);
    let scale = (1.0 + top).ln();
    let mut data = Vec::with_capacity(frame.len() * 3);
    for i in 0..frame.len() {
        let rgb = if !frame.valid[i] {
            [0, 0, 0]
        } else if frame.saturated[i] {
            SATURATED_RGB
        } else {
            sequential((1.0 + f64::from(frame.amplitude[i]).max(0.0)).ln() / scale)
        };
        data.extend_from_slice(&rgb);
    }
    RgbImage {
        width: frame.width,
        height: frame.height,
        data,
    }
}

/// A signed image on the diverging map, scaled to its 99th percentile of magnitude.
pub fn signed_preview(width: u32, height: u32, values: &[f32]) -> RgbImage {
    let top = percentile(values.iter().map(|&v| f64::from(v).abs()), 0.99).max(1e-6);
    let mut data = Vec::with_capacity(values.len() * 3);
    for &v in values {
        data.extend_from_slice(&diverging(f64::from(v) / top));
    }
    RgbImage {
        width,
        height,
        data,
    }
}

impl RgbImage {
    /// Nearest-neighbour enlargement by an integer factor.
    pub fn upscaled(&self, k: u32) -> RgbImage {
        let (w, h) = (self.width * k, self.height * k);
        let mut data = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                let i = (((y / k) * self.width + x / k) * 3) as usize;
                data.extend_from_slice(&self.data[i..i + 3]);
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Images side by side in a grid of `cols` columns with a dark gutter.
    pub fn montage(images: &[RgbImage], cols: usize, gutter: u32) -> RgbImage {
        let cols = cols.max(1);
        let rows = images.len().div_ceil(cols);
        let cw = images.iter().map(|i| i.width).max().unwrap_or(0);
        let ch = images.iter().map(|i| i.height).max().unwrap_or(0);
        let w = cols as u32 * cw + (cols as u32 + 1) * gutter;
        let h = rows as u32 * ch + (rows as u32 + 1) * gutter;
        let mut data = vec![24u8; (w * h * 3) as usize];
        for (n, img) in images.iter().enumerate() {
            let ox = gutter + (n % cols) as u32 * (cw + gutter);
            let oy = gutter + (n / cols) as u32 * (ch + gutter);
            for y in 0..img.height {
                let src = ((y * img.width) * 3) as usize;
                let dst = (((oy + y) * w + ox) * 3) as usize;
                data[dst..dst + (img.width * 3) as usize]
                    .copy_from_slice(&img.data[src..src + (img.width * 3) as usize]);
            }
        }
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Encodes as an 8-bit RGB PNG.
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = match encoder.write_header() {
                Ok(w) => w,
                Err(e) => unreachable!("PNG header for {}x{}: {e}", self.width, self.height),
            };
            if let Err(e) = writer.write_image_data(&self.data) {
                unreachable!("PNG data of {}x{}: {e}", self.width, self.height);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_maps_brighten_monotonically_and_diverge_through_white() {
        let luma =
            |c: [u8; 3]| 0.3 * f64::from(c[0]) + 0.59 * f64::from(c[1]) + 0.11 * f64::from(c[2]);
        let mut last = -1.0;
        for i in 0..=100 {
            let l = luma(sequential(f64::from(i) / 100.0));
            assert!(l > last, "brightness falls at {i}");
            last = l;
        }
        assert_eq!(diverging(0.0), [247, 247, 247]);
        assert!(diverging(-1.0)[2] > 150 && diverging(1.0)[0] > 150);
    }

    #[test]
    fn amplitude_preview_marks_saturation() {
        let mut f = PhaseFrame::zeros(2, 1);
        f.amplitude = vec![10.0, 20.0];
        f.saturated[1] = true;
        let img = amplitude_preview(&f);
        assert_eq!(&img.data[3..6], &SATURATED_RGB);
        assert_ne!(&img.data[0..3], &SATURATED_RGB);
    }
}
