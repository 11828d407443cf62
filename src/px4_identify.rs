//! `quadstack px4 identify`: PX4's rate loop from a recorded flight (`up --record` on a
//! deployment with the MAVLink bridge): the chain's rate setpoints against PX4's measured
//! body rates, fitted per axis by [`flight::identify`], printed with the vehicle-file section
//! that carries them.

use std::path::Path;

use anyhow::{bail, Context, Result};
use flight::identify::{identify, RateLoopFit, RateSample, AXES};

use crate::report_html::arr3;

/// The samples of a recording: each `/state` with the `/rate_thrust_sp` of the same step
/// (the setpoint the chain sent in answer to it), flown ones only (a blind or failsafe
/// setpoint is not the loop's input).
pub fn samples(path: &Path) -> Result<Vec<RateSample>> {
    let f = recorder::read(path)?;
    samples_of(&f, path)
}

use recorder::SITL_ON_PLANT;

/// The vehicle file's section for the loop a recording identifies: PX4 SITL's on the built-in
/// plant (the recording says so) or the vehicle's own.
pub fn section_name(f: &recorder::Flight) -> &'static str {
    if f.metadata.contains_key(SITL_ON_PLANT) {
        "px4_sitl_rate_loop"
    } else {
        "px4_rate_loop"
    }
}

fn samples_of(f: &recorder::Flight, path: &Path) -> Result<Vec<RateSample>> {
    // A message's step and one of its vectors.
    let seq_and = |m: &serde_json::Value, key: &str| Some((m.get("seq")?.as_u64()?, arr3(m, key)?));
    let mut sp = std::collections::HashMap::new();
    for (_, m) in f.messages("/rate_thrust_sp") {
        let Some((seq, w)) = seq_and(m, "rates_frd_rad_s") else {
            continue;
        };
        let flags = m.get("flags").and_then(|v| v.as_u64()).unwrap_or(0);
        let failsafe = m.get("failsafe").and_then(|v| v.as_u64()).unwrap_or(0);
        if flags & shared_types::CHAIN_BLIND as u64 == 0 && failsafe == 0 {
            sp.insert(seq, [w.x, w.y, w.z]);
        }
    }
    let mut out = Vec::new();
    for (t_ns, m) in f.messages("/state") {
        let Some((seq, w)) = seq_and(m, "w_frd_rad_s") else {
            continue;
        };
        if let Some(omega_d) = sp.get(&seq) {
            out.push(RateSample {
                t: *t_ns as f64 * 1e-9,
                omega_d: *omega_d,
                omega: [w.x, w.y, w.z],
            });
        }
    }
    if out.is_empty() {
        bail!(
            "{}: no state with the rate setpoint that answered it (a recording of a flight through the MAVLink bridge, `up --record`, has both /state and /rate_thrust_sp)",
            path.display()
        );
    }
    out.sort_by(|a, b| a.t.total_cmp(&b.t));
    Ok(out)
}

/// Identify, print the table and the vehicle-file section; with a deployment, the inner
/// loop and each law's gains derived for the identified loop (and written to `out`).
pub fn run(path: &Path, deployment: Option<&Path>, out: Option<&Path>) -> Result<RateLoopFit> {
    let f = recorder::read(path)?;
    let s = samples_of(&f, path)?;
    let fit = identify(&s).with_context(|| format!("{}: not identified", path.display()))?;
    print!("{}", render(path, &fit, section_name(&f)));
    let Some(d) = deployment else {
        if out.is_some() {
            bail!("--out needs --deployment: the gains are derived for a deployment's loop");
        }
        return Ok(fit);
    };
    let d = runtime::deployment::Deployment::load(d)?;
    if d.scenario.px4_rate_loop_bound.is_some() {
        print!("{}", bound_verdict(&d.scenario, &fit));
    }
    let derived = derive(&d.scenario, &fit)?;
    print!("{}", derived.render());
    if let Some(o) = out {
        let command = format!(
            "quadstack px4 identify {} --deployment ... --out ...",
            file_name(path)
        );
        std::fs::write(o, derived.gains_file(&command))
            .with_context(|| format!("{}: cannot write", o.display()))?;
        println!("{}", written(o, &derived));
    }
    Ok(fit)
}

