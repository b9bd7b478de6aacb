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

use crate::baseline::BaselineConfig;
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
    /// LAPD's combined filter, the baseline (`--method combined-filter`).
    pub baseline: BaselineConfig,

    /// The fine stage traces from the slot's pose and from poses moved this far along the
    /// sensor's x and y axes, metres (the paper's "several poses around each time").
    pub pose_offset_m: f64,
    /// The plain panel the fine stage compares with lies this many cells from the
    /// suspicious point, along each screen axis.
    pub neighbour_offset_cells: f64,
    /// Before it votes, the fine stage moves the point its rays aim at by up to this much
    /// along each screen axis, metres, to where the field's return stands highest over the
    /// plain panel ([`aim_at_return`]); 0 aims at the coarse stage's point.
    ///
    /// The coarse stage places a cell's point at the mean of its reflections, one pixel
    /// each (2.5 mm of panel at half a metre), seen through tracked poses: on AXON40 behind
    /// glass (seed 1005) the point sat about 2 mm from where the field holds the camera's
    /// return, and rays through it, grazing a 1.65 mm lens, reached a median contrast of
    /// 1.20 against 1.36 two millimetres on. Over plain panel the same search lifts the
    /// median contrast from 0.94-1.00 to 1.02-1.09.
    pub aim_search_m: f64,
    /// The step of that search, metres.
    pub aim_step_m: f64,
    /// The search weighs at most this many of the cell's time slots, spread over them.
    pub aim_slots: usize,
    /// A cell seen in fewer time slots keeps the coarse stage's point. The median of a few
    /// slots' contrasts, maximised over 169 points, finds noise: on camera-free Fold4 scans
    /// (seeds 1000-1004) the search lifted cells of 3 to 7 slots to medians of 1.23 to 1.43,
    /// one of 6 slots to 5 agreeing, a slot short of a false alarm. Cameras are seen in 20
    /// to 76 slots of 120 frames.
    pub aim_min_slots: usize,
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
            baseline: BaselineConfig::default(),
            pose_offset_m: 0.005,
            neighbour_offset_cells: 0.5,
            aim_search_m: 0.003,
            aim_step_m: 0.0005,
            aim_slots: 32,
            aim_min_slots: 12,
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

impl DetectConfig {
    /// Checks the fine stage's aim search: a finite, non-negative reach, and a positive
    /// step giving at most 20 steps each way (41 x 41 points) when the search is on.
    pub fn check_aim(&self) -> Result<()> {
        if !(self.aim_search_m.is_finite() && self.aim_search_m >= 0.0) {
            return Err(DetectError::Invalid {
                field: "aim_search_m".into(),
                reason: format!("is {}, expected 0 or more metres", self.aim_search_m),
            });
        }
        if self.aim_search_m > 0.0
            && !(self.aim_step_m.is_finite()
                && self.aim_step_m > 0.0
                && self.aim_search_m / self.aim_step_m <= 20.0)
        {
            return Err(DetectError::Invalid {
                field: "aim_step_m".into(),
                reason: format!(
                    "is {}, expected a positive step of at least aim_search_m / 20 = {}",
                    self.aim_step_m,
                    self.aim_search_m / 20.0
                ),
            });
        }
        Ok(())
    }
}

/// The fine stage's verdict on one cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellVerdict {
    /// The suspicious cell.
    pub cell: SuspiciousCell,
    /// The screen point its rays aimed at, screen coordinates: the coarse stage's point
    /// moved by the aim search ([`DetectConfig::aim_search_m`]).
    pub aim_uv: [f64; 2],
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

/// How far the plain panel the fine stage compares with lies from its point, screen
/// coordinates along u and v.
fn neighbour_offsets(screen: &Screen, config: &DetectConfig) -> (f64, f64) {
    (
        config.neighbour_offset_cells / f64::from(screen.grid.cols),
        config.neighbour_offset_cells / f64::from(screen.grid.rows),
    )
}

