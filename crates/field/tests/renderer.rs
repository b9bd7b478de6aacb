//! The phase renderer: its gradients agree with finite differences, and a short training on a
//! tiny scene (a translucent plane with a bright disc behind it) converges, predicts a view it
//! was not trained on, and keeps the plane's transmittance drop at the plane.
//!
//! Not yet shown (and so not asserted): the second drop at the disc. The field explains the
//! disc with reflectance spread behind the plane instead (view-dependent reflectance absorbs
//! the parallax that would fix its depth); see the field issue's note.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use nirf_field::model::{FieldConfig, NirfField, SurfacePrior};
use nirf_field::query::query_rays;
use nirf_field::render::{GridPlacement, RayBatch, Sampling, render};
use nirf_field::training::{TrainConfig, Trainer, TrainingSet, phase_loss};
use nirf_tof::phasor::phase_from_distance;

const F_MOD: f64 = 11.78e6;

fn small_config(frames: usize) -> FieldConfig {
    FieldConfig {
        grid: [6, 5, 4],
        features: 4,
        hidden: 8,
        time_code: 2,
        dir_octaves: 2,
        frames,
        empty_raw_opacity: -3.0,
        surface: None,
        lobe: None,
    }
}

fn small_grid() -> GridPlacement {
    GridPlacement {
        min: [-0.03, -0.025, -0.01],
        cell: [0.01, 0.01, 0.01],
    }
}

fn fan_of_rays(n: usize) -> RayBatch {
    let mut rays = RayBatch::default();
    for i in 0..n {
        let a = (i as f32 / n as f32 - 0.5) * 0.08;
        let b = ((i * 7 % n) as f32 / n as f32 - 0.5) * 0.06;
        let d = [a, b, 1.0f32];
        let norm = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
        let d = [d[0] / norm, d[1] / norm, d[2] / norm];
        let o = [0.0, 0.0, -0.3];
        // Crossing z from -0.01 to 0.03.
        rays.push(o, d, 0.29 / d[2], 0.33 / d[2], (i % 2) as i64);
    }
    rays
}

fn loss_of(
    field: &NirfField,
    cfg: &FieldConfig,
    rays: &RayBatch,
    y1: &[f32],
    y2: &[f32],
    device: &Device,
) -> Tensor<1> {
    let sampling = Sampling {
        samples: 12,
        sigma_scale: 300.0,
        modulation_hz: F_MOD,
    };
    let out = render(field, cfg, &small_grid(), &sampling, rays, None, device);
    let n = rays.len();
    let y1 = Tensor::<1>::from_data(TensorData::new(y1.to_vec(), [n]), device);
    let y2 = Tensor::<1>::from_data(TensorData::new(y2.to_vec(), [n]), device);
    phase_loss(out.p1, out.p2, y1, y2)
}

