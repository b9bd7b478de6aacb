//! Phasor math of a four-tap continuous-wave ToF pixel (paper, section 4.2).
//!
//! A pixel correlates the returned light with its exposure window at four phase offsets
//! `0, pi/2, pi, 3pi/2`, giving taps `h0..h3`. The phase outputs are
//! `P1 = h(0) - h(pi)` and `P2 = h(pi/2) - h(3pi/2)`, and `P1 + i P2 = A exp(i phi)` with
//! `phi = 2 pi f_mod s / c` for the round-trip path `s = 2 d` of a radial distance `d`.

use std::f64::consts::{PI, TAU};

/// Speed of light in vacuum, m/s.
pub const SPEED_OF_LIGHT_M_S: f64 = 299_792_458.0;

/// The four correlation taps of one pixel, in the order `h(0), h(pi/2), h(pi), h(3pi/2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Taps4(pub [f64; 4]);

/// The two phase outputs of one pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseOutputs {
    /// Phase output 1, `h(0) - h(pi)`.
    pub p1: f64,
    /// Phase output 2, `h(pi/2) - h(3pi/2)`.
    pub p2: f64,
}

impl Taps4 {
    /// The expected taps of a return with correlation amplitude `amplitude` and phase `phi`
    /// over a common offset `offset` (ambient light, black level, the unmodulated half of
    /// the signal): `h(theta) = offset + amplitude / 2 * cos(phi - theta)`.
    pub fn from_phasor(amplitude: f64, phi: f64, offset: f64) -> Self {
        let half = 0.5 * amplitude;
        Taps4([
            offset + half * phi.cos(),
            offset + half * phi.sin(),
            offset - half * phi.cos(),
            offset - half * phi.sin(),
        ])
    }

    /// The phase outputs of these taps.
    pub fn phase_outputs(&self) -> PhaseOutputs {
        PhaseOutputs {
            p1: self.0[0] - self.0[2],
            p2: self.0[1] - self.0[3],
        }
    }

    /// The common offset (mean of the four taps).
    pub fn offset(&self) -> f64 {
        self.0.iter().sum::<f64>() / 4.0
    }

    /// Each tap clipped to `[0, full_scale]`.
    pub fn clipped(&self, full_scale: f64) -> Self {
        Taps4(self.0.map(|h| h.clamp(0.0, full_scale)))
    }

    /// Whether any tap is at or above `full_scale`.
    pub fn is_saturated(&self, full_scale: f64) -> bool {
        self.0.iter().any(|&h| h >= full_scale)
    }
}

impl PhaseOutputs {
    /// Phase outputs of amplitude `amplitude` at phase `phi`.
    pub fn from_polar(amplitude: f64, phi: f64) -> Self {
        Self {
            p1: amplitude * phi.cos(),
            p2: amplitude * phi.sin(),
        }
    }

    /// `|P1 + i P2|`.
    pub fn amplitude(&self) -> f64 {
        self.p1.hypot(self.p2)
    }

    /// The phase wrapped into `[0, 2 pi)`; 0 for a zero phasor.
    pub fn phase(&self) -> f64 {
        wrap_phase(self.p2.atan2(self.p1))
    }

    /// The radial distance this phasor encodes at modulation frequency `modulation_hz`,
    /// in `[0, unambiguous_range_m(modulation_hz))`.
    pub fn distance_m(&self, modulation_hz: f64) -> f64 {
        distance_from_phase(self.phase(), modulation_hz)
    }
}

/// Wraps a phase into `[0, 2 pi)`.
pub fn wrap_phase(phi: f64) -> f64 {
    let w = phi.rem_euclid(TAU);
    // rem_euclid can return TAU itself for tiny negative inputs.
    if w >= TAU { 0.0 } else { w }
}

/// The phase `2 pi f s / c` of the round trip to a radial distance `distance_m`, not wrapped.
pub fn phase_from_distance(distance_m: f64, modulation_hz: f64) -> f64 {
    4.0 * PI * modulation_hz * distance_m / SPEED_OF_LIGHT_M_S
}

/// The radial distance of a phase, after wrapping it into `[0, 2 pi)`.
pub fn distance_from_phase(phi: f64, modulation_hz: f64) -> f64 {
    wrap_phase(phi) * SPEED_OF_LIGHT_M_S / (4.0 * PI * modulation_hz)
}

/// The unambiguous range `c / (2 f)`: distances are known modulo this.
pub fn unambiguous_range_m(modulation_hz: f64) -> f64 {
    SPEED_OF_LIGHT_M_S / (2.0 * modulation_hz)
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: f64 = 11.78e6;

    #[test]
    fn unambiguous_range_of_the_nimbus_is_12_72_m() {
        assert!((unambiguous_range_m(F) - 12.7246).abs() < 1e-3);
    }

    #[test]
    fn taps_to_phase_outputs_to_depth_and_back() {
        for &d in &[0.05, 0.6, 2.5, 7.0, 12.5] {
            let phi = phase_from_distance(d, F);
            let taps = Taps4::from_phasor(800.0, phi, 1500.0);
            let po = taps.phase_outputs();
            assert!((po.amplitude() - 800.0).abs() < 1e-9);
            assert!((po.distance_m(F) - d).abs() < 1e-9, "d = {d}");
            assert!((taps.offset() - 1500.0).abs() < 1e-9);
            let back = PhaseOutputs::from_polar(po.amplitude(), po.phase());
            assert!((back.p1 - po.p1).abs() < 1e-9 && (back.p2 - po.p2).abs() < 1e-9);
        }
    }

    #[test]
    fn distance_wraps_past_the_unambiguous_range() {
        let r = unambiguous_range_m(F);
        let phi = phase_from_distance(r + 0.3, F);
        let d = distance_from_phase(phi, F);
        assert!((d - 0.3).abs() < 1e-9, "{d}");
        assert_eq!(wrap_phase(-1e-18), 0.0);
        assert!((wrap_phase(-0.5) - (TAU - 0.5)).abs() < 1e-12);
    }

    #[test]
    fn clipping_a_tap_biases_the_phase() {
        // phi in the first quadrant: h0 and h1 are the large taps.
        let phi = 0.4;
        let taps = Taps4::from_phasor(3000.0, phi, 2500.0);
        assert!(!taps.is_saturated(4095.0));
        let clipped = taps.clipped(3500.0);
        assert!(clipped.is_saturated(3500.0));
        let bias = clipped.phase_outputs().phase() - phi;
        // h0 = 2500 + 1500 cos(0.4) = 3881.6 clips to 3500, shrinking P1: the phase moves up.
        assert!(bias > 0.05, "bias {bias}");
    }
}
