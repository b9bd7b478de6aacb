//! Frames registered against a frozen field: each frame's six-parameter pose correction
//! solved by damped Gauss-Newton (Levenberg-Marquardt) on its own rays, with the Jacobian of
//! the rendered phase outputs taken by finite differences.
//!
//! Gradient steps on a few dozen rays a frame ([`crate::pose_refine::fit_frozen`]) place a
//! held-out frame only roughly, and on a streak panel seen near head on one pixel of the
//! streak's or an edge's place is most of the frame's error. A frame's rays whose
//! measurement changes most from pixel to pixel (the screen's edges, the streaks' flanks,
//! the lattice's spots) carry nearly all of what places it; a few hundred of them, solved
//! for together, place it against the field closely (in the tests, a frame 2.4 mm off is
//! brought to 0.1 mm). A step is kept only where it lowers the frame's loss over those
//! rays.
//!
//! [`crate::pose_refine::refined_poses`] registers the held-out frames this way after their
//! fit. Training frames are not registered during training: on a streak panel that lowered
//! their own error but not the held-out frames', as the field then follows the registered
//! poses (and a registration of a hundred frames, on the host renderer, costs about fifty
//! training steps).

use nalgebra::{Matrix6, Vector6};
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::host_render::{HostField, RayOffset, ray_offset};
use crate::pose_refine::PoseOffset;
use crate::render::RayBatch;
use crate::scan::{FrameRays, ScanData};
use crate::training::{Trainer, TrainingSet};

/// How frames are registered.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RegisterConfig {
    /// Rays per frame, the most informative ones ([`informative_rays`]).
    pub rays_per_frame: usize,
    /// Gauss-Newton iterations (each renders the rays of the frames whose correction moved
    /// seven times, the others once).
    pub iterations: usize,
    /// Finite-difference step of the Jacobian, radians and metres.
    pub probe: f64,
    /// The largest step of one iteration, per rotation or translation part, radians and
    /// metres.
    pub max_step: f64,
}

impl Default for RegisterConfig {
    fn default() -> Self {
        Self {
            rays_per_frame: 600,
            iterations: 3,
            probe: 5e-4,
            max_step: 0.01,
        }
    }
}

/// The indices (into `frame`'s rays) of at most `n` rays whose measured phase outputs
/// differ most from their neighbours' (the pixels left, right, above and below that the
/// frame also has), relative to the data loss's weight `1 / (|y|^2 + floor^2)`, in
/// counts: where a small move of the pose changes the measurement most.
pub fn informative_rays(frame: &FrameRays, width: usize, floor: f64, n: usize) -> Vec<usize> {
    let index: std::collections::HashMap<u32, usize> = frame
        .pixels
        .iter()
        .enumerate()
        .map(|(j, &p)| (p, j))
        .collect();
    let w = width as i64;
    let mut score: Vec<(f64, usize)> = frame
        .pixels
        .iter()
        .enumerate()
        .map(|(j, &p)| {
            let (y1, y2) = (f64::from(frame.p1[j]), f64::from(frame.p2[j]));
            let (u, p) = (i64::from(p) % w, i64::from(p));
            let mut g = 0.0;
            for (q, ok) in [
                (p - 1, u > 0),
                (p + 1, u + 1 < w),
                (p - w, true),
                (p + w, true),
            ] {
                if let Some(&k) = u32::try_from(q)
                    .ok()
                    .filter(|_| ok)
                    .and_then(|q| index.get(&q))
                {
                    g += (f64::from(frame.p1[k]) - y1).powi(2)
                        + (f64::from(frame.p2[k]) - y2).powi(2);
                }
            }
            (g / (y1 * y1 + y2 * y2 + floor * floor), j)
        })
        .collect();
    score.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut chosen: Vec<usize> = score.iter().take(n).map(|s| s.1).collect();
    chosen.sort_unstable();
    chosen
}

/// Renders `rays` through `field` (on the host) with `trainer`'s layout and sampling, ray
/// `i` shifted by `per_ray[i]`, samples at their bins' centres; phase outputs in training
/// units.
pub fn render_offsets(
    trainer: &Trainer,
    field: &HostField,
    rays: &RayBatch,
    per_ray: &[PoseOffset],
) -> (Vec<f32>, Vec<f32>) {
    let offsets: Vec<RayOffset> = (0..rays.len())
        .map(|i| per_ray.get(i).map_or([0.0; 6], ray_offset))
        .collect();
    let out = field.render(
        &trainer.grid,
        &trainer.sampling,
        rays,
        Some(&offsets),
        false,
    );
    (out.p1, out.p2)
}

/// Each ray's row among `n_rows` (`None` for a row out of range), over the rays of `set`
/// that `rows` covers.
pub(crate) fn ray_rows(set: &TrainingSet, rows: &[i64], n_rows: usize) -> Vec<Option<usize>> {
    rows.iter()
        .take(set.rays.len())
        .map(|&r| usize::try_from(r).ok().filter(|&r| r < n_rows))
        .collect()
}

