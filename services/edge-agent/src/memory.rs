//! The process's peak resident memory, for the agent's report (the agent is to stay small on
//! the boards it runs on).

/// Peak resident set size in bytes (`VmHWM` of `/proc/self/status`), where the platform
/// reports it.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find_map(|l| {
        let kb = l.strip_prefix("VmHWM:")?.trim().strip_suffix("kB")?.trim();
        kb.parse::<u64>().ok().map(|k| k * 1024)
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn peak_rss_grows_with_touched_memory() {
        let Some(before) = super::peak_rss_bytes() else {
            // Not Linux: nothing to measure.
            return;
        };
        assert!(before > 1 << 20, "a process is more than 1 MiB: {before}");
        let block = vec![1u8; 64 << 20];
        let after = super::peak_rss_bytes().expect("still readable");
        assert!(std::hint::black_box(&block).iter().all(|&b| b == 1));
        assert!(after >= before + (60 << 20), "{before} -> {after}");
    }
}
