//! `quadstack tune --law LAW --campaign FILE`: a law's gains optimised over a campaign's
//! training draws with argmin's Nelder-Mead simplex, then judged on held-out draws.
//!
//! - **Parameters**: the law's loop gains ([`tuned_names`]; limits, ratios and filter
//!   constants stay as shipped), searched in log space, so every gain stays positive and a
//!   step is a ratio.
//! - **Objective** per flight: ΣIAE/T (the mean |e| summed over x, y, z, m) +
//!   `effort_weight` · ∫‖ω_d‖dt/T (rad/s) + `chatter_weight` · chattering (rad/s); a lost
//!   flight costs [`LOST_COST`]. The cost of a gain set is the mean over the draws.
//! - **Constraints**: each gain within [shipped/[`SEARCH_RATIO`], shipped·[`SEARCH_RATIO`]]
//!   and the law's validation (its ranges; PID's Routh condition kp·kd > ki), IBS's Routh
//!   condition, and the cross-term weight inside its bound ([`flight::scenario::Scenario::cross_term_bound`])
//!   for every draw; a violating point costs [`INFEASIBLE_COST`], which Nelder-Mead walks away from.
//! - **Training / validation**: draws 0..train of the campaign (per law: its own seed stream)
//!   train, draws train..train+validate are held out; the report gives both, for the shipped
//!   gains (Table I for PD, PID, BS; Sec. V for SM) and the tuned ones, so over-fitting shows
//!   as a validation cost that does not fall with the training cost.

use std::path::Path;

use anyhow::{bail, Context, Result};
use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use flight::scenario::Scenario;
use position_control::{LawGains, LawKind};
use rayon::prelude::*;
use serde::Serialize;

use crate::sweep::campaign::Campaign;

/// What a lost flight costs (≫ any flown flight's ΣIAE/T).
pub const LOST_COST: f64 = 10.0;
/// What a gain set outside the constraints costs.
pub const INFEASIBLE_COST: f64 = 1.0e3;
/// How far from the shipped value a gain may go, as a ratio either way.
pub const SEARCH_RATIO: f64 = 5.0;

/// The gains `tune` moves, per law.
pub fn tuned_names(kind: LawKind) -> &'static [&'static str] {
    match kind {
        LawKind::Pd => &["kp", "kd"],
        LawKind::Pid => &["kp", "kd", "ki"],
        LawKind::Bs => &["k1", "k2"],
        LawKind::Ibs => &["k1", "k2", "ki"],
        LawKind::Sm => &["lambda", "mu"],
        LawKind::Abs => &["k1", "k2", "gamma"],
        LawKind::Ism => &["lambda", "mu", "ki"],
        LawKind::Stsm => &["lambda", "k_alpha", "k_beta"],
        LawKind::Cascade => &["xy_p", "z_p", "xy_vel_p", "xy_vel_i", "z_vel_p", "z_vel_i"],
    }
}

#[derive(Debug, Clone)]
pub struct TuneOptions {
    pub law: LawKind,
    pub train: u64,
    pub validate: u64,
    pub iters: u64,
    pub effort_weight: f64,
    pub chatter_weight: f64,
    /// Where each gain set's flights are flown: here (None) or as a sharded evaluation.
    pub shards: Option<Shards>,
}

/// A tuning run's evaluations flown as shards: each gain set's draws split over `count`
/// shards (draw i to shard i mod count), each shard a `quadstack tune-eval` process, run
/// by `runner`; the per-draw figures come back and are summed in draw order, so the result
/// is the local run's to the last bit.
#[derive(Debug, Clone)]
pub struct Shards {
    pub count: u64,
    pub runner: Runner,
    /// The campaign file the shards load (the one `tune` was given).
    pub campaign: std::path::PathBuf,
    /// Where the requests and the shards' answers go (each evaluation a folder of its own).
    pub workdir: std::path::PathBuf,
    /// The binary the shards run (this one).
    pub quadstack: std::path::PathBuf,
}

