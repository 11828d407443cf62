//! `quadstack px4 campaign`: each law and PX4's own position controller flown on PX4 SITL's
//! own plant, SIH (airframe 10040), in real time, several runs per cell, every flight scored
//! on PX4's estimate and on SIH's ground truth (`px4_sim --sih`, one PX4 started per flight),
//! and the cells' mean and spread printed against PX4's own row.
//!
//! Real time: PX4 SIH runs on the wall clock, so the figures depend on the machine's load —
//! run it with nothing else busy (a build beside it makes every loop late).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use flight::judge::FlightOutcome;
use position_control::LawKind;
use serde::{Deserialize, Serialize};

/// What to fly.
pub struct CampaignOptions {
    /// PX4 SITL's binary (PX4-Autopilot/build/px4_sitl_default/bin/px4).
    pub px4: PathBuf,
    pub laws: Vec<LawKind>,
    pub trajectories: Vec<String>,
    pub runs: u32,
    /// The judged part of each flight [s].
    pub duration_s: f64,
    /// The vehicle file of SIH's quad (its `[px4_rate_loop]` is SIH's).
    pub vehicle: PathBuf,
    /// What the laws send PX4: `rates` or `attitude`.
    pub interface: String,
    /// Keep every flight's log and PX4 working directory here (default: a temporary folder,
    /// PX4's directory removed after a flight that completed).
    pub dir: Option<PathBuf>,
}

/// One flight of the campaign.
#[derive(Debug, Serialize, Deserialize)]
pub struct CampaignFlight {
    pub controller: String,
    pub trajectory: String,
    pub run: u32,
    /// Scored on PX4's estimate (what the controller flew on).
    pub on_estimate: Option<FlightOutcome>,
    /// Scored on SIH's ground truth.
    pub on_truth: Option<FlightOutcome>,
    /// Why the flight did not happen or gave no outcome.
    pub failed: Option<String>,
    pub wall_s: f64,
}

/// The campaign's flights (the JSON document of `--json`).
#[derive(Debug, Serialize, Deserialize)]
pub struct Campaign {
    pub px4: String,
    pub vehicle: String,
    pub interface: String,
    pub runs: u32,
    pub duration_s: f64,
    pub flights: Vec<CampaignFlight>,
    /// Laws not flown, and why (no gains keep the margins in SIH's rate loop).
    pub not_flown: Vec<String>,
}

