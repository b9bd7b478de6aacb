//! The shared specular lobe: a least-squares refit brings a sharp streak that gradient steps
//! do not learn into the field, and the renderer's gradients with respect to a ray's
//! rotation through the lobe agree with finite differences.
//!
//! The scene is an opaque plane at z = 0 with a dim diffuse return and a bright streak over
//! the view direction's slopes: a vertical band 0.015 wide in slope along x, as a streak
//! panel's, which moves over the plane as the sensor moves.

use burn::prelude::*;
use burn::tensor::TensorData;
use nalgebra::Vector3;
use nirf_field::model::{FieldConfig, LobeConfig, SurfacePrior};
use nirf_field::render::{GridPlacement, RayShift, Sampling};
use nirf_field::training::{TrainConfig, Trainer, TrainingSet};
use nirf_tof::phasor::phase_from_distance;

const F_MOD: f64 = 11.78e6;
const STREAK_WIDTH: f64 = 0.015;

/// The plane's reflectance seen along direction `d` (into the scene): diffuse plus the
/// streak at the slope `-d_x / d_z`.
fn reflectance(d: Vector3<f64>) -> f64 {
    let ax = -d.x / d.z;
    0.3 + 3.0 * (-0.5 * (ax / STREAK_WIDTH).powi(2)).exp()
}

/// The plane's return along a ray.
fn analytic_phasor(o: Vector3<f64>, d: Vector3<f64>) -> (f64, f64) {
    let s = -o.z / d.z;
    let a = reflectance(d) * d.z / (s * s);
    let phi = phase_from_distance(s, F_MOD);
    (a * phi.cos(), a * phi.sin())
}

/// The rays of a view 0.3 m from the plane's centre at azimuth `az` degrees: a 40 x 20 fan
/// over 8 x 4 cm of the plane, in frame `frame`.
fn push_view(set: &mut TrainingSet, az: f64, frame: i64) {
    let a = az.to_radians();
    let o = Vector3::new(0.3 * a.sin(), 0.0, -0.3 * a.cos());
    for j in 0..20 {
        for i in 0..40 {
            let target = Vector3::new(
                (f64::from(i) / 39.0 - 0.5) * 0.08,
                (f64::from(j) / 19.0 - 0.5) * 0.04,
                0.0,
            );
            let d = (target - o).normalize();
            let (p1, p2) = analytic_phasor(o, d);
            let t_hit = -o.z / d.z;
            set.rays.push(
                [o.x as f32, o.y as f32, o.z as f32],
                [d.x as f32, d.y as f32, d.z as f32],
                (t_hit - 0.01) as f32,
                (t_hit + 0.01) as f32,
                frame,
            );
            set.p1.push(p1 as f32);
            set.p2.push(p2 as f32);
        }
    }
}

fn scene(frames: usize) -> (FieldConfig, GridPlacement, Sampling) {
    (
        FieldConfig {
            grid: [24, 12, 11],
            features: 6,
            hidden: 16,
            time_code: 2,
            dir_octaves: 2,
            frames,
            empty_raw_opacity: -6.0,
            // z = 0 is grid index (0 + 0.011) / 0.002 - 0.5 = 5.
            surface: Some(SurfacePrior {
                z_index: 5.0,
                raw_opacity: 1.0,
            }),
            // Slopes to 0.2 in steps of 0.004.
            lobe: Some(LobeConfig {
                cells: 101,
                max_slope: 0.2,
            }),
        },
        GridPlacement {
            min: [-0.05, -0.03, -0.011],
            cell: [0.0045, 0.005, 0.002],
        },
        Sampling {
            samples: 24,
            sigma_scale: 1000.0,
            modulation_hz: F_MOD,
        },
    )
}

/// Views every 2 degrees from -12 to 12: the streak sweeps the plane.
fn views() -> TrainingSet {
    let mut set = TrainingSet::default();
    for (k, az) in (-6..=6).map(|k| f64::from(k) * 2.0).enumerate() {
        push_view(&mut set, az, k as i64);
    }
    set
}

/// Views between the training views, each with the time code of the training view a degree
/// away: the streak falls where no training view saw it.
fn unseen_views() -> TrainingSet {
    let mut set = TrainingSet::default();
    for az in [-11.0, -5.0, 3.0, 9.0] {
        let frame = ((az - 1.0) / 2.0 + 6.0) as i64;
        push_view(&mut set, az, frame);
    }
    set
}

