//! A field's initial weights are its seed's alone: the device's generator is shared by the
//! process and burn draws layers lazily, so fields built on several threads at once must not
//! interleave their draws (a test that trains a field beside another would otherwise start
//! from weights that depend on the other's timing).

use burn::prelude::*;
use nirf_field::NirfField;
use nirf_field::model::FieldConfig;

fn config() -> FieldConfig {
    FieldConfig {
        grid: [6, 5, 4],
        features: 4,
        hidden: 8,
        time_code: 2,
        dir_octaves: 1,
        frames: 3,
        empty_raw_opacity: -6.0,
        surface: None,
        lobe: None,
    }
}

/// Every MLP weight and bias of `field`, in a fixed order.
fn mlp_weights(field: &NirfField) -> Vec<f32> {
    let mut out = Vec::new();
    for layer in [
        &field.static_hidden,
        &field.static_out,
        &field.dyn_hidden,
        &field.dyn_out,
    ] {
        out.extend(
            layer
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32"),
        );
        if let Some(b) = &layer.bias {
            out.extend(b.val().into_data().try_to_vec::<f32>().expect("f32"));
        }
    }
    out
}

#[test]
fn fields_built_on_several_threads_at_once_get_their_seeds_weights() {
    let device = Device::flex().autodiff();
    let alone: Vec<Vec<f32>> = (0..4u64)
        .map(|seed| mlp_weights(&config().init(&device, seed)))
        .collect();
    assert_ne!(alone[0], alone[1], "seeds give different weights");
    assert_eq!(
        alone[2],
        mlp_weights(&config().init(&device, 2)),
        "a seed gives the same weights again"
    );
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..4u64)
            .map(|seed| {
                let device = device.clone();
                scope.spawn(move || {
                    // Built together, first used later: the draws must already be made.
                    let fields: Vec<NirfField> =
                        (0..25).map(|_| config().init(&device, seed)).collect();
                    fields.iter().map(mlp_weights).collect::<Vec<_>>()
                })
            })
            .collect();
        for (seed, h) in handles.into_iter().enumerate() {
            for (k, weights) in h.join().expect("thread").into_iter().enumerate() {
                assert_eq!(weights, alone[seed], "seed {seed}, field {k}");
            }
        }
    });
}