/// Fly the campaign, one flight after the other (PX4 takes the offboard port).
pub fn run(o: &CampaignOptions) -> Result<Campaign> {
    if !(o.duration_s.is_finite() && (5.0..=600.0).contains(&o.duration_s)) {
        bail!("--duration-s {}: must be in [5, 600] s", o.duration_s);
    }
    if o.runs == 0 || o.runs > 100 {
        bail!("--runs {}: must be in [1, 100]", o.runs);
    }
    crate::cli::check_px4_binary(&o.px4)?;
    if !o.vehicle.is_file() {
        bail!(
            "--vehicle {}: no such file (SIH's quad is configs/vehicles/px4-sih-quadx.toml; run from the repository's root or give the path)",
            o.vehicle.display()
        );
    }
    if o.interface != "rates" && o.interface != "attitude" {
        bail!("--interface {}: expected rates or attitude", o.interface);
    }
    for t in &o.trajectories {
        if position_control::Trajectory::by_name(t).is_none() {
            bail!("--trajectories: unknown trajectory `{t}` (expected hover, ascending, circular, circular-ascending)");
        }
    }
    let sim = crate::cli::px4_sim_beside()?;
    let dir = o.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("quadstack-px4-campaign-{}", std::process::id()))
    });
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("{}: cannot create the campaign's folder", dir.display()))?;
    let keep = o.dir.is_some();
    let mut flights = Vec::new();
    let mut not_flown: Vec<String> = Vec::new();
    let mut refused: Vec<LawKind> = Vec::new();
    let mut total = o.trajectories.len() * (1 + o.laws.len()) * o.runs as usize;
    let mut n = 0;
    for t in &o.trajectories {
        for run in 1..=o.runs {
            for law in std::iter::once(None).chain(o.laws.iter().map(Some)) {
                if law.is_some_and(|l| refused.contains(l)) {
                    continue;
                }
                n += 1;
                let controller = law.map_or("PX4".to_string(), |l| format!("{l} via PX4"));
                let tag = format!(
                    "{t}-{}-{run}",
                    law.map_or("px4".to_string(), |l| l.name().to_lowercase())
                );
                let log = dir.join(format!("{tag}.log"));
                let (est, truth) = (
                    dir.join(format!("{tag}.bin")),
                    dir.join(format!("{tag}-truth.bin")),
                );
                let workdir = dir.join(format!("px4-{tag}"));
                eprintln!(
                    "campaign {n}/{total}: {controller}, {t}, run {run} (log {})",
                    log.display()
                );
                let t0 = Instant::now();
                let mut cmd = std::process::Command::new(&sim);
                cmd.arg("--sih")
                    .arg("--matrix")
                    .arg(format!("{t}:calm"))
                    .arg("--vehicle")
                    .arg(&o.vehicle)
                    .arg("--px4")
                    .arg(&o.px4)
                    .arg("--offboard")
                    .arg("udpin:0.0.0.0:14540")
                    .arg("--px4-workdir")
                    .arg(&workdir)
                    .arg("--duration-s")
                    .arg(o.duration_s.to_string())
                    .arg("--result")
                    .arg(&est)
                    .arg("--truth-result")
                    .arg(&truth);
                if let Some(l) = law {
                    cmd.arg("--law")
                        .arg(l.name())
                        .arg("--interface")
                        .arg(&o.interface);
                }
                let _ = std::fs::remove_file(&est);
                let _ = std::fs::remove_file(&truth);
                let status = cmd
                    .stdout(std::process::Stdio::null())
                    .stderr(std::fs::File::create(&log)?)
                    .status()
                    .context("running px4_sim")?;
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                let last = text
                    .lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .unwrap_or("")
                    .trim()
                    .to_string();
                let read = |p: &Path| -> Option<FlightOutcome> {
                    let bytes = std::fs::read(p).ok()?;
                    shared_types::wire::decode(&bytes).ok()
                };
                let wall_s = t0.elapsed().as_secs_f64();
                if !status.success() && !text.contains("PX4 SITL started") {
                    // Refused before PX4 was started (no gains keep the margins in SIH's
                    // loop): the same for every run.
                    let why = format!("{controller}: not flown: {last}");
                    eprintln!("campaign: {why}");
                    not_flown.push(why);
                    if let Some(l) = law {
                        refused.push(*l);
                        total -= o.trajectories.len() * o.runs as usize - 1;
                    } else {
                        bail!("PX4's own flight could not be started: {last}");
                    }
                    continue;
                }
                let on_estimate = read(&est);
                let on_truth = read(&truth);
                let failed = (!status.success() || on_estimate.is_none()).then(|| last.clone());
                match (&on_estimate, &failed) {
                    (Some(e), _) => {
                        let m = &e.result.metrics;
                        eprintln!(
                            "campaign: {controller}, {t}, run {run}: MAE x/y/z {:.3}/{:.3}/{:.3} m on PX4's estimate{}{} ({wall_s:.0} s wall)",
                            m.x.mae,
                            m.y.mae,
                            m.z.mae,
                            on_truth.as_ref().map_or(String::new(), |g| format!(
                                ", {:.3}/{:.3}/{:.3} m on SIH's truth",
                                g.result.metrics.x.mae, g.result.metrics.y.mae, g.result.metrics.z.mae
                            )),
                            if e.completed { "" } else { ", NOT completed" }
                        );
                    }
                    (None, Some(f)) => {
                        eprintln!("campaign: {controller}, {t}, run {run}: no outcome: {f}")
                    }
                    (None, None) => {}
                }
                if !keep && on_estimate.as_ref().is_some_and(|e| e.completed) {
                    let _ = std::fs::remove_dir_all(&workdir);
                }
                flights.push(CampaignFlight {
                    controller,
                    trajectory: t.clone(),
                    run,
                    on_estimate,
                    on_truth,
                    failed,
                    wall_s,
                });
            }
        }
    }
    Ok(Campaign {
        px4: o.px4.display().to_string(),
        vehicle: o.vehicle.display().to_string(),
        interface: o.interface.clone(),
        runs: o.runs,
        duration_s: o.duration_s,
        flights,
        not_flown,
    })
}

/// One controller's row of a trajectory.
#[derive(Debug, Clone)]
struct Cell {
    controller: String,
    /// Runs that did not complete (lost, ended by PX4, handed over).
    lost: usize,
    est: Spread,
    truth: Spread,
}

