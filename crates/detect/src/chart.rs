//! The evaluation's PNG bar charts, one per group, drawn like the paper's figures: for each
//! row a cluster of bars, one per method, with the 95% Wilson interval as a whisker and the
//! rate written above; one panel for the detection rate and one for the false-positive rate
//! (for the camera-free group, one panel: the share of scans raising any alarm).
//!
//! Colours: NIRF orange, the combined filter blue; whiskers, axes and text light grey.

use nirf_tof::preview::RgbImage;

use crate::canvas::{Canvas, GLYPH_HEIGHT};
use crate::evaluation::{Group, Method, RowSummary};
use crate::score::Rate;

const BACKGROUND: [u8; 3] = [250, 250, 250];
const INK: [u8; 3] = [40, 40, 40];
const GRIDLINE: [u8; 3] = [215, 215, 215];
const WHISKER: [u8; 3] = [20, 20, 20];

/// The colour of a method's bars.
pub fn method_colour(method: Method) -> [u8; 3] {
    match method {
        Method::Nirf => [235, 120, 30],
        Method::CombinedFilter => [50, 110, 200],
    }
}

/// Height of a panel's plot area, pixels: 100% is this tall.
pub const PLOT_HEIGHT: i64 = 160;
const BAR_WIDTH: i64 = 18;
const BAR_GAP: i64 = 4;
const CLUSTER_PAD: i64 = 14;
const AXIS_LEFT: i64 = 44;
const PANEL_TITLE: i64 = 22;
const PANEL_BOTTOM: i64 = 34;
const TOP: i64 = 34;

/// Which rate a panel shows.
struct Panel {
    title: &'static str,
    rate: fn(&RowSummary) -> &Rate,
}

fn panels(group: Group) -> Vec<Panel> {
    if group == Group::NoCamera {
        return vec![Panel {
            title: "scans raising any alarm",
            rate: |r| &r.false_alarm_scans,
        }];
    }
    vec![
        Panel {
            title: "detection rate",
            rate: |r| &r.detection,
        },
        Panel {
            title: "false-positive rate",
            rate: |r| &r.false_positive,
        },
    ]
}

