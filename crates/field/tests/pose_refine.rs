//! Pose refinement: the renderer's gradients with respect to a ray shift agree with finite
//! differences; a frame whose reported pose is off by millimetres and milliradians is brought
//! back by fitting its correction with the field frozen, and each frame's loss over its rays
//! says so; and training with refinement on pulls perturbed training frames back onto the
//! field; Gauss-Newton registration against the frozen field places such a frame to a small
//! fraction of the error and leaves an exact frame where it is.
//!
//! The scene is an opaque plane at z = 0 with a sinusoidal reflectance pattern (period 3 cm),
//! so that where a ray meets it is visible in its return.

use burn::prelude::*;
use burn::tensor::TensorData;
use nalgebra::{UnitQuaternion, Vector3};
use nirf_field::model::{FieldConfig, SurfacePrior};
use nirf_field::pose_refine::{PoseOffset, PoseRefineConfig, fit_frozen, row_losses};
use nirf_field::pose_register::{RegisterConfig, register_frozen};
use nirf_field::render::{GridPlacement, RayShift, Sampling, render_shifted};
use nirf_field::training::{TrainConfig, Trainer, TrainingSet};
use nirf_tof::phasor::phase_from_distance;

const F_MOD: f64 = 11.78e6;
const PERIOD_M: f64 = 0.03;

fn reflectance(x: f64, y: f64) -> f64 {
    let k = 2.0 * std::f64::consts::PI / PERIOD_M;
    0.3 * (1.0 + 0.6 * (k * x).sin() * (k * y + 0.7).sin())
}

/// The plane's return along a ray.
fn analytic_phasor(o: Vector3<f64>, d: Vector3<f64>) -> (f64, f64) {
    let s = -o.z / d.z;
    let hit = o + d * s;
    let a = reflectance(hit.x, hit.y) * d.z / (s * s);
    let phi = phase_from_distance(s, F_MOD);
    (a * phi.cos(), a * phi.sin())
}

/// A view 0.3 m from the plane's centre, at azimuth and elevation in degrees: its sensor
/// position and the true directions of a 30 x 30 fan of rays over 6 cm of the plane.
fn view(az: f64, el: f64) -> (Vector3<f64>, Vec<Vector3<f64>>) {
    let (a, e) = (az.to_radians(), el.to_radians());
    let o = Vector3::new(
        0.3 * e.cos() * a.sin(),
        -0.3 * e.sin(),
        -0.3 * e.cos() * a.cos(),
    );
    let mut dirs = Vec::new();
    for j in 0..30 {
        for i in 0..30 {
            let target = Vector3::new(
                (f64::from(i) / 29.0 - 0.5) * 0.06,
                (f64::from(j) / 29.0 - 0.5) * 0.06,
                0.0,
            );
            dirs.push((target - o).normalize());
        }
    }
    (o, dirs)
}

/// A pose error: the sensor moved by `dt` and turned by the rotation vector `dw`.
#[derive(Clone, Copy)]
struct Perturbation {
    dw: Vector3<f64>,
    dt: Vector3<f64>,
}

/// Appends a view's rays as the perturbed pose reports them, with the measurements of the
/// true rays, as frame `frame`.
fn push_view(
    set: &mut TrainingSet,
    o: Vector3<f64>,
    dirs: &[Vector3<f64>],
    p: Perturbation,
    frame: i64,
) {
    let turn = UnitQuaternion::from_scaled_axis(p.dw);
    for d in dirs {
        let (p1, p2) = analytic_phasor(o, *d);
        let (ro, rd) = (o + p.dt, turn * d);
        let t0 = (-0.01 - ro.z) / rd.z;
        let t1 = (0.03 - ro.z) / rd.z;
        set.rays.push(
            [ro.x as f32, ro.y as f32, ro.z as f32],
            [rd.x as f32, rd.y as f32, rd.z as f32],
            t0 as f32,
            t1 as f32,
            frame,
        );
        set.p1.push(p1 as f32);
        set.p2.push(p2 as f32);
    }
}

