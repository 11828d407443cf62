//! `quadstack config`: the configuration files' keys from their types.
//!
//! - `config schema scenario|deployment`: the file's JSON Schema (schemars, from the types the
//!   loaders deserialise: every key, its type, default and doc comment), for editors
//!   (taplo / Even Better TOML take a JSON Schema) and tools.
//! - `config reference`: the same as Markdown tables (docs/reference/config.md is this
//!   command's output), with each number's accepted range found by asking the loader: the key
//!   set to a value far out of range each way, in an otherwise valid file, and the refusal
//!   quoted — so the range is the validator's, not a copy of it.
//! - `config check FILE...`: load each file as the commands do (a scenario, a deployment, a
//!   sweep campaign, a chaos campaign or a vehicle, told apart by their keys) and say `ok` or why not.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Result};
use serde_json::Value;

/// The two file kinds with a schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Scenario,
    Deployment,
}

impl Kind {
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "scenario" => Ok(Kind::Scenario),
            "deployment" => Ok(Kind::Deployment),
            _ => bail!("`{s}`: expected scenario or deployment"),
        }
    }
}

/// The file kind's JSON Schema.
pub fn schema(kind: Kind) -> Value {
    match kind {
        Kind::Scenario => flight::scenario::file_schema(),
        Kind::Deployment => runtime::deployment::file_schema(),
    }
}

/// One key of a file.
struct Row {
    /// `plant.motor_lag_ratio`, `trajectory.radius_m (kind = "circular")`.
    key: String,
    /// The TOML path the probes set (`plant.motor_lag_ratio`), and the trajectory kind.
    path: Vec<String>,
    kind: Option<String>,
    ty: String,
    default: String,
    doc: String,
    numeric: Option<Numeric>,
    /// The table's other required numbers, filled in (with 1) when the key is probed.
    siblings: Vec<(String, Numeric)>,
}

