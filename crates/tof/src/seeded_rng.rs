//! A small, explicitly specified random number generator.
//!
//! The simulator promises that the same seed gives the same bytes, across platforms and across
//! upgrades of our dependencies. Generic RNG crates do not promise stable value streams for their
//! distributions, so the generator (xoshiro256++, seeded through SplitMix64) and the samplers
//! (Box-Muller normals, Knuth/normal-approximation Poisson) are written out here.

/// xoshiro256++ with streams derived from a seed and stream labels.
#[derive(Debug, Clone)]
pub struct SeededRng {
    s: [u64; 4],
    spare_normal: Option<f64>,
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SeededRng {
    /// A generator for `seed`, independent of every other `(seed, stream)` pair.
    ///
    /// `stream` labels what the numbers are for (for example `[frame index, purpose]`), so
    /// that adding a random draw in one place does not shift the numbers drawn elsewhere.
    pub fn new(seed: u64, stream: &[u64]) -> Self {
        let mut state = seed ^ 0x6A09_E667_F3BC_C908;
        for &label in stream {
            state = splitmix64(&mut state) ^ label.wrapping_mul(0xA076_1D64_78BD_642F);
        }
        let s = [
            splitmix64(&mut state),
            splitmix64(&mut state),
            splitmix64(&mut state),
            splitmix64(&mut state),
        ];
        Self {
            s,
            spare_normal: None,
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[0]
            .wrapping_add(self.s[3])
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A standard normal deviate (Box-Muller, both values used).
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare_normal = Some(r * s);
        r * c
    }

    /// A Poisson deviate with mean `lambda`: exact (Knuth) below 30, the normal approximation
    /// with continuity correction above, where it is accurate to well under a percent.
    pub fn poisson(&mut self, lambda: f64) -> f64 {
        if lambda <= 0.0 {
            return 0.0;
        }
        if lambda < 30.0 {
            let limit = (-lambda).exp();
            let mut k = 0.0;
            let mut p = self.uniform();
            while p > limit {
                k += 1.0;
                p *= self.uniform();
            }
            k
        } else {
            (lambda + lambda.sqrt() * self.normal() + 0.5)
                .floor()
                .max(0.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_and_stream_give_the_same_numbers() {
        let mut a = SeededRng::new(7, &[3, 1]);
        let mut b = SeededRng::new(7, &[3, 1]);
        let mut c = SeededRng::new(7, &[3, 2]);
        let va: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let vb: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        let vc: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
    }

    #[test]
    fn normal_and_poisson_have_the_right_moments() {
        let mut rng = SeededRng::new(1, &[]);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        for lambda in [3.0, 12.0, 250.0] {
            let ps: Vec<f64> = (0..n).map(|_| rng.poisson(lambda)).collect();
            let m = ps.iter().sum::<f64>() / n as f64;
            let v = ps.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
            assert!(
                (m - lambda).abs() < 0.02 * lambda,
                "lambda {lambda}: mean {m}"
            );
            assert!(
                (v - lambda).abs() < 0.05 * lambda,
                "lambda {lambda}: variance {v}"
            );
        }
    }
}
