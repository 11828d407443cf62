//! `quadstack sweep --campaign FILE`: Monte Carlo flights per law from a campaign's
//! distributions ([`campaign`]), flown on every core, judged by the same judge as `compare`,
//! and summarised per law as they come in — histograms of fixed size, so memory stays flat
//! as the number of draws grows. The worst draws are kept as scenario files that
//! `quadstack sim` re-flies to the same numbers.

pub mod campaign;
mod plots;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use position_control::gains::GainSet;
use position_control::LawKind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use campaign::{Campaign, Drawn};

/// Worst draws kept per law.
const KEEP_WORST: usize = 5;
/// Bins of the lost-flight shares: wind speed in 1 m/s from 0 to 40 m/s, mass ratio in 0.05
/// from 0.2 to 5 (the campaign's ranges).
pub(crate) const WIND_BIN: f64 = 1.0;
const WIND_BINS: usize = 40;
pub(crate) const MASS_LO: f64 = 0.2;
pub(crate) const MASS_BIN: f64 = 0.05;
const MASS_BINS: usize = 96;
/// Histogram resolution: 3 significant digits; values in µ-units (µm, µm·s, ms, µrad/s).
const SIGFIG: u8 = 3;

/// What one flight contributes.
#[derive(Debug, Clone)]
struct Outcome {
    drawn: Drawn,
    /// Largest per-axis MAE [m].
    mae_m: f64,
    /// Largest per-axis |e| [m] (∞ when diverged).
    max_error_m: f64,
    /// Sum of the per-axis settling times [s]; `None`: never settled.
    st_sum_s: Option<f64>,
    /// ∫‖ω_d‖ dt [rad].
    effort_rad: f64,
    chatter_rad_s: f64,
    diverged: bool,
}

/// The running summary of one law.
#[derive(Debug, Clone)]
struct LawAgg {
    n: u64,
    diverged: u64,
    left_bound: u64,
    never_settled: u64,
    mae: Histogram<u64>,
    max_error: Histogram<u64>,
    st_sum: Histogram<u64>,
    effort: Histogram<u64>,
    chatter: Histogram<u64>,
    worst: Vec<Outcome>,
    /// (flown, lost) per wind-speed bin and per mass-ratio bin.
    pub(crate) by_wind: (Vec<u64>, Vec<u64>),
    pub(crate) by_mass: (Vec<u64>, Vec<u64>),
}

fn bin(x: f64, lo: f64, width: f64, n: usize) -> usize {
    (((x - lo) / width).floor().max(0.0) as usize).min(n - 1)
}

fn hist() -> Histogram<u64> {
    // An auto-resizing histogram fails to build only for more than 5 significant figures.
    Histogram::new(SIGFIG).expect("3 significant figures is within hdrhistogram's range")
}

fn micro(x: f64) -> u64 {
    (x * 1e6).round().clamp(1.0, 1e12) as u64
}

impl LawAgg {
    fn new() -> Self {
        Self {
            n: 0,
            diverged: 0,
            left_bound: 0,
            never_settled: 0,
            mae: hist(),
            max_error: hist(),
            st_sum: hist(),
            effort: hist(),
            chatter: hist(),
            worst: Vec::with_capacity(KEEP_WORST + 1),
            by_wind: (vec![0; WIND_BINS], vec![0; WIND_BINS]),
            by_mass: (vec![0; MASS_BINS], vec![0; MASS_BINS]),
        }
    }

    fn add(&mut self, o: Outcome, bound_m: f64) {
        self.n += 1;
        let w = bin(o.drawn.wind_speed_m_s, 0.0, WIND_BIN, WIND_BINS);
        let m = bin(o.drawn.mass_estimate_ratio, MASS_LO, MASS_BIN, MASS_BINS);
        self.by_wind.0[w] += 1;
        self.by_mass.0[m] += 1;
        if o.diverged {
            self.by_wind.1[w] += 1;
            self.by_mass.1[m] += 1;
        }
        if o.diverged {
            self.diverged += 1;
        }
        if o.diverged || o.max_error_m > bound_m {
            self.left_bound += 1;
        }
        // Diverged flights stop early: their metrics would flatter them, so they count in the
        // shares, the worst list and the "worst" column (as ∞), not in the distributions.
        if !o.diverged {
            let _ = self.mae.record(micro(o.mae_m));
            let _ = self.max_error.record(micro(o.max_error_m));
            match o.st_sum_s {
                Some(s) => {
                    let _ = self.st_sum.record(micro(s));
                }
                None => self.never_settled += 1,
            }
            let _ = self.effort.record(micro(o.effort_rad));
            let _ = self.chatter.record(micro(o.chatter_rad_s));
        }
        self.keep_worst(o);
    }

