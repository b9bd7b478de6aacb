//! In-memory frames: raw taps as a sensor gives them, and phase outputs as everything
//! downstream uses them. All images are row-major, `width * height` pixels, pixel `(u, v)` at
//! index `v * width + u`.

use crate::phasor::Taps4;

/// One frame of raw taps in ADC counts, `h(0), h(pi/2), h(pi), h(3pi/2)` per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TapFrame {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The top tap value, which means saturated.
    pub full_scale: u16,
    /// Taps per pixel.
    pub taps: Vec<[u16; 4]>,
}

/// One frame of taps as floats (expected values, which need not be whole counts).
#[derive(Debug, Clone, PartialEq)]
pub struct TapSamples {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Taps per pixel.
    pub taps: Vec<[f32; 4]>,
}

/// One frame of phase outputs, the common form of every encoding.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseFrame {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Phase output 1, `h(0) - h(pi)`, counts.
    pub p1: Vec<f32>,
    /// Phase output 2, `h(pi/2) - h(3pi/2)`, counts.
    pub p2: Vec<f32>,
    /// Amplitude, counts: `|P1 + i P2|` unless the source gave its own.
    pub amplitude: Vec<f32>,
    /// Pixels with at least one saturated tap (only known from raw taps; else all false).
    pub saturated: Vec<bool>,
    /// Pixels that carry a measurement (false where a depth encoding marked them invalid).
    pub valid: Vec<bool>,
}

impl TapFrame {
    /// The phase outputs of these taps, with the saturation mask.
    pub fn phase_frame(&self) -> PhaseFrame {
        let n = self.taps.len();
        let mut p1 = Vec::with_capacity(n);
        let mut p2 = Vec::with_capacity(n);
        let mut amplitude = Vec::with_capacity(n);
        let mut saturated = Vec::with_capacity(n);
        for t in &self.taps {
            let a = f32::from(t[0]) - f32::from(t[2]);
            let b = f32::from(t[1]) - f32::from(t[3]);
            p1.push(a);
            p2.push(b);
            amplitude.push(a.hypot(b));
            saturated.push(t.iter().any(|&h| h >= self.full_scale));
        }
        PhaseFrame {
            width: self.width,
            height: self.height,
            p1,
            p2,
            amplitude,
            saturated,
            valid: vec![true; n],
        }
    }

    /// The number of pixels with at least one saturated tap.
    pub fn saturated_count(&self) -> usize {
        self.taps
            .iter()
            .filter(|t| t.iter().any(|&h| h >= self.full_scale))
            .count()
    }

    /// The share of pixels with at least one saturated tap.
    pub fn saturated_share(&self) -> f64 {
        self.saturated_count() as f64 / self.taps.len().max(1) as f64
    }
}

impl TapSamples {
    /// The phase outputs of these taps; saturation is marked where a tap reaches `full_scale`.
    pub fn phase_frame(&self, full_scale: f32) -> PhaseFrame {
        let n = self.taps.len();
        let mut frame = PhaseFrame::zeros(self.width, self.height);
        for (idx, t) in self.taps.iter().enumerate().take(n) {
            let po = Taps4(t.map(f64::from)).phase_outputs();
            frame.p1[idx] = po.p1 as f32;
            frame.p2[idx] = po.p2 as f32;
            frame.amplitude[idx] = po.amplitude() as f32;
            frame.saturated[idx] = t.iter().any(|&h| h >= full_scale);
        }
        frame
    }
}

/// The 4-connected neighbours of pixel index `i` (`v * width + u`) in a `width x height`
/// image: left, right, up, down, those that exist.
pub fn neighbours4(i: usize, width: usize, height: usize) -> impl Iterator<Item = usize> {
    let (u, v) = (i % width, i / width);
    [
        (u > 0).then(|| i - 1),
        (u + 1 < width).then(|| i + 1),
        (v > 0).then(|| i - width),
        (v + 1 < height).then(|| i + width),
    ]
    .into_iter()
    .flatten()
}

/// The 4-connected components of `mask` (`width` pixels a row, row-major): each the pixel
/// indices of one component in breadth-first order from its first pixel, the components in
/// the order of their first pixels.
pub fn components4(mask: &[bool], width: usize) -> Vec<Vec<usize>> {
    let n = mask.len();
    let height = n.checked_div(width).unwrap_or(0);
    let mut seen = vec![false; n];
    let mut components = Vec::new();
    for start in 0..n {
        if !mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        let mut pixels = vec![start];
        let mut next = 0;
        while let Some(&i) = pixels.get(next) {
            next += 1;
            for j in neighbours4(i, width, height) {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    pixels.push(j);
                }
            }
        }
        components.push(pixels);
    }
    components
}

impl PhaseFrame {
    /// A frame of zeros, every pixel valid.
    pub fn zeros(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            p1: vec![0.0; n],
            p2: vec![0.0; n],
            amplitude: vec![0.0; n],
            saturated: vec![false; n],
            valid: vec![true; n],
        }
    }

    /// Pixels per frame.
    pub fn len(&self) -> usize {
        self.p1.len()
    }

    /// Whether the frame has no pixels.
    pub fn is_empty(&self) -> bool {
        self.p1.is_empty()
    }

    /// The radial distance of every pixel at modulation frequency `modulation_hz`, metres.
    pub fn distance_m(&self, modulation_hz: f64) -> Vec<f32> {
        self.p1
            .iter()
            .zip(&self.p2)
            .map(|(&a, &b)| {
                crate::phasor::PhaseOutputs {
                    p1: f64::from(a),
                    p2: f64::from(b),
                }
                .distance_m(modulation_hz) as f32
            })
            .collect()
    }
}

#[cfg(test)]
mod neighbour_tests {
    use super::{components4, neighbours4};

    #[test]
    fn neighbours4_stay_inside_the_image() {
        let n = |i| neighbours4(i, 4, 3).collect::<Vec<_>>();
        assert_eq!(n(5), vec![4, 6, 1, 9]);
        assert_eq!(n(0), vec![1, 4]);
        assert_eq!(n(11), vec![10, 7]);
    }

    #[test]
    fn components_are_four_connected_and_ordered_by_their_first_pixel() {
        // 4 x 3:
        // . X X .
        // X . X .
        // X . . X
        let mask = [
            false, true, true, false, true, false, true, false, true, false, false, true,
        ];
        let components = components4(&mask, 4);
        assert_eq!(components, vec![vec![1, 2, 6], vec![4, 8], vec![11]]);
        assert!(components4(&[false; 6], 3).is_empty());
    }
}
