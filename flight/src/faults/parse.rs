//! Reading `[[faults]]`: each entry deserialised as its kind's struct (serde,
//! `deny_unknown_fields`), then checked — times inside the flight, known processes and topics,
//! ranges — with errors naming `faults[i].<field>`.

use super::*;

/// The `[[faults]]` entries as they are written, one struct per kind (`kind` read first): each
/// refuses a field its kind does not take (`deny_unknown_fields`); a field left out is
/// `None`, refused as `missing` where it is required.
mod file {
    use serde::Deserialize;

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Kill {
        pub at_s: Option<f64>,
        pub process: Option<String>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct StopOrHang {
        pub at_s: Option<f64>,
        pub process: Option<String>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Delay {
        pub at_s: Option<f64>,
        pub topic: Option<String>,
        pub latency_ms: Option<f64>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Drop {
        pub at_s: Option<f64>,
        pub topic: Option<String>,
        pub rate: Option<f64>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Corrupt {
        pub at_s: Option<f64>,
        pub topic: Option<String>,
        pub corrupt: Option<String>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Freeze {
        pub at_s: Option<f64>,
        pub topic: Option<String>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct ImuBias {
        pub at_s: Option<f64>,
        pub accel_m_s2: Option<[f64; 3]>,
        pub gyro_rad_s: Option<[f64; 3]>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Gust {
        pub at_s: Option<f64>,
        pub velocity_ned_m_s: Option<[f64; 3]>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct MotorLoss {
        pub at_s: Option<f64>,
        pub rotor: Option<i64>,
        pub thrust_ratio: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct MassStep {
        pub at_s: Option<f64>,
        pub ratio: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct CpuHog {
        pub at_s: Option<f64>,
        pub threads: Option<i64>,
        pub duration_s: Option<f64>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct MemoryPressure {
        pub at_s: Option<f64>,
        pub mib: Option<i64>,
        pub duration_s: Option<f64>,
    }
}

/// One entry's checks, its fields named `faults[i].<field>`.
struct Entry<'a> {
    at: String,
    flight_s: f64,
    table: &'a toml::Table,
}

impl Entry<'_> {
    fn err(&self, name: &str, reason: impl Into<String>) -> FieldError {
        FieldError::new(format!("{}.{name}", self.at), reason)
    }
    /// The entry as its kind's struct (`kind` itself left out), its errors named within it.
    fn typed<T: serde::de::DeserializeOwned>(&self) -> Result<T, FieldError> {
        let mut t = self.table.clone();
        t.remove("kind");
        crate::config::typed_entry(&t).map_err(|e| e.within(&self.at))
    }
    fn req<T>(&self, name: &str, v: Option<T>) -> Result<T, FieldError> {
        v.ok_or_else(|| self.err(name, "missing"))
    }
    fn finite(&self, name: &str, x: Option<f64>) -> Result<f64, FieldError> {
        let x = self.req(name, x)?;
        if !x.is_finite() {
            return Err(self.err(name, format!("must be finite, got {x}")));
        }
        Ok(x)
    }
    fn in_range(&self, name: &str, x: Option<f64>, lo: f64, hi: f64) -> Result<f64, FieldError> {
        let x = self.finite(name, x)?;
        if !(lo..=hi).contains(&x) {
            return Err(self.err(name, format!("must be in [{lo}, {hi}], got {x}")));
        }
        Ok(x)
    }
    /// A vector (zero when left out) of finite components within `[-bound, bound]`.
    fn vec3(&self, name: &str, v: Option<[f64; 3]>, bound: f64) -> Result<[f64; 3], FieldError> {
        let v = v.unwrap_or([0.0; 3]);
        for (i, x) in v.iter().enumerate() {
            let f = format!("{name}[{i}]");
            if !x.is_finite() {
                return Err(self.err(&f, "must be finite"));
            }
            if !(-bound..=bound).contains(x) {
                return Err(self.err(&f, format!("must be in [{}, {bound}], got {x}", -bound)));
            }
        }
        Ok(v)
    }
    /// The fault's time: inside the flight.
    fn at_s(&self, at_s: Option<f64>) -> Result<f64, FieldError> {
        let at_s = self.finite("at_s", at_s)?;
        if !(0.0..self.flight_s).contains(&at_s) {
            return Err(self.err(
                "at_s",
                format!("{at_s} s is outside the flight [0, {}) s", self.flight_s),
            ));
        }
        Ok(at_s)
    }
    /// A duration that must keep the fault inside the flight.
    fn duration(&self, at_s: f64, d: Option<f64>) -> Result<f64, FieldError> {
        let d = self.finite("duration_s", d)?;
        if d <= 0.0 {
            return Err(self.err("duration_s", format!("must be positive, got {d}")));
        }
        if at_s + d > self.flight_s + 1e-9 {
            return Err(self.err(
                "duration_s",
                format!(
                    "the fault would end at {:.3} s, after the flight's {} s",
                    at_s + d,
                    self.flight_s
                ),
            ));
        }
        Ok(d)
    }
    fn process(&self, s: Option<String>) -> Result<Process, FieldError> {
        let s = self.req("process", s)?;
        let names = FAULT_PROCESSES.map(|p| p.name()).join(", ");
        let p = Process::from_name(&s).ok_or_else(|| {
            self.err(
                "process",
                format!("unknown process `{s}` (expected one of {names})"),
            )
        })?;
        if !FAULT_PROCESSES.contains(&p) {
            return Err(self.err(
                "process",
                format!(
                    "`{s}` is the plant side (the simulated world or the link to PX4), not a part of the vehicle's software that fails and restarts (expected one of {names})"
                ),
            ));
        }
        Ok(p)
    }
    fn topic(&self, s: Option<String>) -> Result<Topic, FieldError> {
        let s = self.req("topic", s)?;
        let names = FAULT_TOPICS.map(|t| t.name()).join(", ");
        FAULT_TOPICS
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| {
                self.err(
                    "topic",
                    format!("unknown topic `{s}` (expected one of {names}: the control chain)"),
                )
            })
    }
    fn int(&self, name: &str, v: Option<i64>, lo: i64, hi: i64) -> Result<i64, FieldError> {
        let v = self.req(name, v)?;
        if !(lo..=hi).contains(&v) {
            return Err(self.err(name, format!("must be in [{lo}, {hi}], got {v}")));
        }
        Ok(v)
    }

    /// The entry as a fault of `kind` (one of [`KINDS`]).
    fn fault(&self, kind: &str) -> Result<Fault, FieldError> {
        match kind {
            "kill" | "stop" | "hang" => self.process_fault(kind),
            "delay" | "drop" | "corrupt" | "freeze" => self.topic_fault(kind),
            "imu_bias" | "gust" | "motor_loss" | "mass_step" => self.plant_fault(kind),
            "cpu_hog" | "memory_pressure" => self.load_fault(kind),
            _ => Err(self.err(
                "kind",
                format!(
                    "unknown fault `{kind}` (expected one of {})",
                    KINDS.join(", ")
                ),
            )),
        }
    }

    /// A process fault (kill, stop, hang).
    fn process_fault(&self, kind: &str) -> Result<Fault, FieldError> {
        use file::*;
        let (at_s, kind) = match kind {
            "kill" => {
                let f: Kill = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                (
                    at_s,
                    FaultKind::Kill {
                        process: self.process(f.process)?,
                    },
                )
            }
            "stop" | "hang" => {
                let f: StopOrHang = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let process = self.process(f.process)?;
                if kind == "hang" && !SELF_INJECTING.contains(&process) {
                    return Err(self.err(
                        "process",
                        format!(
                            "a hang is raised by the process itself; {} cannot (one of {})",
                            process.name(),
                            SELF_INJECTING.map(|p| p.name()).join(", ")
                        ),
                    ));
                }
                let duration_s = self.duration(at_s, f.duration_s)?;
                let kind = if kind == "stop" {
                    FaultKind::Stop {
                        process,
                        duration_s,
                    }
                } else {
                    FaultKind::Hang {
                        process,
                        duration_s,
                    }
                };
                (at_s, kind)
            }
            _ => unreachable!("dispatched by kind"),
        };
        Ok(Fault { at_s, kind })
    }

    /// A topic fault (delay, drop, corrupt, freeze).
    fn topic_fault(&self, kind: &str) -> Result<Fault, FieldError> {
        use file::*;
        let (at_s, kind) = match kind {
            "delay" => {
                let f: Delay = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let ms = self.in_range("latency_ms", f.latency_ms, 0.0, MAX_LATENCY_S * 1e3)?;
                if ms <= 0.0 {
                    return Err(self.err("latency_ms", format!("must be positive, got {ms}")));
                }
                let kind = FaultKind::Delay {
                    topic: self.topic(f.topic)?,
                    latency_s: ms * 1e-3,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            "drop" => {
                let f: Drop = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let rate = self.in_range("rate", f.rate, 0.0, 1.0)?;
                let kind = FaultKind::Drop {
                    topic: self.topic(f.topic)?,
                    rate,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            "corrupt" => {
                let f: Corrupt = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let s = self.req("corrupt", f.corrupt)?;
                let how = Corruption::from_name(&s).ok_or_else(|| {
                    self.err(
                        "corrupt",
                        format!(
                            "unknown corruption `{s}` (expected one of {})",
                            Corruption::ALL.map(|c| c.name()).join(", ")
                        ),
                    )
                })?;
                let kind = FaultKind::Corrupt {
                    topic: self.topic(f.topic)?,
                    how,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            "freeze" => {
                let f: Freeze = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let kind = FaultKind::Freeze {
                    topic: self.topic(f.topic)?,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            _ => unreachable!("dispatched by kind"),
        };
        Ok(Fault { at_s, kind })
    }

    /// A fault of the built-in plant (IMU bias, gust, motor loss, mass step).
    fn plant_fault(&self, kind: &str) -> Result<Fault, FieldError> {
        use file::*;
        let (at_s, kind) = match kind {
            "imu_bias" => {
                let f: ImuBias = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let kind = FaultKind::ImuBias {
                    accel_m_s2: self.vec3("accel_m_s2", f.accel_m_s2, 20.0)?,
                    gyro_rad_s: self.vec3("gyro_rad_s", f.gyro_rad_s, 2.0)?,
                };
                (at_s, kind)
            }
            "gust" => {
                let f: Gust = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let kind = FaultKind::Gust {
                    velocity_ned_m_s: self.vec3("velocity_ned_m_s", f.velocity_ned_m_s, 30.0)?,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            "motor_loss" => {
                let f: MotorLoss = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let r = self.req("rotor", f.rotor)?;
                if !(1..=4).contains(&r) {
                    return Err(self.err("rotor", format!("must be 1..4, got {r}")));
                }
                let kind = FaultKind::MotorLoss {
                    rotor: (r - 1) as usize,
                    thrust_ratio: self.in_range("thrust_ratio", f.thrust_ratio, 0.0, 1.0)?,
                };
                (at_s, kind)
            }
            "mass_step" => {
                let f: MassStep = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let ratio = self.in_range("ratio", f.ratio, 0.5, 2.0)?;
                (at_s, FaultKind::MassStep { ratio })
            }
            _ => unreachable!("dispatched by kind"),
        };
        Ok(Fault { at_s, kind })
    }

    /// A load on the machine (CPU hog, memory pressure).
    fn load_fault(&self, kind: &str) -> Result<Fault, FieldError> {
        use file::*;
        let (at_s, kind) = match kind {
            "cpu_hog" => {
                let f: CpuHog = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let threads = self.int("threads", Some(f.threads.unwrap_or(0)), 0, 64)? as usize;
                let kind = FaultKind::CpuHog {
                    threads,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            "memory_pressure" => {
                let f: MemoryPressure = self.typed()?;
                let at_s = self.at_s(f.at_s)?;
                let mib = self.int("mib", f.mib, 1, 65_536)? as u64;
                let kind = FaultKind::MemoryPressure {
                    mib,
                    duration_s: self.duration(at_s, f.duration_s)?,
                };
                (at_s, kind)
            }
            _ => unreachable!("dispatched by kind"),
        };
        Ok(Fault { at_s, kind })
    }
}

/// Parse and check `[[faults]]` entries of a flight of `flight_s` seconds, in the order given
/// (each entry's field path starts with `faults[i]`).
pub fn parse(entries: &[toml::Table], flight_s: f64) -> Result<Vec<Fault>, FieldError> {
    let mut out = Vec::with_capacity(entries.len());
    for (i, table) in entries.iter().enumerate() {
        let e = Entry {
            at: format!("faults[{i}]"),
            flight_s,
            table,
        };
        let kind = match table.get("kind") {
            None => return Err(e.err("kind", "missing")),
            Some(toml::Value::String(s)) => s.as_str(),
            Some(_) => return Err(e.err("kind", "must be a string")),
        };
        out.push(e.fault(kind)?);
    }
    Ok(out)
}
