//! The decoder computes each ray's share of the first layers once (its direction and time
//! code) and both output layers in one product; it must give what the two MLPs give when
//! applied to every sample's whole input (features, direction, code), as the paper's field
//! is defined.

use burn::prelude::*;
use burn::tensor::{TensorData, activation};
use nirf_field::model::FieldConfig;
use nirf_tof::seeded_rng::SeededRng;

fn config() -> FieldConfig {
    FieldConfig {
        grid: [4, 4, 3],
        features: 5,
        hidden: 16,
        time_code: 3,
        dir_octaves: 2,
        frames: 4,
        empty_raw_opacity: -6.0,
        surface: None,
        lobe: None,
    }
}

fn normal(rng: &mut SeededRng, len: usize, scale: f64) -> Vec<f32> {
    (0..len).map(|_| (scale * rng.normal()) as f32).collect()
}

fn host(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

#[test]
fn the_decoder_is_the_two_mlps_applied_to_each_samples_whole_input() {
    let device = Device::flex();
    let config = config();
    let field = config.init(&device, 7);
    let (r, s, c) = (6usize, 5usize, config.features);
    let (e, tc) = (config.dir_encoding_len(), config.time_code);
    let n = r * s;
    let mut rng = SeededRng::new(3, &[1]);
    let features = normal(&mut rng, n * c, 1.0);
    let dirs = normal(&mut rng, r * e, 1.0);
    let codes = normal(&mut rng, r * tc, 1.0);
    let tensor = |v: &[f32], shape: [usize; 2]| {
        Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), &device)
    };
    let out = field.decode(
        tensor(&features, [n, c]),
        tensor(&dirs, [r, e]),
        tensor(&codes, [r, tc]),
        2.5,
    );

    // The reference: every sample's input written out in full, through the layers as they are.
    let mut x_static = Vec::with_capacity(n * (c - 1 + e));
    let mut x_dyn = Vec::with_capacity(n * (c - 1 + e + tc));
    for k in 0..n {
        let ray = k / s;
        let rest = &features[k * c + 1..(k + 1) * c];
        let dir = &dirs[ray * e..(ray + 1) * e];
        x_static.extend_from_slice(rest);
        x_static.extend_from_slice(dir);
        x_dyn.extend_from_slice(rest);
        x_dyn.extend_from_slice(dir);
        x_dyn.extend_from_slice(&codes[ray * tc..(ray + 1) * tc]);
    }
    let l_static = activation::softplus(
        field.static_out.forward(activation::relu(
            field
                .static_hidden
                .forward(tensor(&x_static, [n, c - 1 + e])),
        )),
        1.0,
    )
    .reshape([n]);
    let dyn_out = field.dyn_out.forward(activation::relu(
        field
            .dyn_hidden
            .forward(tensor(&x_dyn, [n, c - 1 + e + tc])),
    ));
    let l_dyn = activation::softplus(dyn_out.clone().narrow(1, 0, 1), 1.0).reshape([n]);
    let blend = host(activation::sigmoid(dyn_out.narrow(1, 1, 1)).reshape([n]));
    let (l_static, l_dyn) = (host(l_static), host(l_dyn));

    let (got_sigma, got_l, got_blend) = (host(out.sigma), host(out.reflectance), host(out.blend));
    let mut blend_spread = (f32::MAX, f32::MIN);
    for k in 0..n {
        let raw = features[k * c];
        let sigma = 2.5 * (raw.exp().ln_1p());
        let l = l_static[k] + (l_dyn[k] - l_static[k]) * blend[k];
        assert!(
            (got_sigma[k] - sigma).abs() <= 1e-5 * sigma.max(1.0),
            "sample {k}: sigma {} against {sigma}",
            got_sigma[k]
        );
        assert!(
            (got_l[k] - l).abs() <= 1e-5 * l.abs().max(1.0),
            "sample {k}: reflectance {} against {l}",
            got_l[k]
        );
        assert!(
            (got_blend[k] - blend[k]).abs() <= 1e-5,
            "sample {k}: blend {} against {}",
            got_blend[k],
            blend[k]
        );
        blend_spread = (blend_spread.0.min(blend[k]), blend_spread.1.max(blend[k]));
    }
    // The inputs reach both MLPs' nonlinear range: the blend is not one value everywhere.
    assert!(
        blend_spread.1 - blend_spread.0 > 1e-3,
        "blend {blend_spread:?}"
    );
}
