//! The chaos campaign's report: one self-contained HTML file (`DIR/report.html`, figures
//! inline and in `DIR/figures/`) from a `quadstack chaos --out DIR` folder — its
//! `chaos.json` (the cases' figures, as `--json` writes them) and each case's recorded flight
//! (`cases/case-NN.mcap`). `quadstack chaos --out` writes it at the end of the campaign;
//! `quadstack report DIR --out R` writes it again from the folder.
//!
//! Per case, on the flight's time axis: the fault's window, the position deviation from the
//! reference (the plant's truth on `/truth` against the reference of `/reference`, as the
//! chaos table's deviation is measured) with the 0.1 m band the recovery is judged by, the
//! height, the moments the campaign measured (detected, control back, settled, rotors off),
//! and the failsafe modes: the attitude loop's on every command it sent the rotors
//! (`/actuator`; a gap is a loop that sent nothing, or samples the recorder missed — the
//! report lists those) and each process's on its health
//! (`/health`, every 100 ms of wall time: sparse in lockstep).
//!
//! Bad input is refused with the reason: a folder without `chaos.json`, a `chaos.json` that
//! is not a list of cases; a case whose recording is missing or unreadable is reported as
//! such, and the other cases still are.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use base64::Engine as _;
use flight::failsafe::Mode;
use flight::failsafe::RECOVERY_BAND_M;
use plotters::prelude::*;
use serde_json::Value;

use crate::chaos::{CaseResult, CHAOS_JSON};
use crate::plots::{ensure_font, PALETTE};
use crate::report_html::{esc, Plot};

/// Whether `dir` is a `chaos --out` folder.
pub fn is_chaos_folder(dir: &Path) -> bool {
    dir.join(CHAOS_JSON).is_file()
}

/// Write the report of the `chaos --out` folder `input` into `out`; returns the HTML file.
pub fn report(input: &Path, out: &Path) -> Result<PathBuf> {
    let json = input.join(CHAOS_JSON);
    if !json.is_file() {
        bail!(
            "{}: a folder without {CHAOS_JSON}: not a `chaos --out` folder",
            input.display()
        );
    }
    let text = std::fs::read_to_string(&json)
        .with_context(|| format!("{}: cannot read", json.display()))?;
    let cases: Vec<CaseResult> = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a chaos result (a list of cases, as `chaos --json` writes)",
            json.display()
        )
    })?;
    let figures = out.join("figures");
    std::fs::create_dir_all(&figures)
        .with_context(|| format!("{}: cannot create", figures.display()))?;
    let mut sections = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let figure = match &c.recording {
            None => Err("no recording (the campaign was flown without --out)".to_string()),
            Some(rec) => Timeline::load(&input.join(rec))
                .map_err(|e| format!("{e:#}"))
                .and_then(|t| {
                    let png = figures.join(format!("case-{i:02}.png"));
                    plot(&png, i, c, &t).map_err(|e| format!("plotting case {i}: {e}"))?;
                    Ok((png, t.notes()))
                }),
        };
        sections.push(figure);
    }
    let html = render(input, &cases, &sections)?;
    let file = out.join("report.html");
    std::fs::write(&file, html).with_context(|| format!("{}: cannot write", file.display()))?;
    Ok(file)
}

/// One case's flight from its log.
struct Timeline {
    /// (t, |p − p_d|, height) from the plant's truth [s, m, m].
    truth: Vec<(f64, f64, f64)>,
    /// The attitude loop's failsafe mode on each command to the rotors.
    attitude: Vec<(f64, u32)>,
    /// Each process's failsafe mode on its health.
    health: BTreeMap<String, Vec<(f64, u32)>>,
    /// Samples the recorder missed, per channel.
    missed: BTreeMap<String, u64>,
}

impl Timeline {
    fn load(path: &Path) -> Result<Self> {
        let f = recorder::read(path)?;
        let segments = crate::report_html::reference_segments(&f, path)?;
        let mut truth = Vec::new();
        let mut seg = 0;
        let mut next = 0.0;
        for (t_ns, m) in f.messages("/truth") {
            let t = *t_ns as f64 * 1e-9;
            // 200 Hz is plenty for the figure.
            if t < next {
                continue;
            }
            next = t + 0.005;
            while seg + 1 < segments.len() && segments[seg + 1].0 <= t {
                seg += 1;
            }
            let Some(p) = crate::report_html::arr3(m, "p_ned_m") else {
                continue;
            };
            let d = (p - segments[seg].1.sample(t).p).norm();
            truth.push((t, d, -p.z));
        }
        let mode = |m: &Value| m.get("failsafe").and_then(Value::as_u64).map(|v| v as u32);
        let attitude = f
            .messages("/actuator")
            .iter()
            .filter_map(|(t, m)| Some((*t as f64 * 1e-9, mode(m)?)))
            .collect();
        let mut health: BTreeMap<String, Vec<(f64, u32)>> = BTreeMap::new();
        for (t, m) in f.messages("/health") {
            let Some(p) = m
                .get("process")
                .and_then(Value::as_u64)
                .and_then(|p| shared_types::Process::from_index(p as u32))
            else {
                continue;
            };
            if let Some(v) = mode(m) {
                health
                    .entry(p.name().to_string())
                    .or_default()
                    .push((*t as f64 * 1e-9, v));
            }
        }
        let missed = crate::report_html::missed_samples(&f);
        Ok(Self {
            truth,
            attitude,
            health,
            missed,
        })
    }

