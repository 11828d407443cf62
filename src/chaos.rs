//! `quadstack chaos --campaign FILE [--json FILE] [--out DIR] [--realtime]`: a matrix of
//! faults flown against the process stack, one case per fault, each in its own instance (its
//! own iceoryx2 prefix), and a table of what each did: detection time, recovery time, largest
//! position deviation, outcome, shared-memory files left behind. With `--out` each case is
//! recorded (`DIR/cases/case-NN.mcap`) and the campaign becomes one HTML report
//! (`DIR/report.html`, [`crate::report_chaos`]).
//!
//! ```toml
//! deployment = "../deployments/sim-lockstep.toml"           # the stack every case flies
//! realtime_deployment = "../deployments/sim-realtime.toml"  # with --realtime (optional)
//! duration_s = 8.0                                          # each case's flight
//! [[cases]]                                                 # one fault each, as in [[faults]]
//! kind = "kill"
//! process = "position_control"
//! at_s = 3.0
//! ```
//!
//! The campaign is checked whole before the first case flies: an unknown key, an unknown
//! process, topic or fault, a time outside the flight or a negative rate is refused naming
//! the file and the field (`cases[3].rate`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use flight::config::ConfigError;
use runtime::deployment::Deployment;
use serde::{Deserialize, Serialize};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    deployment: String,
    #[serde(default)]
    realtime_deployment: Option<String>,
    #[serde(default = "eight")]
    duration_s: f64,
    cases: Vec<toml::Table>,
}

fn eight() -> f64 {
    8.0
}

/// A checked campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub path: PathBuf,
    pub deployment: PathBuf,
    pub realtime_deployment: Option<PathBuf>,
    pub duration_s: f64,
    pub cases: Vec<toml::Table>,
}

impl Campaign {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = flight::config::read(path)?;
        let file = path.display().to_string();
        let f: CampaignFile = flight::config::parse(&text, &file)?;
        let field = |name: &str, reason: String| ConfigError::Field {
            file: file.clone(),
            field: name.to_string(),
            reason,
        };
        if !(f.duration_s.is_finite() && f.duration_s > 0.0 && f.duration_s <= 3600.0) {
            return Err(field(
                "duration_s",
                format!("must be in (0, 3600] s, got {}", f.duration_s),
            ));
        }
        if f.cases.is_empty() {
            return Err(field("cases", "no cases: add [[cases]] entries".into()));
        }
        let deployment = flight::config::relative_to(path, &f.deployment);
        let realtime_deployment = f
            .realtime_deployment
            .as_deref()
            .map(|p| flight::config::relative_to(path, p));
        let c = Campaign {
            path: path.to_path_buf(),
            deployment,
            realtime_deployment,
            duration_s: f.duration_s,
            cases: f.cases,
        };
        for (which, dep) in [
            ("deployment", Some(&c.deployment)),
            ("realtime_deployment", c.realtime_deployment.as_ref()),
        ] {
            let Some(dep) = dep else { continue };
            let base = flight::config::read(dep).map_err(|e| field(which, e.to_string()))?;
            for (i, case) in c.cases.iter().enumerate() {
                let text = with_case(&base, c.duration_s, case)
                    .map_err(|e| field(&format!("cases[{i}]"), e.to_string()))?;
                if let Err(e) = Deployment::from_toml_str(&text, dep) {
                    return Err(match e {
                        ConfigError::Field {
                            field: f, reason, ..
                        } => field(
                            &f.replacen("faults[0]", &format!("cases[{i}]"), 1),
                            format!("{reason} (with {which} {})", dep.display()),
                        ),
                        other => field(&format!("cases[{i}]"), other.to_string()),
                    });
                }
            }
        }
        Ok(c)
    }
}

/// A deployment's text with its duration set and one fault added (as its only top-level
/// `[[faults]]` entry besides its own, which come first).
fn with_case(base: &str, duration_s: f64, case: &toml::Table) -> anyhow::Result<String> {
    let mut doc: toml::Table = toml::from_str(base)?;
    if let Some(toml::Value::Table(f)) = doc.get_mut("flight") {
        f.insert("duration_s".into(), toml::Value::Float(duration_s));
    }
    let mut own = match doc.remove("faults") {
        Some(toml::Value::Array(a)) => a,
        _ => Vec::new(),
    };
    // The case first, so its field path is faults[0].
    own.insert(0, toml::Value::Table(case.clone()));
    doc.insert("faults".into(), toml::Value::Array(own));
    Ok(toml::to_string(&doc)?)
}

