//! The standard Prometheus process gauges of `/metrics`: resident memory and open descriptors.
//!
//! Owns: reading them for this process from `/proc/self` (Linux). Each is `None` where that is
//! not available (other systems, a restricted `/proc`), and `/metrics` then leaves it out. It must
//! not cache: every scrape reads afresh, which costs one small file read and one directory listing.

/// Resident set size in bytes (`VmRSS` of `/proc/self/status`).
pub fn resident_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    vm_rss_bytes(&status)
}

/// Open file descriptors (entries of `/proc/self/fd`, less the one the listing itself holds).
pub fn open_fds() -> Option<u64> {
    let entries = std::fs::read_dir("/proc/self/fd").ok()?;
    Some((entries.count() as u64).saturating_sub(1))
}

/// The `VmRSS:   1234 kB` line of a `/proc/PID/status` text, in bytes.
fn vm_rss_bytes(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let mut words = line["VmRSS:".len()..].split_whitespace();
    let value: u64 = words.next()?.parse().ok()?;
    match words.next() {
        Some("kB") | None => Some(value * 1024),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vm_rss_is_read_in_kibibytes() {
        let status = "Name:\thycbf\nVmPeak:\t  900 kB\nVmRSS:\t   12345 kB\nThreads:\t4\n";
        assert_eq!(vm_rss_bytes(status), Some(12345 * 1024));
        assert_eq!(vm_rss_bytes("Name:\thycbf\n"), None);
        assert_eq!(vm_rss_bytes("VmRSS:\tlots kB\n"), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn this_process_has_memory_and_descriptors() {
        let rss = resident_memory_bytes().expect("VmRSS on Linux");
        assert!(rss > 1 << 20, "a test binary holds more than 1 MiB resident, read {rss}");
        let before = open_fds().expect("/proc/self/fd on Linux");
        let file = std::fs::File::open("/proc/self/status").unwrap();
        assert_eq!(open_fds(), Some(before + 1), "an opened file is one more descriptor");
        drop(file);
    }
}
