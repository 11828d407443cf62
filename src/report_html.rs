//! `quadstack report INPUT --out DIR`: one self-contained HTML file (`DIR/report.html`, every
//! figure inline as a PNG data URI, also written beside it in `DIR/figures/`) from
//!
//! - a compare JSON (`compare --json`, `results.json`): the thesis-style tables with the
//!   thesis's numbers beside ours, the findings (HOLDS / DIFFERS), the chattering measure;
//! - a compare output folder (`compare --out`): the same, and the figures from its 100 Hz
//!   series (`runs/*.csv`): position error per axis (the thesis's Figs. 3, 4, 7), thrust and
//!   rate reference (Figs. 5, 6), the adaptive mass step (Fig. 8), the path against the
//!   reference from above and in 3-D;
//! - a recorded flight (`.mcap` from `sim --record` or `up --record`): the flight judged
//!   again from the log (the estimate on `/state` against the reference on `/reference`,
//!   effort and chattering from `/rate_thrust_sp`) and its figures.
//!
//! - a `chaos --out` folder: the chaos campaign's report ([`crate::report_chaos`]).
//!
//! Bad input is refused with the reason: a folder without `results.json`, JSON that is not a
//! compare document, a truncated or foreign MCAP file.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use base64::Engine as _;
use flight::judge::{Recording, RunResult, Sample, Segment};
use flight::metrics::{EffortAccumulator, Tracking};
use nalgebra::Vector3;
use plotters::prelude::*;
use serde_json::Value;

use crate::plots::{ensure_font, PALETTE};

/// A run and its time series, when there is one.
struct Run {
    result: RunResult,
    series: Option<Recording>,
}

/// What the report is made of.
struct Input {
    title: String,
    runs: Vec<Run>,
    findings: Vec<Value>,
    others: Vec<(String, RunResult)>,
    /// A recorded flight's metadata (`quadstack`), and how its log was written.
    flight: Option<BTreeMap<String, String>>,
    notes: Vec<String>,
}

/// Write the report; returns the HTML file's path.
pub fn report(input: &Path, out: &Path) -> Result<PathBuf> {
    if input.is_dir() && crate::report_chaos::is_chaos_folder(input) {
        return crate::report_chaos::report(input, out);
    }
    let inp = load(input)?;
    std::fs::create_dir_all(out.join("figures"))
        .with_context(|| format!("{}: cannot create", out.display()))?;
    let figures = figures(&inp, &out.join("figures"))?;
    let html = render(&inp, &figures)?;
    let file = out.join("report.html");
    std::fs::write(&file, html).with_context(|| format!("{}: cannot write", file.display()))?;
    Ok(file)
}

fn load(input: &Path) -> Result<Input> {
    if input.is_dir() {
        let json = input.join("results.json");
        if !json.is_file() {
            bail!(
                "{}: a folder without results.json or chaos.json: neither a `compare --out` nor a `chaos --out` folder",
                input.display()
            );
        }
        let mut inp = load_json(&json)?;
        for r in inp.runs.iter_mut() {
            let csv = input.join("runs").join(format!(
                "{}_{}_{}.csv",
                r.result.trajectory,
                r.result.condition,
                r.result.law.name()
            ));
            if csv.is_file() {
                r.series = Some(read_csv(&csv)?);
            }
        }
        inp.title = format!("quadstack compare: {}", input.display());
        return Ok(inp);
    }
    let bytes =
        std::fs::read(input).with_context(|| format!("{}: cannot read", input.display()))?;
    if bytes.starts_with(b"\x89MCAP") {
        return load_mcap(input);
    }
    if bytes.first().is_some_and(|b| *b == b'{') {
        return load_json(input);
    }
    bail!(
        "{}: neither a compare JSON, a `compare --out` folder nor a recorded flight (MCAP)",
        input.display()
    )
}

