//! The whole detector: screen, coarse stage on the views, fine stage through the field,
//! votes over time slots, and the `nirf-detections/1` result.

use burn::prelude::Device;
use nalgebra::Vector3;
use nirf_field::NirfField;
use nirf_field::checkpoint::CheckpointMeta;
use nirf_field::host_render::{HostField, host_field};
use nirf_field::query::{RayProfile, query_rays};
use nirf_field::render::RayBatch;
use nirf_field::scan::{heldout_frames, time_code_frame};
use nirf_field::screen_prompt::ScreenHint;
use nirf_tof::truth::{DetectedCamera, Detections, Votes};
use nirf_tof::{PhaseFrame, Pose, SensorSpec};
use serde::{Deserialize, Serialize};

use crate::coarse::{CoarseConfig, CoarseResult, SuspiciousCell, View, coarse_stage};
use crate::error::{DetectError, Result};
use crate::fine::{PatternConfig, PatternVerdict, shows_camera, test_profile};
use crate::screen::{Screen, ScreenConfig};

/// Which stages run (the paper's ablation: without S1 every cell and slot goes to the fine
/// stage; without S2 the suspicious cells are the result).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stages {
    /// The coarse stage.
    pub s1: bool,
    /// The fine stage.
    pub s2: bool,
}

impl Default for Stages {
    fn default() -> Self {
        Self { s1: true, s2: true }
    }
}

impl Stages {
    /// Parses `s1,s2`, `s1` or `s2`.
    pub fn parse(text: &str) -> Result<Self> {
        let mut stages = Self {
            s1: false,
            s2: false,
        };
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "s1" => stages.s1 = true,
                "s2" => stages.s2 = true,
                other => {
                    return Err(DetectError::Invalid {
                        field: "stages".into(),
                        reason: format!("unknown stage \"{other}\", expected s1 and/or s2"),
                    });
                }
            }
        }
        if !stages.s1 && !stages.s2 {
            return Err(DetectError::Invalid {
                field: "stages".into(),
                reason: "no stage named, expected s1, s2 or s1,s2".into(),
            });
        }
        Ok(stages)
    }
}

/// Settings of the detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectConfig {
    /// Screen finding.
    pub screen: ScreenConfig,
    /// The coarse stage.
    pub coarse: CoarseConfig,
    /// The fine stage's ray pattern.
    pub pattern: PatternConfig,
    /// Which stages run.
    pub stages: Stages,

    /// The fine stage traces from the slot's pose and from poses moved this far along the
    /// sensor's x and y axes, metres (the paper's "several poses around each time").
    pub pose_offset_m: f64,
    /// The plain panel the fine stage compares with lies this many cells from the
    /// suspicious point, along each screen axis.
    pub neighbour_offset_cells: f64,
    /// A cell holds a camera only when at least this many of its time slots agree, besides
    /// more than half of them ([`holds_camera`]).
    pub min_agreeing_slots: usize,
    /// And at least this share of the scan's frames (rounded up): a longer scan sees every
    /// cell, a noisy one too, in more slots. 0.05 is 3 slots of 60 frames, 6 of 120.
    pub min_agreeing_share: f64,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            screen: ScreenConfig::default(),
            coarse: CoarseConfig::default(),
            pattern: PatternConfig::default(),
            stages: Stages::default(),
            pose_offset_m: 0.005,
            neighbour_offset_cells: 0.5,
            min_agreeing_slots: 3,
            min_agreeing_share: 0.05,
        }
    }
}

/// A trained field and what its checkpoint says about it.
pub struct TrainedField<'a> {
    /// The field.
    pub field: &'a NirfField,
    /// Its checkpoint's description.
    pub meta: &'a CheckpointMeta,
    /// The device it is on.
    pub device: &'a Device,
    /// Its parameters on the host, which the ray queries render through.
    host: HostField,
}