#[derive(Debug, Clone)]
pub enum Runner {
    /// `count` child processes here, the cores shared between them.
    Local,
    /// One Slurm array per evaluation (`sbatch --wait --array=1-N SCRIPT`), with these
    /// options; SCRIPT is `deploy/slurm/tune-eval.sbatch` or the user's.
    Slurm {
        script: std::path::PathBuf,
        options: Vec<String>,
    },
}

/// One flight's figures, as a shard returns them (`tune-eval`): enough for [`Score`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, Serialize)]
pub struct DrawScore {
    pub index: u64,
    pub lost: bool,
    /// ΣIAE/T [m].
    pub iae: f64,
    /// ∫‖ω_d‖dt/T [rad/s].
    pub effort: f64,
    pub chatter: f64,
}

/// What a `tune-eval` shard is asked: the campaign, the law's full gains (every one, so the
/// shard flies exactly these values) and the draws.
#[derive(Debug, Clone, serde::Deserialize, Serialize)]
pub struct EvalRequest {
    pub campaign: std::path::PathBuf,
    /// [`Campaign::digest`] of the campaign the tuning run loaded: a file changed since is
    /// refused by the shard, not flown.
    pub campaign_digest: String,
    pub law: String,
    pub gains: Vec<(String, f64)>,
    pub draws: std::ops::Range<u64>,
}

/// A shard's answer: its draws' figures, in draw order.
#[derive(Debug, Clone, serde::Deserialize, Serialize)]
pub struct EvalAnswer {
    pub shard: crate::sweep::Shard,
    pub binary: String,
    pub host: String,
    pub draws: Vec<DrawScore>,
}

/// One flight's figures; a lost flight's are 0 (only its loss is costed, and its figures
/// may not be finite, which JSON cannot carry to a sharded run).
fn draw_score(index: u64, r: &flight::judge::RunResult) -> DrawScore {
    if r.diverged {
        return DrawScore {
            index,
            lost: true,
            iae: 0.0,
            effort: 0.0,
            chatter: 0.0,
        };
    }
    let t = r.duration_s;
    DrawScore {
        index,
        lost: false,
        iae: (r.metrics.x.iae + r.metrics.y.iae + r.metrics.z.iae) / t,
        effort: r.effort.omega_d_integral_rad / t,
        chatter: r.effort.chatter_rad_s,
    }
}

/// The law's gains in `req` applied to the campaign's: the very values the tuning run chose.
fn request_gains(c: &Campaign, req: &EvalRequest) -> Result<(LawKind, LawGains)> {
    let law = LawKind::parse(&req.law).context("tune-eval")?;
    let mut p = position_control::gains::GainPatch::new(law);
    for (k, v) in &req.gains {
        p.set(k, *v)
            .map_err(|e| anyhow::anyhow!("tune-eval: {e}"))?;
    }
    let g = c
        .gains
        .get(law)
        .patched(&p)
        .map_err(|e| anyhow::anyhow!("tune-eval: {e}"))?;
    Ok((law, g))
}

/// `quadstack tune-eval`: fly shard `shard` of the request's draws (draw i when
/// i mod N = I−1) with its gains; the figures in draw order.
pub fn eval_shard(req: &EvalRequest, shard: crate::sweep::Shard) -> Result<EvalAnswer> {
    let c = Campaign::load(&req.campaign)?;
    if c.digest() != req.campaign_digest {
        bail!(
            "tune-eval: {} changed since the tuning run loaded it (its digest differs)",
            req.campaign.display()
        );
    }
    let (law, g) = request_gains(&c, req)?;
    let draws: Vec<u64> = req
        .draws
        .clone()
        .filter(|i| i % shard.count == shard.index)
        .collect();
    let scenarios = draws
        .iter()
        .map(|i| {
            let mut s = c.draw(law, *i).scenario(&c, &c.gains)?;
            s.law = g;
            Ok(s)
        })
        .collect::<Result<Vec<_>>>()?;
    let results: Vec<_> = scenarios
        .par_iter()
        .map(|s| flight::sim::run(s, None).0)
        .collect();
    Ok(EvalAnswer {
        shard,
        binary: crate::sweep::binary_version(),
        host: crate::sweep::host_name(),
        draws: draws
            .iter()
            .zip(&results)
            .map(|(i, r)| draw_score(*i, r))
            .collect(),
    })
}