#[test]
fn renderer_gradients_match_finite_differences() {
    let device = Device::flex().autodiff();
    let cfg = small_config(2);
    let mut field = cfg.init(&device, 3);
    // A denser, more varied field than the nearly empty start, so that every term matters.
    let grid: Vec<f32> = (0..cfg.cells() * cfg.features)
        .map(|i| {
            ((i * 37 % 101) as f32 / 101.0 - 0.5) * 2.0
                + if i % cfg.features == 0 { 0.5 } else { 0.0 }
        })
        .collect();
    field.grid = Param::from_tensor(Tensor::from_data(
        TensorData::new(grid.clone(), [cfg.cells(), cfg.features]),
        &device,
    ));
    let rays = fan_of_rays(24);
    let y1: Vec<f32> = (0..24).map(|i| 0.5 + 0.01 * i as f32).collect();
    let y2: Vec<f32> = (0..24).map(|i| 0.1 - 0.005 * i as f32).collect();

    let loss = loss_of(&field, &cfg, &rays, &y1, &y2, &device);
    let grads = loss.backward();
    let analytic: Vec<f32> = field
        .grid
        .val()
        .grad(&grads)
        .expect("grid has a gradient")
        .into_data()
        .try_to_vec()
        .expect("f32");

    let inner = Device::flex();
    let eval = |values: &[f32]| -> f64 {
        let mut f = field.valid();
        f.grid = Param::from_tensor(Tensor::from_data(
            TensorData::new(values.to_vec(), [cfg.cells(), cfg.features]),
            &inner,
        ));
        f64::from(loss_of(&f, &cfg, &rays, &y1, &y2, &inner).into_scalar::<f32>())
    };
    // The entries with the largest gradients, opacity and feature channels alike.
    let mut order: Vec<usize> = (0..analytic.len()).collect();
    order.sort_by(|&a, &b| analytic[b].abs().total_cmp(&analytic[a].abs()));
    let mut checked = 0;
    for &i in order.iter().take(12) {
        let eps = 1e-2f32;
        let mut plus = grid.clone();
        plus[i] += eps;
        let mut minus = grid.clone();
        minus[i] -= eps;
        let numeric = (eval(&plus) - eval(&minus)) / (2.0 * f64::from(eps));
        let a = f64::from(analytic[i]);
        assert!(
            (a - numeric).abs() <= 0.05 * a.abs().max(1e-4),
            "grid entry {i}: autodiff {a}, finite difference {numeric}"
        );
        checked += 1;
    }
    assert_eq!(checked, 12);
    assert!(
        analytic[order[0]].abs() > 1e-4,
        "gradients are not all vanishing"
    );
}

/// The tiny scene: a plane at z = 0 letting 70% through each way, returning `A_PLANE`; a disc
/// of radius 15 mm at z = 20 mm behind it returning `A_DISC`. The measurements come from this
/// analytic two-surface model, not from the field's own renderer.
const A_PLANE: f64 = 0.3;
const A_DISC: f64 = 3.0;
const T_PLANE: f64 = 0.7;
const DISC_Z: f64 = 0.02;

fn analytic_phasor(o: [f64; 3], d: [f64; 3]) -> (f64, f64) {
    let sp = -o[2] / d[2];
    let cos = d[2];
    let mut re = A_PLANE * cos / (sp * sp) * phase_from_distance(sp, F_MOD).cos();
    let mut im = A_PLANE * cos / (sp * sp) * phase_from_distance(sp, F_MOD).sin();
    let sd = (DISC_Z - o[2]) / d[2];
    let (x, y) = (o[0] + d[0] * sd, o[1] + d[1] * sd);
    if x.hypot(y) < 0.015 {
        let a = T_PLANE * T_PLANE * A_DISC * cos / (sd * sd);
        re += a * phase_from_distance(sd, F_MOD).cos();
        im += a * phase_from_distance(sd, F_MOD).sin();
    }
    (re, im)
}

fn tiny_scene_views() -> (TrainingSet, usize) {
    let mut set = TrainingSet::default();
    let mut view = 0;
    for az in [-30.0f64, -15.0, 0.0, 15.0, 30.0] {
        for el in [-12.0f64, 0.0, 12.0] {
            let (a, e) = (az.to_radians(), el.to_radians());
            let o = [
                0.3 * e.cos() * a.sin(),
                -0.3 * e.sin(),
                -0.3 * e.cos() * a.cos(),
            ];
            for j in 0..36 {
                for i in 0..36 {
                    // Aim at a point on the plane within 4 cm of the centre.
                    let target = [
                        (i as f64 / 35.0 - 0.5) * 0.08,
                        (j as f64 / 35.0 - 0.5) * 0.08,
                        0.0,
                    ];
                    let mut d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
                    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    d = [d[0] / n, d[1] / n, d[2] / n];
                    let t0 = (-0.01 - o[2]) / d[2];
                    let t1 = (0.03 - o[2]) / d[2];
                    let (p1, p2) = analytic_phasor(o, d);
                    set.rays.push(
                        o.map(|v| v as f32),
                        d.map(|v| v as f32),
                        t0 as f32,
                        t1 as f32,
                        view,
                    );
                    set.p1.push(p1 as f32);
                    set.p2.push(p2 as f32);
                }
            }
            view += 1;
        }
    }
    (set, view as usize)
}

