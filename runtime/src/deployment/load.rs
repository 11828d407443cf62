//! Loading a deployment file, one phase per function: each returns its part of the
//! [`Deployment`] or an error naming the file and the field; [`Deployment::from_toml_str`] runs
//! them in order.

use std::collections::BTreeMap;
use std::path::Path;

use flight::config::{self, ConfigError};
use flight::scenario::Scenario;
use shared_types::{Graph, Process, Topic};

use super::*;

/// Where a deployment's errors are made: the field and the reason, with the file.
type Field<'a> = &'a dyn Fn(&str, String) -> ConfigError;

/// The process named `p` at field `f`, or an error listing the processes.
pub(super) fn known(field: Field, f: String, p: &str) -> Result<Process, ConfigError> {
    Process::from_name(p).ok_or_else(|| {
        field(
            &f,
            format!(
                "unknown process `{p}` (expected one of {})",
                Process::names().collect::<Vec<_>>().join(", ")
            ),
        )
    })
}

/// `processes`: each known, none twice, exactly one plant side.
pub(super) fn processes_of(d: &DeploymentFile, field: Field) -> Result<Vec<Process>, ConfigError> {
    let mut processes = Vec::with_capacity(d.processes.len());
    for (i, p) in d.processes.iter().enumerate() {
        let kind = known(field, format!("processes[{i}]"), p)?;
        if processes.contains(&kind) {
            return Err(field(
                &format!("processes[{i}]"),
                format!("`{p}` is listed twice"),
            ));
        }
        processes.push(kind);
    }
    let plant_sides: Vec<&str> = processes
        .iter()
        .filter(|p| p.kind().plant_side)
        .map(|p| p.name())
        .collect();
    if plant_sides.is_empty() {
        return Err(field(
                "processes",
                "no plant side: one of them must be the plant (hil_bridge; mavlink_bridge to fly a PX4; px4_sim to be PX4's simulator)".into(),
            ));
    }
    if plant_sides.len() > 1 {
        return Err(field(
            "processes",
            format!(
                "two plant sides ({}): a flight has one",
                plant_sides.join(" and ")
            ),
        ));
    }
    Ok(processes)
}

/// `poll_us` and `due_poll`.
pub(super) fn check_polling(d: &DeploymentFile, field: Field) -> Result<(), ConfigError> {
    if d.poll_us > 10_000 {
        return Err(field(
            "poll_us",
            format!("must be in [0, 10000] µs, got {}", d.poll_us),
        ));
    }
    if let Some(dp) = d.due_poll {
        if d.mode != Mode::Realtime {
            return Err(field(
                "due_poll",
                "only applies to mode = \"realtime\" (lockstep has poll_us)".into(),
            ));
        }
        if dp.lead_us + dp.window_us > 10_000 {
            return Err(field(
                "due_poll",
                format!(
                    "lead_us + window_us must be at most 10000 µs, got {}",
                    dp.lead_us + dp.window_us
                ),
            ));
        }
    }
    Ok(())
}

/// `[scheduling]`: CPUs and FIFO priorities per process.
pub(super) fn scheduling_of(
    d: &DeploymentFile,
    field: Field,
) -> Result<BTreeMap<String, Sched>, ConfigError> {
    let mut scheduling = BTreeMap::new();
    for (p, sc) in &d.scheduling {
        known(field, format!("scheduling.{p}"), p)?;
        let mut cpus = Vec::with_capacity(sc.cpus.len());
        for (i, &c) in sc.cpus.iter().enumerate() {
            if !(0..=MAX_CPU as i64).contains(&c) {
                return Err(field(
                    &format!("scheduling.{p}.cpus[{i}]"),
                    format!("CPU {c} is out of range [0, {MAX_CPU}]"),
                ));
            }
            if sc.cpus[..i].contains(&c) {
                return Err(field(
                    &format!("scheduling.{p}.cpus[{i}]"),
                    format!("CPU {c} is listed twice"),
                ));
            }
            cpus.push(c as usize);
        }
        let fifo_priority = match sc.fifo_priority {
            None => None,
            Some(prio) => {
                if !(1..=99).contains(&prio) {
                    return Err(field(
                        &format!("scheduling.{p}.fifo_priority"),
                        format!("must be in [1, 99], got {prio}"),
                    ));
                }
                if d.mode != Mode::Realtime {
                    return Err(field(
                            &format!("scheduling.{p}.fifo_priority"),
                            "only applies to mode = \"realtime\": lockstep consumers poll for their input (poll_us), and a polling process with a real-time priority keeps its producer off the CPU".into(),
                        ));
                }
                if d.due_poll.is_some() {
                    return Err(field(
                            &format!("scheduling.{p}.fifo_priority"),
                            "does not mix with due_poll: a polling consumer with a real-time priority keeps its producer off the CPU".into(),
                        ));
                }
                Some(prio as u8)
            }
        };
        scheduling.insert(
            p.clone(),
            Sched {
                cpus,
                fifo_priority,
            },
        );
    }
    Ok(scheduling)
}