fn load_json(path: &Path) -> Result<Input> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let v: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not JSON (truncated?)", path.display()))?;
    let runs = v
        .get("runs")
        .ok_or_else(|| anyhow!("{}: no `runs`: not a compare or sim JSON", path.display()))?;
    let runs: Vec<RunResult> = serde_json::from_value(runs.clone())
        .with_context(|| format!("{}: `runs` is not a list of runs", path.display()))?;
    if runs.is_empty() {
        bail!("{}: `runs` is empty: nothing to report", path.display());
    }
    let findings = v
        .get("findings")
        .and_then(Value::as_array)
        .cloned()
        .unwrap_or_default();
    let others = v
        .get("others")
        .and_then(Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|o| {
                    let c = o.get("controller")?.as_str()?.to_string();
                    let r: RunResult = serde_json::from_value(o.get("run")?.clone()).ok()?;
                    Some((c, r))
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(Input {
        title: format!("quadstack: {}", path.display()),
        runs: runs
            .into_iter()
            .map(|result| Run {
                result,
                series: None,
            })
            .collect(),
        findings,
        others,
        flight: None,
        notes: Vec::new(),
    })
}

/// The CSV series of `compare --out` / `sim --out` (`Recording::write_csv`).
fn read_csv(path: &Path) -> Result<Recording> {
    let mut rd =
        csv::Reader::from_path(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut samples = Vec::new();
    for (i, rec) in rd.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: row {}", path.display(), i + 2))?;
        let f = |j: usize| -> Result<f64> {
            rec.get(j)
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| {
                    anyhow!(
                        "{}: row {}, column {}: not a number",
                        path.display(),
                        i + 2,
                        j + 1
                    )
                })
        };
        samples.push(Sample {
            t: f(0)?,
            p: Vector3::new(f(1)?, f(2)?, f(3)?),
            p_d: Vector3::new(f(4)?, f(5)?, f(6)?),
            thrust_n: f(10)?,
            omega_d: Vector3::new(f(11)?, f(12)?, f(13)?),
            mass_estimate_kg: f(14)?,
        });
    }
    Ok(Recording { samples })
}

pub(crate) fn arr3(v: &Value, key: &str) -> Option<Vector3<f64>> {
    let a = v.get(key)?.as_array()?;
    Some(Vector3::new(
        a.first()?.as_f64()?,
        a.get(1)?.as_f64()?,
        a.get(2)?.as_f64()?,
    ))
}

/// A recorded flight, judged again from its log.
fn load_mcap(path: &Path) -> Result<Input> {
    let f = recorder::read(path)?;
    let meta = f.metadata.get("quadstack").cloned().unwrap_or_default();
    let get = |k: &str| meta.get(k).cloned().unwrap_or_else(|| "?".into());
    let law = position_control::LawKind::parse(&get("law"))
        .with_context(|| format!("{}: the log's metadata", path.display()))?;
    let l = position_control::Trajectory::by_name(&get("trajectory"))
        .map_or(1.0, |t| t.characteristic_length_m());
    let segments = reference_segments(&f, path)?;
    let mut tracking = Tracking::new(l);
    let mut samples = Vec::new();
    let mut seg = 0;
    let mut next_sample = 0.0;
    // The rate setpoints and the mass estimate, looked up by time.
    let rates: Vec<(f64, f64, Vector3<f64>)> = f
        .messages("/rate_thrust_sp")
        .iter()
        .filter_map(|(t, m)| {
            Some((
                *t as f64 * 1e-9,
                m.get("thrust_n")?.as_f64()?,
                arr3(m, "rates_frd_rad_s")?,
            ))
        })
        .collect();
    let masses: Vec<(f64, f64)> = f
        .messages("/thrust_vector_sp")
        .iter()
        .filter_map(|(t, m)| Some((*t as f64 * 1e-9, m.get("mass_estimate_kg")?.as_f64()?)))
        .collect();
    let (mut ri, mut mi) = (0, 0);
    let mut t_end = 0.0;
    for (t_ns, m) in f.messages("/state") {
        let t = *t_ns as f64 * 1e-9;
        while seg + 1 < segments.len() && segments[seg + 1].0 <= t {
            seg += 1;
        }
        let Some(p) = arr3(m, "p_ned_m") else {
            continue;
        };
        let p_d = segments[seg].1.sample(t).p;
        tracking.push(t, &(p - p_d));
        t_end = t;
        if t + 1e-9 >= next_sample {
            next_sample = t + 0.01;
            while ri + 1 < rates.len() && rates[ri + 1].0 <= t {
                ri += 1;
            }
            while mi + 1 < masses.len() && masses[mi + 1].0 <= t {
                mi += 1;
            }
            let (thrust_n, omega_d) = rates
                .get(ri)
                .map_or((0.0, Vector3::zeros()), |r| (r.1, r.2));
            samples.push(Sample {
                t,
                p,
                p_d,
                thrust_n,
                omega_d,
                mass_estimate_kg: masses.get(mi).map_or(0.0, |m| m.1),
            });
        }
    }
    let mut effort = EffortAccumulator::default();
    for w in rates.windows(2) {
        effort.push(w[1].0, w[1].0 - w[0].0, w[1].1, &w[1].2);
    }
    let metrics = tracking.finish();
    let missed: u64 = missed_samples(&f).values().sum();
    let result = RunResult {
        law,
        trajectory: get("trajectory"),
        condition: get("condition"),
        vehicle: get("vehicle"),
        duration_s: t_end,
        st_sum_s: metrics.st_sum(),
        metrics,
        effort: effort.finish(),
        steady_offset_m: [0.0; 3],
        mass_step: None,
        diverged: false,
        estimation: None,
    };
    let mut notes = vec![format!(
        "Judged again from the log: the estimate on /state ({} messages) against the reference on /reference; effort and chattering from /rate_thrust_sp ({} messages).",
        f.messages("/state").len(),
        rates.len()
    )];
    if missed > 0 {
        notes.push(format!(
            "The recorder missed {missed} samples of this flight (its `recorder` metadata lists them per channel): the figures below are from the samples it has."
        ));
    }
    Ok(Input {
        title: format!("quadstack flight: {}", path.display()),
        runs: vec![Run {
            result,
            series: Some(Recording { samples }),
        }],
        findings: Vec::new(),
        others: Vec::new(),
        flight: Some(meta),
        notes,
    })
}

