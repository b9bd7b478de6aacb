//! The field: a voxel grid of features over the slab, decoded by small MLPs into opacity and
//! reflectance, with a per-frame time code blending a static and a time-dependent part
//! (paper, section 4.4).
//!
//! Channel 0 of the grid is raw opacity (so the density grid can be exported as it is); the
//! other channels, with the view direction's encoding, feed the reflectance MLPs.
//!
//! A screen's own reflectance is sharper in direction than a small MLP over a few octaves
//! of the direction can follow: its specular lobes, streaks and spots are a few
//! thousandths of a slope wide (a streak panel's streak is 3 pixels across). They are the
//! same lobe over the whole panel, seen at each pixel's own slope, so the field carries one
//! learnt lobe over the view direction's slopes (a 2-D grid, bilinear) and a per-cell
//! specular strength: `L_r = L_mlp + softplus(strength) * softplus(lobe(slope))`. Every
//! pixel of every frame samples the lobe, so it is learnt from the whole scan at once: by a
//! least-squares refit over every training ray every few steps
//! ([`crate::training::Trainer::refit_lobe`]), since a batch reaches each of its cells too
//! rarely for gradient steps to move it. Its bilinear weights follow the rays' slopes as
//! tensors when poses are refined, so that the streaks pull the rotations.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::{TensorData, activation};
use nirf_raymarch::direction;
use nirf_tof::seeded_rng::SeededRng;
use serde::{Deserialize, Serialize};

pub use nirf_raymarch::LobeConfig;

/// The field's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    /// Grid cells along local x, y, z (each at least 2).
    pub grid: [usize; 3],
    /// Features per cell; channel 0 is raw opacity.
    pub features: usize,
    /// Hidden width of the MLPs.
    pub hidden: usize,
    /// Length of each frame's time code.
    pub time_code: usize,
    /// Octaves of the sine encoding of the view direction's slopes.
    pub dir_octaves: usize,
    /// Frames (one time code each).
    pub frames: usize,
    /// Initial raw opacity of empty space (softplus of it, times the opacity scale, is the
    /// starting density).
    pub empty_raw_opacity: f32,
    /// The screen surface the field starts from, if known (it is: the slab is fitted to it).
    pub surface: Option<SurfacePrior>,
    /// The shared specular lobe over view slopes; `None`: reflectance from the MLPs alone.
    #[serde(default)]
    pub lobe: Option<LobeConfig>,
}

/// A partially opaque sheet the density grid starts with: the screen's surface found in the
/// data. Without it a textureless screen has no preferred depth (every view sees the same
/// image whatever the opacity's profile along z, and 1 cm moves the phase by only 0.005 rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurfacePrior {
    /// The sheet's position as a fractional grid index along z.
    pub z_index: f64,
    /// Raw opacity at the sheet's cells.
    pub raw_opacity: f32,
}

impl FieldConfig {
    /// Cells in the grid.
    pub fn cells(&self) -> usize {
        self.grid.iter().product()
    }

    /// Length of the view-direction encoding: the direction itself, then `sin` and `cos` of
    /// each slope at each octave ([`direction::encoding_len`]).
    pub fn dir_encoding_len(&self) -> usize {
        direction::encoding_len(self.dir_octaves)
    }

    /// The direction encoding of a unit local-frame direction `d` (pointing from the sensor
    /// into the scene), appended to `out` ([`direction::encode`]).
    pub fn encode_dir(&self, d: [f32; 3], out: &mut Vec<f32>) {
        direction::encode(d, self.dir_octaves, out);
    }

    /// The slopes of a unit local-frame direction `d` against the screen's normal, as
    /// [`Self::encode_dir`] and the lobe take them ([`direction::slopes`]).
    pub fn slopes(d: [f32; 3]) -> [f32; 2] {
        direction::slopes(d)
    }

