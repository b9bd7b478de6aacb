//! A bundle made ready for training: the slab found in its frames, the rays of every frame
//! that meet the screen with their measured phase outputs, the held-out split, and the
//! field's layout for that slab.

use std::path::Path;

use nalgebra::Vector3;
use nirf_tof::{Bundle, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::error::{FieldError, Result};
use crate::model::{FieldConfig, LobeConfig, SurfacePrior};
use crate::outline_align::{align_found_poses, aligned_poses};
use crate::pose_init::{InitReport, initial_poses};
use crate::pose_smooth::tracked_poses;
use crate::render::{GridPlacement, RayBatch, Sampling};
use crate::slab::{ScreenSlab, SlabConfig};
use crate::training::TrainingSet;

/// The rays of one frame that cross the slab.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameRays {
    /// Position of the frame in the manifest.
    pub frame: usize,
    /// Pixel index (`v * width + u`) of each ray.
    pub pixels: Vec<u32>,
    /// The rays, in the slab's frame.
    pub rays: RayBatch,
    /// Measured phase output 1, counts.
    pub p1: Vec<f32>,
    /// Measured phase output 2, counts.
    pub p2: Vec<f32>,
    /// Each ray's reference magnitude for the relative loss, counts: the median measured
    /// magnitude of the frame's other rays within [`WEIGHT_RADIUS_PX`] of its pixel
    /// ([`neighbour_magnitudes`]). Empty: each ray's own measurement.
    pub scale: Vec<f32>,
}

/// How far (Chebyshev distance, pixels) the neighbours reach whose measurements give a
/// ray its weight in the relative loss.
pub const WEIGHT_RADIUS_PX: usize = 2;

/// For each of a frame's rays at `pixels` (row-major in an image `width` wide) measuring
/// `p1`, `p2`: the median magnitude measured by the frame's other rays within `radius`
/// pixels, or its own magnitude when it has no such neighbour.
///
/// A relative loss that weighs a ray by `1 / |y|^2` of its own noisy measurement `y`
/// weighs the rays that read low more than those that read high, and its fit reads low by
/// about the measurement's relative variance: 1 to 2% on a panel seen obliquely, where a
/// pixel's noise is 10% (the held-out frames of a Fold4 scan rendered 1.4 to 2% dim). The
/// neighbours' noise is independent of the ray's own, so they weigh without that bias. Their
/// median, not their mean: beside the screen's outline, where the bezel's dark pixels meet
/// the wall's bright ones, most of a pixel's neighbours lie on its own side, and the median
/// keeps its weight that side's (a mean there weighed the wall's edge pixels as the bezel's
/// and moved the held-out frames' registration).
pub fn neighbour_magnitudes(
    pixels: &[u32],
    p1: &[f32],
    p2: &[f32],
    width: usize,
    radius: usize,
) -> Vec<f32> {
    let own: Vec<f32> = p1.iter().zip(p2).map(|(a, b)| a.hypot(*b)).collect();
    if width == 0 || pixels.is_empty() {
        return own;
    }
    let height = pixels
        .iter()
        .map(|&p| p as usize / width)
        .max()
        .unwrap_or(0)
        + 1;
    // Each pixel's ray, if the frame has one there.
    let mut at = vec![u32::MAX; width * height];
    for (j, &p) in pixels.iter().enumerate() {
        if let Some(slot) = at.get_mut(p as usize) {
            *slot = j as u32;
        }
    }
    let r = radius as isize;
    pixels
        .iter()
        .enumerate()
        .map(|(j, &p)| {
            let (x, y) = ((p as usize % width) as isize, (p as usize / width) as isize);
            let mut near: Vec<f32> = Vec::with_capacity((2 * radius + 1).pow(2));
            for dy in -r..=r {
                for dx in -r..=r {
                    let (u, v) = (x + dx, y + dy);
                    if (dx == 0 && dy == 0)
                        || u < 0
                        || v < 0
                        || u >= width as isize
                        || v >= height as isize
                    {
                        continue;
                    }
                    let k = at[v as usize * width + u as usize];
                    if k != u32::MAX {
                        near.push(own[k as usize]);
                    }
                }
            }
            median(&mut near).unwrap_or(own[j])
        })
        .collect()
}

