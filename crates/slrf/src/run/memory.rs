//! Resident memory of this process (Linux /proc), for the report and the benchmarks.

/// `VmHWM` of /proc/self/status in bytes (Linux); `None` elsewhere.
pub fn peak_rss_bytes() -> Option<u64> {
    status_kib("VmHWM:").map(|kb| kb * 1024)
}

/// `VmRSS` of /proc/self/status in bytes (Linux); `None` elsewhere.
pub fn current_rss_bytes() -> Option<u64> {
    status_kib("VmRSS:").map(|kb| kb * 1024)
}

/// Resets the peak (`VmHWM`) to the current resident size, so that the next
/// [`peak_rss_bytes`] is the peak of what runs in between (Linux ≥ 4.0: `5` written to
/// /proc/self/clear_refs). False where that is not possible.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn status_kib(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[cfg(test)]
mod tests {
    /// One test: the process's peak is shared, so a reset in a test running beside this one
    /// could put the peak below a current size read just before it.
    #[test]
    fn reads_plausible_values_and_a_reset_peak_sees_a_later_allocation() {
        if !cfg!(target_os = "linux") {
            return;
        }
        let b = super::peak_rss_bytes().unwrap();
        assert!(b > 1 << 20 && b < 1 << 40);
        assert!(super::current_rss_bytes().unwrap() <= super::peak_rss_bytes().unwrap());
        if !super::reset_peak_rss() {
            return;
        }
        let before = super::current_rss_bytes().unwrap();
        // 256 MiB touched page by page, then freed (a margin for other tests of the process).
        let block = vec![1u8; 256 << 20];
        std::hint::black_box(&block);
        drop(block);
        let peak = super::peak_rss_bytes().unwrap();
        assert!(peak >= before + (200 << 20), "peak {peak}, before {before}");
    }
}
