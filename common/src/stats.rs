//! Order statistics of timing samples.

use serde::Serialize;

/// Median, 99th percentile and maximum of a sample set.
#[derive(Debug, Clone, Default, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Number of samples.
    pub count: usize,
    /// Median.
    pub median: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// Of `samples` (sorted in place). Empty input gives zeros; NaNs sort last.
    pub fn of(samples: &mut [f64]) -> Self {
        if samples.is_empty() {
            return Self {
                count: 0,
                median: 0.0,
                p99: 0.0,
                max: 0.0,
            };
        }
        samples.sort_by(|a, b| a.total_cmp(b));
        let n = samples.len();
        let rank = |q: f64| samples[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
        Self {
            count: n,
            median: rank(0.5),
            p99: rank(0.99),
            max: samples[n - 1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank() {
        let mut v: Vec<f64> = (1..=200).rev().map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!(p.count, 200);
        assert_eq!(p.median, 100.0);
        assert_eq!(p.p99, 198.0);
        assert_eq!(p.max, 200.0);
        assert_eq!(Percentiles::of(&mut []).count, 0);
    }
}
