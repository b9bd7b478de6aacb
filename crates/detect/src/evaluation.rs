//! The evaluation suite of `evaluation.md`: its groups and conditions as scene settings, and
//! the per-row summary (detection and false-positive rates with counts and Wilson intervals)
//! printed as one Markdown table.

use nirf_tof::scene::{
    CameraPlacement, Content, PanelPreset, Protector, SceneConfig, WallMaterial,
};
use serde::{Deserialize, Serialize};

use crate::baseline::{FateCounts, PointTrace};
use crate::detector::{CellVerdict, Stages};
use crate::error::{DetectError, Result};
use crate::grid::Cell;
use crate::score::{MIN_MATCH_RADIUS_M, Rate, ScanScore, match_radius_m, nearest_camera_m};
use nirf_tof::truth::Truth;

/// A group of rows (one of the paper's figures).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Group {
    /// The five phone panels (Fig. 10).
    Panels,
    /// Full, without S1, without S2, on AXON40 (Fig. 11).
    Ablation,
    /// Wall materials (Fig. 12).
    Walls,
    /// Ambient light (Fig. 13).
    Ambient,
    /// Screen protectors (Fig. 16).
    Protectors,
    /// Screen content (Fig. 18).
    Content,
    /// Every panel with no camera (false alarms only).
    NoCamera,
    /// The 65-inch TV with the 18 field-study cameras (Figs. 21, 22).
    FieldStudy,
}

impl Group {
    /// Every group, in the order of `evaluation.md`.
    pub const ALL: [Group; 8] = [
        Group::Panels,
        Group::Ablation,
        Group::Walls,
        Group::Ambient,
        Group::Protectors,
        Group::Content,
        Group::NoCamera,
        Group::FieldStudy,
    ];

    /// The group's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Group::Panels => "panels",
            Group::Ablation => "ablation",
            Group::Walls => "walls",
            Group::Ambient => "ambient",
            Group::Protectors => "protectors",
            Group::Content => "content",
            Group::NoCamera => "no-camera",
            Group::FieldStudy => "field-study",
        }
    }

    /// Parses a group's name.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|g| g.name() == name)
            .ok_or_else(|| DetectError::Invalid {
                field: "group".into(),
                reason: format!(
                    "unknown group \"{name}\", expected one of {}",
                    Self::ALL.map(Group::name).join(", ")
                ),
            })
    }
}

/// One row of the suite: a scene setting scored over several seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    /// Its group.
    pub group: Group,
    /// Its name in the table (`axon40`, `wall cement`, ...).
    pub name: String,
    /// The scene.
    pub scene: SceneConfig,
    /// The stages NIRF runs (only the ablation drops one).
    pub stages: Stages,
    /// Added to the run's seeds for this row's scans. Rows share their seeds (0) so that
    /// rows that change one setting compare the same placements, except where two rows would
    /// then simulate the same scans: the field study's cameras 9 and 10, 8 and 12, 14 and 15
    /// share lens and field of view, and each field-study camera `id` takes its own seeds
    /// from `id` x [`FIELD_STUDY_SEED_STRIDE`].
    pub seed_offset: u64,
}

/// How far apart the field-study cameras' seeds lie (camera `id`'s scans use the run's
/// seeds plus `id` times this).
pub const FIELD_STUDY_SEED_STRIDE: u64 = 1_000_000;

fn condition(group: Group, name: impl Into<String>, scene: SceneConfig) -> Condition {
    Condition {
        group,
        name: name.into(),
        scene,
        stages: Stages::default(),
        seed_offset: 0,
    }
}

