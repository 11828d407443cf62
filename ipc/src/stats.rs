//! Loop statistics for `health`, kept in fixed-size buffers (no allocation in the loop).

use std::time::Instant;

const WINDOW: usize = 1024;

/// Periods of the last [`WINDOW`] iterations and the deadline misses.
#[derive(Debug, Clone)]
pub struct LoopStats {
    periods_us: [f64; WINDOW],
    scratch: [f64; WINDOW],
    n: usize,
    head: usize,
    last: Option<Instant>,
    pub iterations: u64,
    pub deadline_misses: u64,
    deadline_us: f64,
}

impl LoopStats {
    /// `deadline_us`: an iteration whose period exceeds this counts as a miss.
    pub fn new(deadline_us: f64) -> Self {
        Self {
            periods_us: [0.0; WINDOW],
            scratch: [0.0; WINDOW],
            n: 0,
            head: 0,
            last: None,
            iterations: 0,
            deadline_misses: 0,
            deadline_us,
        }
    }

    /// Mark the start of an iteration.
    #[inline]
    pub fn tick(&mut self) {
        let now = Instant::now();
        if let Some(prev) = self.last {
            let p = (now - prev).as_secs_f64() * 1e6;
            self.periods_us[self.head] = p;
            self.head = (self.head + 1) % WINDOW;
            self.n = (self.n + 1).min(WINDOW);
            if p > self.deadline_us {
                self.deadline_misses += 1;
            }
        }
        self.last = Some(now);
        self.iterations += 1;
    }

    /// Count a missed deadline that is not a period (e.g. an input that came too late).
    pub fn miss(&mut self) {
        self.deadline_misses += 1;
    }

    /// (p50, p99, max) of the window [µs].
    pub fn percentiles(&mut self) -> (f64, f64, f64) {
        if self.n == 0 {
            return (0.0, 0.0, 0.0);
        }
        let s = &mut self.scratch[..self.n];
        s.copy_from_slice(&self.periods_us[..self.n]);
        s.sort_unstable_by(|a, b| a.total_cmp(b));
        let q = |p: f64| vehicle::stats::quantile(s, p);
        (q(0.5), q(0.99), s[s.len() - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_window() {
        let mut s = LoopStats::new(1e9);
        for (i, v) in (1..=100).enumerate() {
            s.periods_us[i] = v as f64;
        }
        s.n = 100;
        let (p50, p99, max) = s.percentiles();
        assert_eq!((p50, p99, max), (51.0, 99.0, 100.0));
    }
}
