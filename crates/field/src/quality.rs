//! How well a field predicts what it was not trained on: rendered phase outputs of the
//! held-out frames against the simulator's noise-free outputs, next to the error of the noisy
//! measurement itself (the field should predict the truth better than one measurement does).
//! The same score over training frames tells how well the field fits what it was trained on,
//! and the per-frame scores say which frames carry the error.

use std::path::Path;

use serde::Serialize;

use crate::error::{FieldError, Result};
use crate::host_render::{HostField, host_field};
use crate::model::NirfField;
use crate::render::RayBatch;
use crate::scan::{FieldLayout, ScanData};

/// Renders `rays` through `field` (on the host) with `layout`'s grid and sampling;
/// returns phase outputs in counts.
pub fn render_counts(
    field: &HostField,
    layout: &FieldLayout,
    rays: &RayBatch,
    amplitude_ref: f32,
) -> (Vec<f32>, Vec<f32>) {
    let out = field.render(&layout.grid, &layout.sampling, rays, None, false);
    let counts = |v: Vec<f32>| v.into_iter().map(|v| v * amplitude_ref).collect();
    (counts(out.p1), counts(out.p2))
}

/// Relative errors on the scored frames' screen pixels: the held-out frames for
/// [`evaluate`], any chosen frames for [`evaluate_frames`] (the `heldout_` fields then hold
/// those frames' scores).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Quality {
    /// Held-out frames scored.
    pub frames: usize,
    /// Screen pixels scored.
    pub pixels: usize,
    /// `|rendered - truth| / |truth|` over those pixels, truth = noise-free outputs (or the
    /// measurement when there is no truth).
    pub heldout_rel_error: f64,
    /// `|measured - truth| / |truth|`: what one noisy measurement achieves (none without a
    /// noise-free truth).
    pub measurement_rel_error: Option<f64>,
    /// The held-out error over the plain panel: pixels whose truth amplitude is at most three
    /// times the median (squared errors of the few bright highlight pixels dominate the total).
    pub heldout_rel_error_plain: f64,
    /// The held-out error over the brighter pixels (the highlight and its pattern).
    pub heldout_rel_error_bright: f64,
    /// Share of scored pixels that are bright.
    pub bright_share: f64,
    /// Every scored frame's own errors, in the order scored.
    pub per_frame: Vec<FrameQuality>,
}

/// One frame's relative errors.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameQuality {
    /// The frame's index in the bundle.
    pub frame: usize,
    /// Screen pixels scored in it.
    pub pixels: usize,
    /// `|rendered - truth| / |truth|` over its pixels.
    pub rel_error: f64,
    /// `|measured - truth| / |truth|` over its pixels (none without a noise-free truth).
    pub measurement_rel_error: Option<f64>,
    /// Its share of the squared error summed over every scored frame (the shares add up to
    /// one).
    pub error_share: f64,
}

/// Scores the field on the held-out frames; `noise_free` is the folder of noise-free outputs.
pub fn evaluate(
    field: &NirfField,
    layout: &FieldLayout,
    data: &ScanData,
    noise_free: Option<&Path>,
) -> Result<Quality> {
    evaluate_frames(field, layout, data, &data.heldout, noise_free)
}

/// The training frames scored beside the held-out ones: the one just before each held-out
/// frame (its neighbour in the sweep, trained on), so that the two scores compare frames seen
/// from nearly the same place.
pub fn training_neighbours(data: &ScanData) -> Vec<usize> {
    data.heldout
        .iter()
        .filter_map(|&k| {
            (0..k)
                .rev()
                .find(|j| !data.heldout.contains(j) && !data.frames[*j].rays.is_empty())
        })
        .collect()
}