    /// Builds a field with small random weights drawn from `seed` (the grid and time codes
    /// from our generator, the MLPs from the device's generator seeded with it).
    ///
    /// The device's generator is shared by the process, and burn draws a layer's weights
    /// lazily, at its first use. So the seeding and every MLP draw happen here, under
    /// [`DEVICE_RNG`]: fields built on several threads at once (tests, a process fitting two
    /// scans) each get exactly the weights their seed gives alone.
    pub fn init(&self, device: &Device, seed: u64) -> NirfField {
        let _draws = DEVICE_RNG
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        device.seed(seed);
        let c = self.features;
        let e = self.dir_encoding_len();
        let mut rng = SeededRng::new(seed, &[0xF1E1D]);
        // Start nearly transparent, with the surface's sheet if known, and small feature noise.
        let cells = self.cells();
        let [nx, ny, _] = self.grid;
        let mut grid = Vec::with_capacity(cells * c);
        for cell in 0..cells {
            let z = (cell / (nx * ny)) as f64;
            let raw = match self.surface {
                Some(s) if (z - s.z_index).abs() < 0.5 => s.raw_opacity,
                _ => self.empty_raw_opacity,
            };
            grid.push(raw + 0.05 * rng.normal() as f32);
            for _ in 1..c {
                grid.push(0.05 * rng.normal() as f32);
            }
        }
        let lobe_cells = self.lobe.map_or(1, |l| l.cells.max(2).pow(2));
        let frames = self.frames.max(1);
        let codes: Vec<f32> = (0..frames * self.time_code)
            .map(|_| 0.1 * rng.normal() as f32)
            .collect();
        NirfField {
            grid: Param::from_tensor(Tensor::from_data(TensorData::new(grid, [cells, c]), device)),
            time_codes: Param::from_tensor(Tensor::from_data(
                TensorData::new(codes, [frames, self.time_code]),
                device,
            )),
            log_scale: Param::from_tensor(Tensor::zeros([1], device)),
            // softplus(-6) = 0.0025: the lobe starts dark and grows where the data are bright.
            lobe: Param::from_tensor(Tensor::full([lobe_cells, 1], -6.0, device)),
            specular: Param::from_tensor(Tensor::zeros([cells, 1], device)),
            static_hidden: drawn(LinearConfig::new(c - 1 + e, self.hidden).init(device)),
            static_out: drawn(LinearConfig::new(self.hidden, 1).init(device)),
            dyn_hidden: drawn(
                LinearConfig::new(c - 1 + e + self.time_code, self.hidden).init(device),
            ),
            dyn_out: drawn(LinearConfig::new(self.hidden, 2).init(device)),
        }
    }
}

/// Held while the device's shared generator is seeded and drawn from ([`FieldConfig::init`]).
static DEVICE_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `layer` with its weights drawn now rather than at its first use.
fn drawn(layer: Linear) -> Linear {
    let _ = layer.weight.val();
    if let Some(bias) = &layer.bias {
        let _ = bias.val();
    }
    layer
}

/// The trainable field.
#[derive(Module, Debug)]
pub struct NirfField {
    /// Cell features, `[cells, features]`, cells in x-fastest order.
    pub grid: Param<Tensor<2>>,
    /// Per-frame time codes, `[frames, time_code]`.
    pub time_codes: Param<Tensor<2>>,
    /// Log of the global return scale (illumination over gain, in training units), `[1]`.
    pub log_scale: Param<Tensor<1>>,
    /// The shared specular lobe, raw (softplus gives it), over the slope grid of
    /// [`LobeConfig`], x fastest, `[cells^2, 1]` (`[1, 1]` without a lobe).
    pub lobe: Param<Tensor<2>>,
    /// Raw specular strength per grid cell (softplus gives it), `[cells, 1]`.
    pub specular: Param<Tensor<2>>,
    /// Static reflectance MLP, first layer.
    pub static_hidden: Linear,
    /// Static reflectance MLP, output (reflectance).
    pub static_out: Linear,
    /// Time-dependent MLP, first layer.
    pub dyn_hidden: Linear,
    /// Time-dependent MLP, output (reflectance, blend weight).
    pub dyn_out: Linear,
}

/// What the field says at a set of samples.
#[derive(Debug, Clone)]
pub struct SampleOutputs {
    /// Opacity, 1/m, `[n]`.
    pub sigma: Tensor<1>,
    /// Reflectance `L_r`, `[n]`.
    pub reflectance: Tensor<1>,
    /// Weight of the time-dependent part in `[0, 1]`, `[n]`.
    pub blend: Tensor<1>,
}