/// `keep_awake`: the CPUs kept out of deep idle states (real time only).
pub(super) fn keep_awake_of(d: &DeploymentFile, field: Field) -> Result<Vec<usize>, ConfigError> {
    let mut keep_awake = Vec::with_capacity(d.keep_awake.len());
    for (i, &c) in d.keep_awake.iter().enumerate() {
        let f = format!("keep_awake[{i}]");
        if d.mode != Mode::Realtime {
            return Err(field(
                &f,
                "only applies to mode = \"realtime\" (lockstep does not sleep between periods)"
                    .into(),
            ));
        }
        if !(0..=MAX_CPU as i64).contains(&c) {
            return Err(field(&f, format!("CPU {c} is out of range [0, {MAX_CPU}]")));
        }
        if d.keep_awake[..i].contains(&c) {
            return Err(field(&f, format!("CPU {c} is listed twice")));
        }
        keep_awake.push(c as usize);
    }
    Ok(keep_awake)
}

/// `[flight]`: the scenario, its errors named `flight.<field>`.
pub(super) fn scenario_of(
    d: &DeploymentFile,
    processes: &[Process],
    path: &Path,
    field: Field,
) -> Result<Scenario, ConfigError> {
    // With the MAVLink bridge PX4's rate controller executes the attitude loop's rates.
    let mut flight = d.flight.clone();
    if processes.contains(&Process::MavlinkBridge) && !flight.contains_key("rate_loop") {
        flight.insert("rate_loop".into(), toml::Value::String("px4".into()));
    }
    let flight_text = toml::to_string(&flight).map_err(|e| field("flight", e.to_string()))?;
    let sc = Scenario::from_toml_str(&flight_text, path).map_err(|e| match e {
        ConfigError::Field {
            file,
            field,
            reason,
        } => ConfigError::Field {
            file,
            field: format!("flight.{field}"),
            reason,
        },
        ConfigError::Parse { file, message } => ConfigError::Parse {
            file,
            message: format!("flight: {message}"),
        },
        other => other,
    })?;
    if processes.contains(&Process::MavlinkBridge) {
        px4_rate_loop_known(&sc, field)?;
    }
    Ok(sc)
}

/// On a link to PX4 the laws never fly on a guessed inner loop: PX4's rate controller
/// executes the rates, and the rule book checks the gains against its loop — identified (the
/// vehicle file's `[px4_rate_loop]`) or, for the flight that identifies it, a stated bound.
fn px4_rate_loop_known(sc: &Scenario, field: Field) -> Result<(), ConfigError> {
    if sc.rate_loop != flight::scenario::RateLoop::Px4 {
        return Err(field(
            "flight.rate_loop",
            "is \"plant\", but with mavlink_bridge PX4's rate controller executes the rates: leave it out (\"px4\")".to_string(),
        ));
    }
    if sc.vehicle.px4_rate_loop.is_none() && sc.px4_rate_loop_bound.is_none() {
        return Err(field(
            "flight.vehicle",
            format!(
                "{} has no [px4_rate_loop]: PX4's rate loop on this airframe is not identified, and the inner loop and the gains would be checked against a loop nobody measured. \
                 Identify it first (docs/px4-rate-loop.md): fly once with a stated bound in [flight] (px4_rate_loop_bound = {{ delay_s = 0.05, tau_s = 0.07 }}) and the gains derived for it \
                 (`quadstack px4 derive --deployment THIS --out GAINS.toml`), then `quadstack px4 identify FLIGHT.mcap` prints the vehicle file's section",
                sc.vehicle.name
            ),
        ));
    }
    Ok(())
}

