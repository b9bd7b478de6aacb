//! The PNG report of a detection run: an amplitude view of the screen with the grid, the
//! coarse stage's suspicious cells and the confirmed cameras with their confidence; the
//! coarse stage's votes per cell as a heat map; and for each camera (or, when none was
//! confirmed, the strongest suspicious cell) the transmittance and return along one ray
//! through it (the paper's Figure 8c).
//!
//! Colours: grid grey, suspicious cells yellow, confirmed cameras red; in the plots
//! transmittance blue, the return orange (scaled to its peak), the surface crossing grey.

use nirf_field::query::RayProfile;
use nirf_tof::preview::{RgbImage, amplitude_preview, sequential};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};

use crate::canvas::Canvas;
use crate::detector::{DetectionRun, TrainedField, ray_through};
use crate::fine::return_profile;
use crate::grid::Cell;

const GREY: [u8; 3] = [110, 110, 110];
const YELLOW: [u8; 3] = [255, 220, 0];
const RED: [u8; 3] = [255, 40, 40];
const WHITE: [u8; 3] = [235, 235, 235];
const BLUE: [u8; 3] = [70, 150, 255];
const ORANGE: [u8; 3] = [255, 150, 40];

/// What the report shows besides the run.
pub struct ReportInputs<'a> {
    /// The sensor.
    pub spec: &'a SensorSpec,
    /// The frame whose amplitude is the backdrop, and its pose.
    pub frame: &'a PhaseFrame,
    /// Its pose.
    pub pose: &'a Pose,
    /// One ray profile per camera shown, with where the ray crosses the surface (metres).
    pub profiles: Vec<(RayProfile, f64)>,
}

/// The cells to outline: suspicious, and confirmed with their confidence.
fn marked_cells(run: &DetectionRun) -> (Vec<Cell>, Vec<(Cell, f64)>) {
    let suspicious = run.coarse.suspicious.iter().map(|c| c.cell).collect();
    let confirmed = run
        .detections
        .cameras
        .iter()
        .map(|c| (c.cell, c.confidence))
        .collect();
    (suspicious, confirmed)
}

fn crop(image: &RgbImage, x0: u32, y0: u32, w: u32, h: u32) -> RgbImage {
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in y0..y0 + h {
        let start = ((y * image.width + x0) * 3) as usize;
        data.extend_from_slice(&image.data[start..start + (w * 3) as usize]);
    }
    RgbImage {
        width: w,
        height: h,
        data,
    }
}

fn screen_view(run: &DetectionRun, inputs: &ReportInputs<'_>) -> RgbImage {
    let screen = &run.screen;
    let full = amplitude_preview(inputs.frame);
    // The screen's bounding box in the image, with a margin, enlarged to about 480 pixels.
    let corners: Vec<[f64; 2]> = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
        .into_iter()
        .filter_map(|uv| screen.project_uv(inputs.spec, inputs.pose, uv, 0.0))
        .collect();
    let (fw, fh) = (f64::from(full.width), f64::from(full.height));
    let lo = |k: usize, max: f64| {
        (corners.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min) - 12.0).clamp(0.0, max - 1.0)
    };
    let hi = |k: usize, max: f64| {
        (corners
            .iter()
            .map(|c| c[k])
            .fold(f64::NEG_INFINITY, f64::max)
            + 12.0)
            .clamp(1.0, max)
    };
    let (x0, y0) = if corners.len() == 4 {
        (lo(0, fw), lo(1, fh))
    } else {
        (0.0, 0.0)
    };
    let (x1, y1) = if corners.len() == 4 {
        (hi(0, fw), hi(1, fh))
    } else {
        (fw, fh)
    };
    let (cw, ch) = (((x1 - x0) as u32).max(1), ((y1 - y0) as u32).max(1));
    let k = (480 / cw).clamp(1, 8);
    let mut canvas = Canvas(crop(&full, x0 as u32, y0 as u32, cw, ch).upscaled(k));
    let kf = f64::from(k);
    let project = |uv: [f64; 2]| {
        screen
            .project_uv(inputs.spec, inputs.pose, uv, 0.0)
            .map(|p| [(p[0] - x0) * kf + 0.5 * kf, (p[1] - y0) * kf + 0.5 * kf])
    };
    let (rows, cols) = (f64::from(screen.grid.rows), f64::from(screen.grid.cols));
    for r in 1..screen.grid.rows {
        let v = f64::from(r) / rows;
        if let (Some(a), Some(b)) = (project([0.0, v]), project([1.0, v])) {
            canvas.line(a, b, GREY);
        }
    }
    for c in 1..screen.grid.cols {
        let u = f64::from(c) / cols;
        if let (Some(a), Some(b)) = (project([u, 0.0]), project([u, 1.0])) {
            canvas.line(a, b, GREY);
        }
    }
    let corners: Option<Vec<[f64; 2]>> = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
        .into_iter()
        .map(project)
        .collect();
    if let Some(c) = corners {
        canvas.polygon(&c, WHITE);
    }
    let cell_quad = |cell: Cell| -> Option<Vec<[f64; 2]>> {
        let (u0, v0) = (f64::from(cell[1]) / cols, f64::from(cell[0]) / rows);
        let (u1, v1) = (u0 + 1.0 / cols, v0 + 1.0 / rows);
        [[u0, v0], [u1, v0], [u1, v1], [u0, v1]]
            .into_iter()
            .map(project)
            .collect()
    };
    let (suspicious, confirmed) = marked_cells(run);
    for cell in suspicious {
        if let Some(q) = cell_quad(cell) {
            canvas.polygon(&q, YELLOW);
        }
    }
    for (cell, confidence) in confirmed {
        if let Some(q) = cell_quad(cell) {
            canvas.polygon(&q, RED);
            let shrunk: Vec<[f64; 2]> = q.iter().map(|p| [p[0] + 1.0, p[1] + 1.0]).collect();
            canvas.polygon(&shrunk, RED);
            let top = q.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
            let left = q.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
            let label = format!("{:.0}%", 100.0 * confidence);
            canvas.text(left as i64, top as i64 - 16, &label, 2, RED);
        }
    }
    canvas.0
}