impl NirfField {
    /// Decodes interpolated features.
    ///
    /// - `features`: `[r * s, features]`, channel 0 raw opacity, `s` samples of each of `r`
    ///   rays, ray by ray;
    /// - `dirs`: each ray's direction encoding, `[r, dir_encoding_len]`;
    /// - `codes`: each ray's time code, `[r, time_code]`;
    /// - `sigma_scale`: opacity of raw value `softplus(x) = 1`, 1/m.
    ///
    /// Both MLPs' first layers are linear in the concatenation of features, direction and
    /// code, and a ray's samples share its direction and code: so those parts of the first
    /// layers are computed once per ray and added to each sample's feature part, which is
    /// one product for both MLPs. The two output layers are one product too, through a
    /// block-diagonal weight. This is the same function as the two MLPs applied to each
    /// sample's whole input, at under a third of the multiply-adds per sample (with the
    /// default widths, 640 against 2144).
    pub fn decode(
        &self,
        features: Tensor<2>,
        dirs: Tensor<2>,
        codes: Tensor<2>,
        sigma_scale: f64,
    ) -> SampleOutputs {
        let [n, c] = features.dims();
        let [r, e] = dirs.dims();
        let tc = codes.dims()[1];
        let s = n / r.max(1);
        let f = c - 1;
        let sigma = activation::softplus(features.clone().narrow(1, 0, 1), 1.0)
            .mul_scalar(sigma_scale)
            .reshape([n]);
        let rest = features.narrow(1, 1, f);
        let w_static = self.static_hidden.weight.val();
        let w_dyn = self.dyn_hidden.weight.val();
        let h = w_static.dims()[1];
        let device = rest.device();
        // A layer's bias as a row to add, `[1, len]` (zeros for a layer without one).
        let bias = |layer: &Linear, len: usize| {
            layer
                .bias
                .as_ref()
                .map_or_else(|| Tensor::zeros([len], &device), |b| b.val())
                .unsqueeze_dim::<2>(0)
        };
        // Per sample: the features' part of both first layers, `[n, 2h]`.
        let w_features = Tensor::cat(
            vec![
                w_static.clone().narrow(0, 0, f),
                w_dyn.clone().narrow(0, 0, f),
            ],
            1,
        );
        let per_sample = rest.matmul(w_features);
        // Per ray: the direction's (and for the dynamic MLP the code's) part and the biases,
        // `[r, 2h]`.
        let ray_static =
            dirs.clone().matmul(w_static.narrow(0, f, e)) + bias(&self.static_hidden, h);
        let ray_dyn = dirs.matmul(w_dyn.clone().narrow(0, f, e))
            + codes.matmul(w_dyn.narrow(0, f + e, tc))
            + bias(&self.dyn_hidden, h);
        let per_ray = Tensor::cat(vec![ray_static, ray_dyn], 1);
        let hidden =
            activation::relu(per_sample.reshape([r, s, 2 * h]) + per_ray.unsqueeze_dim::<3>(1))
                .reshape([n, 2 * h]);
        // Both output layers at once: `[2h, 3]`, static reflectance from the first `h`
        // hidden units, the dynamic reflectance and blend from the other `h`.
        let out_static = self.static_out.weight.val();
        let out_dyn = self.dyn_out.weight.val();
        let w_out = Tensor::cat(
            vec![
                Tensor::cat(vec![out_static, Tensor::zeros([h, 2], &device)], 1),
                Tensor::cat(vec![Tensor::zeros([h, 1], &device), out_dyn], 1),
            ],
            0,
        );
        let out = hidden.matmul(w_out)
            + Tensor::cat(vec![bias(&self.static_out, 1), bias(&self.dyn_out, 2)], 1);
        let l_static = activation::softplus(out.clone().narrow(1, 0, 1), 1.0).reshape([n]);
        let l_dyn = activation::softplus(out.clone().narrow(1, 1, 1), 1.0).reshape([n]);
        let blend = activation::sigmoid(out.narrow(1, 2, 1)).reshape([n]);
        let reflectance = l_static.clone() + (l_dyn - l_static) * blend.clone();
        SampleOutputs {
            sigma,
            reflectance,
            blend,
        }
    }
}