/// For a flight flown on a stated bound: whether its gains keep the rule book's margins in
/// the loop the flight identified (the bound held), or not (naming what lies outside it).
pub fn bound_verdict(sc: &flight::scenario::Scenario, fit: &RateLoopFit) -> String {
    let flown = flight::rules::LoopModel::of(sc).flight.describe();
    let mut identified = sc.clone();
    identified.px4_rate_loop_bound = None;
    identified.vehicle.px4_rate_loop = Some(fit.rate_loop());
    let model = flight::rules::LoopModel::of(&identified);
    match model.check(&identified.law) {
        Ok(()) => format!(
            "\nThe flight was flown on a stated bound ({}): its gains ({}, k3 {:.2}, cross-term weight {}) keep the rule book's margins in the identified loop too — the bound held.\n",
            flown,
            sc.law.kind().name(),
            sc.attitude.k3,
            sc.attitude.cross_term_weight
        ),
        Err(e) => {
            // Which of the identified loop's figures (its tilt axes') the bound did not cover.
            let (found, b) = (fit.rate_loop().tilt(), sc.px4_rate_loop_bound);
            let mut beyond = Vec::new();
            if let Some(b) = b {
                if found.delay_s > b.delay_s {
                    beyond.push(format!("dead time {:.0} ms > the bound's {:.0} ms", 1e3 * found.delay_s, 1e3 * b.delay_s));
                }
                if found.tau_s > b.tau_s {
                    beyond.push(format!("lag {:.0} ms > the bound's {:.0} ms", 1e3 * found.tau_s, 1e3 * b.tau_s));
                }
            }
            let outside = if beyond.is_empty() {
                "the loop found lies within the bound, yet the gains do not keep the margins in it".to_string()
            } else {
                format!("the loop found lies outside the bound ({})", beyond.join(", "))
            };
            format!(
                "\nWARNING: the flight was flown on a stated bound ({}), and its gains ({}, k3 {:.2}, cross-term weight {}) do not keep the rule book's margins in the identified loop: {e}. \
                 {outside}: fly nothing more on these gains; put the section below in the vehicle file and fly the gains derived for it.\n",
                flown,
                sc.law.kind().name(),
                sc.attitude.k3,
                sc.attitude.cross_term_weight
            )
        }
    }
}

/// `quadstack px4 derive`: the inner loop and each law's gains for a deployment's PX4 rate
/// loop without a recording — the vehicle file's identified `[px4_rate_loop]`, or the
/// deployment's `px4_rate_loop_bound` for a vehicle not identified yet. The deployment's own
/// gains (`gains_file`, `[gains]`, `[flight.attitude_gains]`) are not read: the derivation
/// starts from the shipped ones, and its gains file may not exist yet.
pub fn derive_command(deployment: &Path, out: Option<&Path>) -> Result<Derived> {
    let mut flight = flight_table(deployment)?;
    for key in ["gains_file", "gains", "attitude_gains", "changes", "faults"] {
        flight.remove(key);
    }
    // PX4 executes the rates, as the deployment's loader says of a link to PX4; the bound,
    // if any, is checked with the scenario (its range, and never beside an identified loop).
    flight.insert("rate_loop".into(), toml::Value::String("px4".into()));
    let sc = flight::scenario::Scenario::for_derivation(&toml::to_string(&flight)?, deployment)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let derived = match (sc.vehicle.px4_rate_loop, sc.px4_rate_loop_bound) {
        (Some(rl), _) => flight::identify::derive_for(&sc, rl)?,
        (None, Some(b)) => flight::identify::derive_for_bound(&sc, b)?,
        (None, None) => bail!(
            "{}: {} has no [px4_rate_loop] and the deployment states no px4_rate_loop_bound: nothing to derive for (docs/px4-rate-loop.md)",
            deployment.display(),
            sc.vehicle.name
        ),
    };
    print!("{}", derived.render());
    if let Some(o) = out {
        let command = format!(
            "quadstack px4 derive --deployment {} --out {}",
            file_name(deployment),
            file_name(o)
        );
        std::fs::write(o, derived.gains_file(&command))
            .with_context(|| format!("{}: cannot write", o.display()))?;
        println!("{}", written(o, &derived));
    }
    Ok(derived)
}

/// A deployment file's `[flight]` table as written (its gains file need not exist yet).
pub fn flight_table(deployment: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(deployment)
        .with_context(|| format!("{}: cannot read", deployment.display()))?;
    let root: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", deployment.display()))?;
    match root.get("flight") {
        Some(toml::Value::Table(t)) => Ok(t.clone()),
        _ => bail!("{}: no [flight] table", deployment.display()),
    }
}

pub use flight::identify::{derive, Derived, Slowed};

/// What a user does with a written gains file: the deployment's lines that fly it.
fn written(o: &Path, d: &Derived) -> String {
    format!(
        "\nwritten: {} (a deployment's [flight]: gains_file = \"{}\", and its [flight.attitude_gains] k3 = {:.2}, cross_term_weight = {})",
        o.display(),
        o.display(),
        d.k3,
        d.cross_term_weight
    )
}

