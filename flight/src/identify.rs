//! The rate loop that executes the inner loop's body rates, identified from a flight: per
//! axis, the measured body rate ω against the rate setpoint ω_d the chain sent, as a dead
//! time and a first-order lag,
//!
//! ω(s) / ω_d(s) = K e^{−s d} / (1 + s τ),
//!
//! fitted by output error (the model driven by the setpoints alone, compared with the
//! measured rates: noise on ω does not bias it, as it would a one-step-ahead regression).
//! The setpoint of step k is held from the time of the state it answers (the chain computes
//! it on that state's arrival; the bridge stamps the state with that arrival), so d is the whole loop's dead time as the margins' model
//! sees it: the estimate's transport to the companion computer, the chain, the link back
//! and PX4's own rate loop and motors up to the rate PX4 measures. K (≈ 1: PX4's rate
//! controller integrates) and an offset (gyro bias, trim) are fitted too and reported.
//!
//! No IPC and no files here: `quadstack px4 identify` reads the recording.

/// One state of a flight with the rate setpoint that answered it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateSample {
    /// The state's time [s].
    pub t: f64,
    /// The rate setpoint sent in answer (FRD) [rad/s].
    pub omega_d: [f64; 3],
    /// The body rate measured (FRD) [rad/s].
    pub omega: [f64; 3],
}

/// One axis's fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFit {
    /// Dead time [s].
    pub delay_s: f64,
    /// First-order time constant [s].
    pub tau_s: f64,
    /// Steady-state gain [-].
    pub gain: f64,
    /// Share of the measured rate's variance the model explains [-].
    pub r2: f64,
    /// Standard deviation of the setpoints [rad/s]: how much the flight excited the loop.
    pub excitation_rad_s: f64,
}

impl AxisFit {
    /// The fit as a vehicle file's axis of `[px4_rate_loop]`.
    pub fn rate_axis(&self) -> vehicle::RateAxis {
        vehicle::RateAxis {
            delay_s: self.delay_s,
            tau_s: self.tau_s,
        }
    }

    /// The −3 dB bandwidth, 1/(2π τ) [Hz] (the dead time leaves the magnitude alone).
    pub fn bandwidth_hz(&self) -> f64 {
        1.0 / (2.0 * std::f64::consts::PI * self.tau_s)
    }
}

/// The axes' fits and what they were fitted on: roll and pitch (the tilt loop the margins'
/// model flies: both needed), yaw if the flight identified it too (a hover seldom excites
/// it: why not, otherwise).
#[derive(Debug, Clone, PartialEq)]
pub struct RateLoopFit {
    pub axes: [AxisFit; 2],
    pub yaw: Result<AxisFit, IdentifyError>,
    pub samples: usize,
    pub duration_s: f64,
    /// The median interval between states [s].
    pub interval_p50_s: f64,
}

impl RateLoopFit {
    /// The vehicle file's `[px4_rate_loop]` of this fit (yaw when identified).
    pub fn rate_loop(&self) -> vehicle::Px4RateLoop {
        vehicle::Px4RateLoop {
            roll: self.axes[0].rate_axis(),
            pitch: self.axes[1].rate_axis(),
            yaw: self.yaw.as_ref().ok().map(|a| a.rate_axis()),
        }
    }
}

/// The axes' names, in order.
pub const AXES: [&str; 3] = ["roll", "pitch", "yaw"];

/// The least share of a rate's variance the fit must explain to be taken. The fit is an
/// open-loop one on a closed loop: what moves the rates besides the setpoints (turbulence the
/// chain corrects) is correlated with the setpoints and biases it — a turbulent hover of the
/// stand-in PX4 explained 0.66-0.71 with the dead time and lag traded for each other (57 ms
/// and 2.5 ms for a 50 ms lag); SIH's flights explain 0.92-1.00.
pub const MIN_R2: f64 = 0.9;
/// The least standard deviation of the setpoints on an axis [rad/s]: below it the flight
/// did not excite the loop enough to tell its lag from its noise.
pub const MIN_EXCITATION_RAD_S: f64 = 0.05;
/// The dead times and time constants searched [s].
pub const DELAY_MAX_S: f64 = 0.3;
pub const TAU_MIN_S: f64 = 0.002;
pub const TAU_MAX_S: f64 = 1.0;
/// The least flight to fit on [s], and the first part of it left out of the residual (the
/// model starts from the measured rate and needs a moment to forget it) [s].
pub const MIN_DURATION_S: f64 = 5.0;
const BURN_IN_S: f64 = 1.0;
/// The fit's time grid [s].
const H: f64 = 0.001;

