//! Process faults at an exact step: a process named by a `kill` or `stop` fault raises the
//! signal itself (a `hang` sleeps: alive and running, answering nothing) when it takes the first sample at or past the fault's step, so a lockstep case
//! replays identically (a SIGKILL raised is the kernel's SIGKILL: no handler, no clean-up, as
//! from outside). The supervisor restarts a killed process and continues a stopped one after
//! the fault's duration (`quadstack up`). A restarted process (`--restarts` > 0) does not
//! inject again.

use crate::deployment::Deployment;
use flight::faults::{fault_step, FaultKind};
use shared_types::Process;

/// The kill, stop and hang faults of one process, by step.
pub struct ProcessFaults {
    due: Vec<(u64, FaultKind)>,
}

impl ProcessFaults {
    pub fn new(d: &Deployment, process: Process, restarts: u32) -> Self {
        let dt = 1.0 / d.scenario.rates.plant_hz as f64;
        let mut due: Vec<(u64, FaultKind)> = if restarts > 0 {
            Vec::new()
        } else {
            d.scenario
                .faults
                .iter()
                .filter(|f| f.process() == Some(process))
                .map(|f| (fault_step(dt, f.at_s), f.kind))
                .collect()
        };
        // Latest first: the next due one is popped from the end.
        due.sort_by_key(|f| std::cmp::Reverse(f.0));
        Self { due }
    }

    /// Called with the step of each sample the process takes: raises what is due.
    #[inline]
    pub fn at(&mut self, k: u64) {
        while let Some(&(at, kind)) = self.due.last() {
            if at > k {
                return;
            }
            self.due.pop();
            if let FaultKind::Hang { duration_s, .. } = kind {
                tracing::warn!("step {k}: fault injected: hang for {duration_s} s");
                std::thread::sleep(std::time::Duration::from_secs_f64(duration_s));
                continue;
            }
            let sig = match kind {
                FaultKind::Kill { .. } => libc::SIGKILL,
                FaultKind::Stop { .. } => libc::SIGSTOP,
                _ => continue,
            };
            tracing::warn!(
                "step {k}: fault injected: {}",
                if sig == libc::SIGKILL {
                    "SIGKILL"
                } else {
                    "SIGSTOP"
                }
            );
            // SAFETY: raise(3) sends a signal to this process.
            unsafe {
                libc::raise(sig);
            }
        }
    }
}