/// One case's figures (the JSON has one object per case).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CaseResult {
    pub fault: String,
    pub process: Option<String>,
    pub topic: Option<String>,
    pub at_s: f64,
    pub detected_after_s: Option<f64>,
    pub recovered_after_s: Option<f64>,
    /// Control back and the error under the judge's 5% band (0.1 m) again [s].
    pub settled_after_s: Option<f64>,
    /// From the fault to the rotors commanded off, if they were [s].
    pub motors_off_after_s: Option<f64>,
    /// The greatest height at which the rotors were commanded off [m] (above 0.05 m: in
    /// the air — the ESCs' own timeout when attitude_control is gone or stopped).
    pub motors_off_height_m: Option<f64>,
    pub max_deviation_m: f64,
    /// `recovered`, `landed` or `lost`.
    pub outcome: String,
    pub restarts: u32,
    /// iceoryx2 files of the case's instance left in /dev/shm and /tmp/iceoryx2 after it.
    pub leftover_resources: usize,
    /// Why the case did not produce a flight outcome, if it did not.
    pub note: Option<String>,
    /// How long the fault lasts [s] (0: a step that stays, or a kill).
    pub fault_duration_s: f64,
    /// The case's recorded flight, relative to the `--out` folder (`None` without `--out`).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub recording: Option<String>,
}

/// The cases' results in a `chaos --out` folder (the `--json` document).
pub const CHAOS_JSON: &str = "chaos.json";

pub struct ChaosOptions {
    pub campaign: PathBuf,
    pub json: Option<PathBuf>,
    /// Record each case (`cases/case-NN.mcap`) and write `chaos.json` and `report.html` here.
    pub out: Option<PathBuf>,
    pub realtime: bool,
    pub bin_dir: Option<PathBuf>,
}