    fn keep_worst(&mut self, o: Outcome) {
        self.worst.push(o);
        self.worst.sort_by(|a, b| {
            b.max_error_m
                .total_cmp(&a.max_error_m)
                .then(a.drawn.index.cmp(&b.drawn.index))
        });
        self.worst.truncate(KEEP_WORST);
    }

    fn merge(mut self, other: LawAgg) -> Self {
        self.n += other.n;
        self.diverged += other.diverged;
        self.left_bound += other.left_bound;
        self.never_settled += other.never_settled;
        for (a, b) in [
            (&mut self.mae, &other.mae),
            (&mut self.max_error, &other.max_error),
            (&mut self.st_sum, &other.st_sum),
            (&mut self.effort, &other.effort),
            (&mut self.chatter, &other.chatter),
        ] {
            let _ = a.add(b);
        }
        for o in other.worst {
            self.keep_worst(o);
        }
        for (a, b) in [
            (&mut self.by_wind.0, &other.by_wind.0),
            (&mut self.by_wind.1, &other.by_wind.1),
            (&mut self.by_mass.0, &other.by_mass.0),
            (&mut self.by_mass.1, &other.by_mass.1),
        ] {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        self
    }
}

/// Median, p90, p99 and worst of one metric over the draws that did not diverge (worst: ∞
/// as `null` when any diverged).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Spread {
    pub median: f64,
    pub p90: f64,
    pub p99: f64,
    pub worst: Option<f64>,
}

fn spread(h: &Histogram<u64>, any_diverged: bool) -> Option<Spread> {
    if h.is_empty() {
        return None;
    }
    let v = |q: f64| h.value_at_quantile(q) as f64 * 1e-6;
    Some(Spread {
        median: v(0.5),
        p90: v(0.9),
        p99: v(0.99),
        worst: (!any_diverged).then(|| h.max() as f64 * 1e-6),
    })
}

/// One law's summary.
#[derive(Debug, Clone, Serialize)]
pub struct LawSummary {
    pub law: LawKind,
    pub draws: u64,
    /// Share of draws that diverged (|e| > 50 m or a non-finite state).
    pub diverged_share: f64,
    /// Share that diverged or whose error left the campaign's safety bound.
    pub left_bound_share: f64,
    /// Share whose error never settled into the 5% band (among those that did not diverge).
    pub never_settled_share: f64,
    /// Largest per-axis MAE [m].
    pub mae_m: Option<Spread>,
    /// Largest per-axis |e| [m].
    pub max_error_m: Option<Spread>,
    /// Sum of the settling times of the draws that settled [s].
    pub st_sum_s: Option<Spread>,
    /// ∫‖ω_d‖ dt [rad].
    pub effort_rad: Option<Spread>,
    /// RMS of ω_d above 5 Hz [rad/s].
    pub chatter_rad_s: Option<Spread>,
    /// The worst draws (by max error): their index and scenario file (with `--out`).
    pub worst: Vec<WorstCase>,
    /// Lost flights per bin of the mean wind speed and of the mass ratio (non-empty bins).
    pub lost_by_wind_m_s: Vec<Bin>,
    pub lost_by_mass_ratio: Vec<Bin>,
}

/// Flown and lost flights in `[from, to)` of a drawn parameter.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Bin {
    pub from: f64,
    pub to: f64,
    pub flown: u64,
    pub lost: u64,
}

fn bins(b: &(Vec<u64>, Vec<u64>), lo: f64, width: f64) -> Vec<Bin> {
    b.0.iter()
        .zip(&b.1)
        .enumerate()
        .filter(|(_, (n, _))| **n > 0)
        .map(|(i, (n, l))| Bin {
            from: lo + i as f64 * width,
            to: lo + (i + 1) as f64 * width,
            flown: *n,
            lost: *l,
        })
        .collect()
}