/// One traced ray of the fine stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RayVerdict {
    /// Its time slot.
    pub slot: usize,
    /// The pattern test along it.
    pub pattern: PatternVerdict,
    /// Its return over the median of the rays through the panel beside it.
    pub contrast: f64,
    /// Whether it shows the camera.
    pub camera: bool,
}

impl<'a> TrainedField<'a> {
    /// `field` with its checkpoint's description, on `device`; an error when the field's
    /// parameters disagree with the shape the description gives.
    pub fn new(field: &'a NirfField, meta: &'a CheckpointMeta, device: &'a Device) -> Result<Self> {
        Ok(Self {
            host: host_field(field, &meta.layout.field)?,
            field,
            meta,
            device,
        })
    }

    /// The field along `rays` (in the slab's frame).
    pub fn query(&self, rays: &RayBatch) -> Vec<RayProfile> {
        let layout = &self.meta.layout;
        query_rays(&self.host, &layout.grid, &layout.sampling, rays)
    }
}

/// The fine stage's verdict on one cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellVerdict {
    /// The suspicious cell.
    pub cell: SuspiciousCell,
    /// Slots whose rays showed the pattern.
    pub agreeing_slots: Vec<usize>,
    /// Every ray's verdict, slot by slot.
    pub rays: Vec<RayVerdict>,
    /// Whether the cell holds a camera.
    pub camera: bool,
}

/// Wall time of each part of a run, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    /// Finding the screen (and aligning the poses when no field is given).
    pub screen: f64,
    /// The coarse stage.
    pub coarse: f64,
    /// The fine stage.
    pub fine: f64,
}

/// Everything the detector found, the result and how it got there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRun {
    /// The result, `nirf-detections/1`.
    pub detections: Detections,
    /// The screen.
    pub screen: Screen,
    /// The coarse stage's output.
    pub coarse: CoarseResult,
    /// The fine stage's verdicts.
    pub verdicts: Vec<CellVerdict>,
    /// How long each part took.
    pub seconds: StageSeconds,
}

/// The views of the captured frames, one time slot each.
pub fn frame_views(frames: &[PhaseFrame], poses: &[Pose]) -> Vec<View> {
    frames
        .iter()
        .zip(poses)
        .enumerate()
        .map(|(slot, (f, p))| View {
            slot,
            pose: *p,
            p1: f.p1.clone(),
            p2: f.p2.clone(),
            valid: f.valid.clone(),
        })
        .collect()
}

/// Checks that a trained field belongs to this scan: same sensor, same frame count, and
/// the same scan name when both have one.
pub fn check_field_matches(
    meta: &CheckpointMeta,
    spec: &SensorSpec,
    frames: usize,
    scan: &str,
) -> Result<()> {
    if meta.sensor != *spec {
        return Err(DetectError::ModelMismatch(format!(
            "the field was trained with sensor {} {}x{}, the scan has {} {}x{}",
            meta.sensor.model,
            meta.sensor.width,
            meta.sensor.height,
            spec.model,
            spec.width,
            spec.height
        )));
    }
    if meta.poses.len() != frames {
        return Err(DetectError::ModelMismatch(format!(
            "the field was trained on {} frames, the scan has {frames}",
            meta.poses.len()
        )));
    }
    if meta.scan != scan {
        return Err(DetectError::ModelMismatch(format!(
            "the field was trained on scan \"{}\", this is \"{scan}\"",
            meta.scan
        )));
    }
    Ok(())
}

/// Poses around `pose`: itself and moved by `offset` along its x and y axes.
fn poses_around(pose: &Pose, offset: f64) -> Vec<Pose> {
    let iso = pose.isometry();
    let mut out = vec![*pose];
    if offset > 0.0 {
        for axis in [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y()] {
            let mut moved = iso;
            moved.translation.vector += iso.rotation * axis * offset;
            out.push(Pose::from_isometry(&moved));
        }
    }
    out
}