/// Why a flight does not identify the rate loop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("{samples} states over {duration_s:.1} s: too short to identify the rate loop (at least {MIN_DURATION_S} s of flight with rate setpoints)")]
    TooShort { samples: usize, duration_s: f64 },
    #[error("the {axis} rate setpoints vary by {std:.3} rad/s (standard deviation): too little to identify the loop (at least {MIN_EXCITATION_RAD_S}); fly a manoeuvre, or a trajectory, not a still hover")]
    NoExcitation { axis: &'static str, std: f64 },
    #[error("the {axis} fit explains {r2:.2} of the measured rate's variance (at least {MIN_R2} needed): the loop is not a dead time and a lag, or the recording is not of one flight")]
    PoorFit { axis: &'static str, r2: f64 },
    #[error("the {axis} {what} came out at the search's limit ({value:.3} s): not identified")]
    AtLimit {
        axis: &'static str,
        what: &'static str,
        value: f64,
    },
    #[error("the link delivered a state every {interval_ms:.1} ms (median), too slow to see a {axis} loop of {loop_ms:.1} ms (dead time plus lag); at least two states per loop time are needed")]
    LinkTooSlow {
        axis: &'static str,
        interval_ms: f64,
        loop_ms: f64,
    },
}

/// Identify the rate loop from a flight's states and the setpoints that answered them (in
/// time order).
pub fn identify(samples: &[RateSample]) -> Result<RateLoopFit, IdentifyError> {
    let n = samples.len();
    let duration_s = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    };
    if n < 50 || duration_s < MIN_DURATION_S {
        return Err(IdentifyError::TooShort {
            samples: n,
            duration_s,
        });
    }
    let mut gaps: Vec<f64> = samples.windows(2).map(|w| w[1].t - w[0].t).collect();
    let interval_p50_s = vehicle::stats::Percentiles::of(&mut gaps).map_or(0.0, |p| p.p50);
    let roll = fit_axis(samples, 0, interval_p50_s)?;
    let pitch = fit_axis(samples, 1, interval_p50_s)?;
    Ok(RateLoopFit {
        axes: [roll, pitch],
        yaw: fit_axis(samples, 2, interval_p50_s),
        samples: n,
        duration_s,
        interval_p50_s,
    })
}

/// One axis (0 roll, 1 pitch, 2 yaw), refused with the reason.
fn fit_axis(
    samples: &[RateSample],
    i: usize,
    interval_p50_s: f64,
) -> Result<AxisFit, IdentifyError> {
    let axis = AXES[i];
    let grid = Grid::new(samples, i);
    let std = grid.setpoint_std();
    if std < MIN_EXCITATION_RAD_S {
        return Err(IdentifyError::NoExcitation { axis, std });
    }
    let f = grid.fit();
    if f.delay_s >= DELAY_MAX_S - 2.0 * H {
        return Err(IdentifyError::AtLimit {
            axis,
            what: "dead time",
            value: f.delay_s,
        });
    }
    if f.tau_s <= TAU_MIN_S * 1.05 || f.tau_s >= TAU_MAX_S * 0.95 {
        return Err(IdentifyError::AtLimit {
            axis,
            what: "time constant",
            value: f.tau_s,
        });
    }
    if f.r2 < MIN_R2 {
        return Err(IdentifyError::PoorFit { axis, r2: f.r2 });
    }
    if interval_p50_s > 0.5 * (f.delay_s + f.tau_s) {
        return Err(IdentifyError::LinkTooSlow {
            axis,
            interval_ms: interval_p50_s * 1e3,
            loop_ms: (f.delay_s + f.tau_s) * 1e3,
        });
    }
    Ok(AxisFit {
        excitation_rad_s: std,
        ..f
    })
}