/// The process graph: one producer per topic, every needed topic produced.
pub(super) fn graph_of(
    d: &DeploymentFile,
    processes: &[Process],
    scenario: &Scenario,
    field: Field,
) -> Result<Graph, ConfigError> {
    let graph = Graph {
        processes: processes.to_vec(),
        fusing: scenario.estimator != estimator::EstimatorKind::Truth,
    };
    if let Some((topic, a, b)) = graph.second_producer() {
        return Err(field(
            "processes",
            format!(
                "both {} and {} write `{}`; it takes one producer{}",
                a.name(),
                b.name(),
                topic.name(),
                if b == Process::MavlinkBridge || a == Process::MavlinkBridge {
                    " (with PX4, PX4's estimate is the state: leave the estimator out)"
                } else {
                    ""
                }
            ),
        ));
    }
    if let Err(u) = graph.check() {
        return Err(field(
            "processes",
            format!(
                "topic `{}` that {} needs has no producer among {}",
                u.topic.name(),
                u.needed_by.name(),
                d.processes.join(", ")
            ),
        ));
    }
    Ok(graph)
}

/// `[mavlink]` and `[hil]`: present exactly when their process runs, and valid for it.
pub(super) fn plant_sections(
    d: &DeploymentFile,
    processes: &[Process],
    scenario: &Scenario,
    path: &Path,
    field: Field,
) -> Result<(Option<Mavlink>, Option<crate::hil::Hil>), ConfigError> {
    let mavlink = if processes.contains(&Process::MavlinkBridge) {
        if d.mode != Mode::Realtime {
            return Err(field(
                "mode",
                "mavlink_bridge flies a real PX4: use mode = \"realtime\"".into(),
            ));
        }
        if scenario.estimator != estimator::EstimatorKind::Truth {
            return Err(field(
                    "flight.estimator",
                    "with mavlink_bridge, PX4's estimate is the state: leave estimator out (or \"truth\")".into(),
                ));
        }
        if d.transport != Transport::Iceoryx2 {
            return Err(field(
                "transport",
                "mavlink_bridge runs over iceoryx2 only".into(),
            ));
        }
        let m = d.mavlink.as_ref().ok_or_else(|| {
            field(
                "mavlink",
                "mavlink_bridge needs a [mavlink] section with at least `connection`".into(),
            )
        })?;
        Some(mavlink_of(m, scenario, path, field)?)
    } else {
        if d.mavlink.is_some() {
            return Err(field(
                "mavlink",
                "a [mavlink] section without mavlink_bridge in processes".into(),
            ));
        }
        None
    };
    let hil = if processes.contains(&Process::Px4Sim) {
        if scenario.estimator != estimator::EstimatorKind::Truth {
            return Err(field(
                    "flight.estimator",
                    "with px4_sim, PX4 estimates the state itself from the simulated sensors: leave estimator out (or \"truth\")".into(),
                ));
        }
        if scenario.plant.ideal_actuators {
            return Err(field(
                    "flight.plant.ideal_actuators",
                    "px4_sim drives the rotors from PX4's actuator outputs: ideal actuators (a commanded thrust and torque) have no meaning there".into(),
                ));
        }
        if d.transport != Transport::Iceoryx2 {
            return Err(field("transport", "px4_sim runs over iceoryx2 only".into()));
        }
        let h = d.hil.clone().unwrap_or_default();
        Some(crate::hil::Hil::from_file(&h, scenario, path, field)?)
    } else {
        if d.hil.is_some() {
            return Err(field(
                "hil",
                "a [hil] section without px4_sim in processes".into(),
            ));
        }
        None
    };
    Ok((mavlink, hil))
}