/// The rows of `group`.
pub fn conditions(group: Group) -> Vec<Condition> {
    let base = SceneConfig::default();
    let with = |f: &dyn Fn(&mut SceneConfig)| {
        let mut s = base.clone();
        f(&mut s);
        s
    };
    match group {
        Group::Panels => PanelPreset::PHONES
            .into_iter()
            .map(|p| condition(group, p.name(), with(&|s| s.preset = p)))
            .collect(),
        Group::Ablation => {
            let mut rows = Vec::new();
            for (name, stages) in [
                ("full", Stages { s1: true, s2: true }),
                (
                    "without S1",
                    Stages {
                        s1: false,
                        s2: true,
                    },
                ),
                (
                    "without S2",
                    Stages {
                        s1: true,
                        s2: false,
                    },
                ),
            ] {
                let mut c = condition(group, name, with(&|s| s.preset = PanelPreset::Axon40));
                c.stages = stages;
                rows.push(c);
            }
            rows
        }
        Group::Walls => WallMaterial::ALL
            .into_iter()
            .map(|w| condition(group, format!("wall {}", w.name()), with(&|s| s.wall = w)))
            .collect(),
        Group::Ambient => [5.0, 150.0, 550.0, 2800.0]
            .into_iter()
            .map(|lux| condition(group, format!("{lux} lux"), with(&|s| s.ambient_lux = lux)))
            .collect(),
        Group::Protectors => [
            "normal-plastic",
            "normal-glass",
            "anti-blue-plastic",
            "anti-blue-glass",
            "privacy-plastic",
            "privacy-glass",
        ]
        .into_iter()
        .map(|name| {
            let protector = Protector::parse(name).ok().flatten();
            condition(group, name, with(&|s| s.protector = protector))
        })
        .collect(),
        Group::Content => Content::ALL
            .into_iter()
            .map(|c| {
                condition(
                    group,
                    format!("content {}", c.name()),
                    with(&|s| s.content = c),
                )
            })
            .collect(),
        Group::NoCamera => PanelPreset::ALL
            .into_iter()
            .map(|p| {
                condition(
                    group,
                    format!("{} no camera", p.name()),
                    with(&|s| {
                        s.preset = p;
                        s.cameras = 0;
                    }),
                )
            })
            .collect(),
        Group::FieldStudy => (1..=18)
            .map(|id| {
                let mut c = condition(
                    group,
                    format!("tv65 camera {id}"),
                    with(&|s| {
                        s.preset = PanelPreset::Tv65;
                        s.placements = CameraPlacement::field_study(id).into_iter().collect();
                    }),
                );
                c.seed_offset = id as u64 * FIELD_STUDY_SEED_STRIDE;
                c
            })
            .collect(),
    }
}

/// The detector a row is scored for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// NIRF (coarse and fine stages).
    Nirf,
    /// LAPD's combined filter.
    CombinedFilter,
}

impl Method {
    /// The method's name in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Nirf => "nirf",
            Method::CombinedFilter => "combined-filter",
        }
    }
}

/// One scored scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanOutcome {
    /// Its group.
    pub group: Group,
    /// Its row.
    pub condition: String,
    /// Its seed.
    pub seed: u64,
    /// The detector.
    pub method: Method,
    /// The score.
    pub score: ScanScore,
    /// Wall time of detection (with training for NIRF), seconds.
    pub seconds: f64,
    /// Why detection failed, if it did (the scan then counts as raising nothing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What the fine stage made of one suspicious cell, kept with a scan's record so that the
/// pattern test's thresholds can be weighed against cells with and without a camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FineCellRecord {
    /// The cell.
    pub cell: Cell,
    /// The screen point the fine stage's rays aimed at, screen coordinates.
    pub uv: [f64; 2],
    /// Time slots the coarse stage gave it.
    pub slots: u32,
    /// Slots whose rays showed the pattern.
    pub agreeing: u32,
    /// Whether the fine stage confirmed it.
    pub camera: bool,
    /// The rays' contrast (return over the plain panel beside it): 25th, 50th and 75th
    /// percentiles over every ray of every slot.
    pub contrast_quartiles: [f64; 3],
    /// On-screen distance to the nearest true camera, millimetres; filled in by scoring,
    /// after detection (`None` for a scan without cameras).
    pub nearest_camera_mm: Option<f64>,
    /// The scan's match radius, millimetres; filled in by scoring with the distance
    /// (`None` in records written before it was kept: they are read with a phone's 8 mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub match_radius_mm: Option<f64>,
}