#[derive(Debug, Clone, Serialize)]
pub struct WorstCase {
    pub index: u64,
    pub trajectory: String,
    pub max_error_m: Option<f64>,
    pub diverged: bool,
    pub mass_estimate_ratio: f64,
    pub thrust_coefficient_ratio: f64,
    pub wind_mean_ned_m_s: [f64; 3],
    pub turbulence_w20_kt: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario_file: Option<String>,
}

/// The `--json` document.
#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    pub campaign: String,
    pub seed: u64,
    pub draws_per_law: u64,
    pub duration_s: f64,
    pub safety_bound_m: f64,
    pub wall_s: f64,
    /// Vehicle-seconds flown per wall second.
    pub vehicle_s_per_s: f64,
    pub laws: Vec<LawSummary>,
    /// A merged run's shards: where and how long each flew (empty for a single run).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub shards: Vec<ShardInfo>,
}

/// One shard of a merged run, as its file records it.
#[derive(Debug, Clone, Serialize)]
pub struct ShardInfo {
    /// `I/N`, 1-based.
    pub shard: String,
    pub file: String,
    pub host: String,
    pub started_unix_s: f64,
    pub wall_s: f64,
    pub flights: u64,
}

/// This binary, as a shard records it: the version and the commit it was built from
/// (`unknown` outside a git checkout; uncommitted changes are not seen).
pub fn binary_version() -> String {
    format!(
        "quadstack {} ({})",
        env!("CARGO_PKG_VERSION"),
        env!("QUADSTACK_COMMIT")
    )
}

/// This machine's host name (a shard records where it flew).
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".to_string())
}

/// Fly a group of draws together ([`flight::batch`]: the plants in lanes, each result the
/// draw's own).
fn fly_group(c: &Campaign, gains: &GainSet, drawn: Vec<Drawn>) -> Result<Vec<Outcome>> {
    let scenarios = drawn
        .iter()
        .map(|d| d.scenario(c, gains))
        .collect::<Result<Vec<_>>>()?;
    let results = flight::batch::run_all(&scenarios);
    Ok(drawn
        .into_iter()
        .zip(results)
        .map(|(drawn, r)| outcome(drawn, &r))
        .collect())
}

fn outcome(drawn: Drawn, r: &flight::judge::RunResult) -> Outcome {
    let axes = [r.metrics.x, r.metrics.y, r.metrics.z];
    Outcome {
        mae_m: axes.iter().map(|a| a.mae).fold(0.0, f64::max),
        max_error_m: if r.diverged {
            f64::INFINITY
        } else {
            axes.iter().map(|a| a.max).fold(0.0, f64::max)
        },
        st_sum_s: r.st_sum_s,
        effort_rad: r.effort.omega_d_integral_rad,
        chatter_rad_s: r.effort.chatter_rad_s,
        diverged: r.diverged,
        drawn,
    }
}

/// The most shards a campaign may be split into (a merge refuses a file claiming more).
pub const MAX_SHARDS: u64 = 1_000_000;

/// One shard of a campaign: the draws whose global index i satisfies i mod count = index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based.
    pub index: u64,
    pub count: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// `I/N` with 1 ≤ I ≤ N (as a cluster scheduler's array index, 1-based).
    pub fn parse(s: &str) -> Result<Self> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| anyhow::anyhow!("--shard: expected I/N, got `{s}`"))?;
        let (i, n): (u64, u64) = (
            i.trim()
                .parse()
                .with_context(|| format!("--shard: `{i}` is not a number"))?,
            n.trim()
                .parse()
                .with_context(|| format!("--shard: `{n}` is not a number"))?,
        );
        if n == 0 || i == 0 || i > n || n > MAX_SHARDS {
            anyhow::bail!("--shard: I must be in 1..=N and N in 1..={MAX_SHARDS}, got {i}/{n}");
        }
        Ok(Self {
            index: i - 1,
            count: n,
        })
    }
}

