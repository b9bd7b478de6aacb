//! The ToF sensor: what a bundle says about it ([`SensorSpec`]) and how it turns light into
//! taps ([`SensorModel`]), with every noise term of `tof-physics.md`.
//!
//! Units: light arriving at a pixel is counted in photo-electrons per tap and exposure. A
//! return is a phasor whose magnitude is its correlation amplitude `A` (what `P1 + i P2`
//! measures) plus an unmodulated part; taps are then digitised to ADC counts.

use serde::{Deserialize, Serialize};

use crate::frame::{TapFrame, TapSamples};
use crate::phasor::{self, Taps4};
use crate::seeded_rng::SeededRng;

/// Pinhole intrinsics in pixels, OpenCV convention: pixel `(u, v)` has its centre at `(u, v)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The camera-frame direction (not normalised, `z = 1`) through pixel position `(u, v)`.
    pub fn ray_camera(&self, u: f64, v: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0]
    }

    /// The pixel position of a camera-frame point, or `None` behind the sensor.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        if p[2] <= 1e-9 {
            return None;
        }
        Some((
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ))
    }
}

/// The sensor as a capture bundle describes it (`capture.json`, `sensor`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorSpec {
    /// Free text naming the sensor, e.g. `pieye-nimbus-3d`.
    pub model: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Continuous-wave modulation frequency, Hz.
    pub modulation_hz: f64,
    /// ADC resolution of the taps, bits (default 12): taps are counts in `0 .. 2^adc_bits - 1`,
    /// and the top value means saturated.
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
}

fn default_adc_bits() -> u32 {
    12
}

impl SensorSpec {
    /// The pieye Nimbus 3D: 352 x 286 pixels, 66 x 54 degrees, 11.78 MHz, 12-bit taps.
    pub fn nimbus_3d() -> Self {
        Self {
            model: "pieye-nimbus-3d".into(),
            width: 352,
            height: 286,
            intrinsics: Intrinsics {
                fx: 271.0,
                fy: 280.6,
                cx: 175.5,
                cy: 142.5,
            },
            modulation_hz: 11.78e6,
            adc_bits: 12,
        }
    }

    /// The top tap value, which means saturated.
    pub fn full_scale_counts(&self) -> u16 {
        ((1u32 << self.adc_bits.clamp(1, 16)) - 1) as u16
    }

    /// Pixels per frame.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The unambiguous range `c / (2 f)`, metres.
    pub fn unambiguous_range_m(&self) -> f64 {
        phasor::unambiguous_range_m(self.modulation_hz)
    }
}

/// Two-exposure HDR as the Nimbus runs it in automatic mode: a long exposure and a short one;
/// pixels the long one saturates are taken from the short one, scaled up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Hdr {
    /// Short exposure time over long exposure time (about 0.3).
    pub short_ratio: f64,
}

/// How the sensor digitises light, with each noise term switchable.
///
/// Defaults follow `tof-physics.md` for the Nimbus 3D.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SensorModel {
    /// Electrons per ADC count.
    pub gain_e_per_count: f64,
    /// ADC counts added to every tap before clipping, so that noise below it is kept.
    pub black_level_counts: f64,
    /// Read noise per tap, electrons (about 20).
    pub read_noise_e: f64,
    /// Correlation amplitude over the unmodulated signal per tap, times two: a return of
    /// amplitude `A` also adds `A / (2 contrast)` unmodulated electrons to each tap.
    pub modulation_contrast: f64,
    /// Correlation amplitude, electrons, of a Lambertian surface of albedo 1 that fills the
    /// pixel, at 1 m and normal incidence (the illumination's strength). Returns fall as
    /// `1/d^2` for surfaces that fill a pixel and `1/d^4` of the area for smaller targets.
    pub illumination_e_m2: f64,
    /// Ambient light: unmodulated electrons per tap per lux on a surface of albedo 1.
    pub ambient_e_per_lux: f64,
    /// Photon shot noise on every tap (Poisson).
    pub shot_noise: bool,
    /// Read noise on every tap.
    pub read_noise: bool,
    /// Amplitude-related phase error: bright returns read up to this far off, metres.
    pub amplitude_walk_m: f64,
    /// The amplitude, electrons, at which the walk reaches 76% (`tanh(1)`) of its maximum.
    pub amplitude_walk_scale_e: f64,
    /// Gaussian point spread of the optics, standard deviation in pixels (0 = none).
    pub psf_sigma_px: f64,
    /// Two-exposure HDR (off: one exposure, which saturates on bright highlights).
    pub hdr: Option<Hdr>,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            gain_e_per_count: 4.0,
            black_level_counts: 64.0,
            read_noise_e: 20.0,
            modulation_contrast: 0.8,
            illumination_e_m2: 9000.0,
            ambient_e_per_lux: 1.2,
            shot_noise: true,
            read_noise: true,
            amplitude_walk_m: 0.02,
            amplitude_walk_scale_e: 8000.0,
            psf_sigma_px: 0.5,
            hdr: None,
        }
    }
}