impl FineCellRecord {
    /// The record of `verdict`, not yet labelled.
    pub fn new(verdict: &CellVerdict) -> Self {
        let mut contrast: Vec<f64> = verdict
            .rays
            .iter()
            .map(|r| r.contrast)
            .filter(|c| !c.is_nan())
            .collect();
        contrast.sort_by(f64::total_cmp);
        let quantile = |q: f64| -> f64 {
            if contrast.is_empty() {
                f64::NAN
            } else {
                contrast[((contrast.len() - 1) as f64 * q).round() as usize]
            }
        };
        Self {
            cell: verdict.cell.cell,
            uv: verdict.aim_uv,
            slots: verdict.cell.slots.len() as u32,
            agreeing: verdict.agreeing_slots.len() as u32,
            camera: verdict.camera,
            contrast_quartiles: [quantile(0.25), quantile(0.5), quantile(0.75)],
            nearest_camera_mm: None,
            match_radius_mm: None,
        }
    }

    /// Fills in the distance to the nearest true camera and the scan's match radius.
    pub fn label(&mut self, truth: &Truth) {
        self.nearest_camera_mm = nearest_camera_m(self.uv, truth).map(|d| d * 1e3);
        self.match_radius_mm = Some(match_radius_m(truth.screen_diagonal_m()) * 1e3);
    }

    /// Whether the cell lies within the match radius of a true camera (once labelled).
    pub fn on_camera(&self) -> bool {
        let radius = self.match_radius_mm.unwrap_or(MIN_MATCH_RADIUS_M * 1e3);
        self.nearest_camera_mm.is_some_and(|d| d <= radius)
    }
}

/// How the fine stage's ray contrast sat against its threshold in one row: the suspicious
/// cells on a camera and the others, each cell by the median contrast of its rays (its
/// `contrast_quartiles[1]`). The nearer the cameras' lowest comes to the others' highest,
/// the less room the threshold ([`crate::fine::PatternConfig::min_contrast`]) has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContrastMargin {
    /// Its group.
    pub group: Group,
    /// Its row.
    pub condition: String,
    /// Suspicious cells within the match radius of a true camera, with rays traced.
    pub camera_cells: u32,
    /// The lowest of their median contrasts (`None` without such cells).
    pub camera_lowest: Option<f64>,
    /// The median of their median contrasts.
    pub camera_median: Option<f64>,
    /// Suspicious cells off every camera, with rays traced.
    pub other_cells: u32,
    /// The highest of their median contrasts.
    pub other_highest: Option<f64>,
    /// The median of their median contrasts.
    pub other_median: Option<f64>,
}

/// The contrast margins per row, in the order rows first appear, from each scan's
/// `(group, row, labelled fine-stage cells)`. Cells whose rays gave no contrast are left out.
pub fn contrast_margins(scans: &[(Group, String, Vec<FineCellRecord>)]) -> Vec<ContrastMargin> {
    rows_in_order(scans)
        .into_iter()
        .map(|(group, condition)| {
            let (mut on, mut off): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
            for (_, _, cells) in scans
                .iter()
                .filter(|(g, c, _)| *g == group && *c == condition)
            {
                for cell in cells.iter().filter(|c| !c.contrast_quartiles[1].is_nan()) {
                    if cell.on_camera() {
                        on.push(cell.contrast_quartiles[1]);
                    } else {
                        off.push(cell.contrast_quartiles[1]);
                    }
                }
            }
            on.sort_by(f64::total_cmp);
            off.sort_by(f64::total_cmp);
            ContrastMargin {
                group,
                condition,
                camera_cells: on.len() as u32,
                camera_lowest: on.first().copied(),
                camera_median: median_of_sorted(&on),
                other_cells: off.len() as u32,
                other_highest: off.last().copied(),
                other_median: median_of_sorted(&off),
            }
        })
        .collect()
}

