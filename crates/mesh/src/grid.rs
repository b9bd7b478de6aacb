//! The reflection grid as a mesh: one quad per cell in the screen's plane, coloured and
//! tagged by the cell's score.

use crate::glb::{MeshError, TriangleMesh};

/// Where the grid lies and how it is divided.
#[derive(Debug, Clone, PartialEq)]
pub struct GridMeshSpec {
    /// The screen's top-left corner, metres.
    pub origin: [f32; 3],
    /// The screen's full width as a vector along its rows, metres.
    pub u_axis: [f32; 3],
    /// The screen's full height as a vector down its columns, metres.
    pub v_axis: [f32; 3],
    /// Cells across (M).
    pub columns: usize,
    /// Cells down (N).
    pub rows: usize,
    /// Gap between neighbouring cells as a fraction of a cell, so cells read apart (0 to 0.5).
    pub gap: f32,
}

/// A mesh of the grid: four vertices and two triangles per cell, each vertex carrying its
/// cell's score (`scores` is row-major, `rows x columns`, 0 to 1) as `_SCORE` and as a colour
/// from dark blue (0) through yellow to red (1).
pub fn reflection_grid_mesh(
    spec: &GridMeshSpec,
    scores: &[f32],
) -> Result<TriangleMesh, MeshError> {
    if spec.columns == 0 || spec.rows == 0 {
        return Err(MeshError::Invalid {
            field: "grid",
            message: format!(
                "{} x {} cells, expected at least 1 x 1",
                spec.columns, spec.rows
            ),
        });
    }
    if scores.len() != spec.rows * spec.columns {
        return Err(MeshError::Invalid {
            field: "scores",
            message: format!(
                "{} scores for {} x {} cells",
                scores.len(),
                spec.rows,
                spec.columns
            ),
        });
    }
    if !(0.0..=0.5).contains(&spec.gap) {
        return Err(MeshError::Invalid {
            field: "gap",
            message: format!("{}, expected 0 to 0.5", spec.gap),
        });
    }
    let at = |s: f32, t: f32| -> [f32; 3] {
        std::array::from_fn(|k| spec.origin[k] + s * spec.u_axis[k] + t * spec.v_axis[k])
    };
    let mut mesh = TriangleMesh::default();
    let (du, dv) = (1.0 / spec.columns as f32, 1.0 / spec.rows as f32);
    let inset = spec.gap / 2.0;
    for r in 0..spec.rows {
        for c in 0..spec.columns {
            let score = scores[r * spec.columns + c];
            if !score.is_finite() {
                return Err(MeshError::Invalid {
                    field: "scores",
                    message: format!("cell ({r}, {c}) score is not finite"),
                });
            }
            let s0 = (c as f32 + inset) * du;
            let s1 = (c as f32 + 1.0 - inset) * du;
            let t0 = (r as f32 + inset) * dv;
            let t1 = (r as f32 + 1.0 - inset) * dv;
            let base = mesh.positions.len() as u32;
            mesh.positions
                .extend([at(s0, t0), at(s1, t0), at(s1, t1), at(s0, t1)]);
            let color = score_color(score);
            mesh.colors.extend([color; 4]);
            mesh.scores.extend([score; 4]);
            mesh.indices
                .extend([base, base + 2, base + 1, base, base + 3, base + 2]);
        }
    }
    Ok(mesh)
}

/// Dark blue at 0, yellow at 0.5, red at 1 (clamped).
pub fn score_color(score: f32) -> [f32; 4] {
    let s = score.clamp(0.0, 1.0);
    if s < 0.5 {
        let t = s / 0.5;
        [0.05 + 0.95 * t, 0.1 + 0.8 * t, 0.4 * (1.0 - t), 1.0]
    } else {
        let t = (s - 0.5) / 0.5;
        [1.0, 0.9 * (1.0 - t), 0.0, 1.0]
    }
}