/// The derivation's report and gains file.
pub trait DerivedText {
    fn render(&self) -> String;
    /// The gains file, its header naming the `command` that wrote it.
    fn gains_file(&self, command: &str) -> String;
}

impl DerivedText for Derived {
    fn render(&self) -> String {
        let trials = self
            .cross_term_trials
            .iter()
            .map(|t| {
                if t.accepted > 0 {
                    format!(
                        "c {}: {} of {}, slowest σ {:.2}",
                        t.weight, t.accepted, t.of, t.slowest_sigma
                    )
                } else {
                    format!("c {}: none of {}", t.weight, t.of)
                }
            })
            .collect::<Vec<_>>()
            .join("; ");
        let mut o = format!(
            "\nThe inner loop for it: k3 = {:.2}, the attitude loop's phase margin the shipped k3, k4 keep on the built-in plant ({:.1}°).\n\
             The cross-term weight for it: cross_term_weight = {}, the largest of the shipped weight's fractions at which the rule book accepts the most laws with a cross term: {trials}.\n\
             Each law's shipped gains slowed (time scale σ: σ² on kp, σ on kd, ...) until the rule book accepts them in {}, z (σ_z) apart from x and y (σ):\n\n",
            self.k3, self.reference_pm_deg, self.cross_term_weight, self.loop_text
        );
        o.push_str(
            "| law | σ | σ_z | x,y gain margin | x,y phase | z gain margin | z phase | gains (x,y) |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        for (kind, f) in &self.laws {
            match f {
                Some(d) => o.push_str(&format!(
                    "| {kind} | {:.2} | {:.2} | {:.2} | {:.0}° | {:.2} | {:.0}° | {} |\n",
                    d.sigma,
                    d.sigma_z,
                    d.xy_gain,
                    d.xy_phase_deg,
                    d.z_gain,
                    d.z_phase_deg,
                    main_gains(&d.gains)
                )),
                None => o.push_str(&format!(
                    "| {kind} | - | - | - | - | - | - | not accepted even 20 times slower |\n"
                )),
            }
        }
        o
    }

    /// A gains file (one table per law) with the derived gains.
    fn gains_file(&self, command: &str) -> String {
        let mut root = toml::Table::new();
        for (kind, f) in &self.laws {
            if let Some(d) = f {
                let t: toml::Table = d
                    .gains
                    .named()
                    .into_iter()
                    .map(|(n, v)| (n, toml::Value::Float(significant(v, 6))))
                    .collect();
                root.insert(kind.name().to_string(), toml::Value::Table(t));
            }
        }
        format!(
            "# Gains derived by `{}`: the shipped\n\
             # gains of each law slowed (time scale σ; z by z_time_scale apart) until the rule book accepts them in\n\
             # {}, with k3 = {:.2} and cross_term_weight = {}.\n{}",
            command,
            self.loop_text,
            self.k3,
            self.cross_term_weight,
            toml::to_string(&root).unwrap_or_default()
        )
    }
}

/// `v` to `digits` significant digits (a gain at the search's edge stays on its side: an
/// absolute rounding moved a small STSM k_β by 0.4% and out of the margins).
fn significant(v: f64, digits: usize) -> f64 {
    format!("{v:.*e}", digits.saturating_sub(1))
        .parse()
        .unwrap_or(v)
}