/// Scores the field on `frames` (indices into the bundle), as [`evaluate`] does on the
/// held-out ones. An index past the scan is an error.
pub fn evaluate_frames(
    field: &NirfField,
    layout: &FieldLayout,
    data: &ScanData,
    frames: &[usize],
    noise_free: Option<&Path>,
) -> Result<Quality> {
    let field = host_field(field, &layout.field)?;
    let (mut err, mut meas, mut norm, mut pixels) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    // (error, norm) over plain and bright pixels, split once the median is known.
    let mut scored: Vec<(f64, f64)> = Vec::new();
    // (frame, pixels, error, measurement error, norm) per frame.
    let mut per_frame: Vec<(usize, usize, f64, f64, f64)> = Vec::new();
    for &k in frames {
        let f = data.frames.get(k).ok_or_else(|| {
            FieldError::Data(format!(
                "frame {k} to score: the scan has {} frames",
                data.frames.len()
            ))
        })?;
        if f.rays.is_empty() {
            continue;
        }
        let (err0, meas0, norm0) = (err, meas, norm);
        let (r1, r2) = render_counts(&field, layout, &f.rays, data.amplitude_ref);
        let truth: Option<Vec<f32>> = match noise_free {
            Some(dir) => {
                let path = data.noise_free_file(dir, k);
                let bytes = std::fs::read(&path)
                    .map_err(|e| FieldError::Data(format!("{}: {e}", path.display())))?;
                let arr =
                    nirf_tof::bundle::npy::read(&bytes, &path.display().to_string(), "noise_free")?;
                Some(arr.data)
            }
            None => None,
        };
        for (j, &px) in f.pixels.iter().enumerate() {
            let (t1, t2) = match &truth {
                Some(t) => {
                    let c = t.len() / (data.sensor.pixel_count()).max(1);
                    (t[px as usize * c], t[px as usize * c + 1])
                }
                None => (f.p1[j], f.p2[j]),
            };
            let (t1, t2) = (f64::from(t1), f64::from(t2));
            let e = (f64::from(r1[j]) - t1).powi(2) + (f64::from(r2[j]) - t2).powi(2);
            err += e;
            scored.push((e, t1 * t1 + t2 * t2));
            meas += (f64::from(f.p1[j]) - t1).powi(2) + (f64::from(f.p2[j]) - t2).powi(2);
            norm += t1 * t1 + t2 * t2;
            pixels += 1;
        }
        per_frame.push((k, f.pixels.len(), err - err0, meas - meas0, norm - norm0));
    }
    if pixels == 0 || norm <= 0.0 {
        return Err(FieldError::Data(format!(
            "no screen pixels to score in frames {frames:?}"
        )));
    }
    let mut sizes: Vec<f64> = scored.iter().map(|s| s.1).collect();
    sizes.sort_by(f64::total_cmp);
    let bright_norm = 9.0 * sizes[sizes.len() / 2];
    let split = |bright: bool| {
        let (e, n) = scored
            .iter()
            .filter(|s| (s.1 > bright_norm) == bright)
            .fold((0.0, 0.0), |acc, s| (acc.0 + s.0, acc.1 + s.1));
        if n > 0.0 { (e / n).sqrt() } else { 0.0 }
    };
    Ok(Quality {
        heldout_rel_error_plain: split(false),
        heldout_rel_error_bright: split(true),
        bright_share: scored.iter().filter(|s| s.1 > bright_norm).count() as f64
            / scored.len() as f64,
        frames: per_frame.len(),
        per_frame: per_frame
            .iter()
            .map(|&(frame, px, e, m, n)| FrameQuality {
                frame,
                pixels: px,
                rel_error: if n > 0.0 { (e / n).sqrt() } else { 0.0 },
                measurement_rel_error: noise_free
                    .map(|_| if n > 0.0 { (m / n).sqrt() } else { 0.0 }),
                error_share: if err > 0.0 { e / err } else { 0.0 },
            })
            .collect(),
        pixels,
        heldout_rel_error: (err / norm).sqrt(),
        measurement_rel_error: noise_free.map(|_| (meas / norm).sqrt()),
    })
}