/// The targets for one trajectory: no law lost; every law at least as good as PX4's
/// own on every axis (mean MAE, on the estimate and on the truth); the best law (smallest sum
/// of the three mean MAE on PX4's estimate) at most half PX4's own. `None` without PX4's row.
fn targets_of(t: &str, cells: &[Cell]) -> Option<String> {
    let px4 = cells.iter().find(|c| c.controller == "PX4")?;
    let laws: Vec<&Cell> = cells.iter().filter(|c| c.controller != "PX4").collect();
    let no_worse =
        |a: &Spread, b: &Spread| a.n > 0 && b.n > 0 && (0..3).all(|i| a.mean[i] <= b.mean[i]);
    let lost: Vec<String> = laws
        .iter()
        .filter(|c| c.lost > 0)
        .map(|c| format!("{} ({} lost)", c.controller, c.lost))
        .collect();
    let worse: Vec<String> = laws
        .iter()
        .filter(|c| !(no_worse(&c.est, &px4.est) && no_worse(&c.truth, &px4.truth)))
        .map(|c| c.controller.clone())
        .collect();
    let best = laws
        .iter()
        .filter(|c| c.est.n > 0)
        .min_by(|a, b| a.est.sum().total_cmp(&b.est.sum()));
    let verdict = |v: &[String]| {
        if v.is_empty() {
            "met".to_string()
        } else {
            format!("NOT met: {}", v.join(", "))
        }
    };
    Some(format!(
        "{t}: no law lost: {}; every law no worse than PX4's own on every axis (estimate and truth): {}; best law {}",
        verdict(&lost),
        verdict(&worse),
        match best {
            Some(b) if px4.est.n > 0 => {
                let r = b.est.sum() / px4.est.sum();
                format!(
                    "{} at {r:.2}x PX4's own error on PX4's estimate (target at most 0.5x: {})",
                    b.controller,
                    if r <= 0.5 { "met" } else { "NOT met" }
                )
            }
            _ => "— (none completed, or PX4's own did not)".to_string(),
        }
    ))
}

/// A cell's figures over its runs.
#[derive(Debug, Clone, Copy, Default)]
struct Spread {
    n: usize,
    mean: [f64; 3],
    min: [f64; 3],
    max: [f64; 3],
}

impl Spread {
    fn of(runs: &[[f64; 3]]) -> Self {
        let n = runs.len();
        if n == 0 {
            return Self::default();
        }
        let mut s = Self {
            n,
            mean: [0.0; 3],
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        };
        for r in runs {
            for (i, v) in r.iter().enumerate() {
                s.mean[i] += v / n as f64;
                s.min[i] = s.min[i].min(*v);
                s.max[i] = s.max[i].max(*v);
            }
        }
        s
    }

    fn text(&self) -> String {
        if self.n == 0 {
            return "—".into();
        }
        let f = |i: usize| {
            if self.n > 1 {
                format!(
                    "{:.3} ({:.3}-{:.3})",
                    self.mean[i], self.min[i], self.max[i]
                )
            } else {
                format!("{:.3}", self.mean[i])
            }
        };
        format!("{} / {} / {}", f(0), f(1), f(2))
    }

    fn sum(&self) -> f64 {
        self.mean.iter().sum()
    }
}

fn mae(o: &FlightOutcome) -> [f64; 3] {
    let m = &o.result.metrics;
    [m.x.mae, m.y.mae, m.z.mae]
}