/// Fly every case; print the table; write the JSON.
pub fn chaos(opts: &ChaosOptions) -> Result<Vec<CaseResult>> {
    let c = Campaign::load(&opts.campaign)?;
    let dep = if opts.realtime {
        c.realtime_deployment.clone().with_context(|| {
            format!(
                "{}: --realtime needs `realtime_deployment` in the campaign",
                c.path.display()
            )
        })?
    } else {
        c.deployment.clone()
    };
    let mode = if opts.realtime {
        "realtime"
    } else {
        "lockstep"
    };
    eprintln!(
        "quadstack chaos: {} cases against {} ({mode}), {} s each",
        c.cases.len(),
        dep.display(),
        c.duration_s
    );
    if let Some(out) = &opts.out {
        std::fs::create_dir_all(out.join("cases"))
            .with_context(|| format!("{}: cannot create", out.join("cases").display()))?;
    }
    let mut results = Vec::with_capacity(c.cases.len());
    for (i, case) in c.cases.iter().enumerate() {
        let faults = flight::faults::parse(std::slice::from_ref(case), c.duration_s)
            .map_err(|e| anyhow::anyhow!("{}: cases[{i}]: {}", c.path.display(), e.reason))?;
        let f = faults[0];
        let instance = format!("chaos-{}-{i}", std::process::id());
        let recording = opts.out.as_ref().map(|_| format!("cases/case-{i:02}.mcap"));
        let up = crate::up::UpOptions {
            deployment: dep.clone(),
            duration: Some(c.duration_s),
            json: None,
            instance: Some(instance.clone()),
            bin_dir: opts.bin_dir.clone(),
            status_line: false,
            faults: vec![case.clone()],
            keep_awake: Vec::new(),
            record: opts
                .out
                .as_ref()
                .zip(recording.as_ref())
                .map(|(o, r)| o.join(r)),
        };
        let flew = crate::up::fly(&up);
        let leftover = ipc::Bus::leftovers(&instance).len();
        let mut r = CaseResult {
            fault: describe(&f),
            process: f.process().map(|p| p.name().to_string()),
            topic: f.topic().map(|t| t.name().to_string()),
            at_s: f.at_s,
            detected_after_s: None,
            recovered_after_s: None,
            settled_after_s: None,
            motors_off_after_s: None,
            motors_off_height_m: None,
            max_deviation_m: f64::NAN,
            outcome: "lost".into(),
            restarts: 0,
            leftover_resources: leftover,
            note: None,
            fault_duration_s: f.duration_s(),
            recording,
        };
        match flew {
            Ok(flew) => {
                r.restarts = flew.ended.restarts.values().sum();
                r.note = flew.ended.outcome_note.clone();
                match flew.outcome.as_ref().and_then(|o| o.faults) {
                    Some(rep) => {
                        r.detected_after_s = rep.detected_after_s;
                        r.recovered_after_s = rep.recovered_after_s;
                        r.settled_after_s = rep.settled_after_s;
                        r.motors_off_after_s = rep.motors_off_after_s;
                        r.motors_off_height_m = rep.motors_off_height_m;
                        r.max_deviation_m = rep.max_deviation_m;
                        r.outcome = flight::failsafe::outcome(&rep).into();
                    }
                    None => {
                        r.note.get_or_insert_with(|| "no flight outcome".into());
                    }
                }
            }
            Err(e) => r.note = Some(format!("{e:#}")),
        }
        eprintln!(
            "  case {:>2}: {:<28} {:<9} {}",
            i,
            r.fault,
            r.outcome,
            r.note.as_deref().unwrap_or("")
        );
        results.push(r);
    }
    print!("{}", table(&results));
    if let Some(p) = &opts.json {
        std::fs::write(p, serde_json::to_string_pretty(&results)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(out) = &opts.out {
        let json = out.join(CHAOS_JSON);
        std::fs::write(&json, serde_json::to_string_pretty(&results)?)
            .with_context(|| format!("{}: cannot write", json.display()))?;
        let html = crate::report_chaos::report(out, out)?;
        eprintln!(
            "wrote {} case recordings, {} and {}",
            results
                .iter()
                .filter(|r| r.recording.as_ref().is_some_and(|f| out.join(f).is_file()))
                .count(),
            json.display(),
            html.display()
        );
    }
    Ok(results)
}

/// `kill position_control`, `drop thrust_vector_sp 50%`, `motor_loss rotor 1 70%`, ...
pub fn describe(f: &flight::faults::Fault) -> String {
    use flight::faults::FaultKind as K;
    match f.kind {
        K::Kill { process } => format!("kill {}", process.name()),
        K::Stop {
            process,
            duration_s,
        } => format!("stop {} {duration_s} s", process.name()),
        K::Hang {
            process,
            duration_s,
        } => format!("hang {} {duration_s} s", process.name()),
        K::Delay {
            topic, latency_s, ..
        } => format!("delay {} {:.0} ms", topic.name(), latency_s * 1e3),
        K::Drop { topic, rate, .. } => format!("drop {} {:.0}%", topic.name(), rate * 100.0),
        K::Corrupt { topic, how, .. } => format!("corrupt {} {}", topic.name(), how.name()),
        K::Freeze { topic, .. } => format!("freeze {}", topic.name()),
        K::ImuBias { .. } => "imu_bias".into(),
        K::Gust {
            velocity_ned_m_s, ..
        } => format!(
            "gust {:.0} m/s",
            nalgebra::Vector3::from(velocity_ned_m_s).norm()
        ),
        K::MotorLoss {
            rotor,
            thrust_ratio,
        } => format!(
            "motor_loss rotor {} {:.0}%",
            rotor + 1,
            thrust_ratio * 100.0
        ),
        K::MassStep { ratio } => format!("mass_step x{ratio}"),
        K::CpuHog { .. } => "cpu_hog".into(),
        K::MemoryPressure { mib, .. } => format!("memory_pressure {mib} MiB"),
    }
}

/// The chaos table.
pub fn table(results: &[CaseResult]) -> String {
    let s = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    let mut out = String::from(
        "\n| case | fault | detected [s] | recovered [s] | settled [s] | max deviation [m] | outcome | restarts | leftover |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (i, r) in results.iter().enumerate() {
        out.push_str(&format!(
            "| {i} | {} | {} | {} | {} | {:.3} | {} | {} | {} |\n",
            r.fault,
            s(r.detected_after_s),
            s(r.recovered_after_s),
            s(r.settled_after_s),
            r.max_deviation_m,
            r.outcome,
            r.restarts,
            r.leftover_resources
        ));
    }
    out
}

/// Fail when a case was lost or left resources (the smoke campaign's contract).
pub fn check(results: &[CaseResult]) -> Result<()> {
    let bad: Vec<String> = results
        .iter()
        .enumerate()
        .filter(|(_, r)| r.outcome == "lost" || r.leftover_resources > 0)
        .map(|(i, r)| {
            format!(
                "case {i} ({}): {} with {} leftover",
                r.fault, r.outcome, r.leftover_resources
            )
        })
        .collect();
    if !bad.is_empty() {
        bail!("{}", bad.join("; "));
    }
    Ok(())
}
