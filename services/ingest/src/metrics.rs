//! Counters of the ingest service, rendered in Prometheus' text format.

use std::sync::atomic::{AtomicU64, Ordering};

/// What the service has done since it started.
#[derive(Debug, Default)]
pub struct IngestMetrics {
    /// Frames stored.
    pub frames_stored: AtomicU64,
    /// Frames that were already stored (accepted once).
    pub frames_duplicate: AtomicU64,
    /// Frames refused.
    pub frames_refused: AtomicU64,
    /// Payload bytes stored.
    pub bytes_stored: AtomicU64,
    /// Upload streams refused by the per-device limit.
    pub streams_refused: AtomicU64,
    /// Calls refused for a missing or bad token.
    pub auth_refused: AtomicU64,
    /// Sum of frame handling times (receipt of the last chunk to the row written), microseconds.
    pub frame_latency_us_sum: AtomicU64,
}

impl IngestMetrics {
    /// Adds one to a counter.
    pub fn inc(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// The counters in Prometheus' text exposition format.
    pub fn render(&self) -> String {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let stored = get(&self.frames_stored);
        let mut out = String::new();
        for (name, help, value) in [
            ("nirf_ingest_frames_stored_total", "Frames stored.", stored),
            (
                "nirf_ingest_frames_duplicate_total",
                "Frames already stored, accepted once.",
                get(&self.frames_duplicate),
            ),
            (
                "nirf_ingest_frames_refused_total",
                "Frames refused.",
                get(&self.frames_refused),
            ),
            (
                "nirf_ingest_bytes_stored_total",
                "Payload bytes stored.",
                get(&self.bytes_stored),
            ),
            (
                "nirf_ingest_streams_refused_total",
                "Upload streams over the per-device limit.",
                get(&self.streams_refused),
            ),
            (
                "nirf_ingest_auth_refused_total",
                "Calls with a missing or bad token.",
                get(&self.auth_refused),
            ),
        ] {
            out.push_str(&format!(
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {value}\n"
            ));
        }
        out.push_str(&format!(
            "# HELP nirf_ingest_frame_seconds Time to check and store a frame.\n\
             # TYPE nirf_ingest_frame_seconds summary\n\
             nirf_ingest_frame_seconds_sum {}\n\
             nirf_ingest_frame_seconds_count {stored}\n",
            get(&self.frame_latency_us_sum) as f64 / 1e6
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_lists_every_counter_with_its_value() {
        let m = IngestMetrics::default();
        IngestMetrics::inc(&m.frames_stored);
        IngestMetrics::inc(&m.frames_stored);
        IngestMetrics::inc(&m.frames_refused);
        m.frame_latency_us_sum.store(1_500_000, Ordering::Relaxed);
        let text = m.render();
        assert!(
            text.contains("nirf_ingest_frames_stored_total 2\n"),
            "{text}"
        );
        assert!(
            text.contains("nirf_ingest_frames_refused_total 1\n"),
            "{text}"
        );
        assert!(
            text.contains("nirf_ingest_frame_seconds_sum 1.5\n"),
            "{text}"
        );
        assert!(
            text.contains("nirf_ingest_frame_seconds_count 2\n"),
            "{text}"
        );
        assert_eq!(text.matches("# TYPE").count(), 7);
    }
}