/// Fly the shard's draws on every core, streaming each into its law's summary.
fn fly_all(
    c: &Campaign,
    shard: Shard,
    progress: bool,
) -> Result<(BTreeMap<LawKind, LawAgg>, u64, f64)> {
    let gains = c.gains.clone();
    let total = c.draws_per_law * c.laws.len() as u64;
    let mine = (total + shard.count - 1 - shard.index) / shard.count;
    let bar = if progress {
        indicatif::ProgressBar::new(mine)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} flights ({per_sec}, eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let bound = c.safety_bound_m;
    let lanes = flight::batch::LANES as u64;
    let aggs: BTreeMap<LawKind, LawAgg> = (0..mine.div_ceil(lanes))
        .into_par_iter()
        .map(|g| {
            let drawn = (g * lanes..((g + 1) * lanes).min(mine))
                .map(|j| {
                    let i = j * shard.count + shard.index;
                    let law = c.laws[(i / c.draws_per_law) as usize];
                    c.draw(law, i % c.draws_per_law)
                })
                .collect();
            let o = fly_group(c, &gains, drawn);
            if let Ok(o) = &o {
                bar.inc(o.len() as u64);
            }
            o
        })
        .try_fold(BTreeMap::new, |mut acc: BTreeMap<LawKind, LawAgg>, o| {
            for o in o? {
                acc.entry(o.drawn.law)
                    .or_insert_with(LawAgg::new)
                    .add(o, bound);
            }
            Ok::<_, anyhow::Error>(acc)
        })
        .try_reduce(BTreeMap::new, |a, b| Ok(merge_maps(a, b)))?;
    bar.finish_and_clear();
    Ok((aggs, mine, t0.elapsed().as_secs_f64()))
}

fn merge_maps(
    mut a: BTreeMap<LawKind, LawAgg>,
    b: BTreeMap<LawKind, LawAgg>,
) -> BTreeMap<LawKind, LawAgg> {
    for (k, v) in b {
        let merged = match a.remove(&k) {
            Some(x) => x.merge(v),
            None => v,
        };
        a.insert(k, merged);
    }
    a
}

/// Run a campaign (or one shard of it); `out` receives the worst draws as scenario files
/// (`worst/`).
pub fn sweep(c: &Campaign, out: Option<&Path>, progress: bool) -> Result<SweepReport> {
    let (aggs, flights, wall) = fly_all(c, Shard::WHOLE, progress)?;
    summarise(c, &aggs, flights, wall, out)
}

/// One shard's state, to be merged (`quadstack sweep merge`): counts, the histograms' buckets
/// and the worst draws' indices, per law.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardResult {
    pub campaign: String,
    /// [`Campaign::digest`]: what the draws fly, not only the campaign's name.
    pub campaign_digest: String,
    pub seed: u64,
    pub draws_per_law: u64,
    pub shard: Shard,
    /// [`binary_version`] of the binary that flew it.
    pub binary: String,
    pub host: String,
    pub started_unix_s: f64,
    pub flights: u64,
    pub wall_s: f64,
    pub laws: BTreeMap<String, ShardLaw>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardLaw {
    pub n: u64,
    pub diverged: u64,
    pub left_bound: u64,
    pub never_settled: u64,
    /// Each histogram as (value, count) of its recorded buckets.
    pub mae: Vec<(u64, u64)>,
    pub max_error: Vec<(u64, u64)>,
    pub st_sum: Vec<(u64, u64)>,
    pub effort: Vec<(u64, u64)>,
    pub chatter: Vec<(u64, u64)>,
    /// The worst draws: index, max error [m] (`null`: diverged).
    pub worst: Vec<(u64, Option<f64>)>,
    /// (flown, lost) per wind-speed and mass-ratio bin.
    pub by_wind: (Vec<u64>, Vec<u64>),
    pub by_mass: (Vec<u64>, Vec<u64>),
}

fn buckets(h: &Histogram<u64>) -> Vec<(u64, u64)> {
    h.iter_recorded()
        .map(|v| (v.value_iterated_to(), v.count_at_value()))
        .collect()
}

fn refill(b: &[(u64, u64)]) -> Result<Histogram<u64>> {
    let mut h = hist();
    for (v, c) in b {
        h.record_n(*v, *c)
            .map_err(|e| anyhow::anyhow!("a shard's histogram: {e}"))?;
    }
    Ok(h)
}

/// Fly one shard and return its mergeable state.
pub fn sweep_shard(c: &Campaign, shard: Shard, progress: bool) -> Result<ShardResult> {
    let started = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let (aggs, flights, wall) = fly_all(c, shard, progress)?;
    Ok(ShardResult {
        campaign: c.name.clone(),
        campaign_digest: c.digest(),
        seed: c.seed,
        draws_per_law: c.draws_per_law,
        shard,
        binary: binary_version(),
        host: host_name(),
        started_unix_s: started,
        flights,
        wall_s: wall,
        laws: aggs
            .iter()
            .map(|(k, a)| {
                (
                    k.name().to_string(),
                    ShardLaw {
                        n: a.n,
                        diverged: a.diverged,
                        left_bound: a.left_bound,
                        never_settled: a.never_settled,
                        mae: buckets(&a.mae),
                        max_error: buckets(&a.max_error),
                        st_sum: buckets(&a.st_sum),
                        effort: buckets(&a.effort),
                        chatter: buckets(&a.chatter),
                        worst: a
                            .worst
                            .iter()
                            .map(|o| {
                                (
                                    o.drawn.index,
                                    o.max_error_m.is_finite().then_some(o.max_error_m),
                                )
                            })
                            .collect(),
                        by_wind: a.by_wind.clone(),
                        by_mass: a.by_mass.clone(),
                    },
                )
            })
            .collect(),
    })
}

/// Merge shard results of one campaign into the table a single run gives. Each shard comes
/// with the file it was read from, which a refusal names: a shard of another campaign (its
/// name, seed, draws or contents), flown by another binary, of another shard count, repeated,
/// or a set with a shard missing.
pub fn merge(
    c: &Campaign,
    shards: &[(String, ShardResult)],
    out: Option<&Path>,
) -> Result<SweepReport> {
    let Some((first_file, first)) = shards.first() else {
        anyhow::bail!("sweep merge: no shard files given");
    };
    let n = first.shard.count;
    for (file, s) in shards {
        if s.shard.count == 0 || s.shard.index >= s.shard.count || s.shard.count > MAX_SHARDS {
            anyhow::bail!(
                "sweep merge: {file}: shard index {} of {} is not a shard (0-based index below a count of 1..={MAX_SHARDS})",
                s.shard.index,
                s.shard.count
            );
        }
    }
    let digest = c.digest();
    let binary = binary_version();
    let mut seen: Vec<Option<&str>> = vec![None; n as usize];
    for (file, s) in shards {
        if s.campaign != c.name || s.seed != c.seed || s.draws_per_law != c.draws_per_law {
            anyhow::bail!(
                "sweep merge: {file}: a shard of campaign `{}` seed {} ({} draws per law), not of `{}` seed {} ({})",
                s.campaign, s.seed, s.draws_per_law, c.name, c.seed, c.draws_per_law
            );
        }
        if s.campaign_digest != digest {
            anyhow::bail!(
                "sweep merge: {file}: flown from other contents of campaign `{}` (digest {} against this file's {}): the campaign, its gains file or its vehicle changed since; delete the file to fly that shard again",
                c.name,
                short(&s.campaign_digest),
                short(&digest)
            );
        }
        if s.binary != binary {
            anyhow::bail!(
                "sweep merge: {file}: flown by {}, not by this binary, {binary}; delete the file to fly that shard again",
                s.binary
            );
        }
        if s.shard.count != n {
            anyhow::bail!(
                "sweep merge: {file}: shard {}/{}, but {first_file} is of {n} shards",
                s.shard.index + 1,
                s.shard.count
            );
        }
        let slot = &mut seen[s.shard.index as usize];
        if let Some(other) = slot {
            anyhow::bail!(
                "sweep merge: {other} and {file} are both shard {}/{n}",
                s.shard.index + 1
            );
        }
        *slot = Some(file);
    }
    if let Some(missing) = seen.iter().position(|x| x.is_none()) {
        anyhow::bail!(
            "sweep merge: shard {}/{n} is missing ({} of {n} given)",
            missing + 1,
            shards.len()
        );
    }
    let shards_info = shards
        .iter()
        .map(|(file, s)| ShardInfo {
            shard: format!("{}/{}", s.shard.index + 1, s.shard.count),
            file: file.clone(),
            host: s.host.clone(),
            started_unix_s: s.started_unix_s,
            wall_s: s.wall_s,
            flights: s.flights,
        })
        .collect();
    let shards: Vec<&ShardResult> = shards.iter().map(|(_, s)| s).collect();
    let mut aggs: BTreeMap<LawKind, LawAgg> = BTreeMap::new();
    let (mut flights, mut wall) = (0, 0.0f64);
    for s in shards {
        flights += s.flights;
        wall = wall.max(s.wall_s);
        for (name, l) in &s.laws {
            let law = LawKind::parse(name).context("sweep merge")?;
            let mut a = LawAgg {
                n: l.n,
                diverged: l.diverged,
                left_bound: l.left_bound,
                never_settled: l.never_settled,
                mae: refill(&l.mae)?,
                max_error: refill(&l.max_error)?,
                st_sum: refill(&l.st_sum)?,
                effort: refill(&l.effort)?,
                chatter: refill(&l.chatter)?,
                worst: Vec::new(),
                by_wind: l.by_wind.clone(),
                by_mass: l.by_mass.clone(),
            };
            if a.by_wind.0.len() != WIND_BINS || a.by_mass.0.len() != MASS_BINS {
                anyhow::bail!("sweep merge: a shard of another build (bins differ)");
            }
            for (index, max) in &l.worst {
                a.keep_worst(Outcome {
                    drawn: c.draw(law, *index),
                    mae_m: 0.0,
                    max_error_m: max.unwrap_or(f64::INFINITY),
                    st_sum_s: None,
                    effort_rad: 0.0,
                    chatter_rad_s: 0.0,
                    diverged: max.is_none(),
                });
            }
            aggs = merge_maps(aggs, [(law, a)].into_iter().collect());
        }
    }
    let mut r = summarise(c, &aggs, flights, wall, out)?;
    r.shards = shards_info;
    Ok(r)
}

/// A digest's first 12 characters, for a message.
fn short(d: &str) -> &str {
    d.get(..12).unwrap_or(d)
}

fn summarise(
    c: &Campaign,
    aggs: &BTreeMap<LawKind, LawAgg>,
    flights: u64,
    wall: f64,
    out: Option<&Path>,
) -> Result<SweepReport> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir.join("worst"))
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let laws: Vec<(LawKind, &LawAgg)> = c
            .laws
            .iter()
            .filter_map(|l| aggs.get(l).map(|a| (*l, a)))
            .collect();
        plots::write(dir, &laws).map_err(|e| anyhow::anyhow!("sweep plots: {e}"))?;
    }
    let mut laws = Vec::new();
    for law in &c.laws {
        let Some(a) = aggs.get(law) else { continue };
        let n = a.n.max(1) as f64;
        let any = a.diverged > 0;
        let mut worst = Vec::new();
        for o in &a.worst {
            let file = match out {
                Some(dir) => {
                    let rel = format!("worst/{}-{}.toml", law, o.drawn.index);
                    std::fs::write(dir.join(&rel), o.drawn.scenario_toml(c))
                        .with_context(|| format!("{}: cannot write", dir.join(&rel).display()))?;
                    Some(rel)
                }
                None => None,
            };
            worst.push(WorstCase {
                index: o.drawn.index,
                trajectory: o.drawn.trajectory.clone(),
                max_error_m: o.max_error_m.is_finite().then_some(o.max_error_m),
                diverged: o.diverged,
                mass_estimate_ratio: o.drawn.mass_estimate_ratio,
                thrust_coefficient_ratio: o.drawn.thrust_coefficient_ratio,
                wind_mean_ned_m_s: o.drawn.wind_mean_ned(),
                turbulence_w20_kt: o.drawn.turbulence_w20_kt,
                scenario_file: file,
            });
        }
        laws.push(LawSummary {
            law: *law,
            draws: a.n,
            diverged_share: a.diverged as f64 / n,
            left_bound_share: a.left_bound as f64 / n,
            never_settled_share: a.never_settled as f64 / (a.n - a.diverged).max(1) as f64,
            mae_m: spread(&a.mae, any),
            max_error_m: spread(&a.max_error, any),
            st_sum_s: spread(&a.st_sum, false),
            effort_rad: spread(&a.effort, any),
            chatter_rad_s: spread(&a.chatter, any),
            worst,
            lost_by_wind_m_s: bins(&a.by_wind, 0.0, WIND_BIN),
            lost_by_mass_ratio: bins(&a.by_mass, MASS_LO, MASS_BIN),
        });
    }
    Ok(SweepReport {
        campaign: c.name.clone(),
        seed: c.seed,
        draws_per_law: c.draws_per_law,
        duration_s: c.duration_s,
        safety_bound_m: c.safety_bound_m,
        wall_s: wall,
        vehicle_s_per_s: flights as f64 * c.duration_s / wall.max(1e-9),
        laws,
        shards: Vec::new(),
    })
}

