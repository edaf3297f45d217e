//! Peak resident memory of this process, for the report.

/// `VmHWM` of /proc/self/status in bytes (Linux); `None` elsewhere.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_a_plausible_value_on_linux() {
        if cfg!(target_os = "linux") {
            let b = super::peak_rss_bytes().unwrap();
            assert!(b > 1 << 20 && b < 1 << 40);
        }
    }
}