/// The median of `values` (the mean of the middle two of an even count), reordering them;
/// `None` when empty.
fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    let n = values.len();
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    })
}

/// A bundle made ready for training.
#[derive(Debug, Clone)]
pub struct ScanData {
    /// The sensor.
    pub sensor: SensorSpec,
    /// The slab around the screen.
    pub slab: ScreenSlab,
    /// The pose of every frame training uses.
    pub poses: Vec<Pose>,
    /// Every frame's rays.
    pub frames: Vec<FrameRays>,
    /// Frames held out of training (the paper's 100/20 split: every sixth).
    pub heldout: Vec<usize>,
    /// Phase outputs are divided by this (the median amplitude of the training rays) for
    /// training, so that the loss is of order one.
    pub amplitude_ref: f32,
    /// Frame file names, for finding noise-free outputs named like them.
    pub frame_files: Vec<String>,
    /// How the poses were found when the bundle has none (then the world frame is the
    /// screen's, see [`crate::pose_init`]); `None` when the bundle gave them.
    pub pose_init: Option<InitReport>,
}

/// Every sixth frame, from the sixth: 20 of 120.
pub fn heldout_frames(frames: usize) -> Vec<usize> {
    (0..frames).filter(|k| k % 6 == 5).collect()
}

/// The frame whose time code frame `k` uses: itself when it is trained on, else the nearest
/// trained frame in time (the earlier one on a tie).
pub fn time_code_frame(k: usize, heldout: &[usize], frames: usize) -> usize {
    if !heldout.contains(&k) {
        return k;
    }
    (1..frames)
        .flat_map(|d| [k.checked_sub(d), Some(k + d).filter(|&j| j < frames)])
        .flatten()
        .find(|j| !heldout.contains(j))
        .unwrap_or(k)
}

impl ScanData {
    /// Width of one pixel on the screen at the median distance from the training poses to
    /// the slab's centre, metres (head-on; an oblique view spreads it further).
    pub fn pixel_footprint_m(&self) -> f64 {
        let centre = self.slab.to_world(&Vector3::new(
            0.5 * (self.slab.min[0] + self.slab.max[0]),
            0.5 * (self.slab.min[1] + self.slab.max[1]),
            0.0,
        ));
        let mut distances: Vec<f64> = self
            .poses
            .iter()
            .map(|p| (p.position() - centre).norm())
            .collect();
        if distances.is_empty() {
            return 0.0;
        }
        distances.sort_by(f64::total_cmp);
        distances[distances.len() / 2] / self.sensor.intrinsics.fx
    }