    /// The last truth sample's time [s].
    fn end_s(&self) -> f64 {
        self.truth.last().map_or(0.0, |x| x.0)
    }

    fn notes(&self) -> Vec<String> {
        if self.missed.is_empty() {
            return Vec::new();
        }
        let list: Vec<String> = self
            .missed
            .iter()
            .map(|(c, n)| format!("{c} {n}"))
            .collect();
        vec![format!(
            "The recorder missed samples of this flight ({}): the figure is drawn from the samples it has.",
            list.join(", ")
        )]
    }
}

/// The case's figure: deviation and height over the fault's window and the measured moments;
/// below, the failsafe modes.
fn plot(path: &Path, i: usize, c: &CaseResult, t: &Timeline) -> Plot {
    ensure_font();
    let root = BitMapBackend::new(path, (1100, 620)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(
        &format!(
            "case {i}: {} at {} s — {}, max deviation {:.3} m",
            c.fault, c.at_s, c.outcome, c.max_deviation_m
        ),
        ("sans-serif", 20),
    )?;
    let (upper, lower) = body.split_vertically(360);
    let t_max = t.end_s().max(c.at_s + c.fault_duration_s).max(1.0);
    let d_max = t
        .truth
        .iter()
        .map(|x| x.1.max(x.2))
        .filter(|v| v.is_finite())
        .fold(RECOVERY_BAND_M * 2.0, f64::max)
        * 1.08;
    let mut chart = ChartBuilder::on(&upper)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, 0.0..d_max)?;
    chart
        .configure_mesh()
        .x_desc("flight time [s]")
        .y_desc("[m]")
        .label_style(("sans-serif", 13))
        .draw()?;
    // The fault's window (a line for a step or a kill).
    let window_end = (c.at_s + c.fault_duration_s).max(c.at_s + t_max * 0.002);
    let fault_color = RGBColor(255, 127, 14);
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(c.at_s, 0.0), (window_end, d_max)],
            fault_color.mix(0.25).filled(),
        )))?
        .label(format!("fault: {}", c.fault))
        .legend(move |(x, y)| {
            Rectangle::new([(x, y - 5), (x + 18, y + 5)], fault_color.mix(0.4).filled())
        });
    chart
        .draw_series(LineSeries::new(
            [(0.0, RECOVERY_BAND_M), (t_max, RECOVERY_BAND_M)],
            BLACK.mix(0.4).stroke_width(1),
        ))?
        .label("0.1 m band (settled)")
        .legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.4).stroke_width(1))
        });
    let red = PALETTE[1];
    chart
        .draw_series(LineSeries::new(
            t.truth.iter().map(|x| (x.0, x.1)),
            red.stroke_width(2),
        ))?
        .label("deviation |p − p_d| (truth)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], red.stroke_width(2)));
    let grey = PALETTE[8];
    chart
        .draw_series(LineSeries::new(
            t.truth.iter().map(|x| (x.0, x.2)),
            grey.stroke_width(1),
        ))?
        .label("height (truth)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(1)));
    let moments = [
        ("detected", c.detected_after_s, PALETTE[0]),
        ("control back", c.recovered_after_s, PALETTE[2]),
        ("settled", c.settled_after_s, PALETTE[3]),
        ("rotors off", c.motors_off_after_s, BLACK),
    ];
    for (name, after, color) in moments {
        let Some(a) = after else { continue };
        let x = c.at_s + a;
        chart
            .draw_series(LineSeries::new(
                [(x, 0.0), (x, d_max)],
                color.stroke_width(2),
            ))?
            .label(format!("{name} (+{a:.3} s)"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    // The failsafe modes: 0 nominal .. 4 motors-off.
    let mut modes = ChartBuilder::on(&lower)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(110)
        .build_cartesian_2d(0.0..t_max, -0.3..4.6)?;
    modes
        .configure_mesh()
        .x_desc("flight time [s]")
        .y_labels(5)
        .y_label_formatter(&|v: &f64| {
            let r = v.round();
            if (v - r).abs() < 1e-6 && (0.0..=4.0).contains(&r) {
                Mode::name_of(r as u32).to_string()
            } else {
                String::new()
            }
        })
        .label_style(("sans-serif", 13))
        .draw()?;
    let blue = PALETTE[0];
    // Steps, broken where the attitude loop sent nothing for more than 50 ms.
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut runs = Vec::new();
    for w in &t.attitude {
        if let Some(last) = run.last() {
            if w.0 - last.0 > 0.05 {
                runs.push(std::mem::take(&mut run));
            } else {
                run.push((w.0, last.1));
            }
        }
        run.push((w.0, w.1 as f64));
    }
    runs.push(run);
    for (k, r) in runs.into_iter().enumerate() {
        let s = modes.draw_series(LineSeries::new(r, blue.stroke_width(2)))?;
        if k == 0 {
            s.label(
                "attitude_control, on each rotor command (/actuator; gaps: none sent or missed)",
            )
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], blue.stroke_width(2))
            });
        }
    }
    for (k, (process, samples)) in t.health.iter().enumerate() {
        let color = PALETTE[(k + 2) % PALETTE.len()];
        let offset = 0.08 * (k as f64 + 1.0);
        modes
            .draw_series(
                samples
                    .iter()
                    .map(|(x, m)| Circle::new((*x, *m as f64 + offset), 3, color.filled())),
            )?
            .label(format!("{process}, on its health (/health)"))
            .legend(move |(x, y)| Circle::new((x + 9, y), 3, color.filled()));
    }
    modes
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}

