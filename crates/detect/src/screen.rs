//! Screen finding (paper, section 5.1), from the data: SAM's weights are not available, and
//! the depth and amplitude of a ToF frame say more about a screen than its look does.
//!
//! The plane and the screen's outline come from [`ScreenSlab::estimate`] (the dark region the
//! sensor aims at, its outline in amplitude, or in depth before a wall as dark as the panel;
//! its plane fitted to the depth of all frames). The
//! active area is the rectangle of that plane the outline covers; as a metric rectangle it
//! fixes the grid's aspect ratio directly (the paper picks the most rectangular of its views'
//! masks to get it). Every view's screen is then the projection of that rectangle, so the
//! screen is tracked exactly as the poses move, and each view's image-to-screen homography
//! comes from its four projected corners.

use nalgebra::Vector3;
use nirf_field::outline_align::aligned_poses;
use nirf_field::slab::{ScreenSlab, SlabConfig};
use nirf_tof::truth::{DETECTIONS_FORMAT, DetectedCamera, DetectedScreen, Detections, GridSize};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::error::{DetectError, Result};
use crate::grid::ReflectionGrid;
use crate::homography::Homography;

/// How the screen and its grid are found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScreenConfig {
    /// How the plane and outline are found.
    pub slab: SlabConfig,
    /// Grid cells span about this many pixels at the scan's median distance: at least twice
    /// the largest retro-reflection blob (3 pixels), see [`crate::grid`].
    pub cell_px: f64,
}

impl Default for ScreenConfig {
    fn default() -> Self {
        Self {
            slab: SlabConfig::default(),
            cell_px: 7.0,
        }
    }
}

fn check_config(config: &ScreenConfig) -> Result<()> {
    if config.cell_px.is_nan() || config.cell_px < 2.0 {
        return Err(DetectError::Invalid {
            field: "screen.cell_px".into(),
            reason: format!("is {}, expected at least 2 pixels", config.cell_px),
        });
    }
    Ok(())
}

/// The screen as found: its plane, its active rectangle in the plane and its grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Screen {
    /// The slab around the screen (its local frame: `x` right, `y` down, `z` into the screen).
    pub slab: ScreenSlab,
    /// The active area in the local frame: `[x_left, y_top, x_right, y_bottom]`, metres.
    pub rect: [f64; 4],
    /// The reflection grid over the active area.
    pub grid: ReflectionGrid,
    /// Median distance from the sensor to the screen's centre over the scan, metres.
    pub median_distance_m: f64,
}

impl Screen {
    /// Finds the screen in `frames` seen from `poses`.
    pub fn find(
        spec: &SensorSpec,
        frames: &[PhaseFrame],
        poses: &[Pose],
        config: &ScreenConfig,
    ) -> Result<Self> {
        check_config(config)?;
        let slab = ScreenSlab::estimate(spec, frames, poses, &config.slab)
            .map_err(|e| DetectError::NoScreen(e.to_string()))?;
        Self::from_slab(slab, spec, poses, config)
    }

    /// Finds the screen as [`Screen::find`] does after turning the poses to meet each frame's
    /// outline (`config.slab.align_rounds` rounds, see [`nirf_field::outline_align`]);
    /// returns the screen and the aligned poses.
    pub fn find_aligned(
        spec: &SensorSpec,
        frames: &[PhaseFrame],
        poses: &[Pose],
        config: &ScreenConfig,
    ) -> Result<(Self, Vec<Pose>)> {
        check_config(config)?;
        let (aligned, slab, _) =
            aligned_poses(spec, frames, poses, &config.slab, config.slab.align_rounds)
                .map_err(|e| DetectError::NoScreen(e.to_string()))?;
        Ok((Self::from_slab(slab, spec, &aligned, config)?, aligned))
    }

