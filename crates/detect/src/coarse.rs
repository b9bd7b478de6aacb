//! The coarse stage (paper, section 5.2): in each time slot's view of the screen, small
//! blobs where phase outputs 1 and 2 depart from the plain panel around them; superimposed
//! over the time slots on the reflection grid, the cells where they keep appearing are
//! suspicious, with the slots in which they appear.
//!
//! The paper's indicator is the difference between phase output 1 and phase output 2 on the
//! screen, which a camera disturbs through its slightly deeper double reflection. Here it is
//! taken as the local residual of the phasor `P1 + i P2`: each pixel minus the per-channel
//! median of its neighbourhood, in units of the view's robust noise. That residual carries
//! both the phase difference (the camera's return arrives later) and the brightness of the
//! retro-reflection, and it does not depend on where the phase happens to wrap.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use nirf_field::outline_align::filled_screen_region;
use nirf_field::screen_prompt::{MaskSeed, ScreenHint};
use nirf_field::slab::SlabConfig;
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::blob::connected_components;
use crate::grid::Cell;
use crate::screen::Screen;

/// One time slot's view: the phase outputs seen from a pose.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// The time slot (frame position in the scan).
    pub slot: usize,
    /// The sensor pose.
    pub pose: Pose,
    /// Phase output 1 per pixel (`width * height`).
    pub p1: Vec<f32>,
    /// Phase output 2 per pixel.
    pub p2: Vec<f32>,
    /// Pixels that carry a value.
    pub valid: Vec<bool>,
}

/// Settings of the coarse stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoarseConfig {
    /// Half-size of the neighbourhood whose median is the plain panel, pixels.
    pub window_px: usize,
    /// A pixel stands out at this many robust standard deviations.
    pub threshold_sigma: f64,
    /// Blobs of more pixels than this are not a camera (LAPD's finding: up to about 9).
    pub max_blob_px: usize,
    /// Pixels this close to the screen's edge in the image are skipped: those that mix
    /// the panel with what surrounds it would stand out. A camera nearer the edge than this
    /// (about 5 mm on a phone at 60 cm) is missed.
    pub edge_margin_px: usize,
    /// A cell is suspicious when blobs land in it in at least this many time slots.
    pub min_slots: usize,
    /// How each frame's own outline of the screen is found.
    pub slab: SlabConfig,
}

impl Default for CoarseConfig {
    fn default() -> Self {
        Self {
            window_px: 3,
            threshold_sigma: 6.0,
            max_blob_px: 9,
            edge_margin_px: 2,
            min_slots: 3,
            slab: SlabConfig::default(),
        }
    }
}

/// A blob in one view that fits one cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reflection {
    /// The time slot.
    pub slot: usize,
    /// The cell.
    pub cell: Cell,
    /// Centroid in screen coordinates.
    pub uv: [f64; 2],
    /// Centroid in the image, pixels.
    pub pixel: [f64; 2],
    /// Peak score, robust standard deviations.
    pub score: f64,
    /// Pixels in the blob.
    pub area: usize,
    /// Tangent of the angle between the ray to the blob and the screen's normal: the
    /// screen point of an oblique view moves most with an error in the plane's depth.
    pub obliqueness: f64,
}

/// A cell where reflections kept appearing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuspiciousCell {
    /// The cell.
    pub cell: Cell,
    /// Median centroid of its most frontal reflections, screen coordinates.
    pub uv: [f64; 2],
    /// The time slots in which it appeared, ascending.
    pub slots: Vec<usize>,
    /// Its strongest reflection's score.
    pub peak_score: f64,
}

/// What the coarse stage found.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CoarseResult {
    /// Every counted reflection, by slot.
    pub reflections: Vec<Reflection>,
    /// Suspicious cells, strongest first.
    pub suspicious: Vec<SuspiciousCell>,
    /// Views the screen was not fully in (skipped).
    pub skipped_views: usize,
}