/// Fly `draws` with `g` as `shards` says; the figures in draw order.
fn eval_sharded(
    sh: &Shards,
    campaign_digest: &str,
    law: LawKind,
    g: &LawGains,
    draws: std::ops::Range<u64>,
    evaluation: u64,
) -> Result<Vec<DrawScore>> {
    let dir = sh.workdir.join(format!("eval-{evaluation:05}"));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let req = EvalRequest {
        campaign: sh.campaign.clone(),
        campaign_digest: campaign_digest.to_string(),
        law: law.name().to_string(),
        gains: g.named(),
        draws: draws.clone(),
    };
    let request = dir.join("request.json");
    std::fs::write(&request, serde_json::to_string(&req)?)
        .with_context(|| format!("{}: cannot write", request.display()))?;
    let answer = |i: u64| dir.join(format!("answer-{i}-of-{}.json", sh.count));
    // A reused --workdir: an answer left there is not this evaluation's.
    for i in 1..=sh.count {
        let _ = std::fs::remove_file(answer(i));
    }
    match &sh.runner {
        Runner::Local => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
            let threads = (cores / sh.count).max(1);
            let mut children = Vec::new();
            for i in 1..=sh.count {
                let child = std::process::Command::new(&sh.quadstack)
                    .arg("tune-eval")
                    .arg("--request")
                    .arg(&request)
                    .arg("--shard")
                    .arg(format!("{i}/{}", sh.count))
                    .arg("--out")
                    .arg(answer(i))
                    .env("RAYON_NUM_THREADS", threads.to_string())
                    .stdout(std::process::Stdio::null())
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .with_context(|| format!("starting {}", sh.quadstack.display()))?;
                children.push(ChildGuard(Some(child)));
            }
            for (i, c) in children.iter_mut().enumerate() {
                let Some(child) = c.0.take() else { continue };
                let o = child.wait_with_output().context("tune-eval shard")?;
                if !o.status.success() {
                    bail!(
                        "tune-eval shard {}/{}: {}",
                        i + 1,
                        sh.count,
                        String::from_utf8_lossy(&o.stderr).trim()
                    );
                }
            }
        }
        Runner::Slurm { script, options } => {
            let o = std::process::Command::new("sbatch")
                .arg("--wait")
                .arg(format!("--array=1-{}", sh.count))
                .arg(format!("--output={}/slurm-%A_%a.out", dir.display()))
                .args(options)
                .arg(script)
                .arg(&request)
                .arg(sh.count.to_string())
                .arg(&dir)
                .arg(&sh.quadstack)
                .output()
                .context("sbatch (is Slurm's client installed and SLURM_CONF set?)")?;
            if !o.status.success() {
                bail!(
                    "the Slurm array of evaluation {evaluation} failed: {} (logs in {})",
                    String::from_utf8_lossy(&o.stderr).trim(),
                    dir.display()
                );
            }
        }
    }
    let mut all = Vec::new();
    for i in 1..=sh.count {
        let p = answer(i);
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
        let a: EvalAnswer = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a whole tune-eval answer", p.display()))?;
        if a.binary != crate::sweep::binary_version() {
            bail!("{}: flown by {}, not by this binary", p.display(), a.binary);
        }
        if a.shard.index + 1 != i || a.shard.count != sh.count {
            bail!(
                "{}: the answer of shard {}/{}",
                p.display(),
                a.shard.index + 1,
                a.shard.count
            );
        }
        all.extend(a.draws);
    }
    all.sort_by_key(|d| d.index);
    let want: Vec<u64> = draws.collect();
    if all.iter().map(|d| d.index).ne(want.iter().copied()) {
        bail!(
            "evaluation {evaluation}: the shards answered {} draws, not the {} asked",
            all.len(),
            want.len()
        );
    }
    Ok(all)
}

