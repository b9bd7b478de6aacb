//! The host renderer is the tensor renderer's forward pass, fused per ray: for a field whose
//! every parameter is drawn at random (so that every term, the lobe and the time codes
//! included, shapes the result), both give the same phase outputs, lobe gains and sample
//! profiles, with and without per-ray pose offsets; and the fused gradient is the tensor
//! renderer's loss run back by autodiff, for every parameter and each ray's offset.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::TensorData;
use nirf_field::host_render::{RayOffset, host_field};
use nirf_field::model::{FieldConfig, LobeConfig, NirfField};
use nirf_field::render::{
    GridPlacement, RayBatch, RayShift, RenderedRays, Sampling, render_shifted,
};
use nirf_raymarch::{Targets, Wanted};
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

/// The tensor renderer's render of `rays` (moved by `shift`) at the bins' centres.
fn tensor_render(
    field: &NirfField,
    config: &FieldConfig,
    rays: &RayBatch,
    shift: Option<&RayShift>,
    device: &Device,
) -> RenderedRays {
    render_shifted(
        field,
        config,
        &grid(),
        &sampling(),
        rays,
        shift,
        None,
        device,
    )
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
    let tensors = tensor_render(&field, &config, &rays, shift.as_ref(), &device);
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
            let up = tensor_render(&raised, &config, &rays, shift.as_ref(), &device);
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

/// `check` run for every case: with and without a lobe, with and without pose offsets.
fn each_case(check: fn(bool, bool)) {
    for lobe in [false, true] {
        for shifted in [false, true] {
            check(lobe, shifted);
        }
    }
}

#[test]
fn the_host_renderer_gives_what_the_tensor_renderer_gives() {
    each_case(compare);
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

/// Every parameter of a module made to carry its gradient.
struct Tracked;

impl ModuleMapper for Tracked {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t.detach().require_grad())
    }
}

fn compare_gradients(lobe: bool, shifted: bool) {
    let device = Device::flex().autodiff();
    let config = config(lobe);
    let field = random_field(&config, &device).map(&mut Tracked);
    let rays = rays();
    let n = rays.len();
    let offsets = offsets(n);
    let column = |k: usize| -> Tensor<2> {
        let v: Vec<f32> = offsets.iter().flat_map(|o| o[k..k + 3].to_vec()).collect();
        Tensor::<2>::from_data(TensorData::new(v, [n, 3]), &device).require_grad()
    };
    let shift = shifted.then(|| RayShift {
        rotation: column(0),
        translation: column(3),
    });
    let out = tensor_render(&field, &config, &rays, shift.as_ref(), &device);
    // Targets off the render, each ray weighted as the relative loss weighs it.
    let p1 = host(out.p1.clone());
    let p2 = host(out.p2.clone());
    let y1: Vec<f32> = p1
        .iter()
        .enumerate()
        .map(|(i, p)| 0.6 * p + 0.01 * (i % 5) as f32)
        .collect();
    let y2: Vec<f32> = p2.iter().map(|p| 1.3 * p - 0.02).collect();
    let weight: Vec<f32> = y1
        .iter()
        .zip(&y2)
        .map(|(a, b)| 1.0 / ((a * a + b * b + 0.09) * n as f32))
        .collect();
    let blend_penalty = 0.3f32;
    let s = sampling().samples;
    let vector = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [n]), &device);
    let data = (((out.p1 - vector(&y1)).powf_scalar(2.0)
        + (out.p2 - vector(&y2)).powf_scalar(2.0))
        * vector(&weight))
    .sum();
    let loss = data.clone() + out.blend.mean().mul_scalar(blend_penalty);
    let grads = loss.backward();
    let hf = host_field(&field.valid(), &config).expect("host field");
    let fused = hf.gradients(
        &grid(),
        &sampling(),
        &rays,
        None,
        shifted.then_some(offsets.as_slice()),
        &Targets {
            p1: &y1,
            p2: &y2,
            weight: &weight,
            blend_weight: blend_penalty / (n * s) as f32,
        },
        Wanted {
            field: true,
            offsets: true,
        },
    );
    let tag = |what: &str| format!("gradient of {what} (lobe {lobe}, shifted {shifted})");
    let data_value = host(data)[0];
    assert!(
        (fused.data_loss as f32 - data_value).abs() < 1e-5 * data_value,
        "{}: {} against {data_value}",
        tag("the loss"),
        fused.data_loss
    );
    let g = fused.field.expect("asked for");
    let grad_of = |t: Tensor<2>| host(t.grad(&grads).expect("a gradient"));
    assert_close(&tag("grid"), &g.cells, &grad_of(field.grid.val()), 1e-3);
    assert_close(
        &tag("time codes"),
        &g.codes,
        &grad_of(field.time_codes.val()),
        1e-3,
    );
    for (what, layer, grad) in [
        ("static first layer", &field.static_hidden, &g.static_hidden),
        ("static output", &field.static_out, &g.static_out),
        ("dynamic first layer", &field.dyn_hidden, &g.dyn_hidden),
        ("dynamic output", &field.dyn_out, &g.dyn_out),
    ] {
        assert_close(&tag(what), &grad.weight, &grad_of(layer.weight.val()), 1e-3);
        let bias = layer.bias.as_ref().expect("a bias").val();
        let want = host(bias.grad(&grads).expect("a gradient"));
        let got = grad.bias.as_ref().expect("a bias");
        // An output layer's bias has one or two entries: compared without the spread check.
        for (a, b) in got.iter().zip(&want) {
            assert!(
                (a - b).abs() <= 1e-3 * b.abs().max(1e-3),
                "{}: {a} against {b}",
                tag(what)
            );
        }
    }
    let scale = host(field.log_scale.val().grad(&grads).expect("a gradient"))[0];
    assert!(
        (g.log_scale - scale).abs() <= 1e-3 * scale.abs(),
        "{}: {} against {scale}",
        tag("log scale"),
        g.log_scale
    );
    match (&g.lobe, lobe) {
        (Some(l), true) => {
            assert_close(&tag("lobe"), &l.raw, &grad_of(field.lobe.val()), 1e-3);
            assert_close(
                &tag("specular"),
                &l.specular,
                &grad_of(field.specular.val()),
                1e-3,
            );
        }
        (None, false) => {}
        (l, _) => panic!("lobe gradient: {}, lobe {lobe}", l.is_some()),
    }
    match (fused.offsets, &shift) {
        (Some(per_ray), Some(sh)) => {
            let rot = host(sh.rotation.grad(&grads).expect("a gradient"));
            let tr = host(sh.translation.grad(&grads).expect("a gradient"));
            let got_rot: Vec<f32> = per_ray.iter().flat_map(|o| o[..3].to_vec()).collect();
            let got_tr: Vec<f32> = per_ray.iter().flat_map(|o| o[3..].to_vec()).collect();
            assert_close(&tag("rotations"), &got_rot, &rot, 2e-3);
            assert_close(&tag("translations"), &got_tr, &tr, 2e-3);
        }
        (None, None) => {}
        (o, _) => panic!("offset gradients: {}, shifted {shifted}", o.is_some()),
    }
}

#[test]
fn the_fused_gradient_is_the_tensor_renderers_run_back_by_autodiff() {
    each_case(compare_gradients);
}
