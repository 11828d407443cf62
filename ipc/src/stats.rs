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
    /// [`LoopStats::tick_sample`]: the wall time a release stamped 0 would have had, the
    /// earliest seen (so the path's least latency is no lateness).
    anchor: Option<Instant>,
    /// Whether there is a schedule to be late against (real time; lockstep has none).
    scheduled: bool,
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
            anchor: None,
            scheduled: true,
        }
    }

    /// Lockstep: no schedule, so [`LoopStats::tick_sample`] counts no misses (simulated time
    /// runs as fast as the chain computes; only explicit [`LoopStats::miss`]es count).
    pub fn unscheduled(mut self) -> Self {
        self.scheduled = false;
        self
    }

    /// Mark the start of an iteration.
    #[inline]
    pub fn tick(&mut self) {
        if self
            .record(Instant::now())
            .is_some_and(|p| p > self.deadline_us)
        {
            self.deadline_misses += 1;
        }
    }

    /// An iteration starting at `now`: its period (from the previous start) into the window;
    /// returns it [µs] (none for the first).
    #[inline]
    fn record(&mut self, now: Instant) -> Option<f64> {
        let period = self.last.map(|prev| {
            let p = (now - prev).as_secs_f64() * 1e6;
            self.periods_us[self.head] = p;
            self.head = (self.head + 1) % WINDOW;
            self.n = (self.n + 1).min(WINDOW);
            p
        });
        self.last = Some(now);
        self.iterations += 1;
        period
    }

    /// Mark the start of an iteration that serves the sample released at `release_ns` on
    /// the flight's clock (a step's timestamp, k·dt), and judge it against its schedule
    /// rather than its predecessor: it misses its deadline when it starts more than one
    /// period (half of `deadline_us`) after its release, measured from the earliest start
    /// seen relative to the releases (the path's least latency is not lateness). A loop woken
    /// late and catching up then counts every step it served late, once each; a period
    /// measured from the previous start counts the late one only, and a late wake-up again in
    /// every consumer down the chain as a short period follows it.
    #[inline]
    pub fn tick_sample(&mut self, release_ns: u64) {
        self.tick_sample_at(Instant::now(), release_ns);
    }

    /// [`LoopStats::tick_sample`] with the start time given.
    pub fn tick_sample_at(&mut self, now: Instant, release_ns: u64) {
        let release = std::time::Duration::from_nanos(release_ns);
        let expected = match self.anchor {
            Some(a) => a + release,
            None => now,
        };
        let late_us = if now <= expected {
            // As early as ever: the anchor moves to it.
            self.anchor = now.checked_sub(release).or(self.anchor);
            0.0
        } else {
            (now - expected).as_secs_f64() * 1e6
        };
        self.record(now);
        if self.scheduled && late_us > 0.5 * self.deadline_us {
            self.deadline_misses += 1;
        }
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
    fn a_late_wake_up_misses_every_step_it_serves_late_and_latency_is_not_lateness() {
        // 1 ms periods (deadline 2 ms); releases stamped k ms, served with a constant path
        // latency, and step 10 woken 3.5 ms late and 11-13 caught up at once after it.
        let mut s = LoopStats::new(2000.0);
        let t0 = Instant::now();
        let mut at = |k: u64, late_us: u64| {
            let start = t0 + std::time::Duration::from_micros(k * 1000 + 80 + late_us);
            s.tick_sample_at(start, k * 1_000_000);
        };
        for k in 0..10 {
            at(k, 0);
        }
        at(10, 3500);
        at(11, 2510);
        at(12, 1520);
        at(13, 530);
        for k in 14..20 {
            at(k, 0);
        }
        assert_eq!(s.iterations, 20);
        // 10 (3.5 ms), 11 (2.5), 12 (1.5) started more than a period late; 13 (0.53) not.
        assert_eq!(s.deadline_misses, 3);
    }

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
