//! Meshes: the GLB encoding read back, the grid's cells and scores, and the iso-surface of a
//! sphere (closed, oriented outwards, with the right radius and area).

use std::collections::HashMap;

use nirf_mesh::glb::parse_glb;
use nirf_mesh::{GridMeshSpec, ScalarGrid, iso_surface, reflection_grid_mesh};

fn sphere(radius: f32, n: usize) -> ScalarGrid {
    let h = 1.0 / (n - 1) as f32;
    let mut values = Vec::with_capacity(n * n * n);
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let p = [x as f32 * h - 0.5, y as f32 * h - 0.5, z as f32 * h - 0.5];
                values.push(radius - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt());
            }
        }
    }
    ScalarGrid {
        dims: [n; 3],
        origin: [-0.5; 3],
        spacing: [h; 3],
        values,
    }
}

#[test]
fn sphere_iso_surface_is_closed_outward_and_the_right_size() {
    let r = 0.3;
    let mesh = iso_surface(&sphere(r, 41), 0.0).expect("surface");
    assert!(
        mesh.triangle_count() > 2000,
        "{} triangles",
        mesh.triangle_count()
    );
    for p in &mesh.positions {
        let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        assert!((d - r).abs() < 0.004, "vertex at radius {d}");
    }
    // Closed and consistently oriented: each directed edge appears once, and its reverse once.
    let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
    let mut area = 0.0f64;
    let mut outward = 0usize;
    for t in mesh.indices.chunks(3) {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            *edges.entry((a, b)).or_default() += 1;
        }
        let [pa, pb, pc] = [t[0], t[1], t[2]].map(|i| mesh.positions[i as usize]);
        let u: [f64; 3] = std::array::from_fn(|k| (pb[k] - pa[k]) as f64);
        let v: [f64; 3] = std::array::from_fn(|k| (pc[k] - pa[k]) as f64);
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        area += 0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let centre: f64 = (0..3).map(|k| n[k] * (pa[k] + pb[k] + pc[k]) as f64).sum();
        if centre > 0.0 {
            outward += 1;
        }
    }
    for (&(a, b), &count) in &edges {
        assert_eq!(count, 1, "directed edge {a}->{b} used {count} times");
        assert_eq!(
            edges.get(&(b, a)),
            Some(&1),
            "edge {a}->{b} has no opposite: a hole"
        );
    }
    assert_eq!(
        outward,
        mesh.triangle_count(),
        "every triangle faces outwards"
    );
    let want = 4.0 * std::f64::consts::PI * (r as f64).powi(2);
    assert!(
        (area - want).abs() / want < 0.02,
        "area {area:.4}, sphere {want:.4}"
    );
}

#[test]
fn empty_and_full_grids_give_no_surface_and_bad_grids_are_refused() {
    let g = sphere(0.3, 9);
    assert_eq!(iso_surface(&g, 10.0).expect("none").triangle_count(), 0);
    assert_eq!(iso_surface(&g, -10.0).expect("none").triangle_count(), 0);
    let bad = ScalarGrid {
        values: vec![0.0; 5],
        ..g.clone()
    };
    assert!(
        iso_surface(&bad, 0.0)
            .expect_err("size")
            .to_string()
            .contains("one value per sample")
    );
    let mut nan = g;
    nan.values[3] = f32::NAN;
    assert!(iso_surface(&nan, 0.0).is_err());
}

#[test]
fn grid_mesh_has_a_quad_per_cell_with_its_score_and_survives_glb() {
    let spec = GridMeshSpec {
        origin: [0.0, 0.0, 0.6],
        u_axis: [0.15, 0.0, 0.0],
        v_axis: [0.0, -0.07, 0.0],
        columns: 8,
        rows: 4,
        gap: 0.1,
    };
    let scores: Vec<f32> = (0..32).map(|i| i as f32 / 31.0).collect();
    let mesh = reflection_grid_mesh(&spec, &scores).expect("grid");
    assert_eq!(mesh.positions.len(), 4 * 32);
    assert_eq!(mesh.triangle_count(), 2 * 32);
    // Cell (row 2, column 5): its four vertices carry its score and lie inside its bounds.
    let cell = 2 * 8 + 5;
    for v in &mesh.positions[4 * cell..4 * cell + 4] {
        let (s, t) = (v[0] / 0.15, -v[1] / 0.07);
        assert!(
            (5.0 / 8.0..=6.0 / 8.0).contains(&s) && (2.0 / 4.0..=3.0 / 4.0).contains(&t),
            "{v:?}"
        );
        assert!((v[2] - 0.6).abs() < 1e-6);
    }
    assert!(
        mesh.scores[4 * cell..4 * cell + 4]
            .iter()
            .all(|&x| (x - scores[cell]).abs() < 1e-6)
    );
    assert!(
        reflection_grid_mesh(&spec, &scores[..31])
            .expect_err("count")
            .to_string()
            .contains("31 scores")
    );

    let glb = mesh.to_glb("reflection grid").expect("glb");
    assert_eq!(glb.len() % 4, 0);
    let parsed = parse_glb(&glb).expect("parse");
    let acc = &parsed.json["accessors"];
    let attrs = &parsed.json["meshes"][0]["primitives"][0]["attributes"];
    assert_eq!(
        acc[attrs["POSITION"].as_u64().expect("pos") as usize]["count"],
        128
    );
    assert_eq!(
        acc[attrs["_SCORE"].as_u64().expect("score") as usize]["count"],
        128
    );
    let idx = parsed.json["meshes"][0]["primitives"][0]["indices"]
        .as_u64()
        .expect("idx") as usize;
    assert_eq!(acc[idx]["count"], 192);
    assert_eq!(
        parsed.json["buffers"][0]["byteLength"].as_u64(),
        Some(parsed.bin.len() as u64)
    );
    // The score of cell 5 read back from the binary chunk.
    let view = &parsed.json["bufferViews"]
        [acc[attrs["_SCORE"].as_u64().expect("s") as usize]["bufferView"]
            .as_u64()
            .expect("v") as usize];
    let off = view["byteOffset"].as_u64().expect("off") as usize + 4 * 4 * 5;
    let got = f32::from_le_bytes(parsed.bin[off..off + 4].try_into().expect("4 bytes"));
    assert!((got - scores[5]).abs() < 1e-7);
    let mut cut = glb.clone();
    cut.truncate(glb.len() - 8);
    assert!(parse_glb(&cut).is_err());
}
