//! The relative loss weighs each ray by its neighbours' measurements, not its own: weighed
//! by its own noisy measurement `y` (`1 / |y|^2`), a ray that reads low counts more than
//! one that reads high, and the fit reads low by about the measurement's relative
//! variance.
//!
//! The scene is an opaque plane at z = 0 with a plain diffuse return, seen from seven views
//! 0.3 m away, each a 40 x 20 fan of rays whose phase outputs carry 15% Gaussian noise.

use burn::prelude::*;
use nalgebra::Vector3;
use nirf_field::model::{FieldConfig, SurfacePrior};
use nirf_field::render::{GridPlacement, Sampling};
use nirf_field::scan::neighbour_magnitudes;
use nirf_field::training::{TrainConfig, Trainer, TrainingSet};
use nirf_tof::phasor::phase_from_distance;
use nirf_tof::seeded_rng::SeededRng;

const F_MOD: f64 = 11.78e6;
const NOISE: f64 = 0.15;
const FAN: (usize, usize) = (40, 20);

/// The views' rays, their noisy measurements and the noise-free truth; with `scaled`, each
/// ray's scale is its fan neighbours' median measured magnitude.
fn views(scaled: bool) -> (TrainingSet, Vec<(f32, f32)>) {
    let mut set = TrainingSet::default();
    let mut truth = Vec::new();
    let mut rng = SeededRng::new(7, &[0x5CA1E]);
    for (k, az) in [-9.0f64, -6.0, -3.0, 0.0, 3.0, 6.0, 9.0].iter().enumerate() {
        let a = az.to_radians();
        let o = Vector3::new(0.3 * a.sin(), 0.0, -0.3 * a.cos());
        let (mut p1, mut p2) = (Vec::new(), Vec::new());
        for j in 0..FAN.1 {
            for i in 0..FAN.0 {
                let target = Vector3::new(
                    (i as f64 / (FAN.0 - 1) as f64 - 0.5) * 0.08,
                    (j as f64 / (FAN.1 - 1) as f64 - 0.5) * 0.04,
                    0.0,
                );
                let d = (target - o).normalize();
                let s = -o.z / d.z;
                let amp = 0.3 * d.z / (s * s);
                let phi = phase_from_distance(s, F_MOD);
                let (t1, t2) = (amp * phi.cos(), amp * phi.sin());
                truth.push((t1 as f32, t2 as f32));
                let sd = NOISE * amp / std::f64::consts::SQRT_2;
                p1.push((t1 + sd * rng.normal()) as f32);
                p2.push((t2 + sd * rng.normal()) as f32);
                set.rays.push(
                    [o.x as f32, o.y as f32, o.z as f32],
                    [d.x as f32, d.y as f32, d.z as f32],
                    (s - 0.01) as f32,
                    (s + 0.01) as f32,
                    k as i64,
                );
            }
        }
        if scaled {
            let pixels: Vec<u32> = (0..(FAN.0 * FAN.1) as u32).collect();
            set.scale
                .extend(neighbour_magnitudes(&pixels, &p1, &p2, FAN.0, 2));
        }
        set.p1.extend(p1);
        set.p2.extend(p2);
    }
    (set, truth)
}

/// The field's rendered magnitude over the truth's, averaged over every ray, after
/// training on `set`.
fn trained_gain(set: &TrainingSet, truth: &[(f32, f32)]) -> f64 {
    let cfg = FieldConfig {
        grid: [24, 12, 11],
        features: 6,
        hidden: 16,
        time_code: 2,
        dir_octaves: 2,
        frames: 7,
        empty_raw_opacity: -6.0,
        surface: Some(SurfacePrior {
            z_index: 5.0,
            raw_opacity: 1.0,
        }),
        lobe: None,
    };
    let grid = GridPlacement {
        min: [-0.05, -0.03, -0.011],
        cell: [0.0045, 0.005, 0.002],
    };
    let sampling = Sampling {
        samples: 24,
        sigma_scale: 1000.0,
        modulation_hz: F_MOD,
    };
    let config = TrainConfig {
        iterations: 300,
        batch_rays: 2048,
        learning_rate: 0.02,
        halve_every: 150,
        seed: 3,
        blend_penalty: 0.01,
        relative_floor: Some(0.3),
        pose_refinement: None,
        lobe_refit_every: 0,
        fused_gradients: true,
    };
    let mut t = Trainer::new(cfg, grid, sampling, config, Device::flex().autodiff());
    for _ in 0..300 {
        t.step(set).expect("step");
    }
    let field = t.inference_field();
    let device = field.grid.val().device();
    let out = t.render_through(&field, &set.rays, None, None, &device);
    let read = |x: Tensor<1>| x.into_data().try_to_vec::<f32>().expect("f32");
    let (p1, p2) = (read(out.p1), read(out.p2));
    let sum: f64 = truth
        .iter()
        .enumerate()
        .map(|(i, &(t1, t2))| f64::from(p1[i].hypot(p2[i])) / f64::from(t1.hypot(t2)))
        .sum();
    sum / truth.len() as f64
}

#[test]
fn weighing_rays_by_their_neighbours_leaves_the_fit_unbiased() {
    let (own, truth) = views(false);
    let (scaled, _) = views(true);
    assert_eq!(scaled.scale.len(), scaled.rays.len());
    let own_gain = trained_gain(&own, &truth);
    let scaled_gain = trained_gain(&scaled, &truth);
    eprintln!(
        "rendered over true magnitude: {own_gain} weighed by own, {scaled_gain} by neighbours"
    );
    // 15% noise: a bias of about -2.25% weighed by the rays' own measurements.
    assert!(own_gain < 0.985, "weighed by own measurements: {own_gain}");
    assert!(
        (scaled_gain - 1.0).abs() < 0.006,
        "weighed by neighbours: {scaled_gain}"
    );
}
