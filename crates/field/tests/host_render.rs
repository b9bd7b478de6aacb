//! The host renderer is the tensor renderer's forward pass, fused per ray: for a field whose
//! every parameter is drawn at random (so that every term, the lobe and the time codes
//! included, shapes the result), both give the same phase outputs, lobe gains and sample
//! profiles, with and without per-ray pose offsets.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use nirf_field::host_render::{RayOffset, host_field};
use nirf_field::model::{FieldConfig, LobeConfig, NirfField};
use nirf_field::render::{GridPlacement, RayBatch, RayShift, Sampling, render_shifted};
use nirf_tof::seeded_rng::SeededRng;

fn config(lobe: bool) -> FieldConfig {
    FieldConfig {
        grid: [7, 6, 5],
        features: 6,
        hidden: 12,
        time_code: 3,
        dir_octaves: 3,
        frames: 3,
        empty_raw_opacity: -3.0,
        surface: None,
        lobe: lobe.then_some(LobeConfig {
            cells: 9,
            max_slope: 0.3,
        }),
    }
}

fn grid() -> GridPlacement {
    GridPlacement {
        min: [-0.035, -0.03, -0.01],
        cell: [0.01, 0.01, 0.008],
    }
}

fn sampling() -> Sampling {
    Sampling {
        samples: 11,
        sigma_scale: 200.0,
        modulation_hz: 11.78e6,
    }
}

/// `t` replaced by normal draws of `scale` about `mean`, its shape kept.
fn redraw<const D: usize>(t: Tensor<D>, rng: &mut SeededRng, mean: f64, scale: f64) -> Tensor<D> {
    let shape = t.shape();
    let n = shape.num_elements();
    let v: Vec<f32> = (0..n)
        .map(|_| (mean + scale * rng.normal()) as f32)
        .collect();
    Tensor::from_data(TensorData::new(v, shape), &t.device())
}

/// A field of `config` with every parameter drawn at random.
fn random_field(config: &FieldConfig, device: &Device) -> NirfField {
    let mut field = config.init(device, 5);
    let mut rng = SeededRng::new(21, &[3]);
    let mut draw = |p: Param<Tensor<2>>, mean: f64, scale: f64| {
        let t = redraw(p.val(), &mut rng, mean, scale);
        p.map(|_| t)
    };
    field.grid = draw(field.grid, 0.0, 1.0);
    field.time_codes = draw(field.time_codes, 0.0, 0.5);
    field.specular = draw(field.specular, -0.5, 1.0);
    field.lobe = draw(field.lobe, 0.0, 1.5);
    let mut rng = SeededRng::new(22, &[3]);
    for layer in [
        &mut field.static_hidden,
        &mut field.static_out,
        &mut field.dyn_hidden,
        &mut field.dyn_out,
    ] {
        let w = redraw(layer.weight.val(), &mut rng, 0.0, 0.6);
        layer.weight = layer.weight.clone().map(|_| w);
        if let Some(b) = layer.bias.take() {
            let v = redraw(b.val(), &mut rng, 0.1, 0.3);
            layer.bias = Some(b.map(|_| v));
        }
    }
    field.log_scale = field.log_scale.map(|t| t.add_scalar(0.4));
    field
}

/// Rays from three points in front of the grid, in every frame, some leaving it on a side.
fn rays() -> RayBatch {
    let mut rays = RayBatch::default();
    for i in 0..150 {
        let a = ((i * 37 % 150) as f32 / 150.0 - 0.5) * 0.5;
        let b = ((i * 11 % 150) as f32 / 150.0 - 0.5) * 0.4;
        let norm = (a * a + b * b + 1.0).sqrt();
        let d = [a / norm, b / norm, 1.0 / norm];
        let o = [0.01 * (i % 3) as f32 - 0.01, -0.005 * (i % 2) as f32, -0.25];
        rays.push(o, d, 0.24 / d[2], 0.29 / d[2], (i % 3) as i64);
    }
    rays
}

fn offsets(n: usize) -> Vec<RayOffset> {
    let mut rng = SeededRng::new(8, &[4]);
    (0..n)
        .map(|_| {
            let mut o = [0f32; 6];
            for (k, v) in o.iter_mut().enumerate() {
                let scale = if k < 3 { 0.01 } else { 0.003 };
                *v = (scale * rng.normal()) as f32;
            }
            o
        })
        .collect()
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

/// `a` and `b` agree to `rel` of the largest magnitude in `b`, element by element.
fn assert_close(what: &str, a: &[f32], b: &[f32], rel: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= rel * scale,
            "{what}[{k}]: host {x}, tensors {y} (scale {scale})"
        );
    }
    // Not a trivial agreement: the values vary.
    let spread = b.iter().fold(0f32, |m, v| m.max((v - b[0]).abs()));
    assert!(
        spread > 0.05 * scale,
        "{what}: nearly constant ({spread} of {scale})"
    );
}