fn trainer(frames: usize, lobe_refit_every: usize, iterations: usize) -> Trainer {
    let (cfg, grid, sampling) = scene(frames);
    let config = TrainConfig {
        iterations,
        batch_rays: 1024,
        learning_rate: 0.02,
        halve_every: 5000,
        seed: 3,
        blend_penalty: 0.01,
        relative_floor: Some(0.3),
        pose_refinement: None,
        lobe_refit_every,
        fused_gradients: true,
    };
    Trainer::new(cfg, grid, sampling, config, Device::flex().autodiff())
}

/// The relative error of the field's rendering of `set`, over its rays whose true return is
/// at least `min_share` of the brightest.
fn rel_error(t: &Trainer, set: &TrainingSet, min_share: f64) -> f64 {
    let field = t.inference_field();
    let device = field.lobe.val().device();
    let out = t.render_through(&field, &set.rays, None, None, &device);
    let read = |x: Tensor<1>| x.into_data().try_to_vec::<f32>().expect("f32");
    let (p1, p2) = (read(out.p1), read(out.p2));
    let amp: Vec<f64> = (0..set.p1.len())
        .map(|i| f64::from(set.p1[i]).hypot(f64::from(set.p2[i])))
        .collect();
    let max = amp.iter().copied().fold(0.0, f64::max);
    let (mut err, mut norm) = (0.0, 0.0);
    for i in 0..amp.len() {
        if amp[i] >= min_share * max {
            err += (f64::from(p1[i] - set.p1[i])).powi(2) + (f64::from(p2[i] - set.p2[i])).powi(2);
            norm += amp[i] * amp[i];
        }
    }
    (err / norm).sqrt()
}

#[test]
fn a_refit_lobe_renders_a_sharp_streak_that_gradient_steps_leave_out() {
    let set = views();
    let unseen = unseen_views();
    let frames = 13;
    // Without refits: the streak's rays stay far off after 200 steps.
    let mut plain = trainer(frames, 0, 200);
    for _ in 0..200 {
        plain.step(&set).expect("step");
    }
    // With one every 40 steps.
    let mut refit = trainer(frames, 40, 200);
    for _ in 0..200 {
        refit.step(&set).expect("step");
    }
    let streak_plain = rel_error(&plain, &unseen, 0.5);
    let streak_refit = rel_error(&refit, &unseen, 0.5);
    let all_refit = rel_error(&refit, &unseen, 0.0);
    eprintln!(
        "unseen views: streak rays {streak_refit} with refits, {streak_plain} without; all rays {all_refit}, training streak rays {} and {}",
        rel_error(&refit, &set, 0.5),
        rel_error(&plain, &set, 0.5)
    );
    assert!(
        streak_refit < 0.5 * streak_plain,
        "streak rays: {streak_refit} with refits, {streak_plain} without"
    );
    assert!(streak_refit < 0.15, "streak rays: {streak_refit}");
    assert!(all_refit < 0.15, "all rays: {all_refit}");
    // A refit on its own takes most of what the lobe leaves unexplained at once.
    let mut once = trainer(frames, 0, 60);
    for _ in 0..60 {
        once.step(&set).expect("step");
    }
    let before = rel_error(&once, &set, 0.5);
    let report = once
        .refit_lobe(&set)
        .expect("refit")
        .expect("the field has a lobe");
    let after = rel_error(&once, &set, 0.5);
    // It weighs the rays whose slopes are inside the lobe's grid (0.2, less a cell).
    let inside = (0..set.rays.len())
        .filter(|&i| {
            let d = &set.rays.dirs[3 * i..3 * i + 3];
            let [ax, ay] = FieldConfig::slopes([d[0], d[1], d[2]]);
            ax.abs() < 0.196 && ay.abs() < 0.196
        })
        .count();
    assert_eq!(report.rays, inside);
    assert!(inside > set.rays.len() / 2 && inside < set.rays.len());
    assert!(report.cells_seen > 100, "{report:?}");
    assert!(
        after < 0.5 * before,
        "streak rays: {before} before, {after} after"
    );
    // A field without a lobe has nothing to refit.
    let (mut cfg, grid, sampling) = scene(frames);
    cfg.lobe = None;
    let mut none = Trainer::new(
        cfg,
        grid,
        sampling,
        TrainConfig::default(),
        Device::flex().autodiff(),
    );
    assert!(none.refit_lobe(&set).expect("refit").is_none());
}

