//! How well a field predicts what it was not trained on: rendered phase outputs of the
//! held-out frames against the simulator's noise-free outputs, next to the error of the noisy
//! measurement itself (the field should predict the truth better than one measurement does).
//! The same score over training frames tells how well the field fits what it was trained on,
//! and the per-frame scores say which frames carry the error; the split into the screen's
//! outline and its inside says how much of it sits where the screen meets its bezel.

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
    /// The held-out error over the scored region's outline: pixels within
    /// [`OUTLINE_RADIUS_PX`] of a pixel the frame does not score (the screen's edge, where
    /// its dark bezel lies between the lit panel and the wall, and a pose or a cell off by
    /// a fraction of a pixel moves the step).
    pub heldout_rel_error_outline: f64,
    /// The held-out error over the rest of the scored pixels.
    pub heldout_rel_error_inside: f64,
    /// Share of scored pixels on the outline.
    pub outline_share: f64,
    /// Share of the squared error summed over the scored pixels that the outline's carry.
    pub outline_error_share: f64,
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

/// How far from a pixel the frame does not score (or the image's border) a scored pixel
/// counts as on the outline, pixels (Chebyshev distance).
pub const OUTLINE_RADIUS_PX: usize = 2;

/// For each of a frame's scored `pixels` (row-major indices into a `width x height`
/// image), whether it lies within `radius` pixels (Chebyshev distance) of a pixel that is
/// not scored or of the image's border (all of them in an image with no pixels, and any
/// index past the image).
pub fn outline_pixels(pixels: &[u32], width: usize, height: usize, radius: usize) -> Vec<bool> {
    if width == 0 || height == 0 {
        return vec![true; pixels.len()];
    }
    let mut scored = vec![false; width * height];
    for &p in pixels {
        if let Some(s) = scored.get_mut(p as usize) {
            *s = true;
        }
    }
    let r = radius as isize;
    pixels
        .iter()
        .map(|&p| {
            let (x, y) = ((p as usize % width) as isize, (p as usize / width) as isize);
            (-r..=r).any(|dy| {
                (-r..=r).any(|dx| {
                    let (u, v) = (x + dx, y + dy);
                    u < 0
                        || v < 0
                        || u >= width as isize
                        || v >= height as isize
                        || !scored[v as usize * width + u as usize]
                })
            })
        })
        .collect()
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
    // Whether each scored pixel lies on its frame's outline, in the order of `scored`.
    let mut on_outline: Vec<bool> = Vec::new();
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
        on_outline.extend(outline_pixels(
            &f.pixels,
            data.sensor.width as usize,
            data.sensor.height as usize,
            OUTLINE_RADIUS_PX,
        ));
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
    // (error, norm) summed over the scored pixels `keep` picks, and the relative error.
    let sums = |keep: &dyn Fn(usize) -> bool| {
        scored
            .iter()
            .enumerate()
            .filter(|(i, _)| keep(*i))
            .fold((0.0f64, 0.0f64), |acc, (_, s)| (acc.0 + s.0, acc.1 + s.1))
    };
    let rel = |(e, n): (f64, f64)| if n > 0.0 { (e / n).sqrt() } else { 0.0 };
    let split = |bright: bool| rel(sums(&|i| (scored[i].1 > bright_norm) == bright));
    let outline = sums(&|i| on_outline[i]);
    let inside = sums(&|i| !on_outline[i]);
    Ok(Quality {
        heldout_rel_error_outline: rel(outline),
        heldout_rel_error_inside: rel(inside),
        outline_share: on_outline.iter().filter(|&&e| e).count() as f64
            / on_outline.len().max(1) as f64,
        outline_error_share: if err > 0.0 { outline.0 / err } else { 0.0 },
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-major indices of the pixels `x0..x1` by `y0..y1` of a `width`-wide image.
    fn block(width: usize, x: std::ops::Range<usize>, y: std::ops::Range<usize>) -> Vec<u32> {
        y.flat_map(|v| x.clone().map(move |u| (v * width + u) as u32))
            .collect()
    }

    #[test]
    fn the_outline_is_the_ring_of_scored_pixels_next_to_unscored_ones() {
        // A 4 x 3 block inside a 6 x 5 image: only its two middle pixels have every
        // neighbour scored.
        let pixels = block(6, 1..5, 1..4);
        let outline = outline_pixels(&pixels, 6, 5, 1);
        let inside: Vec<u32> = pixels
            .iter()
            .zip(&outline)
            .filter(|(_, e)| !**e)
            .map(|(p, _)| *p)
            .collect();
        assert_eq!(inside, vec![2 * 6 + 2, 2 * 6 + 3]);
        // Two pixels out, the block has no inside; no distance at all, no outline.
        assert!(outline_pixels(&pixels, 6, 5, 2).iter().all(|&e| e));
        assert!(outline_pixels(&pixels, 6, 5, 0).iter().all(|&e| !e));
        // The image's border counts as unscored: a fully scored 3 x 3 image is all outline
        // but its centre.
        let all = block(3, 0..3, 0..3);
        let ring = outline_pixels(&all, 3, 3, 1);
        assert_eq!(ring.iter().filter(|&&e| !e).count(), 1);
        assert!(!ring[4]);
        // An index past the image is on the outline; an empty image has nothing inside.
        let mut past = all.clone();
        past.push(9);
        let ring_past = outline_pixels(&past, 3, 3, 1);
        assert!(!ring_past[4] && ring_past[9]);
        assert_eq!(outline_pixels(&[0, 1], 0, 0, 1), vec![true, true]);
    }
}