/// `[recorder]`: present exactly when the recorder runs, naming an MCAP file.
pub(super) fn recorder_of(
    d: &DeploymentFile,
    processes: &[Process],
    path: &Path,
    field: Field,
) -> Result<Option<Recorder>, ConfigError> {
    let recorder = match (processes.contains(&Process::Recorder), &d.recorder) {
        (true, Some(r)) => {
            if r.path.trim().is_empty() {
                return Err(field("recorder.path", "empty: name the MCAP file".into()));
            }
            let p = config::relative_to(path, &r.path);
            if p.is_dir() {
                return Err(field(
                    "recorder.path",
                    format!("`{}` is a directory: name the MCAP file", p.display()),
                ));
            }
            Some(Recorder { path: p })
        }
        (true, None) => {
            return Err(field(
                "recorder",
                "recorder is in processes but there is no [recorder] section with its path".into(),
            ))
        }
        (false, Some(_)) => {
            return Err(field(
                "recorder",
                "a [recorder] section without recorder in processes".into(),
            ))
        }
        (false, None) => None,
    };
    Ok(recorder)
}

/// `name` (the file's stem when absent): letters, digits, - and _.
pub(super) fn name_of(
    d: &DeploymentFile,
    path: &Path,
    field: Field,
) -> Result<String, ConfigError> {
    let name = d.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "deployment".into())
    });
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(field(
            "name",
            format!("`{name}`: use letters, digits, - and _ only"),
        ));
    }
    Ok(name)
}

/// `[ground_link]`: endpoint, vehicle id (the deployment's name when absent), rates, the
/// geofence, the Zenoh and TLS files.
pub(super) fn ground_link_of(
    d: &DeploymentFile,
    processes: &[Process],
    name: &str,
    path: &Path,
    field: Field,
) -> Result<GroundLink, ConfigError> {
    let g = &d.ground_link;
    let listen = g
        .listen
        .clone()
        .unwrap_or_else(|| GROUND_LINK_LISTEN.into());
    let endpoint_ok = listen
        .split_once('/')
        .is_some_and(|(proto, addr)| matches!(proto, "tcp" | "tls" | "udp") && addr.contains(':'));
    if !endpoint_ok {
        return Err(field(
            "ground_link.listen",
            format!("`{listen}` is not a Zenoh endpoint such as tcp/127.0.0.1:7447"),
        ));
    }
    let vehicle_id = g.vehicle_id.clone().unwrap_or_else(|| name.to_string());
    if !key_chunk_ok(&vehicle_id) {
        return Err(field(
            "ground_link.vehicle_id",
            format!("`{vehicle_id}`: use letters, digits, - and _ only (it is a key chunk)"),
        ));
    }
    let telemetry_hz = g.telemetry_hz.unwrap_or(50.0);
    if !(telemetry_hz.is_finite() && telemetry_hz > 0.0 && telemetry_hz <= 1000.0) {
        return Err(field(
            "ground_link.telemetry_hz",
            format!("must be in (0, 1000] Hz, got {telemetry_hz}"),
        ));
    }
    if processes.contains(&Process::GroundLink) && d.transport != Transport::Iceoryx2 {
        return Err(field(
            "processes",
            "ground_link reads the stack over iceoryx2: use transport = \"iceoryx2\"".into(),
        ));
    }
    let geofence = g.geofence.unwrap_or_default();
    for (f, v, lo, hi) in [
        ("radius_m", geofence.radius_m, 0.1, 10_000.0),
        ("min_altitude_m", geofence.min_altitude_m, 0.0, 10_000.0),
        ("max_altitude_m", geofence.max_altitude_m, 0.1, 10_000.0),
        ("max_speed_m_s", geofence.max_speed_m_s, 0.01, 100.0),
        ("max_accel_m_s2", geofence.max_accel_m_s2, 0.01, 100.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(field(
                &format!("ground_link.geofence.{f}"),
                format!("must be in [{lo}, {hi}], got {v}"),
            ));
        }
    }
    if geofence.min_altitude_m >= geofence.max_altitude_m {
        return Err(field(
            "ground_link.geofence.min_altitude_m",
            format!(
                "must be below max_altitude_m ({}), got {}",
                geofence.max_altitude_m, geofence.min_altitude_m
            ),
        ));
    }
    // A shipped file (the access control) must be there at load; a secret of the machine
    // that flies (the password dictionary, the TLS key and certificate) only where it flies:
    // resolved here, checked before anything starts (`Deployment::missing_secrets`).
    let secret = |p: &Option<String>| p.as_ref().map(|p| config::relative_to(path, p));
    let existing =
        |f: &str, p: &Option<String>| -> Result<Option<std::path::PathBuf>, ConfigError> {
            match p {
                None => Ok(None),
                Some(p) => {
                    let q = config::relative_to(path, p);
                    if q.is_file() {
                        Ok(Some(q))
                    } else {
                        Err(field(f, format!("{}: no such file", q.display())))
                    }
                }
            }
        };
    let zenoh_config = existing("ground_link.zenoh_config", &g.zenoh_config)?;
    let usrpwd_dictionary = secret(&g.usrpwd_dictionary);
    let tls = match (secret(&g.tls_certificate), secret(&g.tls_private_key)) {
        (Some(c), Some(k)) => Some((c, k)),
        (None, None) => None,
        _ => {
            return Err(field(
                "ground_link.tls_certificate",
                "tls_certificate and tls_private_key go together".into(),
            ))
        }
    };
    if listen.starts_with("tls/") != tls.is_some() {
        return Err(field(
                "ground_link.listen",
                format!("`{listen}`: a tls/ endpoint needs tls_certificate and tls_private_key, and they need a tls/ endpoint"),
            ));
    }
    Ok(GroundLink {
        zenoh_config,
        usrpwd_dictionary,
        tls,
        listen,
        connect: g.connect.clone(),
        vehicle_id,
        telemetry_hz,
        encoding: g.encoding.unwrap_or_default(),
        geofence,
    })
}