    /// Reads every frame of `bundle`, finds the slab and gathers the rays crossing it.
    pub fn from_bundle(bundle: &Bundle, slab_config: &SlabConfig) -> Result<Self> {
        let m = bundle.manifest();
        let phase: Vec<_> = (0..bundle.len())
            .map(|k| bundle.read_phase_frame(k))
            .collect::<std::result::Result<_, _>>()?;
        let spec = bundle.sensor().clone();
        let (poses, mut pose_init) = if m.has_poses() {
            let poses: Vec<Pose> = m.frames.iter().filter_map(|f| f.pose).collect();
            if poses.len() != phase.len() {
                return Err(FieldError::Data(format!(
                    "{}: {} of {} frames have a pose: a bundle gives every frame one or none",
                    bundle.location(),
                    poses.len(),
                    phase.len()
                )));
            }
            let times: Vec<f64> = m.frames.iter().map(|f| f.time_s).collect();
            (tracked_poses(&poses, &times, slab_config), None)
        } else {
            let (poses, report) = initial_poses(&spec, &phase, slab_config)
                .map_err(|e| FieldError::Data(format!("{}: {e}", bundle.location())))?;
            (poses, Some(report))
        };
        // Tracked poses are aligned to the outline with the slab fitted again each round
        // (with `level_to_wall`, then levelled to the wall and aligned again); poses found
        // from the data took their tilt from the wall as they were found, and are aligned
        // once, to the slab their own screens give.
        let align = slab_config.align_rounds > 0;
        let (poses, slab) = match pose_init.as_mut() {
            None if align => {
                let (aligned, slab, _) =
                    aligned_poses(&spec, &phase, &poses, slab_config, slab_config.align_rounds)?;
                (aligned, slab)
            }
            Some(report) if align => {
                let slab = ScreenSlab::estimate(&spec, &phase, &poses, slab_config)?;
                let (aligned, done) = align_found_poses(&spec, &phase, &poses, &slab, slab_config)?;
                report.aligned = done.aligned;
                report.by_sides = done.by_sides;
                let slab = ScreenSlab::estimate(&spec, &phase, &aligned, slab_config)?;
                (aligned, slab)
            }
            _ => {
                let slab = ScreenSlab::estimate(&spec, &phase, &poses, slab_config)?;
                (poses, slab)
            }
        };
        let mut frames = Vec::with_capacity(phase.len());
        let mut amps = Vec::new();
        let heldout = heldout_frames(phase.len());
        for (k, (frame, pose)) in phase.iter().zip(&poses).enumerate() {
            let mut fr = FrameRays {
                frame: k,
                ..FrameRays::default()
            };
            // A held-out frame's own time code is never trained: it borrows the code of the
            // nearest training frame in time.
            let code = time_code_frame(k, &heldout, phase.len()) as i64;
            for i in 0..frame.len() {
                if !frame.valid[i] || frame.saturated[i] {
                    continue;
                }
                let Some(ray) = slab.pixel_ray_local(&spec, pose, i) else {
                    continue;
                };
                if !slab.meets_screen(&ray, slab_config.margin_m) {
                    continue;
                }
                fr.pixels.push(i as u32);
                ray.push_into(&mut fr.rays, code);
                fr.p1.push(frame.p1[i]);
                fr.p2.push(frame.p2[i]);
                if !heldout.contains(&k) {
                    amps.push(frame.amplitude[i]);
                }
            }
            fr.scale = neighbour_magnitudes(
                &fr.pixels,
                &fr.p1,
                &fr.p2,
                spec.width as usize,
                WEIGHT_RADIUS_PX,
            );
            frames.push(fr);
        }
        if amps.is_empty() {
            return Err(FieldError::Data(format!(
                "{}: no training pixel crosses the screen's slab",
                bundle.location()
            )));
        }
        amps.sort_by(f32::total_cmp);
        let amplitude_ref = amps[amps.len() / 2].max(1.0);
        Ok(Self {
            sensor: spec,
            slab,
            poses,
            frames,
            heldout,
            amplitude_ref,
            frame_files: m.frames.iter().map(|f| f.file.clone()).collect(),
            pose_init,
        })
    }

    /// The training rays (all but the held-out frames), phase outputs in training units.
    pub fn training_set(&self) -> TrainingSet {
        let mut set = TrainingSet::default();
        for f in self
            .frames
            .iter()
            .filter(|f| !self.heldout.contains(&f.frame))
        {
            set.extend_frame(f, None, self.amplitude_ref);
        }
        set
    }

    /// The same scan seen from `poses` (refined ones, say): every frame's rays recomputed
    /// for its pixels. A pixel whose new ray misses the slab keeps its old ray.
    pub fn with_poses(&self, poses: Vec<Pose>) -> Self {
        let mut out = self.clone();
        for (f, pose) in out.frames.iter_mut().zip(&poses) {
            let mut rays = RayBatch::default();
            for (j, &px) in f.pixels.iter().enumerate() {
                let code = f.rays.frame[j];
                match self.slab.pixel_ray_local(&self.sensor, pose, px as usize) {
                    Some(ray) => ray.push_into(&mut rays, code),
                    None => rays.extend(&f.rays.select(&[j])),
                }
            }
            f.rays = rays;
        }
        out.poses = poses;
        out
    }

