//! The three frame encodings of `capture-format.md`, decoded to and encoded from
//! [`FrameData`].

use std::f64::consts::TAU;

use super::error::{BundleError, Result};
use super::manifest::Encoding;
use super::npy;
use super::png16::{self, Channels};
use crate::frame::{PhaseFrame, TapFrame};
use crate::sensor::SensorSpec;

/// A decoded frame: raw taps where the encoding has them, phase outputs otherwise.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameData {
    /// Raw taps (`taps4_u16_png`).
    Taps(TapFrame),
    /// Phase outputs (`phasor_f32_npy`, `depth_amplitude_u16_png`).
    Phase(PhaseFrame),
}

impl FrameData {
    /// The phase outputs of this frame.
    pub fn phase_frame(&self) -> PhaseFrame {
        match self {
            Self::Taps(t) => t.phase_frame(),
            Self::Phase(p) => p.clone(),
        }
    }
}

/// Decodes the bytes of one frame file. `file` and `field` name it in errors.
pub fn decode(
    encoding: Encoding,
    bytes: &[u8],
    spec: &SensorSpec,
    file: &str,
    field: &str,
) -> Result<FrameData> {
    let (w, h) = (spec.width, spec.height);
    match encoding {
        Encoding::Taps4U16Png => {
            let samples = png16::read(bytes, Channels::Rgba, w, h, file, field, encoding.name())?;
            let full_scale = spec.full_scale_counts();
            let mut taps = Vec::with_capacity(samples.len() / 4);
            for (idx, c) in samples.chunks_exact(4).enumerate() {
                if let Some(&over) = c.iter().find(|&&v| v > full_scale) {
                    return Err(BundleError::invalid(
                        file,
                        field,
                        format!(
                            "tap value {over} at pixel ({}, {}) exceeds 2^adc_bits - 1 = {full_scale} (sensor.adc_bits = {})",
                            idx % w as usize,
                            idx / w as usize,
                            spec.adc_bits
                        ),
                    ));
                }
                taps.push([c[0], c[1], c[2], c[3]]);
            }
            Ok(FrameData::Taps(TapFrame {
                width: w,
                height: h,
                full_scale,
                taps,
            }))
        }
        Encoding::PhasorF32Npy => {
            let arr = npy::read(bytes, file, field)?;
            let channels = match arr.shape.as_slice() {
                [hh, ww, c] if *hh == h as usize && *ww == w as usize && (*c == 2 || *c == 3) => *c,
                other => {
                    return Err(BundleError::invalid(
                        file,
                        field,
                        format!(
                            "array of shape {other:?}, expected ({h}, {w}, 2) or ({h}, {w}, 3) (sensor height, width, channels)"
                        ),
                    ));
                }
            };
            let mut frame = PhaseFrame::zeros(w, h);
            for (idx, px) in arr.data.chunks_exact(channels).enumerate() {
                if px.iter().any(|v| !v.is_finite()) {
                    return Err(BundleError::invalid(
                        file,
                        field,
                        format!(
                            "non-finite value at pixel ({}, {}), expected finite phase outputs",
                            idx % w as usize,
                            idx / w as usize
                        ),
                    ));
                }
                frame.p1[idx] = px[0];
                frame.p2[idx] = px[1];
                frame.amplitude[idx] = if channels == 3 {
                    px[2]
                } else {
                    px[0].hypot(px[1])
                };
            }
            Ok(FrameData::Phase(frame))
        }
        Encoding::DepthAmplitudeU16Png => {
            let samples = png16::read(
                bytes,
                Channels::GreyAlpha,
                w,
                h,
                file,
                field,
                encoding.name(),
            )?;
            let mut frame = PhaseFrame::zeros(w, h);
            for (idx, c) in samples.chunks_exact(2).enumerate() {
                let (depth, amp) = (c[0], f64::from(c[1]));
                if depth == 0 {
                    frame.valid[idx] = false;
                    continue;
                }
                // metres = value / 65535 * c / (2 f), and phi = 4 pi f d / c = 2 pi value / 65535.
                let phi = TAU * f64::from(depth) / 65535.0;
                frame.p1[idx] = (amp * phi.cos()) as f32;
                frame.p2[idx] = (amp * phi.sin()) as f32;
                frame.amplitude[idx] = amp as f32;
            }
            Ok(FrameData::Phase(frame))
        }
    }
}

/// Encodes one frame. Raw taps can be written in every encoding; phase outputs in the two
/// that do not need taps.
pub fn encode(encoding: Encoding, frame: &FrameData, spec: &SensorSpec) -> Result<Vec<u8>> {
    let (w, h) = (spec.width, spec.height);
    let size = match frame {
        FrameData::Taps(t) => (t.width, t.height),
        FrameData::Phase(p) => (p.width, p.height),
    };
    if size != (w, h) {
        return Err(BundleError::invalid(
            "(frame)",
            "size",
            format!(
                "frame is {}x{}, expected {w}x{h} (sensor width x height)",
                size.0, size.1
            ),
        ));
    }
    match (encoding, frame) {
        (Encoding::Taps4U16Png, FrameData::Taps(t)) => {
            let samples: Vec<u16> = t.taps.iter().flatten().copied().collect();
            Ok(png16::write(&samples, Channels::Rgba, w, h))
        }
        (Encoding::Taps4U16Png, FrameData::Phase(_)) => Err(BundleError::invalid(
            "(frame)",
            "encoding",
            "taps4_u16_png needs raw taps, but this frame holds phase outputs only",
        )),
        (Encoding::PhasorF32Npy, _) => {
            let p = frame.phase_frame();
            let mut data = Vec::with_capacity(p.len() * 3);
            for idx in 0..p.len() {
                data.extend_from_slice(&[p.p1[idx], p.p2[idx], p.amplitude[idx]]);
            }
            Ok(npy::write_f32(&[h as usize, w as usize, 3], &data))
        }
        (Encoding::DepthAmplitudeU16Png, _) => {
            let p = frame.phase_frame();
            let mut samples = Vec::with_capacity(p.len() * 2);
            for idx in 0..p.len() {
                let amp = p.amplitude[idx];
                if !p.valid[idx] || amp <= 0.0 {
                    samples.extend_from_slice(&[0, 0]);
                    continue;
                }
                let phi =
                    crate::phasor::wrap_phase(f64::from(p.p2[idx]).atan2(f64::from(p.p1[idx])));
                let depth = ((phi / TAU * 65535.0).round() as u32).clamp(1, 65535) as u16;
                let amp = amp.round().clamp(0.0, 65535.0) as u16;
                samples.extend_from_slice(&[depth, amp]);
            }
            Ok(png16::write(&samples, Channels::GreyAlpha, w, h))
        }
    }
}