#[test]
fn a_short_training_converges_predicts_an_unseen_view_and_finds_the_plane() {
    let device = Device::flex().autodiff();
    let (set, views) = tiny_scene_views();
    // The sheet starts at z = 0: grid z index (0 - min) / cell - 0.5 = 5.
    let surface = SurfacePrior {
        z_index: 5.0,
        raw_opacity: -1.0,
    };
    let cfg = FieldConfig {
        grid: [20, 20, 21],
        features: 6,
        hidden: 16,
        time_code: 2,
        dir_octaves: 1,
        frames: views,
        empty_raw_opacity: -6.0,
        surface: Some(surface),
        lobe: None,
    };
    let grid = GridPlacement {
        min: [-0.05, -0.05, -0.011],
        cell: [0.005, 0.005, 0.002],
    };
    let sampling = Sampling {
        samples: 40,
        sigma_scale: 1000.0,
        modulation_hz: F_MOD,
    };
    let iters = 600;
    let lr = 0.03;
    let train = TrainConfig {
        iterations: iters,
        batch_rays: 1024,
        learning_rate: lr,
        halve_every: iters / 2,
        seed: 1,
        blend_penalty: 0.01,
        relative_floor: None,
        pose_refinement: None,
        lobe_refit_every: 0,
        // The tensor renderer run back by autodiff, as a GPU trains: the fused host
        // gradient is what the other training tests take.
        fused_gradients: false,
    };
    let mut trainer = Trainer::new(cfg.clone(), grid, sampling, train, device.clone());
    let first: f32 = (0..5)
        .map(|_| trainer.step(&set).expect("step"))
        .sum::<f32>()
        / 5.0;
    let mut last = 0.0;
    for it in 5..iters {
        let l = trainer.step(&set).expect("step");
        if it >= iters - 10 {
            last += l / 10.0;
        }
    }
    eprintln!("loss {first} -> {last}");
    assert!(last < 0.05 * first, "loss {first} -> {last}");

    // A view the field never saw (between the training views) is predicted from the others.
    let field = trainer.host_field().expect("host field");
    let (a, e) = (22f64.to_radians(), 6f64.to_radians());
    let o = [
        0.3 * e.cos() * a.sin(),
        -0.3 * e.sin(),
        -0.3 * e.cos() * a.cos(),
    ];
    let mut novel = RayBatch::default();
    let mut truth = Vec::new();
    for j in 0..24 {
        for i in 0..24 {
            let target = [
                (f64::from(i) / 23.0 - 0.5) * 0.06,
                (f64::from(j) / 23.0 - 0.5) * 0.06,
                0.0,
            ];
            let d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let d = [d[0] / n, d[1] / n, d[2] / n];
            novel.push(
                o.map(|v| v as f32),
                d.map(|v| v as f32),
                ((-0.01 - o[2]) / d[2]) as f32,
                ((0.03 - o[2]) / d[2]) as f32,
                7,
            );
            truth.push(analytic_phasor(o, d));
        }
    }
    let predicted = query_rays(&field, &grid, &sampling, &novel);
    let (mut err, mut norm) = (0.0, 0.0);
    for (p, t) in predicted.iter().zip(&truth) {
        err += (f64::from(p.p1) - t.0).powi(2) + (f64::from(p.p2) - t.1).powi(2);
        norm += t.0 * t.0 + t.1 * t.1;
    }
    let rel = (err / norm).sqrt();
    eprintln!("novel view relative error {rel}");
    assert!(rel < 0.15, "novel view relative error {rel}");

    // A ray from the front through the disc's centre: nothing before the plane, part of the
    // light through it.
    let mut ray = RayBatch::default();
    ray.push([0.0, 0.0, -0.3], [0.0, 0.0, 1.0], 0.29, 0.33, 7);
    let profile = &query_rays(&field, &grid, &sampling, &ray)[0];
    let z: Vec<f32> = profile.t.iter().map(|t| t - 0.3).collect();
    let trans_at = |zq: f32| {
        let k = z.iter().position(|&v| v >= zq).unwrap_or(z.len() - 1);
        profile.transmittance[k]
    };
    let (before, after_plane) = (trans_at(-0.006), trans_at(0.004));
    assert!(before > 0.95, "nothing in front of the plane: T = {before}");
    assert!(
        (0.6..0.9).contains(&after_plane),
        "the plane lets part through: T = {after_plane}"
    );
    // The drop happens at the plane: most of it within 3 mm of z = 0.
    let drop_near = trans_at(-0.003) - trans_at(0.003);
    assert!(
        drop_near > 0.7 * (before - after_plane),
        "the plane's drop is spread out: {drop_near} of {}",
        before - after_plane
    );
}

