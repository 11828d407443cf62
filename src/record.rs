//! Recording an in-process flight (`quadstack sim --record FILE`, `compare --record DIR`):
//! the flight shows its topics to [`recorder_process::InProcess`], which writes the same MCAP
//! channels the `recorder` process writes from a running stack.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use flight::scenario::Scenario;
use flight::sim::Flown;
use rayon::prelude::*;
use recorder_process::{FlightRecorder, InProcess};

/// Fly `scenario` in-process and record it to `path`; `attachment` is the scenario file
/// (name, text), kept in the log.
pub fn fly_recorded(
    scenario: &Scenario,
    record_hz: Option<f64>,
    path: &Path,
    source: &str,
    attachment: Option<(&str, &[u8])>,
) -> Result<(Flown, recorder::Summary)> {
    let log = recorder::Log::create(path)?;
    let mut tap = InProcess::new(
        FlightRecorder::new(log, scenario, source, attachment),
        scenario,
    );
    let flown = flight::sim::fly_tapped(scenario, record_hz, &mut tap);
    let summary = tap
        .recorder
        .finish()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok((flown, summary))
}

/// The file of a matrix cell in `--record DIR`: `<trajectory>_<condition>_<law>.mcap`.
pub fn cell_file(dir: &Path, s: &Scenario) -> PathBuf {
    dir.join(format!(
        "{}_{}_{}.mcap",
        s.trajectory.name(),
        s.condition,
        s.law.kind().name()
    ))
}

/// Record every scenario into `dir` (across cores); the results in order, and the bytes
/// written.
pub fn record_all(
    scenarios: &[Scenario],
    record_hz: Option<f64>,
    dir: &Path,
) -> Result<Vec<(flight::sim::RunResult, Option<flight::sim::Recording>)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    scenarios
        .par_iter()
        .map(|s| {
            let (f, _) = fly_recorded(s, record_hz, &cell_file(dir, s), "quadstack compare", None)?;
            Ok((f.result, f.recording))
        })
        .collect()
}
