//! The comparison matrix: laws × trajectories × conditions, each cell one in-process run,
//! spread across cores (rayon), with a progress bar.

use indicatif::{ProgressBar, ProgressStyle};
use position_control::gains::GainSet;
use position_control::LawKind;
use rayon::prelude::*;
use vehicle::Vehicle;

use crate::scenario::{Condition, Scenario};
use crate::sim::{self, Recording, RunResult};

/// What to run.
#[derive(Debug, Clone)]
pub struct Matrix {
    pub laws: Vec<LawKind>,
    pub trajectories: Vec<String>,
    pub conditions: Vec<Condition>,
}

impl Matrix {
    /// The evaluation's full matrix: every law × every trajectory × {calm, wind}, plus the
    /// mass step (hover) for every law.
    pub fn full() -> Self {
        Self {
            laws: LawKind::ALL.to_vec(),
            trajectories: position_control::trajectory::TRAJECTORY_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect(),
            conditions: Condition::ALL.to_vec(),
        }
    }

    /// The scenarios of the matrix, in table order. The mass step runs on hover only.
    pub fn scenarios(&self, vehicle: &Vehicle, gains: &GainSet) -> Vec<Scenario> {
        let mut out = Vec::new();
        for c in &self.conditions {
            let trajs: Vec<&str> = if *c == Condition::MassStep {
                vec!["hover"]
            } else {
                self.trajectories.iter().map(|s| s.as_str()).collect()
            };
            for t in trajs {
                for l in &self.laws {
                    if let Some(s) = Scenario::for_matrix(vehicle, gains, *l, t, *c) {
                        out.push(s);
                    }
                }
            }
        }
        out
    }
}

/// Run the scenarios across cores. With `record_hz`, keep each run's time series.
pub fn run_all(
    scenarios: &[Scenario],
    record_hz: Option<f64>,
    progress: bool,
) -> Vec<(RunResult, Option<Recording>)> {
    let bar = if progress {
        let b = ProgressBar::new(scenarios.len() as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} runs {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let out: Vec<_> = scenarios
        .par_iter()
        .map(|s| {
            let r = sim::run(s, record_hz);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    out
}