/// The distinct `(group, row)` of per-scan records, in the order they first appear.
fn rows_in_order<T>(scans: &[(Group, String, T)]) -> Vec<(Group, String)> {
    let mut keys: Vec<(Group, String)> = Vec::new();
    for (group, condition, _) in scans {
        let k = (*group, condition.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys
}

/// Where the combined filter lost one row's true cameras: each scan's
/// [`PointTrace`]s of its cameras, summed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineLosses {
    /// Its group.
    pub group: Group,
    /// Its row.
    pub condition: String,
    /// True cameras traced.
    pub cameras: u32,
    /// Frames that had one of them in view, summed over them.
    pub in_view: u64,
    /// How those frames ended in the per-frame filters.
    pub fates: FateCounts,
    /// The median over the cameras of their blobs' median distance minus the local depth,
    /// metres: how far behind the surface the filter measures a lens.
    pub surface_offset_m: Option<f64>,
    /// Cameras that ended in an anchor, scored or not.
    pub anchored: u32,
    /// The median score of those anchors.
    pub anchor_score: Option<f64>,
}

/// The combined filter's losses per row, in the order rows first appear, from each scan's
/// `(group, row, traces of its true cameras)`.
pub fn baseline_losses(scans: &[(Group, String, Vec<PointTrace>)]) -> Vec<BaselineLosses> {
    rows_in_order(scans)
        .into_iter()
        .map(|(group, condition)| {
            let traces: Vec<&PointTrace> = scans
                .iter()
                .filter(|(g, c, _)| *g == group && *c == condition)
                .flat_map(|(_, _, t)| t)
                .collect();
            let mut fates = FateCounts::default();
            for t in &traces {
                fates += t.fates;
            }
            let sorted = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                median_of_sorted(&v)
            };
            let anchors: Vec<f64> = traces
                .iter()
                .filter_map(|t| t.anchor.as_ref().map(|a| a.score))
                .collect();
            BaselineLosses {
                group,
                condition,
                cameras: traces.len() as u32,
                in_view: traces.iter().map(|t| t.in_view as u64).sum(),
                fates,
                surface_offset_m: sorted(
                    traces.iter().filter_map(|t| t.surface_offset_m).collect(),
                ),
                anchored: anchors.len() as u32,
                anchor_score: sorted(anchors),
            }
        })
        .collect()
}

/// The Markdown table of [`baseline_losses`].
pub fn losses_markdown(losses: &[BaselineLosses]) -> String {
    let num =
        |x: Option<f64>, scale: f64| x.map_or("-".to_string(), |v| format!("{:.1}", v * scale));
    let mut out = String::from(
        "Where the combined filter lost the true cameras: of the frames that had one in view, \
         how many had no bright blob at its pixel (dim), or a blob that a filter stopped, or \
         one it kept; then how many cameras ended in an anchor, and their median score:\n\n\
         | group | condition | cameras | frames in view | dim | too large | not square | out of range | no depth | off surface | offset (mm) | kept | anchored | anchor score |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for l in losses {
        let f = &l.fates;
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            l.group.name(),
            l.condition,
            l.cameras,
            l.in_view,
            f.dim,
            f.too_large,
            f.not_square,
            f.out_of_range,
            f.no_depth,
            f.off_surface,
            num(l.surface_offset_m, 1000.0),
            f.kept,
            l.anchored,
            num(l.anchor_score, 1.0),
        ));
    }
    out
}

/// The median of sorted values (the mean of the middle two for an even count).
fn median_of_sorted(v: &[f64]) -> Option<f64> {
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// The Markdown table of [`contrast_margins`] against the threshold `min_contrast`.
pub fn margins_markdown(margins: &[ContrastMargin], min_contrast: f64) -> String {
    let num = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    let mut out = format!(
        "The fine stage's ray contrast per suspicious cell (the median over its rays), against the threshold {min_contrast:.2}:\n\n\
         | group | condition | cells on a camera | lowest | median | other cells | highest | median |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    );
    for m in margins {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.group.name(),
            m.condition,
            m.camera_cells,
            num(m.camera_lowest),
            num(m.camera_median),
            m.other_cells,
            num(m.other_highest),
            num(m.other_median),
        ));
    }
    out
}

/// One row and method of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowSummary {
    /// Its group.
    pub group: Group,
    /// Its row.
    pub condition: String,
    /// The detector.
    pub method: Method,
    /// Scans scored.
    pub scans: u32,
    /// Matched cameras over all cameras.
    pub detection: Rate,
    /// Unmatched detections over all detections.
    pub false_positive: Rate,
    /// Unmatched detections per scan.
    pub false_positives_per_scan: f64,
    /// Scans that raised any alarm that matched no camera, over all scans.
    pub false_alarm_scans: Rate,
    /// Scans on which detection failed.
    pub errors: u32,
}