impl Row {
    /// A row that names a table (or a trajectory kind), not a value: nothing to probe.
    fn header(
        key: String,
        path: &[String],
        kind: Option<&str>,
        ty: String,
        default: &str,
        doc: String,
    ) -> Self {
        Row {
            key,
            path: path.to_vec(),
            kind: kind.map(String::from),
            ty,
            default: default.into(),
            doc,
            numeric: None,
            siblings: Vec::new(),
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Numeric {
    Float,
    Integer,
    Vector3,
}

fn resolve<'a>(root: &'a Value, v: &'a Value) -> &'a Value {
    let r = v
        .get("$ref")
        .or_else(|| {
            // `Option<T>`: anyOf [{$ref}, {type: null}].
            v.get("anyOf")?
                .as_array()?
                .iter()
                .find(|x| x.get("$ref").is_some())?
                .get("$ref")
        })
        .and_then(Value::as_str);
    match r.and_then(|r| r.strip_prefix("#/$defs/")) {
        Some(name) => root
            .get("$defs")
            .and_then(|d| d.get(name))
            .map_or(v, |d| resolve(root, d)),
        None => v,
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn toml_of(v: &Value) -> String {
    match v {
        Value::String(s) => format!("\"{s}\""),
        Value::Array(a) => format!("[{}]", a.iter().map(toml_of).collect::<Vec<_>>().join(", ")),
        Value::Object(o) if o.is_empty() => "{}".into(),
        Value::Null => "unset".into(),
        other => other.to_string(),
    }
}

/// The type as a user writes it, and whether the probes can try numbers on it.
fn type_of(root: &Value, v: &Value) -> (String, Option<Numeric>) {
    let r = resolve(root, v);
    let optional = v.get("anyOf").and_then(Value::as_array).is_some_and(|a| {
        a.iter()
            .any(|x| x.get("type") == Some(&Value::from("null")))
    }) || r
        .get("type")
        .and_then(Value::as_array)
        .is_some_and(|a| a.contains(&Value::from("null")));
    let ty = |t: &str| {
        r.get("type").and_then(|x| match x {
            Value::String(s) => Some(s == t),
            Value::Array(a) => Some(a.contains(&Value::from(t))),
            _ => None,
        }) == Some(true)
    };
    if let Some(vals) = r
        .get("oneOf")
        .and_then(Value::as_array)
        .filter(|a| a.iter().all(|x| x.get("const").is_some()))
    {
        let names: Vec<String> = vals
            .iter()
            .filter_map(|x| x.get("const").map(toml_of))
            .collect();
        return (format!("one of {}", names.join(", ")), None);
    }
    if let Some(vals) = r.get("enum").and_then(Value::as_array) {
        let names: Vec<String> = vals.iter().map(toml_of).collect();
        return (format!("one of {}", names.join(", ")), None);
    }
    let (name, n) = if ty("number") {
        ("number".to_string(), Some(Numeric::Float))
    } else if ty("integer") {
        let unsigned = r
            .get("format")
            .and_then(Value::as_str)
            .is_some_and(|f| f.starts_with('u'));
        (
            if unsigned {
                "integer ≥ 0".to_string()
            } else {
                "integer".to_string()
            },
            Some(Numeric::Integer),
        )
    } else if ty("boolean") {
        ("true / false".into(), None)
    } else if ty("string") {
        ("string".into(), None)
    } else if ty("array") {
        let items = r
            .get("items")
            .map(|i| type_of(root, i).0)
            .unwrap_or_default();
        if r.get("minItems") == Some(&Value::from(3)) && r.get("maxItems") == Some(&Value::from(3))
        {
            (format!("[{items}; 3]"), Some(Numeric::Vector3))
        } else {
            (format!("array of {items}"), None)
        }
    } else if r.get("additionalProperties").is_some_and(Value::is_object) {
        let items = type_of(root, &r["additionalProperties"]).0;
        (format!("table of name = {items}"), None)
    } else if ty("object") {
        ("table".into(), None)
    } else {
        ("any".into(), None)
    };
    if optional {
        (format!("{name} (optional)"), n)
    } else {
        (name, n)
    }
}

/// What the names of a table of tables are (`scheduling` is keyed by process).
fn name_hint(key: &str) -> &'static str {
    match key {
        "scheduling" => "process",
        _ => "name",
    }
}

/// Every key under `node` (a table's schema), depth first.
fn rows(root: &Value, node: &Value, path: &[String], kind: Option<&str>, out: &mut Vec<Row>) {
    let node = resolve(root, node);
    let Some(props) = node.get("properties").and_then(Value::as_object) else {
        return;
    };
    let required: Vec<&str> = node
        .get("required")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for (k, v) in props {
        if k == "kind" && kind.is_some() {
            continue;
        }
        let mut p = path.to_vec();
        p.push(k.clone());
        let r = resolve(root, v);
        let doc = one_line(
            v.get("description")
                .or_else(|| r.get("description"))
                .and_then(Value::as_str)
                .unwrap_or(""),
        );
        let key = |p: &[String]| match kind {
            Some(kd) => format!("{} (kind = \"{kd}\")", p.join(".")),
            None => p.join("."),
        };
        // A tagged enum of tables (the trajectory): each kind's keys.
        if let Some(variants) = r
            .get("oneOf")
            .and_then(Value::as_array)
            .filter(|a| a.iter().any(|x| x.get("properties").is_some()))
        {
            let kinds: Vec<String> = variants
                .iter()
                .filter_map(|x| x.pointer("/properties/kind/const").map(toml_of))
                .collect();
            out.push(Row::header(
                key(&p),
                &p,
                None,
                format!("table with `kind` = {}", kinds.join(", ")),
                if required.contains(&k.as_str()) {
                    "required"
                } else {
                    "-"
                },
                doc,
            ));
            for x in variants {
                let kd = x
                    .pointer("/properties/kind/const")
                    .and_then(Value::as_str)
                    .unwrap_or("?");
                let d = one_line(x.get("description").and_then(Value::as_str).unwrap_or(""));
                out.push(Row::header(
                    format!("{} (kind = \"{kd}\")", p.join(".")),
                    &p,
                    Some(kd),
                    "table".into(),
                    "-",
                    d,
                ));
                rows(root, x, &p, Some(kd), out);
            }
            continue;
        }
        // A table of named tables (`[scheduling.<process>]`): the inner table's keys.
        if let Some(inner) = r
            .get("additionalProperties")
            .filter(|a| resolve(root, a).get("properties").is_some())
        {
            out.push(Row::header(
                format!("[{}.<{}>]", key(&p), name_hint(k)),
                &p,
                kind,
                "tables by name".into(),
                "-",
                doc,
            ));
            let mut q = p.clone();
            q.push(format!("<{}>", name_hint(k)));
            rows(root, inner, &q, kind, out);
            continue;
        }
        if r.get("properties").is_some() {
            let (ty, _) = type_of(root, v);
            out.push(Row::header(
                format!("[{}]", key(&p)),
                &p,
                kind,
                ty,
                "-",
                doc,
            ));
            rows(root, r, &p, kind, out);
            continue;
        }
        let (ty, numeric) = type_of(root, v);
        let default = if required.contains(&k.as_str()) {
            "required".to_string()
        } else {
            v.get("default")
                .or_else(|| r.get("default"))
                .map_or("-".to_string(), toml_of)
        };
        let siblings = required
            .iter()
            .filter(|r| **r != k.as_str())
            .filter_map(|r| {
                let n = type_of(root, props.get(*r)?).1?;
                matches!(n, Numeric::Float | Numeric::Integer).then(|| (r.to_string(), n))
            })
            .collect();
        out.push(Row {
            key: key(&p),
            path: p,
            kind: kind.map(String::from),
            ty,
            default,
            doc,
            numeric,
            siblings,
        });
    }
}

/// A file of `kind` with the key at `path` set to `value` (TOML), otherwise minimal and
/// valid; `None` where no minimal file is known for that section.
fn probe_text(kind: Kind, row: &Row, value: &str) -> Option<String> {
    let set = |base: &str, path: &[String], traj_kind: Option<&str>| -> Option<String> {
        let mut doc: toml::Table = toml::from_str(base).ok()?;
        let v: toml::Value = toml::from_str::<toml::Table>(&format!("x = {value}"))
            .ok()?
            .remove("x")?;
        let mut t = &mut doc;
        for (i, k) in path.iter().enumerate() {
            let k = &if k == "<process>" {
                "position_control".to_string()
            } else {
                k.clone()
            };
            if i + 1 == path.len() {
                t.insert(k.clone(), v.clone());
                for (sib, n) in &row.siblings {
                    let one = match n {
                        Numeric::Integer => toml::Value::Integer(1),
                        _ => toml::Value::Float(1.0),
                    };
                    t.entry(sib.clone()).or_insert(one);
                }
            } else {
                let e = t
                    .entry(k.clone())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if let (Some(kd), "trajectory") = (traj_kind, k.as_str()) {
                    *e = toml::Value::Table(toml::Table::from_iter([(
                        "kind".to_string(),
                        toml::Value::String(kd.into()),
                    )]));
                }
                t = e.as_table_mut()?;
            }
        }
        toml::to_string(&doc).ok()
    };
    const FLIGHT: &str = "law = \"PID\"\ntrajectory = { kind = \"hover\" }\n";
    match kind {
        Kind::Scenario => set(FLIGHT, &row.path, row.kind.as_deref()),
        Kind::Deployment => {
            let section = row.path.first().map(String::as_str)?;
            let base = match section {
                "flight" => return None,
                // A link to PX4 loads with its rate loop stated (CASCADE's gains keep the
                // margins in the shipped bound's loop).
                "mavlink" => "mode = \"realtime\"\nprocesses = [\"position_control\", \"attitude_control\", \"mavlink_bridge\"]\n[mavlink]\nconnection = \"udpin:0.0.0.0:14540\"\n[flight]\nlaw = \"CASCADE\"\ntrajectory = { kind = \"hover\" }\npx4_rate_loop_bound = { delay_s = 0.05, tau_s = 0.07 }\n".to_string(),
                "hil" => "mode = \"lockstep\"\nprocesses = [\"px4_sim\"]\n[hil]\noffboard = \"udpin:0.0.0.0:14540\"\n[flight]\nlaw = \"PID\"\ntrajectory = { kind = \"hover\" }\n".to_string(),
                _ => "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\"]\n[flight]\nlaw = \"PID\"\ntrajectory = { kind = \"hover\" }\n".to_string(),
            };
            set(&base, &row.path, None)
        }
    }
}

/// The loader's refusal of `text`, if it refuses a value (a file it cannot parse, a type
/// mismatch or a missing sibling, is not an answer about the value: `Ok`).
fn refusal(kind: Kind, text: &str, key: &str, table: &str) -> Option<String> {
    let path = Path::new("probe.toml");
    let r = match kind {
        Kind::Scenario => flight::scenario::Scenario::from_toml_str(text, path).map(|_| ()),
        Kind::Deployment => runtime::deployment::Deployment::from_toml_str(text, path).map(|_| ()),
    };
    match r {
        // The probed key's own refusal (the field names it, as `plant.motor_lag_ratio` or
        // `mavlink.link_timeout_s`), not another field's.
        Err(flight::config::ConfigError::Field { field, reason, .. })
            if field.rsplit('.').next() == Some(key) || (!table.is_empty() && field == table) =>
        {
            Some(reason)
        }
        _ => None,
    }
}

/// What the loader says of the key set far out of range each way (`-`: it takes both).
fn range_of(kind: Kind, row: &Row) -> String {
    let Some(n) = row.numeric else {
        return String::new();
    };
    let (lo, hi) = match n {
        Numeric::Float => ("-1e9".to_string(), "1e9".to_string()),
        Numeric::Integer if row.ty.starts_with("integer ≥ 0") => {
            ("0".to_string(), "1000000000".to_string())
        }
        Numeric::Integer => ("-1".to_string(), "1000000000".to_string()),
        Numeric::Vector3 => (
            "[-1e9, -1e9, -1e9]".to_string(),
            "[1e9, 1e9, 1e9]".to_string(),
        ),
    };
    let mut said: Vec<String> = Vec::new();
    for v in [lo, hi] {
        let Some(text) = probe_text(kind, row, &v) else {
            return String::new();
        };
        let key = row.path.last().map(String::as_str).unwrap_or("");
        let table = row.path[..row.path.len().saturating_sub(1)].join(".");
        if let Some(why) = refusal(kind, &text, key, &table) {
            // The refusal without the value it quotes.
            let why = why
                .split(", got ")
                .next()
                .unwrap_or(&why)
                .trim_end_matches(|c: char| c == ',' || c.is_whitespace())
                .to_string();
            if !said.contains(&why) {
                said.push(why);
            }
        }
    }
    if said.is_empty() {
        "any".into()
    } else {
        said.join("; ")
    }
}

fn esc(s: &str) -> String {
    s.replace('|', "\\|")
}

fn table(kind: Kind) -> String {
    let root = schema(kind);
    let mut out = Vec::new();
    rows(&root, &root, &[], None, &mut out);
    let mut s = String::from(
        "| key | type | default | accepted (the loader's refusal beyond) | what it is |\n|---|---|---|---|---|\n",
    );
    for r in &out {
        if kind == Kind::Deployment
            && r.path.first().is_some_and(|p| p == "flight")
            && r.path.len() > 1
        {
            continue;
        }
        let range = range_of(kind, r);
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} | {} |",
            esc(&r.key),
            esc(&r.ty),
            esc(&if r.default == "-" || r.default == "required" {
                r.default.clone()
            } else {
                format!("`{}`", r.default)
            }),
            esc(&range),
            esc(&r.doc)
        );
    }
    s
}

/// docs/reference/config.md.
pub fn reference() -> String {
    let mut s = String::from(
        "# Configuration keys\n\n\
         Every key of a scenario file (`quadstack sim --scenario`, and a deployment's `[flight]`) and \
         of a deployment file (`quadstack up --deployment`), from the types the loaders read: \
         `quadstack config reference` prints this page, `quadstack config schema scenario|deployment` \
         the JSON Schema it comes from (for an editor), `quadstack config check FILE` loads a file as \
         the commands do. The accepted column is the loader's own answer to the key set far out of \
         range each way in an otherwise valid file (`any`: it took both; empty: not a number, or a \
         section this page cannot probe alone). Units are in the names and the descriptions \
         (`_m`, `_s`, `_hz`, `[m/s]`). The keys of `[[faults]]` are on [the faults page](../faults.md), \
         of `[[changes]]` on [the simulation page](../research/simulate.md), the gains of each law \
         in `configs/gains/position.toml`.\n\n## Scenario\n\n",
    );
    s.push_str(&table(Kind::Scenario));
    s.push_str("\n## Deployment\n\n`[flight]` is a scenario (above).\n\n");
    s.push_str(&table(Kind::Deployment));
    s.push_str(
        "\n## Topics\n\nWhat the processes exchange on board, from the process table \
         (`shared_types::processes`): a deployment starts only if every topic one of its \
         processes needs has a producer among them. The supervisor also writes `gains`, \
         `control_law` and `trajectory` (a scenario's scripted changes). The ground link's Zenoh keys \
         (`quadstack/<vehicle_id>/telemetry/...`, `gains/...`, `law`, `trajectory`, PX4 commands) \
         are on [the ground-station page](../ground-station.md); the recorder's channels \
         (one per topic) on [the recorder page](../recorder.md).\n\n",
    );
    s.push_str(&topics());
    s
}

/// The on-board topics from the process table (`shared_types::processes`): each topic's
/// iceoryx2 service, how it travels, who writes and who reads it, and when.
pub fn topics() -> String {
    use shared_types::{Delivery, When, PROCESS_TABLE};
    let mut topics: Vec<shared_types::Topic> = PROCESS_TABLE
        .iter()
        .flat_map(|k| k.inputs.iter().chain(k.outputs.iter()).map(|u| u.topic))
        .collect();
    topics.sort();
    topics.dedup();
    let when = |w: When| match w {
        When::Always => "",
        When::TruthEstimator => " (truth estimator)",
        When::FusingEstimator => " (fusing estimator)",
        When::IfProduced => " (if produced)",
        When::Monitoring => " (monitor)",
    };
    let who = |t: shared_types::Topic, out: bool| -> String {
        let v: Vec<String> = PROCESS_TABLE
            .iter()
            .flat_map(|k| {
                let list = if out { k.outputs } else { k.inputs };
                list.iter()
                    .filter(move |u| u.topic == t)
                    .map(move |u| format!("{}{}", k.name, when(u.when)))
            })
            .collect();
        match (v.is_empty(), t, out) {
            (true, shared_types::Topic::Health, true) => "every process".into(),
            (true, ..) => "-".into(),
            _ => v.join(", "),
        }
    };
    let mut s = String::from(
        "| topic | iceoryx2 service | delivery | written by | read by |\n|---|---|---|---|---|\n",
    );
    for t in topics {
        let _ = writeln!(
            s,
            "| `{}` | `quadstack/<instance>/{}` | {} | {} | {} |",
            t.name(),
            t.name(),
            match t.delivery() {
                Delivery::Newest => {
                    if t.is_chain() {
                        "newest value (blackboard); UDP or Zenoh with `transport`"
                    } else {
                        "newest value (blackboard)"
                    }
                }
                Delivery::Queued => "every sample (publish-subscribe)",
            },
            who(t, true),
            who(t, false)
        );
    }
    s
}

/// Load `path` as the commands do; the line to print.
pub fn check(path: &Path) -> Result<String> {
    let text = flight::config::read(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let doc: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: not TOML: {e}", path.display()))?;
    let has = |k: &str| doc.contains_key(k);
    if has("processes") || has("mode") {
        let d = runtime::deployment::Deployment::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(m) = d.missing_secrets().first() {
            return Ok(format!(
                "{}: ok, a deployment (processes: {}; {} on {}); `up` would start nothing here: {m}",
                path.display(),
                d.processes.len(),
                d.scenario.law.kind().name(),
                d.scenario.trajectory.name()
            ));
        }
        return Ok(format!(
            "{}: ok, a deployment (processes: {}; {} on {})",
            path.display(),
            d.processes.len(),
            d.scenario.law.kind().name(),
            d.scenario.trajectory.name()
        ));
    }
    if has("mass_kg") {
        let v = crate::config::load_vehicle(&path.display().to_string())?;
        return Ok(format!(
            "{}: ok, a vehicle ({}, {} kg)",
            path.display(),
            v.name,
            v.mass_kg
        ));
    }
    if has("cases") {
        let c = crate::chaos::Campaign::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        return Ok(format!(
            "{}: ok, a chaos campaign ({} cases)",
            path.display(),
            c.cases.len()
        ));
    }
    if has("draws_per_law") {
        let c = crate::sweep::campaign::Campaign::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        return Ok(format!(
            "{}: ok, a sweep campaign ({} draws per law, {} laws)",
            path.display(),
            c.draws_per_law,
            c.laws.len()
        ));
    }
    let s = flight::scenario::Scenario::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(format!(
        "{}: ok, a scenario ({} on {}, {} s)",
        path.display(),
        s.law.kind().name(),
        s.trajectory.name(),
        s.duration_s
    ))
}
