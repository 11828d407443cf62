//! Order statistics: the one percentile rule used by health, benchmarks and reports.

use serde::{Deserialize, Serialize};

/// The `p`-quantile (0..=1) of an ascending-sorted slice: the nearest rank,
/// `sorted[round((n − 1) p)]`; 0 for an empty slice.
#[inline]
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p.clamp(0.0, 1.0)).round() as usize]
}

/// Median, 99th and 99.9th percentile, maximum and count of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub n: u64,
}

impl Percentiles {
    /// Sorts `xs` in place (no allocation); `None` when empty.
    pub fn of(xs: &mut [f64]) -> Option<Self> {
        if xs.is_empty() {
            return None;
        }
        xs.sort_unstable_by(|a, b| a.total_cmp(b));
        Some(Self {
            p50: quantile(xs, 0.5),
            p99: quantile(xs, 0.99),
            p999: quantile(xs, 0.999),
            max: xs[xs.len() - 1],
            n: xs.len() as u64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_of_a_known_sample() {
        let mut xs: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let p = Percentiles::of(&mut xs).unwrap();
        assert_eq!((p.p50, p.p99, p.max, p.n), (51.0, 99.0, 100.0, 100));
        assert_eq!(Percentiles::of(&mut []), None);
    }
}