/// A child killed and reaped if dropped before it was waited for (a failed sibling).
struct ChildGuard(Option<std::process::Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A gain set's figures over a set of draws.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Score {
    /// The objective (mean over the draws).
    pub cost: f64,
    /// Mean ΣIAE/T of the flights not lost [m].
    pub iae_per_s_m: f64,
    /// Mean ∫‖ω_d‖dt/T [rad/s].
    pub effort_rad_s: f64,
    /// Mean chattering [rad/s].
    pub chatter_rad_s: f64,
    /// Flights lost.
    pub lost: u64,
    pub flights: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    pub label: String,
    pub gains: Vec<(String, f64)>,
    /// Its closed-loop margins in the rule book's loop (the constraint the search keeps):
    /// gain margin and phase margin [deg], x,y and z.
    pub margins: [f64; 4],
    pub train: Score,
    pub validation: Score,
}

#[derive(Debug, Clone, Serialize)]
pub struct TuneReport {
    pub law: LawKind,
    pub campaign: String,
    pub train_draws: u64,
    pub validation_draws: u64,
    pub iterations: u64,
    pub cost_evaluations: u64,
    pub effort_weight: f64,
    pub chatter_weight: f64,
    pub candidates: Vec<Candidate>,
}

struct Objective<'a> {
    campaign: &'a Campaign,
    law: LawKind,
    shipped: LawGains,
    names: &'static [&'static str],
    train: std::ops::Range<u64>,
    effort_weight: f64,
    chatter_weight: f64,
    evaluations: std::sync::atomic::AtomicU64,
    shards: Option<Shards>,
    /// [`Campaign::digest`], once, for a sharded run's requests.
    campaign_digest: String,
    /// The rule book's loop (`flight::rules`): a point outside its margins is infeasible.
    rules: flight::rules::LoopModel,
}

impl Objective<'_> {
    fn shipped_values(&self) -> Vec<f64> {
        let named = self.shipped.named();
        self.names
            .iter()
            .map(|n| {
                named
                    .iter()
                    .find(|(k, _)| k == n)
                    .map(|(_, v)| *v)
                    .unwrap_or(f64::NAN)
            })
            .collect()
    }

    /// The gains at log-space point `x`, or why they are outside the constraints.
    fn gains_at(&self, x: &[f64]) -> anyhow::Result<LawGains> {
        let shipped = self.shipped_values();
        let mut t = toml::Table::new();
        for ((name, xi), s) in self.names.iter().zip(x).zip(&shipped) {
            let v = xi.exp();
            if !v.is_finite() || v > s * SEARCH_RATIO || v < s / SEARCH_RATIO {
                anyhow::bail!("{name} = {v} outside its search range");
            }
            t.insert((*name).to_string(), toml::Value::Float(v));
        }
        let g = self
            .shipped
            .with_overrides(&t)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        stability(&g)?;
        self.rules.check(&g).map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(g)
    }

    fn scenarios(&self, g: LawGains, draws: std::ops::Range<u64>) -> Result<Vec<Scenario>> {
        let base = &self.campaign.gains;
        draws
            .map(|i| {
                let mut s = self
                    .campaign
                    .draw(self.law, i)
                    .scenario(self.campaign, base)?;
                s.law = g;
                Ok(s)
            })
            .collect()
    }

    fn score(&self, g: LawGains, draws: std::ops::Range<u64>) -> Result<Score> {
        let evaluation = self
            .evaluations
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let scenarios = self.scenarios(g, draws.clone())?;
        for s in &scenarios {
            if let Some((bound, _)) = s.cross_term_bound() {
                if s.attitude.cross_term_weight > bound {
                    return Ok(Score {
                        cost: INFEASIBLE_COST,
                        iae_per_s_m: f64::NAN,
                        effort_rad_s: f64::NAN,
                        chatter_rad_s: f64::NAN,
                        lost: 0,
                        flights: 0,
                    });
                }
            }
        }
        let results: Vec<DrawScore> = match &self.shards {
            None => scenarios
                .par_iter()
                .zip(draws.clone().collect::<Vec<_>>())
                .map(|(s, i)| draw_score(i, &flight::sim::run(s, None).0))
                .collect(),
            Some(sh) => eval_sharded(sh, &self.campaign_digest, self.law, &g, draws, evaluation)?,
        };
        // Summed in draw order, however they were flown.
        let n = results.len() as f64;
        let (mut cost, mut iae, mut effort, mut chatter, mut lost) = (0.0, 0.0, 0.0, 0.0, 0);
        for r in &results {
            if r.lost {
                lost += 1;
                cost += LOST_COST;
                continue;
            }
            let (i, e, c) = (r.iae, r.effort, r.chatter);
            cost += i + self.effort_weight * e + self.chatter_weight * c;
            iae += i;
            effort += e;
            chatter += c;
        }
        let flown = (results.len() as u64 - lost).max(1) as f64;
        Ok(Score {
            cost: cost / n,
            iae_per_s_m: iae / flown,
            effort_rad_s: effort / flown,
            chatter_rad_s: chatter / flown,
            lost,
            flights: results.len() as u64,
        })
    }
}

