//! Percentiles of measured samples.
//!
//! Owns: the one percentile function of the tests, the benchmarks and the load tools (nearest rank,
//! on samples sorted by the caller). It must not sort, average or interpolate: what a sample is
//! (microseconds, nanoseconds) and how a missing value prints is the caller's.

/// The `q`-quantile (`0 <= q <= 1`) of `sorted` (ascending): the sample at rank
/// `round((len - 1) q)`. `None` for no samples.
pub fn percentile<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    let last = sorted.len().checked_sub(1)?;
    let rank = (last as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted.get(rank.min(last)).copied()
}

#[cfg(test)]
mod tests {
    use super::percentile;

    #[test]
    fn percentiles_take_the_nearest_rank_and_none_of_nothing() {
        assert_eq!(percentile::<u32>(&[], 0.5), None);
        assert_eq!(percentile(&[7u32], 0.99), Some(7));
        let v: Vec<u32> = (1..=101).collect();
        assert_eq!(percentile(&v, 0.0), Some(1));
        assert_eq!(percentile(&v, 0.5), Some(51));
        assert_eq!(percentile(&v, 0.99), Some(100));
        assert_eq!(percentile(&v, 1.0), Some(101));
        // (4 - 1) x 0.5 = 1.5 rounds to rank 2.
        assert_eq!(percentile(&[10u64, 20, 30, 40], 0.5), Some(30));
    }
}