/// Mean distance on the plane, metres, between where the reported rays of a view meet it
/// once corrected by `offset` and where the true rays do.
fn plane_error(
    o: Vector3<f64>,
    dirs: &[Vector3<f64>],
    p: Perturbation,
    offset: &PoseOffset,
) -> f64 {
    let turn = UnitQuaternion::from_scaled_axis(p.dw);
    let fix = UnitQuaternion::from_scaled_axis(Vector3::new(offset[0], offset[1], offset[2]));
    let shift = Vector3::new(offset[3], offset[4], offset[5]);
    let hit = |o: Vector3<f64>, d: Vector3<f64>| o + d * (-o.z / d.z);
    dirs.iter()
        .map(|d| {
            let (ro, rd) = (o + p.dt + shift, fix * (turn * d));
            (hit(ro, rd) - hit(o, *d)).norm()
        })
        .sum::<f64>()
        / dirs.len() as f64
}

fn scene_config(frames: usize) -> (FieldConfig, GridPlacement, Sampling) {
    (
        FieldConfig {
            grid: [24, 24, 11],
            features: 6,
            hidden: 16,
            time_code: 2,
            dir_octaves: 1,
            frames,
            empty_raw_opacity: -6.0,
            // z = 0 is grid index (0 + 0.011) / 0.002 - 0.5 = 5.
            surface: Some(SurfacePrior {
                z_index: 5.0,
                raw_opacity: 1.0,
            }),
            lobe: None,
        },
        GridPlacement {
            min: [-0.06, -0.06, -0.011],
            cell: [0.005, 0.005, 0.002],
        },
        Sampling {
            samples: 24,
            sigma_scale: 1000.0,
            modulation_hz: F_MOD,
        },
    )
}

const NONE: Perturbation = Perturbation {
    dw: Vector3::new(0.0, 0.0, 0.0),
    dt: Vector3::new(0.0, 0.0, 0.0),
};

fn training_views() -> Vec<(f64, f64)> {
    let mut views = Vec::new();
    for az in [-30.0, -15.0, 0.0, 15.0, 30.0] {
        for el in [-12.0, 0.0, 12.0] {
            views.push((az, el));
        }
    }
    views
}

fn trainer(frames: usize, pose_refinement: Option<PoseRefineConfig>) -> Trainer {
    let (cfg, grid, sampling) = scene_config(frames);
    let config = TrainConfig {
        iterations: 400,
        batch_rays: 1024,
        learning_rate: 0.03,
        halve_every: 300,
        seed: 4,
        blend_penalty: 0.01,
        relative_floor: None,
        pose_refinement,
        lobe_refit_every: 0,
        fused_gradients: true,
    };
    Trainer::new(cfg, grid, sampling, config, Device::flex().autodiff())
}

#[test]
fn shift_gradients_match_finite_differences() {
    let mut set = TrainingSet::default();
    let (o, dirs) = view(10.0, 5.0);
    push_view(&mut set, o, &dirs[..64], NONE, 0);
    let mut t = trainer(1, None);
    for _ in 0..60 {
        t.step(&set).expect("step");
    }
    let device = t.device().clone();
    let field = t.field.clone().no_grad();
    let loss_at = |values: &[f32]| {
        let n = set.rays.len();
        let per_ray: Vec<f32> = (0..n).flat_map(|_| values.iter().copied()).collect();
        let all = Tensor::<2>::from_data(TensorData::new(per_ray, [n, 6]), &device).require_grad();
        let shift = RayShift {
            rotation: all.clone().narrow(1, 0, 3),
            translation: all.clone().narrow(1, 3, 3),
        };
        let out = render_shifted(
            &field,
            &t.field_config,
            &t.grid,
            &t.sampling,
            &set.rays,
            Some(&shift),
            None,
            &device,
        );
        let loss = t.data_loss(
            out.p1,
            out.p2,
            set.p1.clone(),
            set.p2.clone(),
            &set.all_weight_magnitudes(),
        );
        (loss, all)
    };
    let base = [0.002f32, -0.001, 0.0015, 0.001, -0.0005, 0.0008];
    let (loss, all) = loss_at(&base);
    let grads = loss.backward();
    let g: Vec<f32> = all
        .grad(&grads)
        .expect("the shift has a gradient")
        .into_data()
        .try_to_vec()
        .expect("f32");
    // Every ray carries the same shift: the gradient of each parameter is the sum over rays.
    let analytic: Vec<f64> = (0..6)
        .map(|k| g.iter().skip(k).step_by(6).map(|v| f64::from(*v)).sum())
        .collect();
    let value = |v: &[f32]| f64::from(loss_at(v).0.into_scalar::<f32>());
    // The loss is piecewise smooth: trilinear weights kink at cell centres, and with 24
    // samples over 4 cm the sheet at z = 0 makes kinks every few tenths of a millimetre
    // along z. The steps stay well inside them (10 um, 10 urad).
    for k in 0..6 {
        let eps = 1e-5f32;
        let (mut plus, mut minus) = (base, base);
        plus[k] += eps;
        minus[k] -= eps;
        let numeric = (value(&plus) - value(&minus)) / (2.0 * f64::from(eps));
        let a = analytic[k];
        assert!(
            (a - numeric).abs() <= 0.05 * a.abs().max(numeric.abs()) + 1e-3,
            "parameter {k}: autodiff {a}, finite difference {numeric}"
        );
    }
    assert!(
        analytic.iter().any(|a| a.abs() > 1e-3),
        "gradients are not all vanishing: {analytic:?}"
    );
}