/// One axis on the fit's 1 ms grid: the setpoint held from each state's time, and the
/// measured rates with their grid index.
struct Grid {
    u: Vec<f64>,
    measured: Vec<(usize, f64)>,
    y0: f64,
}

impl Grid {
    fn new(samples: &[RateSample], axis: usize) -> Self {
        let t0 = samples[0].t;
        let idx = |t: f64| ((t - t0) / H).round().max(0.0) as usize;
        let len = idx(samples[samples.len() - 1].t) + 1;
        let mut u = vec![0.0; len];
        for (j, w) in samples.iter().enumerate() {
            let from = idx(w.t);
            let to = samples.get(j + 1).map_or(len, |nx| idx(nx.t)).min(len);
            for v in u.iter_mut().take(to).skip(from) {
                *v = w.omega_d[axis];
            }
        }
        let burn = idx(t0 + BURN_IN_S);
        let measured = samples
            .iter()
            .map(|s| (idx(s.t), s.omega[axis]))
            .filter(|(k, _)| *k >= burn && *k < len)
            .collect();
        Self {
            u,
            measured,
            y0: samples[0].omega[axis],
        }
    }

    fn setpoint_std(&self) -> f64 {
        let n = self.u.len() as f64;
        let mean = self.u.iter().sum::<f64>() / n;
        (self.u.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
    }

    /// The residual of the best gain and offset for a dead time of `d` grid steps and a
    /// time constant τ: (sum of squares, gain, total sum of squares).
    fn residual(&self, d: usize, tau: f64) -> (f64, f64, f64) {
        let a = (-H / tau).exp();
        let mut y = self.y0;
        // The model's rate ŷ at each measured one, into the sums of ω ≈ K ŷ + c's least
        // squares (closed form below).
        let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut next = 0;
        for k in 0..self.u.len() {
            while let Some(&(_, yv)) = self.measured.get(next).filter(|(i, _)| *i == k) {
                sx += y;
                sy += yv;
                sxx += y * y;
                sxy += y * yv;
                syy += yv * yv;
                next += 1;
            }
            let input = if k >= d { self.u[k - d] } else { self.u[0] };
            y = a * y + (1.0 - a) * input;
        }
        let m = next as f64;
        let vx = sxx - sx * sx / m;
        let cxy = sxy - sx * sy / m;
        let sst = syy - sy * sy / m;
        let k = if vx > 0.0 { cxy / vx } else { 0.0 };
        let sse = (sst - k * cxy).max(0.0);
        (sse, k, sst)
    }

    /// The best time constant for a dead time (golden section on ln τ) and its residual.
    fn best_tau(&self, d: usize) -> (f64, f64) {
        let phi = (5f64.sqrt() - 1.0) / 2.0;
        let (mut lo, mut hi) = (TAU_MIN_S.ln(), TAU_MAX_S.ln());
        let f = |x: f64| self.residual(d, x.exp()).0;
        let mut x1 = hi - phi * (hi - lo);
        let mut x2 = lo + phi * (hi - lo);
        let (mut f1, mut f2) = (f(x1), f(x2));
        while hi - lo > 0.005 {
            if f1 <= f2 {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - phi * (hi - lo);
                f1 = f(x1);
            } else {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + phi * (hi - lo);
                f2 = f(x2);
            }
        }
        let x = (lo + hi) / 2.0;
        (x.exp(), f(x))
    }

    /// Dead time on a 5 ms grid, then to 1 ms about the best.
    fn fit(&self) -> AxisFit {
        let d_max = (DELAY_MAX_S / H).round() as usize;
        let best = |ds: &mut dyn Iterator<Item = usize>| {
            ds.map(|d| {
                let (tau, sse) = self.best_tau(d);
                (d, tau, sse)
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .unwrap_or((0, TAU_MIN_S, f64::INFINITY))
        };
        let (d0, _, _) = best(&mut (0..=d_max).step_by(5));
        let (d, tau, _) = best(&mut (d0.saturating_sub(4)..=(d0 + 4).min(d_max)));
        let (sse, gain, sst) = self.residual(d, tau);
        AxisFit {
            delay_s: d as f64 * H,
            tau_s: tau,
            gain,
            r2: if sst > 0.0 { 1.0 - sse / sst } else { 0.0 },
            excitation_rad_s: 0.0,
        }
    }
}

/// A rate loop's frequency response: magnitude and (unwrapped) phase [rad] at ω [rad/s].
pub type Response = dyn Fn(f64) -> (f64, f64);

/// PX4's identified rate loop, e^{−jωd}/(1 + jωτ).
pub fn px4_response(r: vehicle::RateAxis) -> impl Fn(f64) -> (f64, f64) {
    move |w| {
        (
            1.0 / (1.0 + (w * r.tau_s).powi(2)).sqrt(),
            -(w * r.tau_s).atan() - w * r.delay_s,
        )
    }
}

/// The built-in plant's rate loop of eq. (69), ω̇ = k4 (ω_d − ω) through rotors of time
/// constant τ_m: k4 / (τ_m s² + s + k4).
pub fn plant_response(k4: f64, tau_m: f64) -> impl Fn(f64) -> (f64, f64) {
    move |w| {
        let re = k4 - tau_m * w * w;
        (k4 / (re * re + w * w).sqrt(), -w.atan2(re))
    }
}

/// The phase margin of the attitude loop alone, ω_d = θ̇_d − k3 e through the rate loop
/// `g`: L(s) = k3 G(s)/s, at its crossover [deg].
pub fn attitude_phase_margin(k3: f64, g: &Response) -> f64 {
    // |L| = k3 |G|/ω falls with ω: bisection on ln ω.
    let (mut lo, mut hi) = (1e-3f64.ln(), 1e4f64.ln());
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        let w = mid.exp();
        if k3 * g(w).0 / w > 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let w = (0.5 * (lo + hi)).exp();
    (std::f64::consts::FRAC_PI_2 + g(w).1).to_degrees()
}

/// The k3 at which the attitude loop alone keeps `phase_deg` of phase margin through `g`
/// (the margin falls as k3 rises: bisection), `None` if not even k3 = 0.1 keeps it.
pub fn k3_for_phase_margin(phase_deg: f64, g: &Response) -> Option<f64> {
    let (mut lo, mut hi) = (0.1f64, 100.0f64);
    if attitude_phase_margin(lo, g) < phase_deg {
        return None;
    }
    for _ in 0..60 {
        let mid = (lo * hi).sqrt();
        if attitude_phase_margin(mid, g) >= phase_deg {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// The slower motor time constant of the vehicles the shipped attitude gains were designed
/// and swept on (the Iris and the x500: 25 ms slowing down) [s].
pub const REFERENCE_MOTOR_TAU_S: f64 = 0.025;

/// The inner loop for PX4's rate loop: the k3 that keeps the attitude loop's phase margin
/// what the shipped gains (k3, k4) keep on the built-in plant with
/// [`REFERENCE_MOTOR_TAU_S`] motors — the design the laws' gains were swept against, carried
/// over to the loop that executes the rates. Returns (k3, that phase margin [deg]).
pub fn derived_k3(
    reference: &attitude_control::AttitudeGains,
    r: vehicle::RateAxis,
) -> Option<(f64, f64)> {
    let pm = attitude_phase_margin(
        reference.k3,
        &plant_response(reference.k4, REFERENCE_MOTOR_TAU_S),
    );
    k3_for_phase_margin(pm, &px4_response(r)).map(|k3| (k3, pm))
}

/// What the identified loop gives a deployment: the inner loop's k3 and cross-term weight, and
/// each law's gains slowed, per axis, to keep the stated margins
/// ([`crate::rules::LoopModel::time_scale_for`]).
pub struct Derived {
    pub k3: f64,
    /// The attitude loop's phase margin on the built-in plant that k3 keeps [deg].
    pub reference_pm_deg: f64,
    /// The cross-term weight c of eq. (62) for the loop ([`cross_term_for`]), and every
    /// weight tried.
    pub cross_term_weight: f64,
    pub cross_term_trials: Vec<CrossTrial>,
    pub loop_text: String,
    /// Per law: its gains slowed, or `None` when not even σ = 1/20 keeps the margins.
    pub laws: LawsSlowed,
}

/// Each law and its gains slowed (`None`: not accepted even 20 times slower).
pub type LawsSlowed = Vec<(position_control::LawKind, Option<Slowed>)>;

/// A law's derived gains: the time scales σ (x, y) and σ_z, the gains, the margins.
#[derive(Debug, Clone)]
pub struct Slowed {
    pub sigma: f64,
    pub sigma_z: f64,
    pub gains: position_control::LawGains,
    pub xy_gain: f64,
    pub xy_phase_deg: f64,
    pub z_gain: f64,
    pub z_phase_deg: f64,
}

/// The derivation for the deployment's scenario `sc` with the identified loop `fit`.
pub fn derive(sc: &crate::scenario::Scenario, fit: &RateLoopFit) -> Result<Derived, NoInnerLoop> {
    derive_for(sc, fit.rate_loop())
}

/// The derivation for `sc` flown through PX4's rate loop `rl` (a vehicle file's
/// `[px4_rate_loop]`): the scenario's rate loop is taken as PX4's.
pub fn derive_for(
    sc: &crate::scenario::Scenario,
    rl: vehicle::Px4RateLoop,
) -> Result<Derived, NoInnerLoop> {
    let mut sc = sc.clone();
    sc.rate_loop = crate::scenario::RateLoop::Px4;
    sc.vehicle.px4_rate_loop = Some(rl);
    sc.px4_rate_loop_bound = None;
    derive_in(sc, rl.tilt())
}

/// The derivation for `sc` flown through a PX4 rate loop stated as a bound `b` (the tilt
/// axes' dead time and lag at most these): the flight that identifies a vehicle not
/// identified yet (a deployment's `px4_rate_loop_bound`).
pub fn derive_for_bound(
    sc: &crate::scenario::Scenario,
    b: vehicle::RateAxis,
) -> Result<Derived, NoInnerLoop> {
    let mut sc = sc.clone();
    sc.rate_loop = crate::scenario::RateLoop::Px4;
    sc.vehicle.px4_rate_loop = None;
    sc.px4_rate_loop_bound = Some(b);
    derive_in(sc, b)
}

/// [`derive_for`]'s work on a scenario whose rate loop is set; `tilt` its tilt axes.
fn derive_in(
    mut sc: crate::scenario::Scenario,
    tilt: vehicle::RateAxis,
) -> Result<Derived, NoInnerLoop> {
    let (k3, reference_pm_deg) =
        derived_k3(&attitude_control::AttitudeGains::defaults(), tilt).ok_or(NoInnerLoop)?;
    // The k3 a deployment is given (two decimals, down: less attitude gain, more phase), so
    // the laws' gains are derived for the loop that flies them — at the search's edge, 0.2%
    // more k3 turned STSM's 30.0° of phase into a refusal.
    let k3 = (k3 * 100.0).floor() / 100.0;
    sc.attitude.k3 = k3;
    let (cross_term_weight, cross_term_trials, laws) = cross_term_for(&sc);
    sc.attitude.cross_term_weight = cross_term_weight;
    let model = crate::rules::LoopModel::of(&sc);
    Ok(Derived {
        k3,
        reference_pm_deg,
        cross_term_weight,
        cross_term_trials,
        loop_text: model.flight.describe(),
        laws,
    })
}

/// One cross-term weight tried by [`cross_term_for`]: how many of the laws with a cross
/// term the rule book accepts at some time scale, and the slowest of their σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossTrial {
    pub weight: f64,
    pub accepted: usize,
    pub of: usize,
    pub slowest_sigma: f64,
}

/// The fractions of the shipped cross-term weight [`cross_term_for`] tries (0: eq. 81's
/// inner loop, no cross term; 1: the shipped design).
pub const CROSS_TERM_FRACTIONS: [f64; 6] = [0.0, 0.0625, 0.125, 0.25, 0.5, 1.0];

/// The cross-term weight c of eq. (62) for the rate loop of `sc` (k3 set), and each law's
/// gains slowed for it: a bound, as the shipped c (0.1) is one for the built-in plant's rates
/// and motor lag ([`attitude_control::stability`]). Through PX4's rate loop the term also
/// passes the loop's dead time and lag, and the laws that have one must slow further to keep
/// the margins: at the real vehicles' bound (50 + 70 ms) SM, IBS, ISM and STSM keep no margin
/// at any σ with 0.1. So of the shipped weight's fractions ([`CROSS_TERM_FRACTIONS`]), c is
/// the largest at which the rule book accepts the most laws with a cross term — the thesis's
/// design kept as far as the loop lets every law fly it. Not the weight that makes the laws
/// fastest: the linear model about hover says any weight slows them (σ 0.66 against 0.41 for
/// STSM through SIH's loop at 0.00625 and 0.1), but flown in lockstep through PX4 SITL (Iris,
/// 2026-12-25) the faster designs without it tracked worse — STSM rang in hover (0.055
/// against 0.013 m, rate chatter 0.12 rad/s), SM, ISM, STSM and ABS followed the circle worse
/// (z2, on which the term acts, stays non-zero on a turning reference, which a hover's linear
/// model does not see), only BS and IBS better. When no weight lets any of them fly, c is the
/// shipped weight (it enters none of the laws then accepted). Returns c, every weight's trial,
/// and every law's gains at c (`None`: not accepted even 20 times slower).
pub fn cross_term_for(sc: &crate::scenario::Scenario) -> (f64, Vec<CrossTrial>, LawsSlowed) {
    let gains = position_control::gains::GainSet::defaults();
    let shipped = attitude_control::AttitudeGains::defaults().cross_term_weight;
    let slowed_at = |c: f64, kind: position_control::LawKind| -> Option<Slowed> {
        let mut s = sc.clone();
        s.attitude.cross_term_weight = c;
        let model = crate::rules::LoopModel::of(&s);
        model.time_scale_for(&gains.get(kind)).map(|t| {
            let m = model.margins(&t.gains).ok();
            Slowed {
                sigma: t.sigma,
                sigma_z: t.sigma_z,
                gains: t.gains,
                xy_gain: m.map_or(f64::NAN, |m| m.xy.gain()),
                xy_phase_deg: m.map_or(f64::NAN, |m| m.xy.phase()),
                z_gain: m.map_or(f64::NAN, |m| m.z.gain()),
                z_phase_deg: m.map_or(f64::NAN, |m| m.z.phase()),
            }
        })
    };
    let crossed: Vec<_> = position_control::LawKind::ALL
        .iter()
        .copied()
        .filter(|&k| gains.get(k).linear_outer().is_some())
        .collect();
    let mut tried = Vec::new();
    for f in CROSS_TERM_FRACTIONS {
        let c = f * shipped;
        let found: Vec<_> = crossed.iter().map(|&k| (k, slowed_at(c, k))).collect();
        let sigmas: Vec<f64> = found
            .iter()
            .filter_map(|(_, s)| s.as_ref().map(|s| s.sigma))
            .collect();
        let trial = CrossTrial {
            weight: c,
            accepted: sigmas.len(),
            of: crossed.len(),
            slowest_sigma: sigmas.iter().copied().fold(f64::INFINITY, f64::min),
        };
        tried.push((trial, found));
    }
    // The most laws accepted, then the largest weight that accepts them (the shipped one,
    // the last tried, when none accepts any).
    let most = tried.iter().map(|(t, _)| t.accepted).max().unwrap_or(0);
    let (chosen, found) = tried
        .iter()
        .rev()
        .find(|(t, _)| t.accepted == most)
        .map(|(t, f)| (t.weight, f.clone()))
        .unwrap_or((shipped, Vec::new()));
    let laws = position_control::LawKind::ALL
        .iter()
        .map(|&kind| {
            let s = match found.iter().find(|(k, _)| *k == kind) {
                Some((_, s)) => s.clone(),
                None => slowed_at(chosen, kind),
            };
            (kind, s)
        })
        .collect();
    (chosen, tried.into_iter().map(|(t, _)| t).collect(), laws)
}

/// No attitude gain keeps the reference's phase margin through the rate loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoInnerLoop;

impl std::fmt::Display for NoInnerLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("no attitude gain keeps the reference's phase margin through this rate loop")
    }
}

impl std::error::Error for NoInnerLoop {}

/// Height above the flight's start from which the vehicle counts as airborne [m]: the
/// identification manoeuvre and its recording start there (on the ground the rates do not
/// follow their setpoints), and the MAVLink bridge's hover-thrust estimate (on the ground the
/// specific force is −g whatever the thrust).
pub const AIRBORNE_M: f64 = 0.3;

/// An identification manoeuvre: a random binary sequence added to the roll and pitch rate
/// setpoints, each held 1-8 chain steps (10-80 ms at 100 Hz), so the loop is excited over
/// 1-50 Hz. A law's own flight rings at one frequency, where a dead time and a lag cannot be
/// told apart (only their phase there is seen): fitted on it, the split wandered between
/// flights (29 + 67 ms, then 72 + 17 ms for the same loop) while the sum stayed.
pub struct Excitation {
    amplitude: f64,
    state: u64,
    held: [f64; 2],
    left: u32,
}

impl Excitation {
    pub fn new(amplitude: f64) -> Self {
        Self {
            amplitude,
            state: 0x9e37_79b9_7f4a_7c15,
            held: [0.0; 2],
            left: 0,
        }
    }

    fn next_u64(&mut self) -> u64 {
        // xorshift64*: deterministic, the same manoeuvre every flight.
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        self.state.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// This step's manoeuvre added to the roll and pitch rates of `rates` (FRD) [rad/s].
    pub fn add_to(&mut self, rates: &mut [f64; 3]) {
        let [r, p] = self.step();
        rates[0] += r;
        rates[1] += p;
    }

    fn step(&mut self) -> [f64; 2] {
        if self.left == 0 {
            let r = self.next_u64();
            let sign = |bit: u64| if r >> bit & 1 == 1 { 1.0 } else { -1.0 };
            self.held = [self.amplitude * sign(40), self.amplitude * sign(41)];
            self.left = 1 + (r % 8) as u32;
        }
        self.left -= 1;
        self.held
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flight of a known loop: setpoints from a random walk held over irregular state
    /// intervals (10-14 ms), rates from the exact loop on a 0.1 ms grid, with noise.
    fn flight(delay_s: f64, tau_s: f64, noise: f64, excitation: f64) -> Vec<RateSample> {
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let h = 1e-4;
        let mut t = 0.0;
        let mut omega = [0.0; 3];
        let mut sp = [0.0; 3];
        let mut history: Vec<(f64, [f64; 3])> = vec![(0.0, sp)];
        let mut out = Vec::new();
        let mut next_state = 0.0;
        let mut sim_t = 0.0;
        let mut held_at = 0;
        while t < 30.0 {
            // The rates up to the state's time, driven by the setpoint held d earlier.
            while sim_t < next_state {
                let at = sim_t - delay_s;
                while held_at + 1 < history.len() && history[held_at + 1].0 <= at {
                    held_at += 1;
                }
                let held = history[held_at].1;
                for i in 0..3 {
                    omega[i] += h / tau_s * (held[i] - omega[i]);
                }
                sim_t += h;
            }
            t = next_state;
            for (i, s) in sp.iter_mut().enumerate() {
                *s = 0.97 * *s + excitation * (uniform() - 0.5) * (1.0 + i as f64 * 0.2);
            }
            history.push((t, sp));
            out.push(RateSample {
                t,
                omega_d: sp,
                omega: omega.map(|w| w + noise * (uniform() - 0.5)),
            });
            next_state = t + 0.010 + 0.004 * uniform();
        }
        out
    }

    #[test]
    fn a_known_loop_is_found_through_noise_and_irregular_states() {
        let samples = flight(0.060, 0.030, 0.05, 0.5);
        let f = identify(&samples).unwrap();
        for a in [f.axes[0], f.axes[1], f.yaw.clone().unwrap()] {
            assert!((a.delay_s - 0.060).abs() <= 0.004, "{a:?}");
            assert!((a.tau_s - 0.030).abs() <= 0.004, "{a:?}");
            assert!((a.gain - 1.0).abs() < 0.05, "{a:?}");
            assert!(a.r2 > 0.9, "{a:?}");
        }
        assert!((f.interval_p50_s - 0.012).abs() < 0.001);
    }

    #[test]
    fn the_attitude_loops_phase_margin_is_the_textbook_one() {
        // An integrator through a pure lag τ: L = k3 / (s (1 + sτ)); at k3 τ = 1 the
        // crossover is ω = 0.786/τ and the margin 90° − atan(0.786) = 51.8°.
        let r = vehicle::RateAxis {
            delay_s: 0.0,
            tau_s: 0.1,
        };
        let pm = attitude_phase_margin(10.0, &px4_response(r));
        assert!((pm - 51.83).abs() < 0.05, "{pm}");
        // A dead time alone: crossover at ω = k3, margin 90° − k3 d.
        let d = vehicle::RateAxis {
            delay_s: 0.05,
            tau_s: 1e-9,
        };
        let pm = attitude_phase_margin(4.0, &px4_response(d));
        assert!((pm - (90.0 - (0.2f64).to_degrees())).abs() < 0.05, "{pm}");
        // k3 for a margin inverts it.
        let k3 = k3_for_phase_margin(51.83, &px4_response(r)).unwrap();
        assert!((k3 - 10.0).abs() < 0.05, "{k3}");
        // A slower rate loop gets a smaller k3 for the reference's margin.
        let reference = attitude_control::AttitudeGains::defaults();
        let fast = vehicle::RateAxis {
            delay_s: 0.01,
            tau_s: 0.02,
        };
        let slow = vehicle::RateAxis {
            delay_s: 0.035,
            tau_s: 0.062,
        };
        let (kf, pm_ref) = derived_k3(&reference, fast).unwrap();
        let (ks, _) = derived_k3(&reference, slow).unwrap();
        assert!(ks < kf && ks < reference.k3, "{ks} {kf}");
        assert!(pm_ref > 45.0 && pm_ref < 90.0, "{pm_ref}");
    }

    #[test]
    fn a_flight_that_leaves_yaw_still_identifies_the_tilt_loop_and_says_why_not_yaw() {
        let mut samples = flight(0.040, 0.050, 0.01, 0.5);
        for s in samples.iter_mut() {
            s.omega_d[2] = 0.0;
            s.omega[2] = 0.0;
        }
        let f = identify(&samples).unwrap();
        assert!((f.axes[0].tau_s - 0.050).abs() <= 0.005, "{:?}", f.axes[0]);
        assert!(matches!(
            f.yaw,
            Err(IdentifyError::NoExcitation { axis: "yaw", .. })
        ));
    }

    #[test]
    fn a_flight_that_cannot_identify_the_loop_is_refused_with_the_reason() {
        // A still hover: setpoints hardly vary.
        let still = flight(0.06, 0.03, 0.001, 0.01);
        let e = identify(&still).unwrap_err();
        assert!(matches!(e, IdentifyError::NoExcitation { .. }), "{e}");
        assert!(e.to_string().contains("fly a manoeuvre"), "{e}");
        // Rates unrelated to the setpoints (another flight's, say).
        let mut other = flight(0.06, 0.03, 0.0, 0.5);
        let shuffled: Vec<[f64; 3]> = other.iter().rev().map(|s| s.omega).collect();
        for (s, w) in other.iter_mut().zip(shuffled) {
            s.omega = w;
        }
        let e = identify(&other).unwrap_err();
        assert!(
            matches!(
                e,
                IdentifyError::PoorFit { .. } | IdentifyError::AtLimit { .. }
            ),
            "{e}"
        );
        // Too short.
        let short = &flight(0.06, 0.03, 0.0, 0.5)[..200];
        assert!(matches!(
            identify(short),
            Err(IdentifyError::TooShort { .. })
        ));
        // A link too slow for the loop: one state every 100 ms for a 20 ms loop.
        let slow: Vec<RateSample> = flight(0.010, 0.010, 0.0, 0.5)
            .into_iter()
            .step_by(8)
            .collect();
        let e = identify(&slow).unwrap_err();
        assert!(
            matches!(
                e,
                IdentifyError::LinkTooSlow { .. } | IdentifyError::AtLimit { .. }
            ),
            "{e}"
        );
    }
}