/// The table `sweep` prints.
pub fn render(r: &SweepReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "quadstack sweep: campaign {} (seed {}), {} draws per law of {} s, safety bound {} m, in {:.1} s wall ({:.0} vehicle-s per s)",
        r.campaign, r.seed, r.draws_per_law, r.duration_s, r.safety_bound_m, r.wall_s, r.vehicle_s_per_s
    );
    let _ = writeln!(
        s,
        "\n{:<8} {:>9} {:>9} {:>9}   {:>25}   {:>25}   {:>17}",
        "law",
        "diverged",
        "left",
        "unsettld",
        "max |e| m: p50 p90 p99 worst",
        "MAE m: p50 p90 p99",
        "chatter p50 p99"
    );
    let f = |x: Option<f64>| x.map_or("inf".to_string(), |v| format!("{v:.3}"));
    for l in &r.laws {
        let (m, a, c) = (l.max_error_m, l.mae_m, l.chatter_rad_s);
        let _ = writeln!(
            s,
            "{:<8} {:>8.1}% {:>8.1}% {:>8.1}%   {:>25}   {:>25}   {:>17}",
            l.law.name(),
            100.0 * l.diverged_share,
            100.0 * l.left_bound_share,
            100.0 * l.never_settled_share,
            m.map_or("-".into(), |m| format!(
                "{:.3} {:.3} {:.3} {}",
                m.median,
                m.p90,
                m.p99,
                f(m.worst)
            )),
            a.map_or("-".into(), |a| format!(
                "{:.3} {:.3} {:.3}",
                a.median, a.p90, a.p99
            )),
            c.map_or("-".into(), |c| format!("{:.3} {:.3}", c.median, c.p99)),
        );
    }
    s
}