fn compare(lobe: bool, shifted: bool) {
    let device = Device::flex();
    let config = config(lobe);
    let field = random_field(&config, &device);
    let rays = rays();
    let n = rays.len();
    let offsets = offsets(n);
    let shift = shifted.then(|| {
        let rot: Vec<f32> = offsets.iter().flat_map(|o| o[..3].to_vec()).collect();
        let tr: Vec<f32> = offsets.iter().flat_map(|o| o[3..].to_vec()).collect();
        RayShift {
            rotation: Tensor::from_data(TensorData::new(rot, [n, 3]), &device),
            translation: Tensor::from_data(TensorData::new(tr, [n, 3]), &device),
        }
    });
    let tensors = render_shifted(
        &field,
        &config,
        &grid(),
        &sampling(),
        &rays,
        shift.as_ref(),
        None,
        &device,
    );
    let hf = host_field(&field, &config).expect("host field");
    let out = hf.render(
        &grid(),
        &sampling(),
        &rays,
        shifted.then_some(offsets.as_slice()),
        true,
    );
    let tag = |what: &str| format!("{what} (lobe {lobe}, shifted {shifted})");
    assert_close(&tag("p1"), &out.p1, &host(tensors.p1.clone()), 2e-5);
    assert_close(&tag("p2"), &out.p2, &host(tensors.p2.clone()), 2e-5);
    let profiles = out.profiles.expect("profiles asked for");
    assert_close(&tag("t"), &profiles.t, &host(tensors.t), 1e-6);
    assert_close(&tag("sigma"), &profiles.sigma, &host(tensors.sigma), 2e-5);
    assert_close(
        &tag("transmittance"),
        &profiles.transmittance,
        &host(tensors.transmittance),
        2e-5,
    );
    assert_close(
        &tag("reflectance"),
        &profiles.reflectance,
        &host(tensors.reflectance),
        2e-5,
    );
    // The phasors are linear in the lobe's value at each ray's slope: raising every lobe
    // value by `delta` moves the tensor renderer's outputs by `delta` times the gain.
    match (out.lobe_gain, lobe) {
        (Some([h1, h2]), true) => {
            let delta = 2.0f32;
            let mut raised = field.clone();
            raised.lobe = raised.lobe.map(|raw| {
                let v: Vec<f32> = host(raw.clone())
                    .iter()
                    .map(|&x| {
                        let value = x.exp().ln_1p() + delta;
                        value.exp_m1().ln()
                    })
                    .collect();
                Tensor::from_data(TensorData::new(v, raw.shape()), &device)
            });
            let up = render_shifted(
                &raised,
                &config,
                &grid(),
                &sampling(),
                &rays,
                shift.as_ref(),
                None,
                &device,
            );
            let p1 = host(tensors.p1);
            let p2 = host(tensors.p2);
            let g1: Vec<f32> = host(up.p1)
                .iter()
                .zip(&p1)
                .map(|(a, b)| (a - b) / delta)
                .collect();
            let g2: Vec<f32> = host(up.p2)
                .iter()
                .zip(&p2)
                .map(|(a, b)| (a - b) / delta)
                .collect();
            assert_close(&tag("lobe gain 1"), &h1, &g1, 1e-4);
            assert_close(&tag("lobe gain 2"), &h2, &g2, 1e-4);
        }
        (None, false) => {}
        (h, _) => panic!("lobe gains: host {}, lobe {lobe}", h.is_some()),
    }
}

#[test]
fn the_host_renderer_gives_what_the_tensor_renderer_gives() {
    for lobe in [false, true] {
        for shifted in [false, true] {
            compare(lobe, shifted);
        }
    }
}

#[test]
fn without_profiles_only_the_phase_outputs_come_back_and_they_are_the_same() {
    let device = Device::flex();
    let config = config(true);
    let field = random_field(&config, &device);
    let hf = host_field(&field, &config).expect("host field");
    let rays = rays();
    let with = hf.render(&grid(), &sampling(), &rays, None, true);
    let without = hf.render(&grid(), &sampling(), &rays, None, false);
    assert!(without.profiles.is_none());
    assert_eq!(with.p1, without.p1);
    assert_eq!(with.p2, without.p2);
    // Rendered alone, a ray gives what it gives among the others (blocks joined in order).
    let one = hf.render(&grid(), &sampling(), &rays.select(&[97]), None, false);
    assert_eq!(one.p1[0], with.p1[97]);
    assert_eq!(one.p2[0], with.p2[97]);
}

#[test]
fn a_field_of_another_shape_is_refused_by_name() {
    let device = Device::flex();
    let field = random_field(&config(false), &device);
    let mut other = config(false);
    other.grid = [7, 6, 6];
    let err = host_field(&field, &other).expect_err("grid of another size");
    let text = err.to_string();
    assert!(text.contains("grid"), "{text}");
    assert!(text.contains("expected"), "{text}");
}