/// The samples the recorder missed, per channel (its `recorder` metadata's `missed /topic`
/// entries; the channels it missed none of left out).
pub(crate) fn missed_samples(f: &recorder::Flight) -> BTreeMap<String, u64> {
    f.metadata
        .get("recorder")
        .map(|r| {
            r.iter()
                .filter_map(|(k, v)| {
                    let ch = k.strip_prefix("missed ")?;
                    let n = v.parse::<u64>().ok().filter(|n| *n > 0)?;
                    Some((ch.to_string(), n))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// A recorded flight's reference segments, in order, with their start times [s]: refused when
/// a `/reference` message is not one, or when there is none.
pub(crate) fn reference_segments(f: &recorder::Flight, path: &Path) -> Result<Vec<(f64, Segment)>> {
    let mut segments: Vec<(f64, Segment)> = Vec::new();
    for (_, m) in f.messages("/reference") {
        let msg: shared_types::ReferenceSegment = serde_json::from_value(with_padding(m))
            .with_context(|| {
                format!(
                    "{}: a /reference message that is not a ReferenceSegment",
                    path.display()
                )
            })?;
        if let Some(s) = runtime::convert::segment_of(&msg) {
            segments.push((msg.timestamp_ns as f64 * 1e-9, s));
        }
    }
    if segments.is_empty() {
        bail!(
            "{}: no /reference message: the flight's reference is unknown",
            path.display()
        );
    }
    Ok(segments)
}

/// A channel's JSON back into the message: the padding fields the log leaves out, zeroed.
fn with_padding(m: &Value) -> Value {
    let mut m = m.clone();
    if let Value::Object(o) = &mut m {
        o.remove("timestamp");
        for t in ["trajectory", "from_trajectory"] {
            if let Some(Value::Object(s)) = o.get_mut(t) {
                s.insert("_pad".into(), Value::from(0));
            }
        }
    }
    m
}

/// A figure: its title and PNG file.
struct Figure {
    title: String,
    file: PathBuf,
}

fn figures(inp: &Input, dir: &Path) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    let mut groups: BTreeMap<(String, String), Vec<(&RunResult, &Recording)>> = BTreeMap::new();
    for r in &inp.runs {
        if let Some(s) = &r.series {
            groups
                .entry((r.result.trajectory.clone(), r.result.condition.clone()))
                .or_default()
                .push((&r.result, s));
        }
    }
    for ((t, c), runs) in &groups {
        let written = crate::plots::write_group(dir, t, c, runs)
            .map_err(|e| anyhow!("plotting {t}/{c}: {e}"))?;
        for name in written {
            out.push(Figure {
                title: caption(&name),
                file: dir.join(name),
            });
        }
        let name = format!("path_{t}_{c}.png");
        path_from_above(
            &dir.join(&name),
            &format!("Path from above, {t}, {c}"),
            runs,
        )
        .map_err(|e| anyhow!("plotting {name}: {e}"))?;
        out.push(Figure {
            title: format!("Path against the reference from above (north, east), {t}, {c}"),
            file: dir.join(name),
        });
        let name = format!("path3d_{t}_{c}.png");
        path_3d(&dir.join(&name), &format!("Path in 3-D, {t}, {c}"), runs)
            .map_err(|e| anyhow!("plotting {name}: {e}"))?;
        out.push(Figure {
            title: format!("Path against the reference in 3-D (north, east, up), {t}, {c}"),
            file: dir.join(name),
        });
    }
    if inp.runs.len() > 1 {
        let name = "chattering.png";
        chattering(&dir.join(name), &inp.runs).map_err(|e| anyhow!("plotting {name}: {e}"))?;
        out.push(Figure {
            title: "Chattering: RMS of the high-passed body-rate reference per run".into(),
            file: dir.join(name),
        });
    }
    Ok(out)
}

fn caption(name: &str) -> String {
    let stem = name.trim_end_matches(".png");
    let (kind, rest) = stem.split_once('_').unwrap_or((stem, ""));
    let what = match kind {
        "errors" => "Position error per axis (the thesis's Figs. 3, 4, 7)",
        "actuation" => "Thrust and body-rate reference (the thesis's Figs. 5, 6)",
        "mass" => "Adaptive mass step: altitude error and mass estimate (the thesis's Fig. 8)",
        _ => kind,
    };
    format!(
        "{what}, {}",
        rest.replace("estimate_", "").replace('_', ", ")
    )
}

pub(crate) type Plot = std::result::Result<(), Box<dyn std::error::Error>>;

fn bounds(
    runs: &[(&RunResult, &Recording)],
    f: impl Fn(&Sample) -> [f64; 2],
) -> ([f64; 2], [f64; 2]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for (_, r) in runs {
        for s in &r.samples {
            for (i, v) in f(s).into_iter().enumerate() {
                if v.is_finite() {
                    lo[i] = lo[i].min(v);
                    hi[i] = hi[i].max(v);
                }
            }
        }
    }
    for i in 0..2 {
        if !lo[i].is_finite() {
            (lo[i], hi[i]) = (-1.0, 1.0);
        }
        let pad = ((hi[i] - lo[i]) * 0.08).max(0.05);
        lo[i] -= pad;
        hi[i] += pad;
    }
    (lo, hi)
}

/// East right, north up; the reference dashed in black.
fn path_from_above(path: &Path, title: &str, runs: &[(&RunResult, &Recording)]) -> Plot {
    ensure_font();
    let root = BitMapBackend::new(path, (800, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (lo, hi) = bounds(runs, |s| [s.p.y.min(s.p_d.y), s.p.x.min(s.p_d.x)]);
    let (lo2, hi2) = bounds(runs, |s| [s.p.y.max(s.p_d.y), s.p.x.max(s.p_d.x)]);
    let (x0, x1) = (lo[0].min(lo2[0]), hi[0].max(hi2[0]));
    let (y0, y1) = (lo[1].min(lo2[1]), hi[1].max(hi2[1]));
    // Equal scales: a circle stays round.
    let half = ((x1 - x0).max(y1 - y0)) / 2.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))?;
    chart
        .configure_mesh()
        .x_desc("east [m]")
        .y_desc("north [m]")
        .label_style(("sans-serif", 13))
        .draw()?;
    if let Some((_, r)) = runs.first() {
        chart
            .draw_series(DashedLineSeries::new(
                r.samples.iter().map(|s| (s.p_d.y, s.p_d.x)),
                6,
                4,
                BLACK.stroke_width(2),
            ))?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    }
    for (k, (r, rec)) in runs.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                rec.samples.iter().map(|s| (s.p.y, s.p.x)),
                color.stroke_width(1),
            ))?
            .label(r.law.name())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}

/// North, east, up.
fn path_3d(path: &Path, title: &str, runs: &[(&RunResult, &Recording)]) -> Plot {
    ensure_font();
    let root = BitMapBackend::new(path, (900, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let (lo, hi) = bounds(runs, |s| [s.p.x, s.p.y]);
    let (lz, hz) = bounds(runs, |s| [-s.p.z, -s.p_d.z]);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .build_cartesian_3d(
            lo[0]..hi[0],
            lz[0].min(lz[1])..hz[0].max(hz[1]),
            lo[1]..hi[1],
        )?;
    chart.with_projection(|mut p| {
        p.pitch = 0.45;
        p.yaw = 0.6;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .label_style(("sans-serif", 12))
        .draw()?;
    if let Some((_, r)) = runs.first() {
        chart
            .draw_series(LineSeries::new(
                r.samples.iter().map(|s| (s.p_d.x, -s.p_d.z, s.p_d.y)),
                BLACK.stroke_width(2),
            ))?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    }
    for (k, (r, rec)) in runs.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                rec.samples.iter().map(|s| (s.p.x, -s.p.z, s.p.y)),
                color.stroke_width(1),
            ))?
            .label(r.law.name())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}

/// One bar per run: the chattering measure (`Effort::chatter_rad_s`).
fn chattering(path: &Path, runs: &[Run]) -> Plot {
    ensure_font();
    let n = runs.len();
    let root = BitMapBackend::new(path, (1100, 140 + 22 * n as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let max = runs
        .iter()
        .map(|r| r.result.effort.chatter_rad_s)
        .filter(|v| v.is_finite())
        .fold(1e-6, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Chattering (RMS of ω_d high-passed at 5 Hz) [rad/s]",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(260)
        .build_cartesian_2d(0.0..max * 1.1, 0..n)?;
    let labels: Vec<String> = runs
        .iter()
        .map(|r| {
            format!(
                "{} {} {}",
                r.result.law.name(),
                r.result.trajectory,
                r.result.condition
            )
        })
        .collect();
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(n)
        .y_label_formatter(&|i| labels.get(*i).cloned().unwrap_or_default())
        .label_style(("sans-serif", 12))
        .draw()?;
    chart.draw_series(runs.iter().enumerate().map(|(i, r)| {
        let color = PALETTE[(r.result.law as usize) % PALETTE.len()];
        Rectangle::new(
            [(0.0, i), (r.result.effort.chatter_rad_s, i + 1)],
            color.filled(),
        )
    }))?;
    root.present()?;
    Ok(())
}

/// The end of a report page: a script that counts the images decoded once the page has loaded
/// (`data-images` on the body, for a headless check).
pub(crate) const PAGE_END: &str = r#"<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute('data-images', ok + '/' + imgs.length);
});
</script>
</body></html>
"#;

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn render(inp: &Input, figures: &[Figure]) -> Result<String> {
    let runs: Vec<RunResult> = inp.runs.iter().map(|r| r.result.clone()).collect();
    let tables = crate::report::render_with(&runs, &[], &inp.others);
    let mut h = String::new();
    write!(
        h,
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }}
pre {{ background: #f6f6f6; padding: 1em; overflow-x: auto; font-size: 12px; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: left; vertical-align: top; }}
.holds {{ color: #1a7f37; font-weight: bold; }} .differs {{ color: #c62828; font-weight: bold; }}
.na {{ color: #777; }} figure {{ margin: 2em 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }}
</style></head><body>
<h1>{title}</h1>
"#,
        title = esc(&inp.title)
    )?;
    if let Some(m) = &inp.flight {
        h.push_str("<h2>The flight</h2><table>");
        for (k, v) in m {
            write!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v))?;
        }
        h.push_str("</table>");
    }
    for n in &inp.notes {
        write!(h, "<p>{}</p>", esc(n))?;
    }
    if !inp.findings.is_empty() {
        h.push_str("<h2>The thesis's findings, on our runs</h2><table><tr><th>#</th><th>finding</th><th>verdict</th><th>detail</th></tr>");
        for f in &inp.findings {
            let (class, word) = match f.get("holds").and_then(Value::as_bool) {
                Some(true) => ("holds", "HOLDS"),
                Some(false) => ("differs", "DIFFERS"),
                None => ("na", "not in these runs"),
            };
            write!(
                h,
                "<tr><td>{}</td><td>{}</td><td class=\"{class}\">{word}</td><td>{}</td></tr>",
                f.get("id").and_then(Value::as_u64).unwrap_or(0),
                esc(f.get("statement").and_then(Value::as_str).unwrap_or("")),
                esc(f.get("detail").and_then(Value::as_str).unwrap_or(""))
            )?;
        }
        h.push_str("</table>");
    }
    write!(
        h,
        "<h2>Tables (ours beside the thesis's Tables II-V, PX4 SITL + Gazebo)</h2><pre>{}</pre>",
        esc(&tables)
    )?;
    if !figures.is_empty() {
        h.push_str("<h2>Figures</h2>");
    }
    for f in figures {
        let png =
            std::fs::read(&f.file).with_context(|| format!("{}: cannot read", f.file.display()))?;
        write!(
            h,
            "<figure><img alt=\"{t}\" src=\"data:image/png;base64,{}\"><figcaption>{t}</figcaption></figure>",
            base64::engine::general_purpose::STANDARD.encode(&png),
            t = esc(&f.title)
        )?;
    }
    h.push_str(PAGE_END);
    Ok(h)
}