/// Each ray's correction: its row's (none for a ray without a row).
pub(crate) fn per_ray(row_of: &[Option<usize>], offsets: &[PoseOffset]) -> Vec<PoseOffset> {
    row_of
        .iter()
        .map(|r| r.map_or([0.0; 6], |r| offsets[r]))
        .collect()
}

/// Each ray's weight in the data loss ([`Trainer::loss_weight`]), over the rays `row_of`
/// covers.
pub(crate) fn ray_weights(
    trainer: &Trainer,
    set: &TrainingSet,
    row_of: &[Option<usize>],
) -> Vec<f64> {
    (0..row_of.len())
        .map(|i| trainer.loss_weight(f64::from(set.weight_magnitude(i))))
        .collect()
}

/// Each row's mean weighted data loss over its rays (zero for a row without rays), given
/// the rays' rendered phase outputs and their weights ([`ray_weights`]).
pub(crate) fn mean_row_losses(
    set: &TrainingSet,
    row_of: &[Option<usize>],
    weight: &[f64],
    (p1, p2): (&[f32], &[f32]),
    n_rows: usize,
) -> Vec<f64> {
    let (mut sum, mut count) = (vec![0f64; n_rows], vec![0usize; n_rows]);
    for (i, r) in row_of.iter().enumerate() {
        let Some(r) = *r else {
            continue;
        };
        let (y1, y2) = (f64::from(set.p1[i]), f64::from(set.p2[i]));
        let e = (f64::from(p1[i]) - y1).powi(2) + (f64::from(p2[i]) - y2).powi(2);
        sum[r] += weight[i] * e;
        count[r] += 1;
    }
    sum.iter()
        .zip(&count)
        .map(|(s, &c)| if c > 0 { s / c as f64 } else { 0.0 })
        .collect()
}

/// What a registration found.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// One correction per row, radians and metres (the starting one where no step helped).
    pub offsets: Vec<PoseOffset>,
    /// Each row's mean weighted data loss over its rays at the starting correction.
    pub loss_before: Vec<f64>,
    /// The same at the returned correction (never above `loss_before`).
    pub loss_after: Vec<f64>,
}

/// Registers every row of `set` against `trainer`'s field, frozen: ray `i` belongs to row
/// `rows[i]`, and row `r` starts from correction `start[r]`. Each iteration renders the
/// rays at the current corrections and at six probes (one per parameter), solves each row's
/// damped normal equations for a step, renders the stepped corrections, and keeps a row's
/// step only where its loss fell (raising that row's damping where it did not). An error
/// comes only from reading the field to the host.
pub fn register_frozen(
    trainer: &Trainer,
    set: &TrainingSet,
    rows: &[i64],
    start: &[PoseOffset],
    config: &RegisterConfig,
) -> Result<Registration> {
    let field = trainer.host_field()?;
    let n_rows = start.len();
    let row_of = ray_rows(set, rows, n_rows);
    let n = row_of.len();
    let weight = ray_weights(trainer, set, &row_of);
    let per_ray = |offsets: &[PoseOffset]| per_ray(&row_of, offsets);
    let losses = |p1: &[f32], p2: &[f32]| mean_row_losses(set, &row_of, &weight, (p1, p2), n_rows);
    let mut current = start.to_vec();
    let (mut b1, mut b2) = render_offsets(trainer, &field, &set.rays, &per_ray(&current));
    let mut loss = losses(&b1, &b2);
    let loss_before = loss.clone();
    let mut damping = vec![1e-3f64; n_rows];
    // The probes' renders per parameter, kept between iterations: only the rays of rows
    // whose correction moved since are rendered again (a refused step leaves a row's
    // Jacobian as it was).
    let mut columns: Vec<(Vec<f32>, Vec<f32>)> = vec![(vec![0.0; n], vec![0.0; n]); 6];
    let mut moved = vec![true; n_rows];
    for _ in 0..config.iterations {
        let mut normal = vec![Matrix6::<f64>::zeros(); n_rows];
        let mut rhs = vec![Vector6::<f64>::zeros(); n_rows];
        let stale: Vec<usize> = (0..n)
            .filter(|&i| row_of[i].is_some_and(|r| moved[r]))
            .collect();
        let stale_rays = set.rays.select(&stale);
        for (j, (c1, c2)) in columns.iter_mut().enumerate() {
            let probed: Vec<PoseOffset> = stale
                .iter()
                .map(|&i| {
                    let mut o = row_of[i].map_or([0.0; 6], |r| current[r]);
                    o[j] += config.probe;
                    o
                })
                .collect();
            let (p1, p2) = render_offsets(trainer, &field, &stale_rays, &probed);
            for (k, &i) in stale.iter().enumerate() {
                c1[i] = p1[k];
                c2[i] = p2[k];
            }
        }
        for i in 0..n {
            let Some(r) = row_of[i] else {
                continue;
            };
            let mut j1 = Vector6::<f64>::zeros();
            let mut j2 = Vector6::<f64>::zeros();
            for (j, (c1, c2)) in columns.iter().enumerate() {
                j1[j] = (f64::from(c1[i]) - f64::from(b1[i])) / config.probe;
                j2[j] = (f64::from(c2[i]) - f64::from(b2[i])) / config.probe;
            }
            let (e1, e2) = (
                f64::from(set.p1[i]) - f64::from(b1[i]),
                f64::from(set.p2[i]) - f64::from(b2[i]),
            );
            normal[r] += weight[i] * (j1 * j1.transpose() + j2 * j2.transpose());
            rhs[r] += weight[i] * (j1 * e1 + j2 * e2);
        }
        let candidate: Vec<PoseOffset> = (0..n_rows)
            .map(|r| {
                let h = normal[r];
                let ridge = 1e-12 * h.trace().max(1e-30);
                let mut a = h;
                for d in 0..6 {
                    a[(d, d)] += damping[r] * h[(d, d)] + ridge;
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&rhs[r])) else {
                    return current[r];
                };
                let mut o = current[r];
                for part in [0..3, 3..6] {
                    let norm = step.rows(part.start, 3).norm();
                    let scale = if norm > config.max_step {
                        config.max_step / norm
                    } else {
                        1.0
                    };
                    for d in part {
                        o[d] += scale * step[d];
                    }
                }
                o
            })
            .collect();
        let (c1, c2) = render_offsets(trainer, &field, &set.rays, &per_ray(&candidate));
        let tried = losses(&c1, &c2);
        let better: Vec<bool> = (0..n_rows).map(|r| tried[r] < loss[r]).collect();
        moved.clone_from(&better);
        for r in 0..n_rows {
            if better[r] {
                current[r] = candidate[r];
                loss[r] = tried[r];
                damping[r] = (damping[r] * 0.3).max(1e-6);
            } else {
                damping[r] *= 10.0;
            }
        }
        for i in 0..n {
            if row_of[i].is_some_and(|r| better[r]) {
                b1[i] = c1[i];
                b2[i] = c2[i];
            }
        }
    }
    Ok(Registration {
        offsets: current,
        loss_before,
        loss_after: loss,
    })
}