/// A field trained for 400 steps on the training views with their exact poses.
fn trained_on_exact_views() -> Trainer {
    let views = training_views();
    let mut set = TrainingSet::default();
    for (k, (az, el)) in views.iter().enumerate() {
        let (o, dirs) = view(*az, *el);
        push_view(&mut set, o, &dirs, NONE, k as i64);
    }
    let mut t = trainer(views.len(), None);
    for _ in 0..400 {
        t.step(&set).expect("step");
    }
    t
}

/// A view between the training views, reported 2.5 mm and 4.5 mrad off: its sensor, its
/// true rays, the perturbation and its rays as reported. Its rays borrow a trained time
/// code, as held-out frames do.
fn perturbed_view() -> (Vector3<f64>, Vec<Vector3<f64>>, Perturbation, TrainingSet) {
    let (o, dirs) = view(22.0, 6.0);
    let p = Perturbation {
        dw: Vector3::new(0.003, -0.003, 0.0015),
        dt: Vector3::new(0.0015, -0.001, 0.0015),
    };
    let mut probe = TrainingSet::default();
    push_view(&mut probe, o, &dirs, p, 2);
    (o, dirs, p, probe)
}

#[test]
fn a_frame_off_by_millimetres_is_registered_by_gauss_newton() {
    let t = trained_on_exact_views();
    let (o, dirs, p, probe) = perturbed_view();
    let rows = vec![0i64; probe.rays.len()];
    let reg = register_frozen(&t, &probe, &rows, &[[0.0; 6]], &RegisterConfig::default())
        .expect("registered");
    let before = plane_error(o, &dirs, p, &[0.0; 6]);
    let after = plane_error(o, &dirs, p, &reg.offsets[0]);
    eprintln!(
        "registered: plane error {:.3} mm -> {:.3} mm, loss {:?} -> {:?}, {:?}",
        before * 1e3,
        after * 1e3,
        reg.loss_before,
        reg.loss_after,
        reg.offsets[0]
    );
    assert!(
        after < 0.1 * before,
        "registration leaves {:.3} mm of {:.3} mm",
        after * 1e3,
        before * 1e3
    );
    assert!(
        reg.loss_after[0] < 0.2 * reg.loss_before[0],
        "{:?} -> {:?}",
        reg.loss_before,
        reg.loss_after
    );
    // An exact frame stays where it is: its loss never rises, and it moves by a small
    // fraction of the perturbation.
    let (o2, dirs2) = view(-8.0, -6.0);
    let mut exact = TrainingSet::default();
    push_view(&mut exact, o2, &dirs2, NONE, 1);
    let rows2 = vec![0i64; exact.rays.len()];
    let still = register_frozen(&t, &exact, &rows2, &[[0.0; 6]], &RegisterConfig::default())
        .expect("registered");
    let drift = plane_error(o2, &dirs2, NONE, &still.offsets[0]);
    assert!(still.loss_after[0] <= still.loss_before[0], "{still:?}");
    assert!(
        drift < 0.1 * before,
        "an exact frame drifts {:.3} mm",
        drift * 1e3
    );
}

