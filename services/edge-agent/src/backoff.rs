//! Exponential backoff with jitter. The jitter's generator is seeded from the scan's key, so
//! a run is repeatable while agents in many rooms still spread their retries.

use std::time::Duration;

use nirf_tof::seeded_rng::SeededRng;

use crate::config::RetryConfig;

/// The waits between attempts: `initial * 2^n`, capped, each drawn in `[d/2, d]`.
#[derive(Debug)]
pub struct Backoff {
    config: RetryConfig,
    rng: SeededRng,
    failures: u32,
}

impl Backoff {
    /// Backoff for one scan; `seed` spreads agents apart.
    pub fn new(config: RetryConfig, seed: u64) -> Self {
        Self {
            config,
            rng: SeededRng::new(seed, &[0xBAC0FF]),
            failures: 0,
        }
    }

    /// Consecutive failures so far.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// Records a failure; the wait before the next attempt, or `None` when the attempts are
    /// spent.
    pub fn failed(&mut self) -> Option<Duration> {
        self.failures += 1;
        if self.failures >= self.config.max_attempts {
            return None;
        }
        let exp = self.failures.saturating_sub(1).min(30);
        let full = self
            .config
            .initial_backoff_ms
            .saturating_mul(1u64 << exp)
            .min(self.config.max_backoff_ms) as f64;
        Some(Duration::from_secs_f64(
            full * self.rng.range(0.5, 1.0) / 1000.0,
        ))
    }

    /// Records progress: the next failure starts from the first wait again.
    pub fn succeeded(&mut self) {
        self.failures = 0;
    }
}

/// A seed from a text (FNV-1a), for [`Backoff::new`].
pub fn seed_of(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_grow_cap_and_stop_after_the_attempts() {
        let cfg = RetryConfig {
            initial_backoff_ms: 100,
            max_backoff_ms: 1000,
            max_attempts: 7,
        };
        let mut b = Backoff::new(cfg.clone(), seed_of("scan-1"));
        let waits: Vec<f64> = std::iter::from_fn(|| b.failed())
            .map(|d| d.as_secs_f64() * 1000.0)
            .collect();
        assert_eq!(waits.len(), 6, "7 attempts: 6 waits");
        let caps = [100.0, 200.0, 400.0, 800.0, 1000.0, 1000.0];
        for (w, cap) in waits.iter().zip(caps) {
            assert!(*w >= cap / 2.0 - 1e-9 && *w <= cap + 1e-9, "{w} vs {cap}");
        }
        b.succeeded();
        let first = b.failed().expect("after progress").as_secs_f64() * 1000.0;
        assert!((50.0..=100.0).contains(&first), "{first}");
        // Seeded: the same key gives the same waits.
        let mut again = Backoff::new(cfg, seed_of("scan-1"));
        let w0 = again.failed().expect("first").as_secs_f64() * 1000.0;
        assert!((w0 - waits[0]).abs() < 1e-9);
    }
}