/// Where the fine stage reads the plain panel beside screen point `uv`: offsets of `du`
/// and `dv` (screen coordinates) either way along u and v, less those whose point lies off
/// the screen or, along the axis it is moved on, less than half its offset inside the
/// edge. Beyond the panel's edge the field holds the bezel or nothing, and the screen's
/// outline places that edge only to a few millimetres: a corner cell of AXON40 behind glass
/// (seed 1006) was confirmed against two points off the screen, and one of Fold4 (seed 1010)
/// against a point 0.6 mm inside its edge, each a false camera with 6 of its 11 slots
/// agreeing.
pub fn plain_panel_offsets(uv: [f64; 2], du: f64, dv: f64) -> Vec<[f64; 2]> {
    let inside = |x: f64, margin: f64| (margin..=1.0 - margin).contains(&x);
    [[du, 0.0], [-du, 0.0], [0.0, dv], [0.0, -dv]]
        .into_iter()
        .filter(|o| {
            let (u, v) = (uv[0] + o[0], uv[1] + o[1]);
            inside(u, 0.5 * o[0].abs()) && inside(v, 0.5 * o[1].abs())
        })
        .collect()
}

/// The candidate aim offsets of the fine stage around screen point `uv`, screen
/// coordinates, nearest first (so that a tie keeps the nearer point): a square grid of
/// `step_m` reaching `search_m` along each axis of a `size_m` (width, height) screen. A point
/// stays at least `margin` (screen coordinates along u and v: the plain panel's offset) from
/// the screen's edge, or at least gets no nearer it than `uv`: where the panel meets the
/// bezel the field's return rises (the bottom row's cells of AXON40 behind glass, seed
/// 1005, all climbed 2 mm towards it without this). Only the zero offset when the search is
/// off.
pub fn aim_offsets(
    uv: [f64; 2],
    search_m: f64,
    step_m: f64,
    size_m: [f64; 2],
    margin: [f64; 2],
) -> Vec<[f64; 2]> {
    let steps = if search_m > 0.0 && step_m > 0.0 {
        (search_m / step_m + 1e-9).floor() as i64
    } else {
        0
    };
    let [w, h] = size_m;
    let inside = |x: f64, from: f64, margin: f64| -> bool {
        (margin..=1.0 - margin).contains(&x) || (x - 0.5).abs() <= (from - 0.5).abs()
    };
    let mut offsets: Vec<[f64; 2]> = Vec::new();
    for j in -steps..=steps {
        for i in -steps..=steps {
            let o = [i as f64 * step_m / w, j as f64 * step_m / h];
            if inside(uv[0] + o[0], uv[0], margin[0]) && inside(uv[1] + o[1], uv[1], margin[1]) {
                offsets.push(o);
            }
        }
    }
    offsets.sort_by(|a, b| {
        (a[0] * w)
            .hypot(a[1] * h)
            .total_cmp(&(b[0] * w).hypot(b[1] * h))
    });
    offsets
}

/// Which candidate aim wins: the one whose contrasts (one per time slot) have the highest
/// median; the first of equals. `None` when no candidate has any.
pub fn best_aim(contrasts: &[Vec<f64>]) -> Option<usize> {
    let mut best: Option<(f64, usize)> = None;
    for (k, cs) in contrasts.iter().enumerate() {
        let mut cs: Vec<f64> = cs.iter().copied().filter(|c| !c.is_nan()).collect();
        if cs.is_empty() {
            continue;
        }
        cs.sort_by(f64::total_cmp);
        let median = cs[cs.len() / 2];
        if best.is_none_or(|(m, _)| median > m) {
            best = Some((median, k));
        }
    }
    best.map(|(_, k)| k)
}