    /// The noise-free file of frame `k` in folder `dir`: named like the frame, `.npy`.
    pub fn noise_free_file(&self, dir: &Path, k: usize) -> std::path::PathBuf {
        let name = Path::new(&self.frame_files[k])
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        dir.join(format!("{name}.npy"))
    }
}

/// How the field is laid out over a slab.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LayoutConfig {
    /// Grid cells at most.
    pub max_cells: usize,
    /// Where `max_cells` would leave lateral cells more than 1.5 pixel footprints wide on
    /// the screen (a TV seen from 2 m: 7.4 mm pixels, where 250 000 cells are 12.8 mm wide
    /// and a camera's return is smeared over the panel around it), the budget grows to make
    /// them one footprint wide, up to this many cells ([`FieldLayout::for_scan`]). The
    /// phone presets stay under 1.5 with the default budget. With the quick evaluation's
    /// 60 000 cells a small phone does too (1.36 on AXON20), but Fold4, the largest panel,
    /// grows to about 212 000 (87 x 74 x 33).
    pub max_cells_at_pixel_scale: usize,
    /// Depth resolution of the grid, metres.
    pub depth_cell_m: f64,
    /// Features per cell.
    pub features: usize,
    /// Hidden width of the MLPs.
    pub hidden: usize,
    /// Time-code length.
    pub time_code: usize,
    /// Octaves of the direction encoding.
    pub dir_octaves: usize,
    /// Samples per ray (64 in the paper).
    pub samples: usize,
    /// The shared specular lobe over view slopes ([`LobeConfig`]); `None`: none.
    pub lobe: Option<LobeConfig>,
}

impl Default for LayoutConfig {
    fn default() -> Self {
        Self {
            max_cells: 250_000,
            max_cells_at_pixel_scale: 1_000_000,
            depth_cell_m: 0.0015,
            features: 8,
            hidden: 32,
            time_code: 4,
            dir_octaves: 5,
            samples: 64,
            // Slopes to 0.45 (24 degrees off head-on) in steps of 0.003: a streak panel's
            // narrowest streak is 0.006 wide.
            lobe: Some(LobeConfig {
                cells: 301,
                max_slope: 0.45,
            }),
        }
    }
}

/// The field's shape, where its grid sits, and how rays are sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldLayout {
    /// The field's shape.
    pub field: FieldConfig,
    /// Where its grid sits.
    pub grid: GridPlacement,
    /// How rays are sampled.
    pub sampling: Sampling,
}

impl FieldLayout {
    /// The layout for `data`'s slab and frames: [`FieldLayout::for_slab`], except that
    /// lateral cells more than 1.5 pixel footprints wide (on the screen, at the scan's
    /// median distance) are made one footprint wide where `config.max_cells_at_pixel_scale`
    /// allows.
    pub fn for_scan(data: &ScanData, config: &LayoutConfig) -> Self {
        let max_cells = pixel_scale_budget(&data.slab.size(), data.pixel_footprint_m(), config);
        Self::for_slab(
            &data.slab,
            data.frames.len(),
            data.sensor.modulation_hz,
            &LayoutConfig {
                max_cells,
                ..config.clone()
            },
        )
    }