#[test]
fn a_frame_off_by_millimetres_is_brought_back_with_the_field_frozen() {
    let t = trained_on_exact_views();
    let (o, dirs, p, probe) = perturbed_view();
    let rows = vec![0i64; probe.rays.len()];
    let config = PoseRefineConfig::default();
    let fitted = fit_frozen(&t, &probe, &rows, 1, &config, 9).expect("a host field");
    let before = plane_error(o, &dirs, p, &[0.0; 6]);
    let after = plane_error(o, &dirs, p, &fitted[0]);
    eprintln!(
        "plane error {:.2} mm -> {:.2} mm, {:?}",
        before * 1e3,
        after * 1e3,
        fitted[0]
    );
    assert!(before > 0.0015, "the perturbation moves the view: {before}");
    assert!(
        after < 0.25 * before,
        "the fit leaves {:.2} mm of {:.2} mm",
        after * 1e3,
        before * 1e3
    );
    // Over all of their rays, each frame's loss is its own: the fitted pose lowers the
    // perturbed frame's, and turning an exact frame (row 1) by 3 mrad raises its.
    let mut both = probe.clone();
    let (o2, dirs2) = view(-8.0, -6.0);
    push_view(&mut both, o2, &dirs2, NONE, 1);
    let mut rows2 = rows.clone();
    rows2.resize(both.rays.len(), 1);
    let found = row_losses(&t, &both, &rows2, &[[0.0; 6]; 2]).expect("losses");
    let moved = row_losses(
        &t,
        &both,
        &rows2,
        &[fitted[0], [0.003, 0.0, 0.0, 0.0, 0.0, 0.0]],
    )
    .expect("losses");
    eprintln!("row losses as found {found:?}, moved {moved:?}");
    assert!(
        moved[0] < 0.5 * found[0],
        "the fitted pose lowers the perturbed frame's loss: {} -> {}",
        found[0],
        moved[0]
    );
    assert!(
        found[1] < 0.5 * found[0],
        "the exact frame fits better than the perturbed one: {found:?}"
    );
    assert!(
        moved[1] > 2.0 * found[1],
        "turning the exact frame raises its loss: {} -> {}",
        found[1],
        moved[1]
    );
}

#[test]
fn training_with_refinement_pulls_perturbed_frames_onto_the_field() {
    let views = training_views();
    // Four frames are off, two one way and two the other, so that the errors have no common
    // part (which would be the field's to take, not the poses'); the others are exact.
    let perturb = |k: usize| {
        [1usize, 4, 7, 10].iter().position(|&j| j == k).map(|i| {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            Perturbation {
                dw: Vector3::new(0.002, 0.0025, -0.001) * s,
                dt: Vector3::new(-0.001, 0.0015, 0.001) * s,
            }
        })
    };
    let mut set = TrainingSet::default();
    let mut seen = Vec::new();
    for (k, (az, el)) in views.iter().enumerate() {
        let (o, dirs) = view(*az, *el);
        push_view(&mut set, o, &dirs, perturb(k).unwrap_or(NONE), k as i64);
        seen.push((o, dirs));
    }
    let config = PoseRefineConfig {
        start: 100,
        ..PoseRefineConfig::default()
    };
    let mut t = trainer(views.len(), Some(config));
    for _ in 0..400 {
        t.step(&set).expect("step");
    }
    let offsets = t.pose_offsets().expect("refinement is on");
    assert_eq!(offsets.len(), views.len());
    // The corrections are centred over the frames: a common shift is the field's, not the
    // poses'.
    for c in 0..6 {
        let mean: f64 = offsets.iter().map(|o| o[c]).sum::<f64>() / offsets.len() as f64;
        assert!(mean.abs() < 1e-6, "component {c} has mean {mean}");
    }
    let (mut before, mut after) = (0.0, 0.0);
    for (k, (o, dirs)) in seen.iter().enumerate() {
        let Some(p) = perturb(k) else { continue };
        before += plane_error(*o, dirs, p, &[0.0; 6]);
        after += plane_error(*o, dirs, p, &offsets[k]);
    }
    eprintln!(
        "perturbed frames' plane error {:.2} mm -> {:.2} mm",
        before * 1e3 / 4.0,
        after * 1e3 / 4.0
    );
    assert!(
        after < 0.5 * before,
        "refinement leaves {:.2} mm of {:.2} mm",
        after * 1e3 / 4.0,
        before * 1e3 / 4.0
    );
}