/// The light arriving at every pixel of one frame, before the sensor digitises it.
///
/// Row-major, `width * height` entries each.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalImage {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Real part of the returned phasor, electrons of correlation amplitude.
    pub re: Vec<f64>,
    /// Imaginary part of the returned phasor.
    pub im: Vec<f64>,
    /// Unmodulated electrons per tap that carry no signal (ambient light, display emission),
    /// on top of the unmodulated half of the returns themselves.
    pub background_e: Vec<f64>,
    /// The sum of the magnitudes of all returns, electrons: the unmodulated light they bring
    /// (phasors of different phase can cancel; their light does not).
    pub return_e: Vec<f64>,
}

impl SignalImage {
    /// A dark frame.
    pub fn zeros(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            re: vec![0.0; n],
            im: vec![0.0; n],
            background_e: vec![0.0; n],
            return_e: vec![0.0; n],
        }
    }

    /// Adds a return of correlation amplitude `amplitude_e` at radial distance `distance_m`.
    pub fn add_return(
        &mut self,
        idx: usize,
        amplitude_e: f64,
        distance_m: f64,
        modulation_hz: f64,
    ) {
        let phi = phasor::phase_from_distance(distance_m, modulation_hz);
        self.re[idx] += amplitude_e * phi.cos();
        self.im[idx] += amplitude_e * phi.sin();
        self.return_e[idx] += amplitude_e;
    }

    /// Spreads the image with a separable Gaussian of standard deviation `sigma_px`.
    pub fn blur(&mut self, sigma_px: f64) {
        if sigma_px <= 0.0 {
            return;
        }
        let radius = (3.0 * sigma_px).ceil() as isize;
        let mut kernel: Vec<f64> = (-radius..=radius)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma_px * sigma_px)).exp())
            .collect();
        let total: f64 = kernel.iter().sum();
        kernel.iter_mut().for_each(|k| *k /= total);
        let (w, h) = (self.width, self.height);
        for plane in [
            &mut self.re,
            &mut self.im,
            &mut self.background_e,
            &mut self.return_e,
        ] {
            blur_plane(plane, w, h, &kernel, radius);
        }
    }
}

fn blur_plane(plane: &mut [f64], w: usize, h: usize, kernel: &[f64], radius: isize) {
    let mut tmp = vec![0.0; plane.len()];
    // Rows, then columns; edges clamp.
    for y in 0..h {
        let row = &plane[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (k, weight) in kernel.iter().enumerate() {
                let xx = (x as isize + k as isize - radius).clamp(0, w as isize - 1) as usize;
                acc += weight * row[xx];
            }
            tmp[y * w + x] = acc;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (k, weight) in kernel.iter().enumerate() {
                let yy = (y as isize + k as isize - radius).clamp(0, h as isize - 1) as usize;
                acc += weight * tmp[yy * w + x];
            }
            plane[y * w + x] = acc;
        }
    }
}

impl SensorModel {
    /// The amplitude-related distance error for a return of amplitude `amplitude_e`, metres.
    pub fn amplitude_walk(&self, amplitude_e: f64) -> f64 {
        if self.amplitude_walk_scale_e <= 0.0 {
            return 0.0;
        }
        self.amplitude_walk_m * (amplitude_e / self.amplitude_walk_scale_e).tanh()
    }

    /// The expected taps, electrons, of one pixel for one exposure of relative length
    /// `exposure` (1 = the long exposure).
    fn expected_taps_e(
        &self,
        signal: &SignalImage,
        idx: usize,
        spec: &SensorSpec,
        exposure: f64,
    ) -> Taps4 {
        let re = signal.re[idx] * exposure;
        let im = signal.im[idx] * exposure;
        let amplitude = re.hypot(im);
        let walk = self.amplitude_walk(amplitude);
        let phi = im.atan2(re) + phasor::phase_from_distance(walk, spec.modulation_hz);
        let offset = (signal.return_e[idx] / (2.0 * self.modulation_contrast)
            + signal.background_e[idx])
            * exposure;
        Taps4::from_phasor(amplitude, phi, offset)
    }