fn vote_map(run: &DetectionRun) -> RgbImage {
    let grid = run.screen.grid;
    let size = 24i64;
    let (w, h) = (grid.cols as i64 * size, grid.rows as i64 * size);
    let mut canvas = Canvas::blank(w as u32 + 2, h as u32 + 2);
    let mut votes = vec![0usize; (grid.rows * grid.cols) as usize];
    for r in &run.coarse.reflections {
        votes[(r.cell[0] * grid.cols + r.cell[1]) as usize] += 1;
    }
    let top = votes.iter().copied().max().unwrap_or(0).max(1) as f64;
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let v = votes[(row * grid.cols + col) as usize] as f64 / top;
            canvas.fill(
                1 + i64::from(col) * size,
                1 + i64::from(row) * size,
                size - 1,
                size - 1,
                sequential(v.sqrt()),
            );
        }
    }
    let box_of = |cell: Cell| -> Vec<[f64; 2]> {
        let (x, y) = (
            f64::from(cell[1]) * size as f64,
            f64::from(cell[0]) * size as f64,
        );
        let s = size as f64;
        vec![[x, y], [x + s, y], [x + s, y + s], [x, y + s]]
    };
    let (suspicious, confirmed) = marked_cells(run);
    for cell in suspicious {
        canvas.polygon(&box_of(cell), YELLOW);
    }
    for (cell, _) in confirmed {
        canvas.polygon(&box_of(cell), RED);
    }
    canvas.0
}

fn ray_plot(profile: &RayProfile, surface_t: f64, confirmed: bool) -> RgbImage {
    let (w, h) = (240i64, 160i64);
    let mut canvas = Canvas::blank(w as u32, h as u32);
    canvas.polygon(
        &[
            [0.0, 0.0],
            [(w - 1) as f64, 0.0],
            [(w - 1) as f64, (h - 1) as f64],
            [0.0, (h - 1) as f64],
        ],
        if confirmed { RED } else { GREY },
    );
    let n = profile.t.len();
    if n < 2 {
        return canvas.0;
    }
    let (t0, t1) = (f64::from(profile.t[0]), f64::from(profile.t[n - 1]));
    let x_of = |t: f64| 4.0 + (t - t0) / (t1 - t0).max(1e-9) * (w - 8) as f64;
    let y_of = |v: f64| (h - 6) as f64 - v.clamp(0.0, 1.0) * (h - 12) as f64;
    let xs = x_of(surface_t);
    canvas.line([xs, 2.0], [xs, (h - 3) as f64], GREY);
    let ret = return_profile(profile);
    let peak = ret.iter().copied().fold(0.0, f64::max).max(1e-12);
    for k in 1..n {
        let (ta, tb) = (f64::from(profile.t[k - 1]), f64::from(profile.t[k]));
        canvas.line(
            [x_of(ta), y_of(f64::from(profile.transmittance[k - 1]))],
            [x_of(tb), y_of(f64::from(profile.transmittance[k]))],
            BLUE,
        );
        canvas.line(
            [x_of(ta), y_of(ret[k - 1] / peak)],
            [x_of(tb), y_of(ret[k] / peak)],
            ORANGE,
        );
    }
    canvas.0
}

/// The report as one PNG image.
pub fn render_report(run: &DetectionRun, inputs: &ReportInputs<'_>) -> RgbImage {
    let confirmed = !run.detections.cameras.is_empty();
    let mut panels = vec![screen_view(run, inputs), vote_map(run)];
    for (profile, surface_t) in &inputs.profiles {
        panels.push(ray_plot(profile, *surface_t, confirmed));
    }
    let cols = panels.len();
    RgbImage::montage(&panels, cols, 8)
}

/// The report of `run`: the backdrop is the middle frame of the strongest camera's (or, with
/// none, the strongest suspicious cell's) time slots; the ray plots come from the field when
/// one is given (for up to three cameras, else the suspicious cell).
pub fn run_report(
    run: &DetectionRun,
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    trained: Option<&TrainedField<'_>>,
) -> RgbImage {
    let mut shown: Vec<([f64; 2], Vec<usize>)> = run
        .detections
        .cameras
        .iter()
        .take(3)
        .filter_map(|c| {
            let v = run.verdicts.iter().find(|v| v.cell.cell == c.cell)?;
            Some((v.aim_uv, v.agreeing_slots.clone()))
        })
        .collect();
    if shown.is_empty() {
        shown.extend(
            run.coarse
                .suspicious
                .first()
                .map(|c| (c.uv, c.slots.clone())),
        );
    }
    let slot = shown
        .first()
        .and_then(|(_, slots)| slots.get(slots.len() / 2).copied())
        .unwrap_or(frames.len() / 2)
        .min(frames.len().saturating_sub(1));
    let profiles = match trained {
        Some(t) => shown
            .iter()
            .filter_map(|(uv, slots)| {
                let s = slots.get(slots.len() / 2).copied().unwrap_or(slot);
                ray_through(*uv, s, &run.screen, t)
            })
            .collect(),
        None => Vec::new(),
    };
    render_report(
        run,
        &ReportInputs {
            spec,
            frame: &frames[slot],
            pose: &poses[slot],
            profiles,
        },
    )
}