/// The campaign's table: per trajectory and controller, the runs flown and lost, MAE x/y/z
/// (mean, min-max over the completed runs) on PX4's estimate and on SIH's truth, PX4's
/// estimate's RMS error against the truth; then the targets, measured.
pub fn report(c: &Campaign) -> String {
    let mut s = format!(
        "PX4 SIH campaign (real time, {} run(s) per cell, {} s judged, laws on the {} interface; MAE x / y / z in m, mean (min-max) over completed runs)\n",
        c.runs, c.duration_s, c.interface
    );
    let mut controllers: Vec<&str> = Vec::new();
    for f in &c.flights {
        if !controllers.contains(&f.controller.as_str()) {
            controllers.push(&f.controller);
        }
    }
    let mut trajectories: Vec<&str> = Vec::new();
    for f in &c.flights {
        if !trajectories.contains(&f.trajectory.as_str()) {
            trajectories.push(&f.trajectory);
        }
    }
    let mut targets = Vec::new();
    for t in &trajectories {
        s += &format!(
            "\n{t}\n{:<16} {:>5} {:>5} {:>6}  {:<64} {:<64} {}\n",
            "controller",
            "flown",
            "lost",
            "failed",
            "on PX4's estimate",
            "on SIH's ground truth",
            "estimate off truth (RMS m)"
        );
        let mut cells = Vec::new();
        for ctl in &controllers {
            let fl: Vec<&CampaignFlight> = c
                .flights
                .iter()
                .filter(|f| f.trajectory == *t && f.controller == *ctl)
                .collect();
            if fl.is_empty() {
                continue;
            }
            // Completed on both scorings: a flight the truth's judge lost (the vehicle gone
            // while PX4's estimate stayed near the reference) is lost. A flight with no
            // outcome (PX4 did not boot, the port was taken) failed: not the law's.
            let failed = fl.iter().filter(|f| f.on_estimate.is_none()).count();
            let done: Vec<&CampaignFlight> = fl
                .iter()
                .copied()
                .filter(|f| {
                    f.on_estimate.as_ref().is_some_and(|e| e.completed)
                        && f.on_truth.as_ref().is_none_or(|g| g.completed)
                })
                .collect();
            let lost = fl.len() - done.len() - failed;
            let est = Spread::of(
                &done
                    .iter()
                    .filter_map(|f| f.on_estimate.as_ref().map(mae))
                    .collect::<Vec<_>>(),
            );
            let truth = Spread::of(
                &done
                    .iter()
                    .filter_map(|f| f.on_truth.as_ref().map(mae))
                    .collect::<Vec<_>>(),
            );
            let rms: Vec<f64> = done
                .iter()
                .filter_map(|f| {
                    f.on_truth
                        .as_ref()?
                        .result
                        .estimation
                        .as_ref()
                        .map(|e| e.position_rms_m)
                })
                .collect();
            let rms_text = if rms.is_empty() {
                "—".to_string()
            } else {
                let lo = rms.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = rms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                format!("{lo:.3}-{hi:.3}")
            };
            s += &format!(
                "{:<16} {:>5} {:>5} {:>6}  {:<64} {:<64} {}\n",
                ctl,
                fl.len() - failed,
                lost,
                failed,
                est.text(),
                truth.text(),
                rms_text
            );
            cells.push(Cell {
                controller: ctl.to_string(),
                lost,
                est,
                truth,
            });
        }
        if let Some(line) = targets_of(t, &cells) {
            targets.push(line);
        }
    }
    if !c.not_flown.is_empty() {
        s += &format!("\nnot flown:\n  {}\n", c.not_flown.join("\n  "));
    }
    if !targets.is_empty() {
        s += &format!("\ntargets:\n  {}\n", targets.join("\n  "));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(controller: &str, lost: usize, est: [f64; 3], truth: [f64; 3]) -> Cell {
        Cell {
            controller: controller.into(),
            lost,
            est: Spread::of(&[est]),
            truth: Spread::of(&[truth]),
        }
    }

    #[test]
    fn the_spread_is_the_mean_and_range_of_the_runs() {
        let s = Spread::of(&[[0.1, 0.2, 0.3], [0.3, 0.2, 0.1]]);
        assert_eq!(s.n, 2);
        for i in 0..3 {
            assert!((s.mean[i] - 0.2).abs() < 1e-12);
        }
        assert_eq!((s.min[0], s.max[0]), (0.1, 0.3));
        assert_eq!(
            s.text(),
            "0.200 (0.100-0.300) / 0.200 (0.200-0.200) / 0.200 (0.100-0.300)"
        );
        assert_eq!(Spread::of(&[]).text(), "—");
    }

    #[test]
    fn the_targets_name_the_laws_that_miss_them() {
        let cells = [
            cell("PX4", 0, [0.2, 0.2, 0.1], [0.3, 0.3, 0.1]),
            // Better everywhere and under half PX4's own error on the estimate.
            cell("ISM via PX4", 0, [0.05, 0.05, 0.05], [0.2, 0.2, 0.1]),
            // Better on the estimate, worse in z on the truth.
            cell("PID via PX4", 0, [0.1, 0.1, 0.05], [0.2, 0.2, 0.2]),
            // Lost once.
            cell("SM via PX4", 1, [0.1, 0.1, 0.05], [0.2, 0.2, 0.1]),
        ];
        let t = targets_of("hover", &cells).expect("PX4's row is there");
        assert!(
            t.contains("no law lost: NOT met: SM via PX4 (1 lost)"),
            "{t}"
        );
        assert!(
            t.contains("(estimate and truth): NOT met: PID via PX4;"),
            "{t}"
        );
        assert!(t.contains("best law ISM via PX4 at 0.30x"), "{t}");
        assert!(t.contains("at most 0.5x: met"), "{t}");
        // All met.
        let t = targets_of("circular", &cells[..2]).expect("PX4's row");
        assert!(t.contains("no law lost: met; every law no worse than PX4's own on every axis (estimate and truth): met;"), "{t}");
        // A law with no completed run is no better than PX4's own.
        let none = Cell {
            controller: "BS via PX4".into(),
            lost: 5,
            est: Spread::default(),
            truth: Spread::default(),
        };
        let t = targets_of("hover", &[cells[0].clone(), none]).expect("PX4's row");
        assert!(
            t.contains("NOT met: BS via PX4 (5 lost)")
                && t.contains("(estimate and truth): NOT met: BS via PX4;")
                && t.contains("none completed"),
            "{t}"
        );
        // Without PX4's own row there is nothing to compare with.
        assert!(targets_of("hover", &cells[1..]).is_none());
    }
}