    /// The layout for `slab` with `frames` time codes, starting from the screen's surface:
    /// at most `config.max_cells` cells, cubes across the screen no smaller than 1.5 mm.
    pub fn for_slab(
        slab: &ScreenSlab,
        frames: usize,
        modulation_hz: f64,
        config: &LayoutConfig,
    ) -> Self {
        let size = slab.size();
        let nz = depth_cells(&size, config);
        let lateral = ((size[0] * size[1] * nz as f64) / config.max_cells as f64)
            .sqrt()
            .max(0.0015);
        let nx = ((size[0] / lateral).ceil() as usize).max(2);
        let ny = ((size[1] / lateral).ceil() as usize).max(2);
        let cell = [
            size[0] / nx as f64,
            size[1] / ny as f64,
            size[2] / nz as f64,
        ];
        let grid = GridPlacement {
            min: slab.min,
            cell,
        };
        // The surface z = 0 as a fractional cell index (cells are centred at (i + 0.5) cell).
        let z_index = (0.0 - slab.min[2]) / cell[2] - 0.5;
        let field = FieldConfig {
            grid: [nx, ny, nz],
            features: config.features,
            hidden: config.hidden,
            time_code: config.time_code,
            dir_octaves: config.dir_octaves,
            frames,
            empty_raw_opacity: -6.0,
            surface: Some(SurfacePrior {
                z_index,
                raw_opacity: -1.0,
            }),
            lobe: config.lobe,
        };
        let sampling = Sampling {
            samples: config.samples,
            sigma_scale: config.samples as f64 / size[2].max(1e-3),
            modulation_hz,
        };
        Self {
            field,
            grid,
            sampling,
        }
    }
}

/// Lateral cells up to this many pixel footprints wide are left as the budget makes them
/// (see [`LayoutConfig::max_cells_at_pixel_scale`]).
const COARSEST_FOOTPRINTS: f64 = 1.5;

/// The cell budget for a slab of `size` seen with pixels `footprint` metres wide on the
/// screen ([`LayoutConfig::max_cells_at_pixel_scale`]).
fn pixel_scale_budget(size: &[f64; 3], footprint: f64, config: &LayoutConfig) -> usize {
    if footprint <= 0.0 {
        return config.max_cells;
    }
    let nz = depth_cells(size, config) as f64;
    let at_pixel_scale = size[0] * size[1] * nz / (footprint * footprint);
    if at_pixel_scale > COARSEST_FOOTPRINTS.powi(2) * config.max_cells as f64 {
        (at_pixel_scale.ceil() as usize).min(config.max_cells_at_pixel_scale.max(config.max_cells))
    } else {
        config.max_cells
    }
}