    /// Digitises one exposure: electrons to counts with the black level, clipped to full
    /// scale. With `rng`, shot and read noise are drawn (as switched on); without, the
    /// expected values are returned unrounded.
    fn digitise(&self, taps_e: Taps4, full_scale: f64, rng: Option<&mut SeededRng>) -> Taps4 {
        let mut out = [0.0; 4];
        match rng {
            Some(rng) => {
                for (k, &e) in taps_e.0.iter().enumerate() {
                    let mut electrons = e.max(0.0);
                    if self.shot_noise {
                        electrons = rng.poisson(electrons);
                    }
                    if self.read_noise {
                        electrons += self.read_noise_e * rng.normal();
                    }
                    out[k] = (electrons / self.gain_e_per_count + self.black_level_counts).round();
                }
            }
            None => {
                for (k, &e) in taps_e.0.iter().enumerate() {
                    out[k] = e.max(0.0) / self.gain_e_per_count + self.black_level_counts;
                }
            }
        }
        Taps4(out).clipped(full_scale)
    }

    /// The ADC resolution of what this model writes: `spec.adc_bits`, or two bits more with
    /// HDR, whose merged taps reach `full_scale / short_ratio`.
    pub fn output_adc_bits(&self, spec: &SensorSpec) -> u32 {
        match self.hdr {
            Some(hdr) => {
                let range = f64::from(spec.full_scale_counts()) / hdr.short_ratio.clamp(0.05, 1.0);
                (range.log2().ceil() as u32).clamp(spec.adc_bits, 16)
            }
            None => spec.adc_bits,
        }
    }

    /// One pixel's taps: noisy with `rng`, expected (noise-free, unrounded) without.
    pub fn pixel_taps(
        &self,
        signal: &SignalImage,
        idx: usize,
        spec: &SensorSpec,
        mut rng: Option<&mut SeededRng>,
    ) -> Taps4 {
        let full_scale = f64::from(spec.full_scale_counts());
        let long = self.digitise(
            self.expected_taps_e(signal, idx, spec, 1.0),
            full_scale,
            rng.as_deref_mut(),
        );
        let Some(hdr) = self.hdr else {
            return long;
        };
        let out_full = f64::from(((1u32 << self.output_adc_bits(spec)) - 1) as u16);
        if !long.is_saturated(full_scale) {
            return long;
        }
        let short = self.digitise(
            self.expected_taps_e(signal, idx, spec, hdr.short_ratio),
            full_scale,
            rng,
        );
        let black = self.black_level_counts;
        let saturated = short.is_saturated(full_scale);
        let merged = short.0.map(|h| {
            if saturated {
                out_full
            } else {
                ((h - black) / hdr.short_ratio + black).min(out_full - 1.0)
            }
        });
        Taps4(merged)
    }

    /// Digitises a whole frame with noise drawn from `rng`.
    pub fn expose(&self, signal: &SignalImage, spec: &SensorSpec, rng: &mut SeededRng) -> TapFrame {
        let n = signal.width * signal.height;
        let mut taps = Vec::with_capacity(n);
        for idx in 0..n {
            let t = self.pixel_taps(signal, idx, spec, Some(rng));
            taps.push(t.0.map(|h| h as u16));
        }
        TapFrame {
            width: signal.width as u32,
            height: signal.height as u32,
            full_scale: ((1u32 << self.output_adc_bits(spec)) - 1) as u16,
            taps,
        }
    }

    /// The expected (noise-free) taps of a whole frame, unrounded: noise terms off, every
    /// deterministic effect (spread, walk, saturation, HDR merge) kept.
    pub fn expose_expected(&self, signal: &SignalImage, spec: &SensorSpec) -> TapSamples {
        let n = signal.width * signal.height;
        let taps = (0..n)
            .map(|idx| self.pixel_taps(signal, idx, spec, None).0.map(|h| h as f32))
            .collect();
        TapSamples {
            width: signal.width as u32,
            height: signal.height as u32,
            taps,
        }
    }
}
