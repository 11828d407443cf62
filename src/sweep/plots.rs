//! The sweep's figures (`--out DIR`): per metric a box per law, the CDF of the max error, and
//! the share of lost flights against the wind speed and against the mass ratio.

use std::path::Path;

use hdrhistogram::Histogram;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use position_control::LawKind;

use super::{LawAgg, MASS_BIN, MASS_LO, WIND_BIN};
use crate::plots::{ensure_font, PALETTE};

type Plot = Result<(), Box<dyn std::error::Error>>;
/// One metric's histogram of a law.
type Metric = fn(&LawAgg) -> &Histogram<u64>;
type Chart<'a, X> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, RangedCoordf64>>;

/// A law's line with its legend entry, and (after the last law) the legend box.
fn law_line<'a, X: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, X>,
    i: usize,
    law: LawKind,
    pts: Vec<(f64, f64)>,
) -> Plot {
    let c = PALETTE[i % PALETTE.len()];
    chart
        .draw_series(LineSeries::new(pts, c.stroke_width(2)))?
        .label(law.name())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    Ok(())
}

fn legend<'a, X: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, X>,
    at: SeriesLabelPosition,
) -> Plot {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(at)
        .draw()?;
    Ok(())
}

/// The figures' file names.
pub const FILES: [&str; 4] = [
    "boxes.png",
    "cdf_max_error.png",
    "lost_vs_wind.png",
    "lost_vs_mass_ratio.png",
];

fn q(h: &Histogram<u64>, p: f64) -> f64 {
    h.value_at_quantile(p) as f64 * 1e-6
}

/// Per metric, a box per law: whiskers p5-p95, box p25-p75, the median as a line.
fn boxes(path: &Path, laws: &[(LawKind, &LawAgg)]) -> Plot {
    ensure_font();
    let metrics: [(&str, Metric); 3] = [
        ("largest per-axis max |e| [m]", |a| &a.max_error),
        ("largest per-axis MAE [m]", |a| &a.mae),
        ("chattering [rad/s]", |a| &a.chatter),
    ];
    let root = BitMapBackend::new(path, (1100, 300 * 3 + 40)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(
        "Spread per law over the campaign (whiskers p5-p95, box p25-p75, line median; lost flights excluded)",
        ("sans-serif", 18),
    )?;
    let n = laws.len();
    for (area, (label, get)) in body.split_evenly((3, 1)).iter().zip(metrics) {
        let hi = laws
            .iter()
            .filter(|(_, a)| !get(a).is_empty())
            .map(|(_, a)| q(get(a), 0.95))
            .fold(1e-3, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..hi)?;
        chart
            .configure_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n {
                    laws[i as usize].0.name().to_string()
                } else {
                    String::new()
                }
            })
            .y_desc(label)
            .label_style(("sans-serif", 13))
            .draw()?;
        for (i, (_, a)) in laws.iter().enumerate() {
            let h = get(a);
            if h.is_empty() {
                continue;
            }
            let x = i as f64;
            let c = PALETTE[i % PALETTE.len()];
            let (p5, p25, p50, p75, p95) =
                (q(h, 0.05), q(h, 0.25), q(h, 0.5), q(h, 0.75), q(h, 0.95));
            chart.draw_series([Rectangle::new(
                [(x - 0.3, p25), (x + 0.3, p75)],
                c.mix(0.35).filled(),
            )])?;
            chart.draw_series([
                PathElement::new(vec![(x - 0.3, p50), (x + 0.3, p50)], c.stroke_width(2)),
                PathElement::new(vec![(x, p5), (x, p25)], c.stroke_width(1)),
                PathElement::new(vec![(x, p75), (x, p95)], c.stroke_width(1)),
            ])?;
        }
    }
    root.present()?;
    Ok(())
}

/// The CDF of the largest per-axis max error per law (log x).
fn cdf(path: &Path, laws: &[(LawKind, &LawAgg)]) -> Plot {
    ensure_font();
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let lo = laws
        .iter()
        .filter(|(_, a)| !a.max_error.is_empty())
        .map(|(_, a)| a.max_error.min() as f64 * 1e-6)
        .fold(f64::INFINITY, f64::min)
        .max(1e-3);
    let hi = laws
        .iter()
        .filter(|(_, a)| !a.max_error.is_empty())
        .map(|(_, a)| a.max_error.max() as f64 * 1e-6)
        .fold(lo * 10.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "CDF of the largest per-axis max |e| (a lost flight counts as never reaching 1)",
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("max |e| [m]")
        .y_desc("share of flights")
        .label_style(("sans-serif", 13))
        .draw()?;
    for (i, (law, a)) in laws.iter().enumerate() {
        let n = a.n.max(1) as f64;
        let mut acc = 0u64;
        let pts: Vec<(f64, f64)> = a
            .max_error
            .iter_recorded()
            .map(|v| {
                acc += v.count_at_value();
                (
                    (v.value_iterated_to() as f64 * 1e-6).max(lo),
                    acc as f64 / n,
                )
            })
            .collect();
        law_line(&mut chart, i, *law, pts)?;
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present()?;
    Ok(())
}

/// The share of lost flights per bin of a drawn parameter, a line per law.
fn lost_vs(
    path: &Path,
    laws: &[(LawKind, &LawAgg)],
    what: &str,
    bins: fn(&LawAgg) -> (&[u64], &[u64]),
    x_of: fn(usize) -> f64,
    width: f64,
) -> Plot {
    ensure_font();
    let used: Vec<usize> = (0..bins(laws[0].1).0.len())
        .filter(|&b| laws.iter().any(|(_, a)| bins(a).0[b] > 0))
        .collect();
    let (Some(&first), Some(&last)) = (used.first(), used.last()) else {
        return Ok(());
    };
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Share of flights lost against {what}"),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x_of(first)..(x_of(last) + width), 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc(what)
        .y_desc("lost / flown")
        .label_style(("sans-serif", 13))
        .draw()?;
    for (i, (law, a)) in laws.iter().enumerate() {
        let (total, lost) = bins(a);
        let pts: Vec<(f64, f64)> = (first..=last)
            .filter(|&b| total[b] > 0)
            .map(|b| (x_of(b) + width / 2.0, lost[b] as f64 / total[b] as f64))
            .collect();
        law_line(&mut chart, i, *law, pts)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()?;
    Ok(())
}

/// Write the four figures into `dir`.
pub(super) fn write(dir: &Path, laws: &[(LawKind, &LawAgg)]) -> Plot {
    if laws.is_empty() {
        return Ok(());
    }
    boxes(&dir.join(FILES[0]), laws)?;
    cdf(&dir.join(FILES[1]), laws)?;
    lost_vs(
        &dir.join(FILES[2]),
        laws,
        "mean wind speed [m/s]",
        |a| (&a.by_wind.0, &a.by_wind.1),
        |b| b as f64 * WIND_BIN,
        WIND_BIN,
    )?;
    lost_vs(
        &dir.join(FILES[3]),
        laws,
        "mass_estimate_ratio (controller's mass / true mass)",
        |a| (&a.by_mass.0, &a.by_mass.1),
        |b| MASS_LO + b as f64 * MASS_BIN,
        MASS_BIN,
    )?;
    Ok(())
}