/// The rows of `group` in `rows` (any group's summaries may be passed), in their order, and
/// the methods among them.
fn group_rows(group: Group, rows: &[RowSummary]) -> (Vec<String>, Vec<Method>) {
    let mut conditions: Vec<String> = Vec::new();
    let mut methods: Vec<Method> = Vec::new();
    for r in rows.iter().filter(|r| r.group == group) {
        if !conditions.contains(&r.condition) {
            conditions.push(r.condition.clone());
        }
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    methods.sort();
    (conditions, methods)
}

/// The chart of `group`'s rows among `rows`; `None` when the group has none.
pub fn group_chart(group: Group, rows: &[RowSummary]) -> Option<RgbImage> {
    let (conditions, methods) = group_rows(group, rows);
    if conditions.is_empty() {
        return None;
    }
    let bars_width = methods.len() as i64 * (BAR_WIDTH + BAR_GAP) - BAR_GAP;
    let cluster: Vec<i64> = conditions
        .iter()
        .map(|c| bars_width.max(Canvas::text_width(c, 1)) + CLUSTER_PAD)
        .collect();
    let plot_width: i64 = cluster.iter().sum::<i64>() + CLUSTER_PAD;
    let panels = panels(group);
    let panel_height = PANEL_TITLE + PLOT_HEIGHT + PANEL_BOTTOM;
    let legend_width: i64 = methods
        .iter()
        .map(|m| 16 + Canvas::text_width(m.name(), 1) + 16)
        .sum();
    let title = format!("{}: rates and 95% intervals", group.name());
    let width = (AXIS_LEFT + plot_width + 10)
        .max(Canvas::text_width(&title, 2) + 20)
        .max(legend_width + 20);
    let height = TOP + panel_height * panels.len() as i64 + 24;
    let mut canvas = Canvas::filled(width as u32, height as u32, BACKGROUND);
    canvas.text(10, 8, &title, 2, INK);
    for (p, panel) in panels.iter().enumerate() {
        let top = TOP + p as i64 * panel_height;
        canvas.text(AXIS_LEFT, top + 6, panel.title, 1, INK);
        let base = top + PANEL_TITLE + PLOT_HEIGHT;
        // Gridlines every 25%, labelled on the left.
        for k in 0..=4 {
            let y = base - PLOT_HEIGHT * k / 4;
            let colour = if k == 0 { INK } else { GRIDLINE };
            canvas.fill(AXIS_LEFT, y, plot_width, 1, colour);
            let label = format!("{}%", 25 * k);
            canvas.text(
                AXIS_LEFT - 6 - Canvas::text_width(&label, 1),
                y - GLYPH_HEIGHT / 2,
                &label,
                1,
                INK,
            );
        }
        canvas.fill(AXIS_LEFT, base - PLOT_HEIGHT, 1, PLOT_HEIGHT + 1, INK);
        let mut x = AXIS_LEFT + CLUSTER_PAD;
        for (condition, span) in conditions.iter().zip(&cluster) {
            let inner = span - CLUSTER_PAD;
            let mut bx = x + (inner - bars_width) / 2;
            for method in &methods {
                let row = rows
                    .iter()
                    .find(|r| r.group == group && &r.condition == condition && r.method == *method);
                let rate = row.map(panel.rate);
                draw_bar(&mut canvas, bx, base, rate, method_colour(*method));
                bx += BAR_WIDTH + BAR_GAP;
            }
            canvas.text(
                x + (inner - Canvas::text_width(condition, 1)) / 2,
                base + 8,
                condition,
                1,
                INK,
            );
            x += span;
        }
    }
    // The legend along the bottom.
    let mut lx = 10;
    let ly = height - 18;
    for method in &methods {
        canvas.fill(lx, ly, 10, 10, method_colour(*method));
        canvas.text(lx + 14, ly + 2, method.name(), 1, INK);
        lx += 16 + Canvas::text_width(method.name(), 1) + 16;
    }
    Some(canvas.0)
}

/// One bar from the baseline `base` up: its rate as the bar, the interval as a whisker, the
/// percentage above. A rate without trials draws `n/a`.
fn draw_bar(canvas: &mut Canvas, x: i64, base: i64, rate: Option<&Rate>, colour: [u8; 3]) {
    let y_of = |r: f64| base - (r.clamp(0.0, 1.0) * PLOT_HEIGHT as f64).round() as i64;
    let Some(rate) = rate.filter(|r| r.total > 0 && r.rate.is_finite()) else {
        canvas.text(x, base - 10, "n/a", 1, INK);
        return;
    };
    let top = y_of(rate.rate);
    canvas.fill(x, top, BAR_WIDTH, base - top, colour);
    if rate.low.is_finite() && rate.high.is_finite() {
        let (lo, hi) = (y_of(rate.low), y_of(rate.high));
        let mid = x + BAR_WIDTH / 2;
        canvas.fill(mid, hi, 1, lo - hi + 1, WHISKER);
        canvas.fill(mid - 3, hi, 7, 1, WHISKER);
        canvas.fill(mid - 3, lo, 7, 1, WHISKER);
    }
    let label = format!("{:.0}", 100.0 * rate.rate);
    let label_y = (y_of(rate.high.max(rate.rate)) - GLYPH_HEIGHT - 3).max(base - PLOT_HEIGHT - 11);
    canvas.text(
        x + (BAR_WIDTH - Canvas::text_width(&label, 1)) / 2,
        label_y,
        &label,
        1,
        INK,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(condition: &str, method: Method, detected: u32, of: u32) -> RowSummary {
        RowSummary {
            group: Group::Panels,
            condition: condition.into(),
            method,
            scans: of,
            detection: Rate::new(detected, of),
            false_positive: Rate::new(0, detected),
            false_positives_per_scan: 0.0,
            false_alarm_scans: Rate::new(0, of),
            errors: 0,
        }
    }

    /// The height of each bar of `colour`: a bar is a run of columns holding the colour,
    /// starting with one of more than 12 pixels of it (the legend's box holds 10); its
    /// height is the longest run in its left column, which the whisker and its caps do not
    /// cross.
    fn bar_heights(image: &RgbImage, colour: [u8; 3]) -> Vec<i64> {
        let (w, h) = (image.width as usize, image.height as usize);
        let at = |x: usize, y: usize| {
            let i = (y * w + x) * 3;
            image.data[i..i + 3] == colour
        };
        let mut heights = Vec::new();
        let mut in_bar = false;
        for x in 0..w {
            let count = (0..h).filter(|&y| at(x, y)).count();
            if count > 12 && !in_bar {
                let (mut best, mut run) = (0i64, 0i64);
                for y in 0..h {
                    run = if at(x, y) { run + 1 } else { 0 };
                    best = best.max(run);
                }
                heights.push(best);
            }
            in_bar = count > 12 || (in_bar && count > 0);
        }
        heights
    }

    #[test]
    fn bars_stand_as_tall_as_their_rates() {
        let rows = vec![
            row("axon40", Method::Nirf, 20, 20),
            row("axon40", Method::CombinedFilter, 5, 20),
            row("fold4", Method::Nirf, 15, 20),
            row("fold4", Method::CombinedFilter, 10, 20),
        ];
        let image = group_chart(Group::Panels, &rows).expect("a chart");
        // Two panels: the detection bars first, then the false-positive ones (all 0%, so
        // none drawn).
        let nirf = bar_heights(&image, method_colour(Method::Nirf));
        let lapd = bar_heights(&image, method_colour(Method::CombinedFilter));
        assert_eq!(nirf.len(), 2, "{nirf:?}");
        assert_eq!(lapd.len(), 2, "{lapd:?}");
        // A bar's left column is clear of the whisker and its caps: its run is the bar.
        assert!((nirf[0] - PLOT_HEIGHT).abs() <= 1, "{nirf:?}");
        for (h, want) in [(nirf[1], 0.75), (lapd[0], 0.25), (lapd[1], 0.5)] {
            let want = (want * PLOT_HEIGHT as f64) as i64;
            assert!((h - want).abs() <= 1, "{h} vs {want}");
        }
    }

    #[test]
    fn a_group_without_rows_has_no_chart_and_the_camera_free_group_one_panel() {
        let rows = vec![row("axon40", Method::Nirf, 1, 2)];
        assert!(group_chart(Group::Walls, &rows).is_none());
        let mut free = row("axon40 (no camera)", Method::Nirf, 0, 0);
        free.group = Group::NoCamera;
        free.false_alarm_scans = Rate::new(1, 4);
        let two = group_chart(Group::Panels, &rows).expect("panels");
        let one = group_chart(Group::NoCamera, &[free]).expect("no-camera");
        assert!(one.height < two.height, "{} vs {}", one.height, two.height);
        let heights = bar_heights(&one, method_colour(Method::Nirf));
        assert_eq!(heights, vec![PLOT_HEIGHT / 4], "a 25% bar");
    }
}