/// The renderer works on blocks of rays at once (the corner search in parallel, the
/// decoder's per-ray terms): a batch must render every ray as that ray renders alone,
/// moved by a shift or not, across several blocks.
#[test]
fn a_batch_renders_each_ray_as_it_renders_alone() {
    use nirf_field::render::{RayShift, render_shifted};
    let device = Device::flex();
    let cfg = small_config(2);
    let field = cfg.init(&device, 5);
    let sampling = Sampling {
        samples: 12,
        sigma_scale: 300.0,
        modulation_hz: F_MOD,
    };
    let rays = fan_of_rays(300);
    let n = rays.len();
    let host = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().expect("f32");
    let turns: Vec<f32> = (0..n * 3)
        .map(|k| 1e-3 * ((k * 37 % 11) as f32 - 5.0))
        .collect();
    let moves: Vec<f32> = (0..n * 3)
        .map(|k| 2e-4 * ((k * 13 % 7) as f32 - 3.0))
        .collect();
    let shift_of = |idx: &[usize]| {
        let pick = |v: &[f32]| -> Vec<f32> {
            idx.iter()
                .flat_map(|&i| v[3 * i..3 * i + 3].to_vec())
                .collect()
        };
        RayShift {
            rotation: Tensor::from_data(TensorData::new(pick(&turns), [idx.len(), 3]), &device),
            translation: Tensor::from_data(TensorData::new(pick(&moves), [idx.len(), 3]), &device),
        }
    };
    let all: Vec<usize> = (0..n).collect();
    for shifted in [false, true] {
        let shift = shifted.then(|| shift_of(&all));
        let batch = render_shifted(
            &field,
            &cfg,
            &small_grid(),
            &sampling,
            &rays,
            shift.as_ref(),
            None,
            &device,
        );
        let (p1, p2) = (host(batch.p1), host(batch.p2));
        assert!(
            p1.iter().any(|v| v.abs() > 1e-6),
            "the batch renders something"
        );
        for i in [0, 1, 127, 128, 129, 255, 256, 299] {
            let one = rays.select(&[i]);
            let shift = shifted.then(|| shift_of(&[i]));
            let alone = render_shifted(
                &field,
                &cfg,
                &small_grid(),
                &sampling,
                &one,
                shift.as_ref(),
                None,
                &device,
            );
            let (a1, a2) = (host(alone.p1)[0], host(alone.p2)[0]);
            let scale = p1[i].abs().max(p2[i].abs()).max(1e-6);
            assert!(
                (a1 - p1[i]).abs() <= 1e-5 * scale && (a2 - p2[i]).abs() <= 1e-5 * scale,
                "ray {i} (shifted: {shifted}): alone ({a1}, {a2}), in the batch ({}, {})",
                p1[i],
                p2[i]
            );
        }
    }
}