#[test]
fn the_last_step_refits_the_lobe_whatever_the_refit_period() {
    let set = views();
    // 60 steps with a period of 100: no refit on the way, one at the last step, so the
    // field ends as a plain run of 60 steps followed by one refit.
    let mut periodic = trainer(13, 100, 60);
    for _ in 0..60 {
        periodic.step(&set).expect("step");
    }
    let mut plain = trainer(13, 0, 60);
    for _ in 0..60 {
        plain.step(&set).expect("step");
    }
    let unrefit = rel_error(&plain, &set, 0.5);
    plain.refit_lobe(&set).expect("refit").expect("a lobe");
    let refit = rel_error(&plain, &set, 0.5);
    let ended = rel_error(&periodic, &set, 0.5);
    assert!(
        refit < 0.5 * unrefit,
        "a refit must take most of the streak's error: {unrefit} before, {refit} after"
    );
    assert!(
        (ended - refit).abs() <= 1e-4 * refit.max(1e-6),
        "the run's last step must refit the lobe: {ended} at its end, {refit} refit, {unrefit} not"
    );
}

#[test]
fn rotation_gradients_through_the_lobe_match_finite_differences() {
    let mut set = TrainingSet::default();
    push_view(&mut set, 1.0, 0);
    let full = views();
    let mut t = trainer(13, 0, 60);
    for _ in 0..60 {
        t.step(&full).expect("step");
    }
    t.refit_lobe(&full).expect("refit").expect("a lobe");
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
        let out = t.render_through(&field, &set.rays, Some(&shift), None, &device);
        let loss = t.data_loss(
            out.p1,
            out.p2,
            set.p1.clone(),
            set.p2.clone(),
            &set.all_weight_magnitudes(),
        );
        (loss, all)
    };
    let base = [0.0005f32, 0.0021, 0.0003, 0.0, 0.0, 0.0];
    // (A turn about y moves d_x and so the slope along x directly.)
    let (loss, all) = loss_at(&base);
    let grads = loss.backward();
    let g: Vec<f32> = all
        .grad(&grads)
        .expect("the shift has a gradient")
        .into_data()
        .try_to_vec()
        .expect("f32");
    let analytic: Vec<f64> = (0..3)
        .map(|k| g.iter().skip(k).step_by(6).map(|v| f64::from(*v)).sum())
        .collect();
    let value = |v: &[f32]| f64::from(loss_at(v).0.into_scalar::<f32>());
    for (k, a) in analytic.iter().enumerate() {
        let eps = 2e-5f32;
        let (mut plus, mut minus) = (base, base);
        plus[k] += eps;
        minus[k] -= eps;
        let numeric = (value(&plus) - value(&minus)) / (2.0 * f64::from(eps));
        assert!(
            (a - numeric).abs() <= 0.1 * a.abs().max(numeric.abs()) + 1e-3,
            "rotation {k}: autodiff {a}, finite difference {numeric}"
        );
    }
    // Turns about x and y both move the slope along x (through d_z and d_x), across the
    // streak: without the lobe's share the gradients are a tenth as large (and disagree
    // with the finite differences above).
    assert!(
        analytic[0].abs() > 0.5 && analytic[1].abs() > 0.3,
        "{analytic:?}"
    );
}

#[test]
fn slopes_no_training_ray_saw_take_the_lobe_around_them() {
    // The streak's centre is left out of training, as a highlight's core is where it
    // saturates: its lobe cells are reached by no ray.
    let all = views();
    let core = |i: usize| {
        let d = &all.rays.dirs[3 * i..3 * i + 3];
        FieldConfig::slopes([d[0], d[1], d[2]])[0].abs() < 0.006
    };
    let pick = |keep: &dyn Fn(usize) -> bool| {
        let idx: Vec<usize> = (0..all.rays.len()).filter(|&i| keep(i)).collect();
        TrainingSet {
            rays: all.rays.select(&idx),
            p1: idx.iter().map(|&i| all.p1[i]).collect(),
            p2: idx.iter().map(|&i| all.p2[i]).collect(),
            scale: Vec::new(),
        }
    };
    let seen = pick(&|i| !core(i));
    let unseen = pick(&core);
    assert!(unseen.rays.len() > 100, "{} core rays", unseen.rays.len());
    let mut t = trainer(13, 40, 200);
    for _ in 0..200 {
        t.step(&seen).expect("step");
    }
    let report = t.refit_lobe(&seen).expect("refit").expect("a lobe");
    let core_error = rel_error(&t, &unseen, 0.0);
    let seen_error = rel_error(&t, &seen, 0.5);
    eprintln!("core rays {core_error}, seen streak rays {seen_error}, {report:?}");
    assert!(report.cells_filled > 0, "{report:?}");
    // The core reads 3.3 against 3.1 at its edge. Left at the lobe's dark start, its cells
    // rendered it at a fifth of that (a relative error of 0.82).
    assert!(core_error < 0.3, "core rays: {core_error}");
}