/// Closed-loop conditions beyond the gains' own validation.
fn stability(g: &LawGains) -> anyhow::Result<()> {
    if let LawGains::Ibs(g) = g {
        // Routh-Hurwitz for s³ + (k1+k2) s² + (k1 k2 + 1 + k_i) s + k2 k_i.
        let (a2, a1, a0) = (g.k1 + g.k2, g.k1 * g.k2 + 1.0 + g.ki, g.k2 * g.ki);
        if a2 * a1 <= a0 {
            anyhow::bail!(
                "IBS unstable: (k1+k2)(k1k2+1+ki) = {} ≤ k2 ki = {a0}",
                a2 * a1
            );
        }
    }
    Ok(())
}

/// The training cost, as argmin sees it.
struct TrainingCost<'a, 'b>(&'a Objective<'b>);

impl CostFunction for TrainingCost<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, argmin::core::Error> {
        match self.0.gains_at(x) {
            Err(_) => Ok(INFEASIBLE_COST),
            Ok(g) => Ok(self.0.score(g, self.0.train.clone())?.cost),
        }
    }
}

/// Tune, validate, report. `out` receives the tuned gains as a gains file (`[LAW]` table).
pub fn tune(c: &Campaign, o: &TuneOptions, out: Option<&Path>) -> Result<TuneReport> {
    if o.train == 0 || o.validate == 0 {
        bail!("--train and --validate must be at least 1");
    }
    let weight_ok = |w: f64| w.is_finite() && w >= 0.0;
    if !weight_ok(o.effort_weight) || !weight_ok(o.chatter_weight) {
        bail!("--effort-weight and --chatter-weight must be finite and ≥ 0");
    }
    if !c.laws.contains(&o.law) {
        bail!("campaign `{}` does not fly {}", c.name, o.law);
    }
    let shipped = c.gains.get(o.law);
    let obj = Objective {
        campaign: c,
        law: o.law,
        shipped,
        names: tuned_names(o.law),
        train: 0..o.train,
        effort_weight: o.effort_weight,
        chatter_weight: o.chatter_weight,
        evaluations: 0.into(),
        shards: o.shards.clone(),
        campaign_digest: if o.shards.is_some() {
            c.digest()
        } else {
            String::new()
        },
        rules: flight::rules::LoopModel::of(&c.draw(o.law, 0).scenario(c, &c.gains)?),
    };
    let validation = o.train..o.train + o.validate;
    let x0: Vec<f64> = obj.shipped_values().iter().map(|v| v.ln()).collect();
    // The starting simplex: the shipped point and one 35% step up each gain.
    let mut simplex = vec![x0.clone()];
    for i in 0..x0.len() {
        let mut x = x0.clone();
        x[i] += 0.3;
        simplex.push(x);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-4)
        .context("Nelder-Mead set-up")?;
    let res = Executor::new(TrainingCost(&obj), solver)
        .configure(|s| s.max_iters(o.iters))
        .run()
        .context("Nelder-Mead")?;
    let state = res.state();
    let best = state
        .get_best_param()
        .cloned()
        .context("Nelder-Mead returned no point")?;
    let iterations = state.get_iter();
    let tuned = obj
        .gains_at(&best)
        .map_err(|e| anyhow::anyhow!("the best point is infeasible: {e}"))?;

    let thesis = matches!(
        o.law,
        LawKind::Pd | LawKind::Pid | LawKind::Bs | LawKind::Sm
    );
    let shipped_label = if c.gains_file.is_some() {
        "the campaign's gains_file"
    } else if thesis {
        "shipped = thesis (Table I / Sec. V)"
    } else {
        "shipped"
    };
    let mut candidates = Vec::new();
    for (label, g) in [(shipped_label, shipped), ("tuned", tuned)] {
        let m = obj
            .rules
            .margins(&g)
            .map_err(|e| anyhow::anyhow!("{label}: {e}"))?;
        candidates.push(Candidate {
            label: label.into(),
            gains: pick(&g, obj.names),
            margins: [m.xy.gain(), m.xy.phase(), m.z.gain(), m.z.phase()],
            train: obj.score(g, obj.train.clone())?,
            validation: obj.score(g, validation.clone())?,
        });
    }
    if let Some(path) = out {
        let mut root = toml::Table::new();
        let mut t = toml::Table::new();
        for (k, v) in pick(&tuned, obj.names) {
            t.insert(k, toml::Value::Float(v));
        }
        root.insert(o.law.name().into(), toml::Value::Table(t));
        let text = format!(
            "# Gains tuned by `quadstack tune --law {} --campaign` ({}, {} training draws, validated on\n\
             # {} held-out). Use from a scenario (or a deployment's [flight]): gains_file = \"{}\"\n{}",
            o.law,
            c.name,
            o.train,
            o.validate,
            path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default(),
            toml::to_string(&root)?
        );
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(TuneReport {
        law: o.law,
        campaign: c.name.clone(),
        train_draws: o.train,
        validation_draws: o.validate,
        iterations,
        cost_evaluations: obj.evaluations.load(std::sync::atomic::Ordering::Relaxed),
        effort_weight: o.effort_weight,
        chatter_weight: o.chatter_weight,
        candidates,
    })
}

fn pick(g: &LawGains, names: &[&str]) -> Vec<(String, f64)> {
    g.named()
        .into_iter()
        .filter(|(k, _)| names.contains(&k.as_str()))
        .collect()
}

/// The report as text.
pub fn render(r: &TuneReport) -> String {
    let mut s = format!(
        "quadstack tune: {} on campaign {} — {} training draws, {} held out; {} Nelder-Mead iterations, {} cost evaluations\n\
         objective per flight: ΣIAE/T + {} · ∫‖ω_d‖dt/T + {} · chatter (lost: {LOST_COST})\n\n",
        r.law, r.campaign, r.train_draws, r.validation_draws, r.iterations, r.cost_evaluations,
        r.effort_weight, r.chatter_weight
    );
    s += &format!(
        "{:<38} {:>9} {:>9} {:>9} {:>9} {:>9} {:>5}   gains\n",
        "gains", "train", "valid.", "ΣIAE/T", "effort", "chatter", "lost"
    );
    for c in &r.candidates {
        let g: Vec<String> = c.gains.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
        s += &format!(
            "{:<38} {:>9.4} {:>9.4} {:>9.4} {:>9.3} {:>9.4} {:>5}   {}\n",
            c.label,
            c.train.cost,
            c.validation.cost,
            c.validation.iae_per_s_m,
            c.validation.effort_rad_s,
            c.validation.chatter_rad_s,
            c.validation.lost,
            g.join(", ")
        );
    }
    s += "(ΣIAE/T, effort, chatter and lost on the held-out draws)\n";
    s += &format!(
        "margins (the search keeps gain ≥ {}, phase ≥ {}°; flight::rules::MARGINS):\n",
        flight::rules::MARGINS.gain,
        flight::rules::MARGINS.phase_deg
    );
    for c in &r.candidates {
        let [gxy, pxy, gz, pz] = c.margins;
        s += &format!(
            "  {:<36} gain x,y {gxy:.2} z {gz:.2}, phase x,y {pxy:.0}° z {pz:.0}°\n",
            c.label
        );
    }
    s
}
