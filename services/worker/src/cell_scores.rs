//! One score per reflection-grid cell, what the grid mesh shows: 0 for a cell nothing
//! marked, [`SUSPICIOUS`] plus up to 0.2 by how many time slots the coarse stage marked it
//! in, and for a confirmed camera's cell 0.6 plus 0.4 times its confidence.

use nirf_detect::DetectionRun;
use serde::{Deserialize, Serialize};

/// The score of a cell the coarse stage marked in a single slot.
pub const SUSPICIOUS: f32 = 0.3;

/// Scores over the grid, row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellScores {
    /// Rows (along the screen's `v`).
    pub rows: u32,
    /// Columns (along `u`).
    pub cols: u32,
    /// `rows x cols` scores, 0 to 1.
    pub scores: Vec<f32>,
}

impl CellScores {
    /// The scores of a detection run over `slots` time slots.
    pub fn of_run(run: &DetectionRun, slots: usize) -> CellScores {
        let (rows, cols) = (run.screen.grid.rows, run.screen.grid.cols);
        let mut scores = vec![0.0f32; rows as usize * cols as usize];
        let index = |cell: [u32; 2]| {
            (cell[0] < rows && cell[1] < cols).then(|| (cell[0] * cols + cell[1]) as usize)
        };
        for s in &run.coarse.suspicious {
            if let Some(i) = index(s.cell) {
                let share = s.slots.len() as f32 / slots.max(1) as f32;
                scores[i] = scores[i].max(SUSPICIOUS + 0.2 * share.min(1.0));
            }
        }
        for c in &run.detections.cameras {
            if let Some(i) = index(c.cell) {
                scores[i] = scores[i].max(0.6 + 0.4 * c.confidence.clamp(0.0, 1.0) as f32);
            }
        }
        CellScores { rows, cols, scores }
    }
}