/// Throughput of repeated runs: median and p99 of the wall time, and the vehicle-seconds
/// per wall second at each (the p99 wall time gives the slow end of the throughput).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Throughput {
    pub median_wall_s: f64,
    pub p99_wall_s: f64,
    pub median_vehicle_s_per_s: f64,
    pub p99_vehicle_s_per_s: f64,
}

fn throughput(mut walls: Vec<f64>, vehicle_s: f64) -> Throughput {
    walls.sort_by(|a, b| a.total_cmp(b));
    let (m, p) = (
        vehicle::stats::quantile(&walls, 0.5),
        vehicle::stats::quantile(&walls, 0.99),
    );
    Throughput {
        median_wall_s: m,
        p99_wall_s: p,
        median_vehicle_s_per_s: vehicle_s / m,
        p99_vehicle_s_per_s: vehicle_s / p,
    }
}

/// `quadstack bench sweep`: throughput in vehicle-seconds flown per wall second on every
/// core, for a campaign and, as the baseline in the same run, for `compare`'s matrix
/// (interleaved repeats, so a slow phase of the machine hits both).
#[derive(Debug, Clone, Serialize)]
pub struct SweepBench {
    pub repeats: usize,
    pub threads: usize,
    pub sweep_flights: u64,
    pub sweep: Throughput,
    pub matrix_runs: usize,
    pub matrix: Throughput,
    /// Sweep over matrix throughput, at the medians.
    pub ratio: f64,
}