/// The rays of `frames` (indices into `data.frames`) that register them: each frame's
/// [`informative_rays`], phase outputs in training units, and each ray's row (its frame's
/// position in `frames`).
pub fn registration_set(
    data: &ScanData,
    frames: &[usize],
    floor: f64,
    rays_per_frame: usize,
) -> (TrainingSet, Vec<i64>) {
    let mut set = TrainingSet::default();
    let mut rows = Vec::new();
    let floor_counts = floor * f64::from(data.amplitude_ref);
    for (row, &k) in frames.iter().enumerate() {
        let Some(f) = data.frames.get(k) else {
            continue;
        };
        let chosen = informative_rays(f, data.sensor.width as usize, floor_counts, rays_per_frame);
        set.extend_frame(f, Some(&chosen), data.amplitude_ref);
        rows.extend(std::iter::repeat_n(row as i64, chosen.len()));
    }
    (set, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 x 6 frame whose left half is dark and right half bright, with one bright
    /// pixel in the dark half: the rays chosen are those beside the edge and the spot.
    #[test]
    fn the_rays_chosen_are_those_beside_edges_and_spots() {
        let (w, h) = (10usize, 6usize);
        let mut frame = FrameRays {
            frame: 0,
            pixels: Vec::new(),
            rays: RayBatch::default(),
            p1: Vec::new(),
            p2: Vec::new(),
            scale: Vec::new(),
        };
        for v in 0..h {
            for u in 0..w {
                let mut a = if u < 5 { 100.0 } else { 1000.0 };
                if (u, v) == (1, 3) {
                    a = 900.0;
                }
                frame.pixels.push((v * w + u) as u32);
                frame.rays.push([0.0; 3], [0.0, 0.0, 1.0], 0.1, 0.2, 0);
                frame.p1.push(a);
                frame.p2.push(0.0);
            }
        }
        let chosen = informative_rays(&frame, w, 50.0, 2 * h + 5);
        let at = |j: usize| (frame.pixels[j] as usize % w, frame.pixels[j] as usize / w);
        let mut expected: Vec<usize> = (0..h).flat_map(|v| [v * w + 4, v * w + 5]).collect();
        expected.extend([3 * w + 1, 3 * w, 3 * w + 2, 2 * w + 1, 4 * w + 1]);
        expected.sort_unstable();
        assert_eq!(
            chosen,
            expected,
            "chosen {:?}",
            chosen.iter().map(|&j| at(j)).collect::<Vec<_>>()
        );
        // Fewer rays than asked for when the frame has fewer; none from an empty budget.
        assert_eq!(informative_rays(&frame, w, 50.0, 1000).len(), w * h);
        assert!(informative_rays(&frame, w, 50.0, 0).is_empty());
    }
}