/// Sums the outcomes per row and method, in the order rows first appear.
pub fn summarise(outcomes: &[ScanOutcome]) -> Vec<RowSummary> {
    let mut keys: Vec<(Group, String, Method)> = Vec::new();
    for o in outcomes {
        let k = (o.group, o.condition.clone(), o.method);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(group, condition, method)| {
            let rows: Vec<&ScanOutcome> = outcomes
                .iter()
                .filter(|o| o.group == group && o.condition == condition && o.method == method)
                .collect();
            let sum = |f: fn(&ScanScore) -> u32| rows.iter().map(|o| f(&o.score)).sum::<u32>();
            let scans = rows.len() as u32;
            let fps = sum(|s| s.false_positives);
            RowSummary {
                group,
                condition,
                method,
                scans,
                detection: Rate::new(sum(|s| s.matched), sum(|s| s.cameras)),
                false_positive: Rate::new(fps, sum(|s| s.detections)),
                false_positives_per_scan: f64::from(fps) / f64::from(scans.max(1)),
                false_alarm_scans: Rate::new(
                    rows.iter().filter(|o| o.score.false_positives > 0).count() as u32,
                    scans,
                ),
                errors: rows.iter().filter(|o| o.error.is_some()).count() as u32,
            }
        })
        .collect()
}

fn cell(rate: &Rate) -> String {
    if rate.total == 0 {
        return "-".into();
    }
    format!(
        "{:.1}% ({}/{}, {:.0}-{:.0}%)",
        100.0 * rate.rate,
        rate.hits,
        rate.total,
        100.0 * rate.low,
        100.0 * rate.high
    )
}

