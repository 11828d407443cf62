//! PNG figures like the thesis's: position error per axis per law (Figs. 3, 4, 7), thrust and
//! rate reference (Figs. 5, 6), and the adaptive mass-step altitude error (Fig. 8).

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::sim::{Recording, RunResult, Sample};

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

pub(crate) fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is embedded; a failure here means a corrupt build, and plots then lack text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

pub(crate) const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(80, 80, 80),
];

type Series<'a> = (&'a str, &'a [Sample]);

/// Stacked panels sharing the time axis; `f(panel, sample)` gives each panel's value.
fn panels(
    path: &Path,
    title: &str,
    labels: &[&str],
    series: &[Series],
    f: &dyn Fn(usize, &Sample) -> f64,
) -> Result<(), Box<dyn std::error::Error>> {
    ensure_font();
    let h = 260 * labels.len() as u32 + 40;
    let root = BitMapBackend::new(path, (1100, h)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(title, ("sans-serif", 22))?;
    let areas = body.split_evenly((labels.len(), 1));
    let t_max = series
        .iter()
        .filter_map(|(_, s)| s.last().map(|x| x.t))
        .fold(1.0, f64::max);
    for (i, (area, label)) in areas.iter().zip(labels).enumerate() {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (_, s) in series {
            for x in s.iter() {
                let v = f(i, x);
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        if !lo.is_finite() {
            lo = -1.0;
            hi = 1.0;
        }
        let pad = ((hi - lo) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(*label)
            .label_style(("sans-serif", 13))
            .draw()?;
        for (k, (name, s)) in series.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    s.iter().map(|x| (x.t, f(i, x))),
                    color.stroke_width(1),
                ))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        if i == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .position(SeriesLabelPosition::UpperRight)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

/// Write the figures of one (trajectory, condition) group of runs into `dir`.
pub fn write_group(
    dir: &Path,
    trajectory: &str,
    condition: &str,
    runs: &[(&RunResult, &Recording)],
) -> Result<Vec<String>, Box<dyn std::error::Error>> {
    let series: Vec<Series> = runs
        .iter()
        .map(|(r, rec)| (r.law.name(), rec.samples.as_slice()))
        .collect();
    let mut written = Vec::new();
    let name = format!("errors_{trajectory}_{condition}.png");
    panels(
        &dir.join(&name),
        &format!("Position error z1 = p − p_d, {trajectory}, {condition} (NED)"),
        &["x error [m]", "y error [m]", "z error [m]"],
        &series,
        &|i, s| s.p[i] - s.p_d[i],
    )?;
    written.push(name);
    let name = format!("actuation_{trajectory}_{condition}.png");
    panels(
        &dir.join(&name),
        &format!("Actuation, {trajectory}, {condition}: thrust and body-rate reference ω_d (FRD)"),
        &["thrust T [N]", "ω_d,x [rad/s]", "ω_d,y [rad/s]"],
        &series,
        &|i, s| match i {
            0 => s.thrust_n,
            1 => s.omega_d.x,
            _ => s.omega_d.y,
        },
    )?;
    written.push(name);
    if condition == "mass-step" {
        let name = format!("mass_estimate_{trajectory}_{condition}.png");
        let title = match runs.iter().find_map(|(r, _)| r.mass_step) {
            Some(m) => format!(
                "Mass step {:+.0}% at {} s: altitude error and the controllers' mass estimate",
                (m.ratio - 1.0) * 100.0,
                m.at_s
            ),
            None => "Mass step: altitude error and the controllers' mass estimate".into(),
        };
        panels(
            &dir.join(&name),
            &title,
            &["z error [m]", "mass estimate [kg]"],
            &series,
            &|i, s| {
                if i == 0 {
                    s.p.z - s.p_d.z
                } else {
                    s.mass_estimate_kg
                }
            },
        )?;
        written.push(name);
    }
    Ok(written)
}