pub fn bench(c: &Campaign, repeats: usize) -> Result<SweepBench> {
    if repeats == 0 {
        anyhow::bail!("--repeats: must be at least 1");
    }
    let vehicle = crate::config::load_vehicle("iris")?;
    let gains = c.gains.clone();
    let scenarios = crate::compare::Matrix::full().scenarios(&vehicle, &gains);
    let matrix_vehicle_s: f64 = scenarios.iter().map(|s| s.duration_s).sum();
    let (mut sw, mut mx) = (Vec::new(), Vec::new());
    let mut flights = 0;
    for _ in 0..repeats {
        let t0 = Instant::now();
        std::hint::black_box(crate::compare::run_all(&scenarios, None, false));
        mx.push(t0.elapsed().as_secs_f64());
        let (_, n, wall) = fly_all(c, Shard::WHOLE, false)?;
        flights = n;
        sw.push(wall);
    }
    let sweep = throughput(sw, flights as f64 * c.duration_s);
    let matrix = throughput(mx, matrix_vehicle_s);
    Ok(SweepBench {
        repeats,
        threads: rayon::current_num_threads(),
        sweep_flights: flights,
        ratio: sweep.median_vehicle_s_per_s / matrix.median_vehicle_s_per_s,
        sweep,
        matrix_runs: scenarios.len(),
        matrix,
    })
}