/// Where the fine stage aims at `cell`: of the points [`aim_offsets`] gives around the
/// coarse stage's point, the one whose rays' return, over that of the plain panel around the
/// coarse point, has the highest median ([`best_aim`]) over up to
/// [`DetectConfig::aim_slots`] of the cell's time slots, spread over them, each traced
/// from its own pose. Returns the coarse point when the search is off, the cell has fewer
/// than [`DetectConfig::aim_min_slots`] slots, or no ray reaches the slab.
pub fn aim_at_return(
    cell: &SuspiciousCell,
    screen: &Screen,
    trained: &TrainedField<'_>,
    config: &DetectConfig,
) -> [f64; 2] {
    let (du, dv) = neighbour_offsets(screen, config);
    let offsets = aim_offsets(
        cell.uv,
        config.aim_search_m,
        config.aim_step_m,
        [screen.width_m(), screen.height_m()],
        [du, dv],
    );
    if offsets.len() < 2 || cell.slots.len() < config.aim_min_slots.max(1) || config.aim_slots == 0
    {
        return cell.uv;
    }
    let meta = trained.meta;
    let frames = meta.poses.len();
    let heldout = heldout_frames(frames);
    let n = cell.slots.len();
    let take = config.aim_slots.min(n);
    let slots: Vec<usize> = (0..take).map(|k| cell.slots[k * n / take]).collect();
    let neighbours = plain_panel_offsets(cell.uv, du, dv);
    let mut batch = RayBatch::default();
    // (slot index in `slots`, neighbour k or offset 4 + k, surface crossing)
    let mut owners: Vec<(usize, usize, f64)> = Vec::new();
    for (si, &slot) in slots.iter().enumerate() {
        let Some(pose) = meta.poses.get(slot) else {
            continue;
        };
        let code = time_code_frame(slot, &heldout, frames) as i64;
        for (k, o) in neighbours.iter().chain(&offsets).enumerate() {
            let target = screen.world_of_uv([cell.uv[0] + o[0], cell.uv[1] + o[1]], 0.0);
            if let Some(surface_t) = push_ray(&mut batch, &meta.slab, pose, &target, code) {
                owners.push((si, k, surface_t));
            }
        }
    }
    if batch.is_empty() {
        return cell.uv;
    }
    let totals: Vec<f64> = trained
        .query(&batch)
        .iter()
        .zip(&owners)
        .map(|(p, o)| test_profile(p, o.2, &config.pattern).return_total)
        .collect();
    // Each slot's plain panel: the median of its neighbours, as `shows_camera` takes it.
    let mut base = vec![f64::NAN; slots.len()];
    for (si, b) in base.iter_mut().enumerate() {
        let mut around: Vec<f64> = owners
            .iter()
            .zip(&totals)
            .filter(|(o, _)| o.0 == si && o.1 < neighbours.len())
            .map(|(_, &t)| t)
            .collect();
        if !around.is_empty() {
            around.sort_by(f64::total_cmp);
            *b = around[around.len() / 2];
        }
    }
    let mut contrasts: Vec<Vec<f64>> = vec![Vec::new(); offsets.len()];
    for (o, &t) in owners.iter().zip(&totals) {
        let b = base[o.0];
        if o.1 >= neighbours.len() && b > 0.0 {
            contrasts[o.1 - neighbours.len()].push(t / b);
        }
    }
    best_aim(&contrasts).map_or(cell.uv, |k| {
        [cell.uv[0] + offsets[k][0], cell.uv[1] + offsets[k][1]]
    })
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
    let (du, dv) = neighbour_offsets(screen, config);
    let aim = aim_at_return(cell, screen, trained, config);
    let points: Vec<Vector3<f64>> = std::iter::once([0.0, 0.0])
        .chain(plain_panel_offsets(aim, du, dv))
        .map(|o| screen.world_of_uv([aim[0] + o[0], aim[1] + o[1]], 0.0))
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
        aim_uv: aim,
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
    config.check_aim()?;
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
    let p = screen.world_of_uv(v.aim_uv, 0.0);
    let slots = v.cell.slots.len() as u32;
    let agreeing = v.agreeing_slots.len() as u32;
    DetectedCamera {
        position_m: [p.x, p.y, p.z],
        screen_uv: Some(v.aim_uv),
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