/// The Markdown table: one line per row, detection and false-positive rates per method.
pub fn table_markdown(rows: &[RowSummary]) -> String {
    let mut methods: Vec<Method> = rows.iter().map(|r| r.method).collect();
    methods.sort();
    methods.dedup();
    let mut out = String::from("| group | condition | scans |");
    for m in &methods {
        out.push_str(&format!(
            " {0} detection | {0} false positives | {0} FP/scan | {0} scans with a false alarm | {0} failed |",
            m.name()
        ));
    }
    out.push_str("\n| --- | --- | --- |");
    for _ in &methods {
        out.push_str(" --- | --- | --- | --- | --- |");
    }
    out.push('\n');
    let mut seen: Vec<(Group, String)> = Vec::new();
    for r in rows {
        let key = (r.group, r.condition.clone());
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        let scans = rows
            .iter()
            .filter(|x| x.group == r.group && x.condition == r.condition)
            .map(|x| x.scans)
            .max()
            .unwrap_or(0);
        out.push_str(&format!(
            "| {} | {} | {} |",
            r.group.name(),
            r.condition,
            scans
        ));
        for m in &methods {
            match rows
                .iter()
                .find(|x| x.group == r.group && x.condition == r.condition && x.method == *m)
            {
                Some(x) => out.push_str(&format!(
                    " {} | {} | {:.2} | {} | {} |",
                    cell(&x.detection),
                    cell(&x.false_positive),
                    x.false_positives_per_scan,
                    cell(&x.false_alarm_scans),
                    x.errors
                )),
                None => out.push_str(" - | - | - | - | - |"),
            }
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_suite_has_the_rows_of_the_evaluation_page() {
        let count = |g| conditions(g).len();
        assert_eq!(count(Group::Panels), 5);
        assert_eq!(count(Group::Ablation), 3);
        assert_eq!(count(Group::Walls), 5);
        assert_eq!(count(Group::Ambient), 4);
        assert_eq!(count(Group::Protectors), 6);
        assert_eq!(count(Group::NoCamera), 6);
        assert_eq!(count(Group::FieldStudy), 18);
        assert!(
            conditions(Group::NoCamera)
                .iter()
                .all(|c| c.scene.cameras == 0)
        );
        let ablation = conditions(Group::Ablation);
        assert_eq!(
            ablation[1].stages,
            Stages {
                s1: false,
                s2: true
            }
        );
        assert!(
            conditions(Group::Protectors)
                .iter()
                .all(|c| c.scene.protector.is_some())
        );
        let e = Group::from_name("wall").expect_err("unknown");
        assert!(e.to_string().contains("\"wall\"") && e.to_string().contains("walls"));
    }

    #[test]
    fn rows_sum_their_scans_and_the_table_shows_counts() {
        let outcome = |seed, matched, detections, method| ScanOutcome {
            group: Group::Panels,
            condition: "axon40".into(),
            seed,
            method,
            score: ScanScore {
                cameras: 1,
                matched,
                detections,
                false_positives: detections - matched,
            },
            seconds: 1.0,
            error: None,
        };
        let outcomes = vec![
            outcome(0, 1, 1, Method::Nirf),
            outcome(1, 1, 2, Method::Nirf),
            outcome(2, 0, 0, Method::Nirf),
            outcome(0, 0, 3, Method::CombinedFilter),
        ];
        let rows = summarise(&outcomes);
        assert_eq!(rows.len(), 2);
        let nirf = &rows[0];
        assert_eq!((nirf.detection.hits, nirf.detection.total), (2, 3));
        assert_eq!(
            (nirf.false_positive.hits, nirf.false_positive.total),
            (1, 3)
        );
        assert!((nirf.false_positives_per_scan - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(nirf.false_alarm_scans.hits, 1);
        let table = table_markdown(&rows);
        assert!(table.contains("| panels | axon40 | 3 |"), "{table}");
        assert!(table.contains("66.7% (2/3"), "{table}");
        assert!(table.contains("100.0% (3/3"), "{table}");
    }

    #[test]
    fn contrast_margins_split_cells_on_and_off_cameras_by_the_match_radius() {
        let record = |contrast: f64, nearest: Option<f64>, radius: Option<f64>| FineCellRecord {
            cell: [0, 0],
            uv: [0.5, 0.5],
            slots: 10,
            agreeing: 5,
            camera: false,
            contrast_quartiles: [contrast - 0.1, contrast, contrast + 0.1],
            nearest_camera_mm: nearest,
            match_radius_mm: radius,
        };
        let panels = |cells| (Group::Panels, "fold4".to_string(), cells);
        let scans = vec![
            // On a camera: 2 mm within 8; and 30 mm within a TV's 33.
            panels(vec![
                record(1.10, Some(2.0), Some(8.0)),
                record(0.90, Some(20.0), Some(8.0)),
            ]),
            panels(vec![
                record(1.40, Some(30.0), Some(33.0)),
                // An old record without its radius is read with a phone's 8 mm.
                record(1.30, Some(7.5), None),
                record(1.20, Some(9.0), None),
                // A cell whose rays gave no contrast is left out.
                record(f64::NAN, Some(1.0), Some(8.0)),
            ]),
            // A camera-free scan: every cell is off a camera.
            (
                Group::NoCamera,
                "fold4".to_string(),
                vec![record(1.05, None, Some(8.0)), record(0.71, None, Some(8.0))],
            ),
        ];
        let margins = contrast_margins(&scans);
        assert_eq!(margins.len(), 2);
        let fold4 = &margins[0];
        assert_eq!((fold4.camera_cells, fold4.other_cells), (3, 2));
        assert!((fold4.camera_lowest.expect("camera lowest") - 1.10).abs() < 1e-12);
        assert!((fold4.camera_median.expect("camera median") - 1.30).abs() < 1e-12);
        assert!((fold4.other_highest.expect("other highest") - 1.20).abs() < 1e-12);
        assert!((fold4.other_median.expect("other median") - 1.05).abs() < 1e-12);
        let free = &margins[1];
        assert_eq!((free.camera_cells, free.other_cells), (0, 2));
        assert!(free.camera_lowest.is_none() && free.camera_median.is_none());
        assert!((free.other_median.expect("other median") - 0.88).abs() < 1e-12);
        let table = margins_markdown(&margins, 1.25);
        assert!(table.contains("threshold 1.25"), "{table}");
        assert!(
            table.contains("| panels | fold4 | 3 | 1.10 | 1.30 | 2 | 1.20 | 1.05 |"),
            "{table}"
        );
        assert!(
            table.contains("| no-camera | fold4 | 0 | - | - | 2 | 1.05 | 0.88 |"),
            "{table}"
        );
    }
}