fn render(
    input: &Path,
    cases: &[CaseResult],
    sections: &[std::result::Result<(PathBuf, Vec<String>), String>],
) -> Result<String> {
    let title = format!("quadstack chaos: {}", input.display());
    let mut h = String::new();
    write!(
        h,
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{t}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: left; vertical-align: top; }}
.recovered {{ color: #1a7f37; font-weight: bold; }} .landed {{ color: #9a6700; font-weight: bold; }}
.lost {{ color: #c62828; font-weight: bold; }} figure {{ margin: 2em 0; }}
img {{ max-width: 100%; border: 1px solid #ddd; }}
</style></head><body>
<h1>{t}</h1>
<p>Each case is one fault flown against the process stack in its own instance. Times are
after the fault: <em>detected</em> — a failsafe left nominal; <em>control back</em> — every
failsafe nominal again for 0.2 s; <em>settled</em> — control back and the deviation under
0.1 m from then on; <em>rotors off</em> — the rotors commanded off. <em>recovered</em>: control
back; <em>landed</em>: down under a failsafe landing, slower than 1 m/s; <em>lost</em>: neither.</p>
<table><tr><th>case</th><th>fault</th><th>at [s]</th><th>detected [s]</th><th>control back [s]</th>
<th>settled [s]</th><th>rotors off [s]</th><th>max deviation [m]</th><th>outcome</th><th>restarts</th>
<th>leftover files</th><th>note</th></tr>
"#,
        t = esc(&title)
    )?;
    let s = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    for (i, c) in cases.iter().enumerate() {
        write!(
            h,
            "<tr><td><a href=\"#case-{i}\">{i}</a></td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.3}</td><td class=\"{o}\">{o}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&c.fault),
            c.at_s,
            s(c.detected_after_s),
            s(c.recovered_after_s),
            s(c.settled_after_s),
            s(c.motors_off_after_s),
            c.max_deviation_m,
            c.restarts,
            c.leftover_resources,
            esc(c.note.as_deref().unwrap_or("")),
            o = esc(&c.outcome),
        )?;
    }
    h.push_str("</table>");
    for (i, (c, section)) in cases.iter().zip(sections).enumerate() {
        write!(h, "<h2 id=\"case-{i}\">case {i}: {}</h2>", esc(&c.fault))?;
        match section {
            Ok((png, notes)) => {
                for n in notes {
                    write!(h, "<p>{}</p>", esc(n))?;
                }
                let bytes = std::fs::read(png)
                    .with_context(|| format!("{}: cannot read", png.display()))?;
                write!(
                    h,
                    "<figure><img alt=\"case {i}\" src=\"data:image/png;base64,{}\"><figcaption>{}: \
                     deviation and height over the fault's window, and the failsafe modes (recording {})</figcaption></figure>",
                    base64::engine::general_purpose::STANDARD.encode(bytes),
                    esc(&c.fault),
                    esc(c.recording.as_deref().unwrap_or("-"))
                )?;
            }
            Err(why) => write!(h, "<p class=\"lost\">No figure: {}</p>", esc(why))?,
        }
    }
    h.push_str(crate::report_html::PAGE_END);
    Ok(h)
}