/// Appends the ray from `pose` through world point `target` (in the slab's frame, with time
/// code `code`) to `batch`; returns where it crosses the surface, or `None` when it misses
/// the slab or runs along the surface.
fn push_ray(
    batch: &mut RayBatch,
    slab: &nirf_field::ScreenSlab,
    pose: &Pose,
    target: &Vector3<f64>,
    code: i64,
) -> Option<f64> {
    let origin = slab.to_local(&pose.position());
    let dir = (slab.to_local(target) - origin).normalize();
    let (t0, t1) = slab.intersect_local(&origin, &dir)?;
    if dir.z.abs() < 1e-6 {
        return None;
    }
    batch.push(
        [origin.x as f32, origin.y as f32, origin.z as f32],
        [dir.x as f32, dir.y as f32, dir.z as f32],
        t0 as f32,
        t1 as f32,
        code,
    );
    Some(-origin.z / dir.z)
}

/// The field along the ray from slot `slot`'s pose through screen point `uv`, and where
/// that ray crosses the surface (for reports).
pub fn ray_through(
    uv: [f64; 2],
    slot: usize,
    screen: &Screen,
    trained: &TrainedField<'_>,
) -> Option<(RayProfile, f64)> {
    let meta = trained.meta;
    let pose = meta.poses.get(slot)?;
    let heldout = heldout_frames(meta.poses.len());
    let code = time_code_frame(slot, &heldout, meta.poses.len()) as i64;
    let mut batch = RayBatch::default();
    let surface_t = push_ray(
        &mut batch,
        &meta.slab,
        pose,
        &screen.world_of_uv(uv, 0.0),
        code,
    )?;
    let profile = trained.query(&batch).pop()?;
    Some((profile, surface_t))
}

/// Whether a cell whose fine stage agrees in `agreeing` of its `slots` time slots, in a
/// scan of `frames` frames, holds a camera: more than half of them (the paper's vote), and
/// at least `config.min_agreeing_slots` and `config.min_agreeing_share` of the frames. The
/// coarse stage marks cells seen in as few as 3 slots, and a few slots' majority is what one
/// bright rendering artefact at the screen's edge reaches: it raised the quick suite's MIX4
/// false alarms (cells with 3 slots, 2 agreeing) and the full settings' Fold4 ones (3 of 4
/// and 3 of 5 slots in 120 frames), against 20 to 76 slots nearly all agreeing for the
/// cameras.
pub fn holds_camera(agreeing: usize, slots: usize, frames: usize, config: &DetectConfig) -> bool {
    // Rounded up, less a hair so that an exact product is not pushed up by rounding.
    let share = (config.min_agreeing_share * frames as f64 - 1e-9).ceil();
    let floor = if share.is_finite() && share > 0.0 {
        config.min_agreeing_slots.max(share as usize)
    } else {
        config.min_agreeing_slots
    };
    agreeing >= floor && 2 * agreeing > slots
}

