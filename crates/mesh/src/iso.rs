//! Iso-surfaces of a scalar grid (the field's density) by marching tetrahedra.
//!
//! Each cube of eight neighbouring samples is split into the six tetrahedra of the Kuhn
//! triangulation (paths from the low corner to the high one, one axis at a time), which meet
//! face to face across cubes, so the surface has no cracks. Vertices on shared grid edges are
//! shared, and each triangle faces from the inside (value above the level) to the outside.

use std::collections::HashMap;

use crate::glb::{MeshError, TriangleMesh};

/// Samples on a regular grid. `values` has `dims[0] * dims[1] * dims[2]` entries, x fastest:
/// index `x + dims[0] * (y + dims[1] * z)`; sample (x, y, z) lies at `origin + spacing * (x, y, z)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarGrid {
    /// Samples along x, y, z (each at least 2).
    pub dims: [usize; 3],
    /// Position of sample (0, 0, 0), metres.
    pub origin: [f32; 3],
    /// Distance between samples along each axis, metres.
    pub spacing: [f32; 3],
    /// The samples.
    pub values: Vec<f32>,
}

impl ScalarGrid {
    fn index(&self, p: [usize; 3]) -> usize {
        p[0] + self.dims[0] * (p[1] + self.dims[1] * p[2])
    }

    fn position(&self, p: [usize; 3]) -> [f32; 3] {
        std::array::from_fn(|k| self.origin[k] + self.spacing[k] * p[k] as f32)
    }
}

/// The six Kuhn tetrahedra of a unit cube, as corner offsets.
const KUHN: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

/// The surface where the grid crosses `level` (inside is above it).
pub fn iso_surface(grid: &ScalarGrid, level: f32) -> Result<TriangleMesh, MeshError> {
    let n: usize = grid.dims.iter().product();
    if grid.dims.iter().any(|&d| d < 2) || grid.values.len() != n {
        return Err(MeshError::Invalid {
            field: "grid",
            message: format!(
                "dims {:?} with {} values: expected at least 2 per axis and one value per sample",
                grid.dims,
                grid.values.len()
            ),
        });
    }
    if grid.values.iter().any(|v| !v.is_finite()) || !level.is_finite() {
        return Err(MeshError::Invalid {
            field: "grid",
            message: "a value or the level is not finite".into(),
        });
    }
    // Samples exactly at the level would put vertices on grid corners, where triangles of
    // neighbouring tetrahedra collapse; move them just outside, far below any visible scale.
    let range = grid
        .values
        .iter()
        .fold(0.0f32, |m, v| m.max((v - level).abs()));
    let eps = (range * 1e-5).max(f32::MIN_POSITIVE);
    let nudged = ScalarGrid {
        values: grid
            .values
            .iter()
            .map(|&v| {
                if (v - level).abs() < eps {
                    level - eps
                } else {
                    v
                }
            })
            .collect(),
        ..grid.clone()
    };
    let grid = &nudged;
    let mut mesh = TriangleMesh::default();
    let mut edge_vertex: HashMap<(usize, usize), u32> = HashMap::new();
    let [nx, ny, nz] = grid.dims;
    for z in 0..nz - 1 {
        for y in 0..ny - 1 {
            for x in 0..nx - 1 {
                for perm in KUHN {
                    let mut corner = [x, y, z];
                    let mut tet = [[0usize; 3]; 4];
                    tet[0] = corner;
                    for (i, axis) in perm.iter().enumerate() {
                        corner[*axis] += 1;
                        tet[i + 1] = corner;
                    }
                    march_tetrahedron(grid, level, &tet, &mut mesh, &mut edge_vertex);
                }
            }
        }
    }
    Ok(mesh)
}

fn march_tetrahedron(
    grid: &ScalarGrid,
    level: f32,
    tet: &[[usize; 3]; 4],
    mesh: &mut TriangleMesh,
    edge_vertex: &mut HashMap<(usize, usize), u32>,
) {
    let ids: [usize; 4] = std::array::from_fn(|i| grid.index(tet[i]));
    let vals: [f32; 4] = std::array::from_fn(|i| grid.values[ids[i]]);
    let inside: Vec<usize> = (0..4).filter(|&i| vals[i] > level).collect();
    let outside: Vec<usize> = (0..4).filter(|&i| vals[i] <= level).collect();
    if inside.is_empty() || outside.is_empty() {
        return;
    }
    let mut vertex = |a: usize, b: usize| -> u32 {
        let key = (ids[a].min(ids[b]), ids[a].max(ids[b]));
        *edge_vertex.entry(key).or_insert_with(|| {
            let (pa, pb) = (grid.position(tet[a]), grid.position(tet[b]));
            let t = ((level - vals[a]) / (vals[b] - vals[a])).clamp(0.0, 1.0);
            mesh.positions
                .push(std::array::from_fn(|k| pa[k] + t * (pb[k] - pa[k])));
            (mesh.positions.len() - 1) as u32
        })
    };
    let tris: Vec<[u32; 3]> = match (inside.len(), outside.len()) {
        (1, 3) => vec![[
            vertex(inside[0], outside[0]),
            vertex(inside[0], outside[1]),
            vertex(inside[0], outside[2]),
        ]],
        (3, 1) => vec![[
            vertex(outside[0], inside[0]),
            vertex(outside[0], inside[1]),
            vertex(outside[0], inside[2]),
        ]],
        _ => {
            let (i0, i1, o0, o1) = (inside[0], inside[1], outside[0], outside[1]);
            let (a, b, c, d) = (
                vertex(i0, o0),
                vertex(i0, o1),
                vertex(i1, o1),
                vertex(i1, o0),
            );
            vec![[a, b, c], [a, c, d]]
        }
    };
    // Face each triangle from the inside corners towards the outside ones.
    let centroid = |set: &[usize]| -> [f32; 3] {
        let mut c = [0.0f32; 3];
        for &i in set {
            let p = grid.position(tet[i]);
            for k in 0..3 {
                c[k] += p[k] / set.len() as f32;
            }
        }
        c
    };
    let (ci, co) = (centroid(&inside), centroid(&outside));
    let out_dir: [f32; 3] = std::array::from_fn(|k| co[k] - ci[k]);
    for [a, b, c] in tris {
        if a == b || b == c || a == c {
            continue;
        }
        let (pa, pb, pc) = (
            mesh.positions[a as usize],
            mesh.positions[b as usize],
            mesh.positions[c as usize],
        );
        let u: [f32; 3] = std::array::from_fn(|k| pb[k] - pa[k]);
        let v: [f32; 3] = std::array::from_fn(|k| pc[k] - pa[k]);
        let normal = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let facing: f32 = (0..3).map(|k| normal[k] * out_dir[k]).sum();
        if facing >= 0.0 {
            mesh.indices.extend([a, b, c]);
        } else {
            mesh.indices.extend([a, c, b]);
        }
    }
}