fn main_gains(g: &position_control::LawGains) -> String {
    g.named()
        .into_iter()
        .filter(|(n, _)| position_control::LawGains::time_exponent(g.kind(), n) > 0.0)
        .map(|(n, v)| format!("{n} {v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The report: the figures per axis, then the section for the vehicle file.
pub fn render(path: &Path, f: &RateLoopFit, sec: &str) -> String {
    let mut o = format!(
        "PX4's rate loop, identified from {} ({} states over {:.1} s, one every {:.1} ms (median)):\n\n",
        path.display(),
        f.samples,
        f.duration_s,
        f.interval_p50_s * 1e3
    );
    o.push_str("| axis | dead time ms | time constant ms | bandwidth Hz | gain | fit R² | setpoints' std rad/s |\n");
    o.push_str("|---|---|---|---|---|---|---|\n");
    for (name, a) in AXES.iter().zip(axes(f)) {
        match a {
            Ok(a) => o.push_str(&format!(
                "| {name} | {:.0} | {:.1} | {:.2} | {:.2} | {:.2} | {:.3} |\n",
                a.delay_s * 1e3,
                a.tau_s * 1e3,
                a.bandwidth_hz(),
                a.gain,
                a.r2,
                a.excitation_rad_s
            )),
            Err(e) => o.push_str(&format!("| {name} | not identified: {e} | | | | | |\n")),
        }
    }
    o.push_str("\nFor the vehicle file (the margins' model of a PX4 deployment flies it):\n\n");
    o.push_str(&section(path, f, sec));
    o
}

/// The `[px4_rate_loop]` (or `[px4_sitl_rate_loop]`) section of a vehicle file.
pub fn section(path: &Path, f: &RateLoopFit, name: &str) -> String {
    let mut o = format!(
        "[{name}]   # quadstack px4 identify {} ({} states, {:.1} s)\n",
        file_name(path),
        f.samples,
        f.duration_s
    );
    for (name, a) in AXES.iter().zip(axes(f)) {
        if let Ok(a) = a {
            o.push_str(&format!(
                "{name} = {{ delay_s = {:.3}, tau_s = {:.4} }}\n",
                a.delay_s, a.tau_s
            ));
        }
    }
    o
}

/// Roll, pitch and yaw, yaw possibly not identified.
fn axes(
    f: &RateLoopFit,
) -> [Result<flight::identify::AxisFit, &flight::identify::IdentifyError>; 3] {
    [Ok(f.axes[0]), Ok(f.axes[1]), f.yaw.as_ref().copied()]
}

/// A recording's file name, for the provenance comments.
fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight::identify::{AxisFit, IdentifyError};

    fn fit(delay_s: f64, tau_s: f64) -> RateLoopFit {
        let a = AxisFit {
            delay_s,
            tau_s,
            gain: 1.0,
            r2: 0.99,
            excitation_rad_s: 1.0,
        };
        RateLoopFit {
            axes: [a, a],
            yaw: Err(IdentifyError::NoExcitation {
                std: 0.0,
                axis: "yaw",
            }),
            samples: 1000,
            duration_s: 20.0,
            interval_p50_s: 0.01,
        }
    }

    #[test]
    fn the_shipped_px4_deployments_fly_the_k3_and_cross_term_weight_derived_for_their_loop() {
        // What `px4 derive` prints for each is what its [flight.attitude_gains] carries, and
        // its gains file's header names the same (the gains were derived with them).
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        for name in [
            "px4-offboard",
            "px4-offboard-pinned",
            "px4-companion",
            "px4-sitl-sih",
        ] {
            let dep = root.join(format!("configs/deployments/{name}.toml"));
            let d = derive_command(&dep, None).unwrap();
            let flight = flight_table(&dep).unwrap();
            let att = flight["attitude_gains"].as_table().unwrap();
            assert_eq!(att["k3"].as_float(), Some(d.k3), "{name}");
            assert_eq!(
                att["cross_term_weight"].as_float(),
                Some(d.cross_term_weight),
                "{name}"
            );
            let gains = dep
                .parent()
                .unwrap()
                .join(flight["gains_file"].as_str().unwrap());
            let header = std::fs::read_to_string(&gains).unwrap();
            assert!(
                header.contains(&format!(
                    "with k3 = {:.2} and cross_term_weight = {}.",
                    d.k3, d.cross_term_weight
                )),
                "{name}: {}",
                gains.display()
            );
        }
    }

    #[test]
    fn a_bound_flight_is_told_whether_the_loop_it_identified_kept_its_margins() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"));
        let text = format!(
            "vehicle = \"iris\"\nlaw = \"PID\"\ntrajectory = {{ kind = \"hover\" }}\nrate_loop = \"px4\"\n\
             px4_rate_loop_bound = {{ delay_s = 0.05, tau_s = 0.07 }}\n\
             gains_file = \"{root}/configs/gains/px4-first-flight.toml\"\n\
             [rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n[attitude_gains]\nk3 = 2.45\n"
        );
        let sc = flight::scenario::Scenario::from_toml_str(&text, Path::new("b.toml")).unwrap();
        let held = bound_verdict(&sc, &fit(0.03, 0.05));
        assert!(
            held.contains("the bound held") && !held.contains("WARNING"),
            "{held}"
        );
        // A loop far slower than the bound: the flight's gains lose their margins in it.
        let slower = bound_verdict(&sc, &fit(0.08, 0.15));
        assert!(
            slower.contains("WARNING")
                && slower.contains("outside the bound (dead time 80 ms > the bound's 50 ms, lag 150 ms > the bound's 70 ms)"),
            "{slower}"
        );
    }
}