fn median_of(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

/// The residual score image of one view over the screen pixels `inside`: `|z - median(z)|`
/// over the neighbourhood, divided by 1.4826 times its median over the screen. Zero outside.
pub fn residual_scores(view: &View, width: usize, inside: &[bool], window_px: usize) -> Vec<f32> {
    let n = view.p1.len();
    let height = n / width.max(1);
    let mut residual = vec![0.0f32; n];
    let r = window_px as isize;
    let mut a = Vec::with_capacity((2 * window_px + 1).pow(2));
    let mut b = Vec::with_capacity(a.capacity());
    let mut on_screen = Vec::new();
    for i in 0..n {
        if !inside[i] {
            continue;
        }
        let (u, v) = ((i % width) as isize, (i / width) as isize);
        a.clear();
        b.clear();
        for dv in -r..=r {
            for du in -r..=r {
                let (x, y) = (u + du, v + dv);
                if x < 0 || y < 0 || x >= width as isize || y >= height as isize {
                    continue;
                }
                let j = y as usize * width + x as usize;
                if inside[j] {
                    a.push(view.p1[j]);
                    b.push(view.p2[j]);
                }
            }
        }
        let (m1, m2) = (median_of(&mut a), median_of(&mut b));
        residual[i] = (view.p1[i] - m1).hypot(view.p2[i] - m2);
        on_screen.push(residual[i]);
    }
    let scale = 1.4826 * median_of(&mut on_screen);
    if scale > 0.0 {
        residual.iter_mut().for_each(|x| *x /= scale);
    }
    residual
}

/// The frame's own screen region (see [`filled_screen_region`]); `None` when the frame shows
/// no outline.
fn filled_screen_mask(
    view: &View,
    spec: &SensorSpec,
    seed: MaskSeed,
    config: &CoarseConfig,
) -> Option<Vec<bool>> {
    let n = spec.width as usize * spec.height as usize;
    let frame = PhaseFrame {
        width: spec.width,
        height: spec.height,
        p1: view.p1.clone(),
        p2: view.p2.clone(),
        amplitude: view
            .p1
            .iter()
            .zip(&view.p2)
            .map(|(a, b)| a.hypot(*b))
            .collect(),
        saturated: vec![false; n],
        valid: view.valid.clone(),
    };
    let region = filled_screen_region(spec, &frame, seed, &config.slab);
    region.iter().any(|r| *r).then_some(region)
}

/// How much of the projected screen a view's own dark region may leave out and still be
/// trusted: a pose a few millimetres off leaves out a strip a pixel or so wide along the
/// outline, about 5% of a phone's screen at 60 cm.
const REGION_SHORTFALL: f64 = 0.12;

/// The pixels of the projected screen `on_screen` that the view's dark region `seen` covers
/// too, or `on_screen` alone when `seen` leaves out more than [`REGION_SHORTFALL`] of it: a
/// bright streak of the panel's pattern that runs across the whole screen cuts the dark
/// region in two, the seed keeps one side, and the other side, cameras and all, would be
/// hidden from the coarse stage in that view.
fn agreed_screen(on_screen: Vec<bool>, seen: &[bool]) -> Vec<bool> {
    let projected = on_screen.iter().filter(|p| **p).count();
    let agreed: Vec<bool> = on_screen.iter().zip(seen).map(|(a, b)| *a && *b).collect();
    let kept = agreed.iter().filter(|p| **p).count();
    if (kept as f64) < (1.0 - REGION_SHORTFALL) * projected as f64 {
        on_screen
    } else {
        agreed
    }
}

/// `mask` less every pixel within `by` pixels (4-neighbour steps) of its outside.
fn erode(mask: &[bool], width: usize, by: usize) -> Vec<bool> {
    let n = mask.len();
    let mut out = mask.to_vec();
    for _ in 0..by {
        let prev = out.clone();
        for (i, o) in out.iter_mut().enumerate() {
            let u = i % width;
            let keep = prev[i]
                && u > 0
                && u + 1 < width
                && i >= width
                && i + width < n
                && prev[i - 1]
                && prev[i + 1]
                && prev[i - width]
                && prev[i + width];
            *o = keep;
        }
    }
    out
}

/// Finds the reflections of one view that fit a cell of the screen's grid; `hint` says where
/// the view's own dark screen region is sought (the operator's prompt, or the image centre).
pub fn view_reflections(
    view: &View,
    spec: &SensorSpec,
    screen: &Screen,
    hint: &ScreenHint,
    config: &CoarseConfig,
) -> Option<Vec<Reflection>> {
    let to_screen = screen.image_to_screen(spec, &view.pose)?;
    let width = spec.width as usize;
    let n = width * spec.height as usize;
    let on_screen: Vec<bool> = (0..n)
        .map(|i| {
            view.valid[i]
                && to_screen
                    .apply([(i % width) as f64, (i / width) as f64])
                    .is_some_and(|uv| (0.0..=1.0).contains(&uv[0]) && (0.0..=1.0).contains(&uv[1]))
        })
        .collect();
    // Where the data agree: the dark region the frame shows (its holes filled, so that the
    // highlight and the camera stay in). A pose a few millimetres off would otherwise put the
    // panel's edge inside the projected outline.
    let seen = filled_screen_mask(view, spec, hint.seed_for(spec, &view.pose), config);
    let on_screen = match seen {
        Some(seen) => agreed_screen(on_screen, &seen),
        None => on_screen,
    };
    let inside = erode(&on_screen, width, config.edge_margin_px);
    if inside.iter().filter(|x| **x).count() < 50 {
        return None;
    }
    let scores = residual_scores(view, width, &inside, config.window_px);
    let threshold = config.threshold_sigma as f32;
    let mask: Vec<bool> = scores.iter().map(|&s| s >= threshold).collect();
    let mut out = Vec::new();
    for blob in connected_components(&mask, &scores, width) {
        if blob.area() > config.max_blob_px {
            continue;
        }
        let pixels: Vec<[f64; 2]> = blob
            .pixels
            .iter()
            .map(|&i| [(i % width) as f64, (i / width) as f64])
            .collect();
        if let Some(hit) = screen.grid.place_blob(&to_screen, &pixels, blob.centroid) {
            let rc = spec
                .intrinsics
                .ray_camera(blob.centroid[0], blob.centroid[1]);
            let dir = screen
                .slab
                .dir_to_local(&(view.pose.isometry().rotation * Vector3::new(rc[0], rc[1], rc[2])));
            out.push(Reflection {
                obliqueness: dir.x.hypot(dir.y) / dir.z.abs().max(1e-9),
                slot: view.slot,
                cell: hit.cell,
                uv: hit.uv,
                pixel: blob.centroid,
                score: f64::from(blob.peak),
                area: blob.area(),
            });
        }
    }
    Some(out)
}

/// Superimposes the reflections of every view on the grid: a cell seen in at least
/// `min_slots` slots is suspicious.
pub fn superimpose(reflections: &[Reflection], config: &CoarseConfig) -> Vec<SuspiciousCell> {
    let mut by_cell: BTreeMap<Cell, Vec<&Reflection>> = BTreeMap::new();
    for r in reflections {
        by_cell.entry(r.cell).or_default().push(r);
    }
    let mut cells: Vec<SuspiciousCell> = by_cell
        .into_iter()
        .filter_map(|(cell, hits)| {
            let mut slots: Vec<usize> = hits.iter().map(|h| h.slot).collect();
            slots.sort_unstable();
            slots.dedup();
            if slots.len() < config.min_slots {
                return None;
            }
            // The screen point from the most frontal half of the views (at least 3): an error
            // in the plane's depth moves an oblique view's point the most.
            let mut frontal: Vec<&&Reflection> = hits.iter().collect();
            frontal.sort_by(|a, b| a.obliqueness.total_cmp(&b.obliqueness));
            frontal.truncate((hits.len() / 2).max(3).min(hits.len()));
            let mut us: Vec<f64> = frontal.iter().map(|h| h.uv[0]).collect();
            let mut vs: Vec<f64> = frontal.iter().map(|h| h.uv[1]).collect();
            us.sort_by(f64::total_cmp);
            vs.sort_by(f64::total_cmp);
            let peak_score = hits.iter().map(|h| h.score).fold(0.0, f64::max);
            Some(SuspiciousCell {
                cell,
                uv: [us[us.len() / 2], vs[vs.len() / 2]],
                slots,
                peak_score,
            })
        })
        .collect();
    cells.sort_by(|a, b| {
        b.slots
            .len()
            .cmp(&a.slots.len())
            .then(b.peak_score.total_cmp(&a.peak_score))
    });
    cells
}

/// Runs the coarse stage over `views`.
pub fn coarse_stage(
    views: &[View],
    spec: &SensorSpec,
    screen: &Screen,
    hint: &ScreenHint,
    config: &CoarseConfig,
) -> CoarseResult {
    let mut result = CoarseResult::default();
    for view in views {
        match view_reflections(view, spec, screen, hint, config) {
            Some(found) => result.reflections.extend(found),
            None => result.skipped_views += 1,
        }
    }
    result.suspicious = superimpose(&result.reflections, config);
    result
}