/// Grid cells through the slab's depth (`size[2]`): `config.depth_cell_m` each, 4 to 64.
fn depth_cells(size: &[f64; 3], config: &LayoutConfig) -> usize {
    ((size[2] / config.depth_cell_m).round() as usize).clamp(4, 64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_coarser_than_a_pixel_on_the_screen_is_made_finer() {
        let config = LayoutConfig::default();
        let quick = LayoutConfig {
            max_cells: 60_000,
            ..LayoutConfig::default()
        };
        // A phone at 60 cm (2.2 mm pixels): 1.5 mm cells with the default budget, 3.0 mm
        // (1.36 pixels) with the quick one; both stay as they are.
        let phone = [0.176, 0.094, 0.05];
        assert_eq!(pixel_scale_budget(&phone, 0.0022, &config), 250_000);
        assert_eq!(pixel_scale_budget(&phone, 0.0022, &quick), 60_000);
        // The TV at 2 m (7.4 mm pixels): 12.8 mm cells (1.7 pixels) with the default budget,
        // so the budget grows to one pixel a cell, 33 cells deep.
        let tv = [1.45, 0.85, 0.05];
        let want = (1.45 * 0.85 * 33.0 / (0.0074f64 * 0.0074)).ceil() as usize;
        for c in [&config, &quick] {
            assert_eq!(pixel_scale_budget(&tv, 0.0074, c), want);
        }
        let capped = LayoutConfig {
            max_cells_at_pixel_scale: 400_000,
            ..LayoutConfig::default()
        };
        assert_eq!(pixel_scale_budget(&tv, 0.0074, &capped), 400_000);
        // A footprint that could not be measured leaves the budget alone.
        assert_eq!(pixel_scale_budget(&tv, 0.0, &config), 250_000);
        // The layout made from the grown budget has cells about one pixel wide.
        let slab = ScreenSlab {
            local_to_world: Pose::at([0.0, 0.0, 0.0]),
            min: [-0.725, -0.425, -0.01],
            max: [0.725, 0.425, 0.04],
            plane_scatter_m: 0.001,
            screen_pixels: 1000,
            screen: None,
        };
        let layout = FieldLayout::for_slab(
            &slab,
            60,
            11.78e6,
            &LayoutConfig {
                max_cells: want,
                ..LayoutConfig::default()
            },
        );
        for a in 0..2 {
            assert!(
                (layout.grid.cell[a] - 0.0074).abs() < 0.0003,
                "{:?}",
                layout.grid.cell
            );
        }
    }

    #[test]
    fn held_out_frames_borrow_the_nearest_trained_time_code() {
        let heldout = heldout_frames(120);
        assert_eq!(heldout.len(), 20);
        assert_eq!(heldout[0], 5);
        assert_eq!(time_code_frame(4, &heldout, 120), 4);
        assert_eq!(time_code_frame(5, &heldout, 120), 4);
        assert_eq!(time_code_frame(119, &heldout, 120), 118);
        // Every frame maps to a trained one.
        for k in 0..120 {
            assert!(!heldout.contains(&time_code_frame(k, &heldout, 120)));
        }
    }

    #[test]
    fn a_ray_is_weighed_by_its_neighbours_median_magnitude_not_its_own() {
        // A 4 x 3 frame with rays on all pixels but (3, 2); magnitudes 1..=11 (p1 = 0.6 m,
        // p2 = 0.8 m), with (1, 1) reading 100.
        let width = 4;
        let pixels: Vec<u32> = (0..11).collect();
        let magnitude: Vec<f32> = (0..11)
            .map(|i| if i == 5 { 100.0 } else { i as f32 + 1.0 })
            .collect();
        let p1: Vec<f32> = magnitude.iter().map(|m| 0.6 * m).collect();
        let p2: Vec<f32> = magnitude.iter().map(|m| 0.8 * m).collect();
        let scale = neighbour_magnitudes(&pixels, &p1, &p2, width, 1);
        assert_eq!(scale.len(), 11);
        // (0, 0): neighbours (1, 0), (0, 1), (1, 1) read 2, 5 and 100.
        assert!((scale[0] - 5.0).abs() < 1e-4, "{}", scale[0]);
        // (1, 1) itself: its eight neighbours 1, 2, 3, 5, 7, 9, 10, 11, not its own 100.
        assert!((scale[5] - 6.0).abs() < 1e-4, "{}", scale[5]);
        // (2, 2), on the last row: (3, 2) has no ray, so four neighbours: 100, 7, 8, 10.
        assert!((scale[10] - 9.0).abs() < 1e-4, "{}", scale[10]);
        // A ray with no neighbour keeps its own magnitude.
        let lone = neighbour_magnitudes(&[0, 10], &[3.0, 1.0], &[4.0, 0.0], 4, 1);
        assert_eq!(lone, vec![5.0, 1.0]);
    }

    #[test]
    fn beside_an_edge_a_ray_is_weighed_as_its_own_side() {
        // A 10 x 5 frame, dark (1) left of column 5 and bright (50) from it.
        let width = 10;
        let pixels: Vec<u32> = (0..50).collect();
        let p1: Vec<f32> = (0..50)
            .map(|i| if i % width < 5 { 1.0 } else { 50.0 })
            .collect();
        let p2 = vec![0.0; 50];
        let scale = neighbour_magnitudes(&pixels, &p1, &p2, width, 2);
        for (i, (&s, &own)) in scale.iter().zip(&p1).enumerate() {
            assert_eq!(s, own, "pixel {i}: scale {s}, own {own}");
        }
    }
}