/// The deployment's faults join the flight's; each must name a process that runs and a topic
/// that flows in this deployment.
pub(super) fn add_faults(
    d: &DeploymentFile,
    processes: &[Process],
    graph: &Graph,
    scenario: &mut Scenario,
    field: Field,
) -> Result<(), ConfigError> {
    let own = flight::faults::parse(&d.faults, scenario.duration_s)
        .map_err(|e| field(&e.field, e.reason))?;
    let n_flight = scenario.faults.len();
    scenario.faults.extend(own);
    for (i, f) in scenario.faults.iter().enumerate() {
        let at = if i < n_flight {
            format!("flight.faults[{i}]")
        } else {
            format!("faults[{}]", i - n_flight)
        };
        if let Some(p) = f.process() {
            if !processes.contains(&p) {
                return Err(field(
                    &format!("{at}.process"),
                    format!(
                        "`{}` does not run in this deployment ({})",
                        p.name(),
                        d.processes.join(", ")
                    ),
                ));
            }
        }
        if let Some(t) = f.topic() {
            if !graph.produced(t) {
                return Err(field(
                        &format!("{at}.topic"),
                        format!(
                            "`{}` does not flow in this deployment{}",
                            t.name(),
                            match t {
                                Topic::Truth => " (it is the truth estimator's input; this flight fuses sensors)",
                                Topic::Sensors => " (it is a fusing estimator's input; this flight uses the truth estimator)",
                                _ => "",
                            }
                        ),
                    ));
            }
        }
        let plant_side = graph.plant_side();
        if f.topic() == Some(Topic::Actuator) && plant_side != Some(Process::HilBridge) {
            return Err(field(
                    &format!("{at}.topic"),
                    format!(
                        "an `actuator` fault is injected where the built-in plant (hil_bridge) reads it; this deployment's plant side is {}, which reads rate_thrust_sp, so nothing would inject it",
                        plant_side.map_or("none", |p| p.name())
                    ),
                ));
        }
        if f.layer() == flight::faults::Layer::Plant && plant_side != Some(Process::HilBridge) {
            return Err(field(
                &format!("{at}.kind"),
                format!(
                    "a `{}` fault changes the built-in plant; this deployment's plant side is {}",
                    f.name(),
                    plant_side.map_or("none", |p| p.name())
                ),
            ));
        }
    }
    Ok(())
}