/// Traces the rays of every slot of `cell` (and of the plain panel beside it) and votes.
fn fine_stage(
    cell: &SuspiciousCell,
    screen: &Screen,
    trained: &TrainedField<'_>,
    config: &DetectConfig,
) -> CellVerdict {
    let meta = trained.meta;
    let frames = meta.poses.len();
    let heldout = heldout_frames(frames);
    let slab = &meta.slab;
    let (du, dv) = (
        config.neighbour_offset_cells / f64::from(screen.grid.cols),
        config.neighbour_offset_cells / f64::from(screen.grid.rows),
    );
    let points: Vec<Vector3<f64>> = [[0.0, 0.0], [du, 0.0], [-du, 0.0], [0.0, dv], [0.0, -dv]]
        .iter()
        .map(|o| screen.world_of_uv([cell.uv[0] + o[0], cell.uv[1] + o[1]], 0.0))
        .collect();
    let mut batch = RayBatch::default();
    // (slot, group, index within the group, surface crossing)
    let mut owners: Vec<(usize, usize, usize, f64)> = Vec::new();
    let mut groups = 0;
    for &slot in &cell.slots {
        let Some(pose) = meta.poses.get(slot) else {
            continue;
        };
        let code = time_code_frame(slot, &heldout, frames) as i64;
        for p in poses_around(pose, config.pose_offset_m) {
            for (k, target) in points.iter().enumerate() {
                if let Some(surface_t) = push_ray(&mut batch, slab, &p, target, code) {
                    owners.push((slot, groups, k, surface_t));
                }
            }
            groups += 1;
        }
    }
    let profiles = if batch.is_empty() {
        Vec::new()
    } else {
        trained.query(&batch)
    };
    let verdicts: Vec<PatternVerdict> = profiles
        .iter()
        .zip(&owners)
        .map(|(profile, o)| test_profile(profile, o.3, &config.pattern))
        .collect();
    let mut rays = Vec::new();
    for g in 0..groups {
        let members: Vec<usize> = (0..owners.len()).filter(|&i| owners[i].1 == g).collect();
        let Some(&centre) = members.iter().find(|&&i| owners[i].2 == 0) else {
            continue;
        };
        let neighbours: Vec<PatternVerdict> = members
            .iter()
            .filter(|&&i| owners[i].2 != 0)
            .map(|&i| verdicts[i])
            .collect();
        let (camera, contrast) = shows_camera(&verdicts[centre], &neighbours, &config.pattern);
        rays.push(RayVerdict {
            slot: owners[centre].0,
            pattern: verdicts[centre],
            contrast,
            camera,
        });
    }
    let agreeing_slots: Vec<usize> = cell
        .slots
        .iter()
        .copied()
        .filter(|&slot| {
            let of_slot: Vec<&RayVerdict> = rays.iter().filter(|r| r.slot == slot).collect();
            let yes = of_slot.iter().filter(|v| v.camera).count();
            !of_slot.is_empty() && 2 * yes > of_slot.len()
        })
        .collect();
    let camera = holds_camera(agreeing_slots.len(), cell.slots.len(), frames, config);
    CellVerdict {
        cell: cell.clone(),
        agreeing_slots,
        rays,
        camera,
    }
}

/// Every cell of the grid with every slot: what the fine stage gets without the coarse one.
fn all_cells(screen: &Screen, slots: usize) -> Vec<SuspiciousCell> {
    let mut out = Vec::new();
    for r in 0..screen.grid.rows {
        for c in 0..screen.grid.cols {
            out.push(SuspiciousCell {
                cell: [r, c],
                uv: screen.grid.cell_centre([r, c]),
                slots: (0..slots).collect(),
                peak_score: 0.0,
            });
        }
    }
    out
}

