//! Numbers written for people: byte sizes and counts with thousands separators, as the command
//! line's summary of a spec and the spec's size errors print them.
//!
//! Owns: these two formats. It must not be parsed back: what it writes is for reading.

/// A byte count in decimal units with one decimal: `512.0 kB`, `80.0 MB`, `1.6 GB`, `2.4 TB`.
/// Below a megabyte it is in kilobytes (`0.0 kB` for a handful of bytes).
pub fn human_bytes(bytes: u128) -> String {
    let b = bytes as f64;
    if b >= 1e12 {
        format!("{:.1} TB", b / 1e12)
    } else if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}

/// A whole number with a comma between groups of three digits: `20,000,000`.
pub fn thousands(n: u128) -> String {
    let s = n.to_string();
    let mut out = String::with_capacity(s.len() + s.len() / 3);
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_sizes_take_the_largest_decimal_unit_below_them() {
        assert_eq!(human_bytes(0), "0.0 kB");
        assert_eq!(human_bytes(4), "0.0 kB");
        assert_eq!(human_bytes(1_500), "1.5 kB");
        assert_eq!(human_bytes(999_999), "1000.0 kB");
        assert_eq!(human_bytes(1_000_000), "1.0 MB");
        assert_eq!(human_bytes(80_000_000), "80.0 MB");
        assert_eq!(human_bytes(1_600_000_000), "1.6 GB");
        assert_eq!(human_bytes(2_400_000_000_000), "2.4 TB");
        assert_eq!(human_bytes(u128::from(u64::MAX)), "18446744.1 TB");
    }

    #[test]
    fn thousands_are_separated_by_commas() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1_000), "1,000");
        assert_eq!(thousands(20_000_000), "20,000,000");
        assert_eq!(thousands(123_456_789_012), "123,456,789,012");
    }
}