    /// The screen of a slab found before (a trained field's), seen from `poses`.
    pub fn from_slab(
        slab: ScreenSlab,
        spec: &SensorSpec,
        poses: &[Pose],
        config: &ScreenConfig,
    ) -> Result<Self> {
        check_config(config)?;
        if poses.is_empty() {
            return Err(DetectError::NoScreen("no frames".into()));
        }
        let centre = slab.to_world(&Vector3::new(
            0.5 * (slab.min[0] + slab.max[0]),
            0.5 * (slab.min[1] + slab.max[1]),
            0.0,
        ));
        let mut distances: Vec<f64> = poses
            .iter()
            .map(|p| (p.position() - centre).norm())
            .collect();
        distances.sort_by(f64::total_cmp);
        let median_distance_m = distances[distances.len() / 2];
        // The slab's screen is the outline's extent (the slab's box less its margin, or
        // where the frames seeing it whole agree). The outline takes in the panel's bezel,
        // which is as dark, but the mask's erosion and the outline's blur take more back:
        // under exact poses the rectangle lies 1 to 5.5 mm inside the active area on the
        // phone presets (`the_screen_rectangle_lies_just_inside_the_active_area` in the
        // field's tests), so a camera nearer the edge than that lies outside the grid.
        let footprint = median_distance_m / spec.intrinsics.fx;
        let m = config.slab.margin_m;
        let rect = slab.screen_rect(m);
        let (w, h) = (rect[2] - rect[0], rect[3] - rect[1]);
        if !(w > 0.0 && h > 0.0) {
            return Err(DetectError::NoScreen(format!(
                "the screen's outline spans {w:.4} x {h:.4} m"
            )));
        }
        let grid = ReflectionGrid::for_screen(w, h, config.cell_px * footprint);
        Ok(Self {
            slab,
            rect,
            grid,
            median_distance_m,
        })
    }

    /// Width of the active area, metres.
    pub fn width_m(&self) -> f64 {
        self.rect[2] - self.rect[0]
    }

    /// Height of the active area, metres.
    pub fn height_m(&self) -> f64 {
        self.rect[3] - self.rect[1]
    }

    /// The local point (on the surface, `z = depth_m` behind it) of screen coordinates `uv`.
    pub fn local_of_uv(&self, uv: [f64; 2], depth_m: f64) -> Vector3<f64> {
        Vector3::new(
            self.rect[0] + uv[0] * self.width_m(),
            self.rect[1] + uv[1] * self.height_m(),
            depth_m,
        )
    }

    /// The world point of screen coordinates `uv`, `depth_m` behind the surface.
    pub fn world_of_uv(&self, uv: [f64; 2], depth_m: f64) -> Vector3<f64> {
        self.slab.to_world(&self.local_of_uv(uv, depth_m))
    }

    /// Screen coordinates of a local point (its `z` ignored).
    pub fn uv_of_local(&self, p: &Vector3<f64>) -> [f64; 2] {
        [
            (p.x - self.rect[0]) / self.width_m(),
            (p.y - self.rect[1]) / self.height_m(),
        ]
    }

    /// World corners of the active area: top-left, top-right, bottom-right, bottom-left.
    pub fn corners_world(&self) -> [[f64; 3]; 4] {
        [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]].map(|uv| {
            let p = self.world_of_uv(uv, 0.0);
            [p.x, p.y, p.z]
        })
    }

    /// The view's image-to-screen homography: pixel `(u, v)` to screen coordinates, from the
    /// four corners projected by `pose`. `None` when a corner is behind the sensor.
    pub fn image_to_screen(&self, spec: &SensorSpec, pose: &Pose) -> Option<Homography> {
        let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut image = [[0.0; 2]; 4];
        for (k, uv) in square.iter().enumerate() {
            let cam = pose.world_to_camera(&self.world_of_uv(*uv, 0.0));
            let (u, v) = spec.intrinsics.project([cam.x, cam.y, cam.z])?;
            image[k] = [u, v];
        }
        Homography::from_correspondences(&image, &square).ok()
    }

    /// A `nirf-detections/1` result on this screen and its grid.
    pub fn detections(&self, cameras: Vec<DetectedCamera>) -> Detections {
        Detections {
            format: DETECTIONS_FORMAT.into(),
            screen: DetectedScreen {
                corners_m: self.corners_world(),
                grid: GridSize {
                    rows: self.grid.rows,
                    cols: self.grid.cols,
                },
            },
            cameras,
        }
    }

    /// Where screen coordinates `uv` (at `depth_m` behind the surface) appear in the image of
    /// `pose`.
    pub fn project_uv(
        &self,
        spec: &SensorSpec,
        pose: &Pose,
        uv: [f64; 2],
        depth_m: f64,
    ) -> Option<[f64; 2]> {
        let cam = pose.world_to_camera(&self.world_of_uv(uv, depth_m));
        spec.intrinsics
            .project([cam.x, cam.y, cam.z])
            .map(|(u, v)| [u, v])
    }
}