/// Runs the detector on a scan's frames and poses, with a trained field for the fine stage.
pub fn detect(
    spec: &SensorSpec,
    frames: &[PhaseFrame],
    poses: &[Pose],
    field: Option<&TrainedField<'_>>,
    config: &DetectConfig,
) -> Result<DetectionRun> {
    if frames.len() != poses.len() {
        return Err(DetectError::Invalid {
            field: "poses".into(),
            reason: format!("{} frames but {} poses", frames.len(), poses.len()),
        });
    }
    if config.stages.s2 && field.is_none() {
        return Err(DetectError::Invalid {
            field: "stages".into(),
            reason: "the fine stage (s2) needs a trained field".into(),
        });
    }
    let clock = std::time::Instant::now();
    let mut seconds = StageSeconds::default();
    // The poses the views are seen from: the field's (aligned when it was trained), else
    // the tracked ones aligned to the screen's outline here.
    let (screen, poses) = match field {
        Some(t) => (
            Screen::from_slab(t.meta.slab.clone(), spec, &t.meta.poses, &config.screen)?,
            t.meta.poses.clone(),
        ),
        None => Screen::find_aligned(spec, frames, poses, &config.screen)?,
    };
    seconds.screen = clock.elapsed().as_secs_f64();
    let coarse = if config.stages.s1 {
        let views = frame_views(frames, &poses);
        let hint = ScreenHint::resolve(config.screen.slab.prompt.as_ref(), spec, frames, &poses)
            .map_err(|e| DetectError::Invalid {
                field: "screen.slab.prompt".into(),
                reason: e.to_string(),
            })?;
        coarse_stage(&views, spec, &screen, &hint, &config.coarse)
    } else {
        CoarseResult {
            suspicious: all_cells(&screen, frames.len()),
            ..CoarseResult::default()
        }
    };
    tracing::debug!(
        reflections = coarse.reflections.len(),
        suspicious = coarse.suspicious.len(),
        "coarse stage"
    );
    seconds.coarse = clock.elapsed().as_secs_f64() - seconds.screen;
    let mut verdicts = Vec::new();
    let mut cameras = Vec::new();
    match (config.stages.s2, field) {
        (true, Some(trained)) => {
            for cell in &coarse.suspicious {
                let v = fine_stage(cell, &screen, trained, config);
                if v.camera {
                    cameras.push(camera_of(&v, &screen));
                }
                verdicts.push(v);
            }
        }
        _ => {
            let total = frames.len().max(1) as f64;
            for cell in &coarse.suspicious {
                let p = screen.world_of_uv(cell.uv, 0.0);
                cameras.push(DetectedCamera {
                    position_m: [p.x, p.y, p.z],
                    screen_uv: Some(cell.uv),
                    cell: cell.cell,
                    confidence: (cell.slots.len() as f64 / total).min(1.0),
                    votes: Votes {
                        time_slots: cell.slots.len() as u32,
                        agreeing: cell.slots.len() as u32,
                    },
                });
            }
        }
    }
    let cameras = merge_neighbours(cameras, &screen);
    seconds.fine = clock.elapsed().as_secs_f64() - seconds.screen - seconds.coarse;
    Ok(DetectionRun {
        detections: screen.detections(cameras),
        screen,
        coarse,
        verdicts,
        seconds,
    })
}

/// The detected camera of a confirmed cell, on the screen's plane.
fn camera_of(v: &CellVerdict, screen: &Screen) -> DetectedCamera {
    let p = screen.world_of_uv(v.cell.uv, 0.0);
    let slots = v.cell.slots.len() as u32;
    let agreeing = v.agreeing_slots.len() as u32;
    DetectedCamera {
        position_m: [p.x, p.y, p.z],
        screen_uv: Some(v.cell.uv),
        cell: v.cell.cell,
        confidence: f64::from(agreeing) / f64::from(slots.max(1)),
        votes: Votes {
            time_slots: slots,
            agreeing,
        },
    }
}

/// One detection per camera: detections closer than a cell merge into the one with the
/// most agreeing votes.
fn merge_neighbours(mut cameras: Vec<DetectedCamera>, screen: &Screen) -> Vec<DetectedCamera> {
    cameras.sort_by(|a, b| {
        b.votes
            .agreeing
            .cmp(&a.votes.agreeing)
            .then(b.confidence.total_cmp(&a.confidence))
    });
    let (cw, ch) = (
        1.0 / f64::from(screen.grid.cols),
        1.0 / f64::from(screen.grid.rows),
    );
    let mut kept: Vec<DetectedCamera> = Vec::new();
    for c in cameras {
        let uv = c.screen_uv.unwrap_or_default();
        let near = kept.iter().any(|k| {
            let kuv = k.screen_uv.unwrap_or_default();
            (kuv[0] - uv[0]).abs() <= cw && (kuv[1] - uv[1]).abs() <= ch
        });
        if !near {
            kept.push(c);
        }
    }
    kept
}
