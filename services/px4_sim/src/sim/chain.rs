//! quadstack's laws through PX4 on the built-in plant: the chain's position law and inner
//! loop ([`flight::sim::PositionSide`], [`flight::sim::AttitudeSide`]: the code the
//! `position_control` and `attitude_control` processes run) fly PX4's estimate from its
//! offboard link, and their body-rate and thrust setpoints go back over it, as from a
//! companion computer — PX4's rate loop and mixer fly the plant. In lockstep the plant waits
//! for PX4 and PX4 for the plant; the chain answers each estimate as it arrives, as the
//! MAVLink bridge does.
//!
//! One estimate is one step of the chain's clock at its attitude rate, by when it is answered
//! on PX4's lockstep clock (the plant's; [`px4_link::bridge::step_of`], the bridge's rule), so
//! the laws integrate over the periods their gains were derived for; of estimates that came
//! together the newest is answered.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use flight::judge::Segment;
use flight::scenario::Scenario;
use flight::schedule::Due;
use flight::sim::{initial_setpoint, AttitudeSide, PositionSide, Schedule};
use ipc::convert::state_to_msg;
use nalgebra::UnitQuaternion;
use px4_link::bridge::step_of;
use recorder::SITL_ON_PLANT;
use shared_types::{RateThrustSetpoint, Topic};
use vehicle::{State, ThrustVectorSp};

/// The laws' side of the offboard link.
pub struct LawChain {
    position: PositionSide,
    attitude: AttitudeSide,
    sp: ThrustVectorSp,
    pos_due: Due,
    /// The chain's step [ns] (its attitude period).
    dt_ns: u64,
    last_k: Option<u64>,
    /// PX4's time when the flight started (armed in offboard).
    t0: Option<Duration>,
    /// The take-off is set on the first estimate of the flight (where the vehicle is), whose
    /// height is kept: airborne is [`px4_link::bridge::AIRBORNE_M`] above it.
    took_off: Option<f64>,
    trajectory: position_control::Trajectory,
    /// The flight as the chain saw it (`/state`, `/rate_thrust_sp`, their step as `seq`):
    /// what `quadstack px4 identify` fits PX4's rate loop on.
    record: Option<recorder::Log<std::io::BufWriter<std::fs::File>>>,
    excite: Option<flight::identify::Excitation>,
    /// The last estimate answered was in the air ([`px4_link::bridge::AIRBORNE_M`] above the
    /// start).
    airborne: bool,
    /// What PX4 is sent: body rates (its rate loop flies them) or the attitude (its attitude
    /// loop closes the inner loop, the inner loop's rates unused).
    pub interface: Interface,
    pub steps: u64,
}

/// The offboard interface the laws fly PX4 through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Interface {
    /// SET_ATTITUDE_TARGET's body rates and thrust: quadstack's inner loop (eq. 62) on PX4's
    /// rate loop (the thesis's arrangement).
    #[default]
    Rates,
    /// SET_ATTITUDE_TARGET's attitude and thrust: the attitude with body z along the law's
    /// thrust axis and its heading ([`vehicle::ThrustVectorSp::attitude`]), PX4's attitude
    /// loop (MC_ROLL_P, MC_PITCH_P, MC_YAW_P) and rate loop closing the inner loop. The
    /// laws' cross terms and ṙ3d feed-forward (eq. 62) are not flown.
    Attitude,
}

impl LawChain {
    /// The chain of `sc` (its law and gains, inner-loop gains, loop rates: the plant rate of
    /// `sc.rates` is ignored, one chain step is one attitude period), recording to `record`.
    pub fn new(
        sc: &Scenario,
        record: Option<&Path>,
        excite_rad_s: Option<f64>,
        interface: Interface,
    ) -> Result<Self> {
        let mut sc = sc.clone();
        sc.rates.plant_hz = sc.rates.attitude_hz;
        sc.rates
            .validate()
            .context("the laws' loop rates through PX4")?;
        let schedule = Schedule::new(&sc.rates, sc.duration_s);
        let record = match record {
            Some(p) => {
                let mut log = recorder::Log::create(p)
                    .with_context(|| format!("{}: cannot record the flight", p.display()))?;
                // What `quadstack px4 identify` reads to name the section: PX4 SITL's loop on
                // this plant, not the vehicle's own.
                log.metadata(
                    SITL_ON_PLANT,
                    [
                        ("vehicle".to_string(), sc.vehicle.name.clone()),
                        ("law".to_string(), sc.law.kind().name().to_string()),
                        ("k3".to_string(), format!("{}", sc.attitude.k3)),
                        (
                            "excitation_rad_s".to_string(),
                            format!("{}", excite_rad_s.unwrap_or(0.0)),
                        ),
                    ]
                    .into(),
                )?;
                Some(log)
            }
            None => None,
        };
        tracing::info!(
            "quadstack's {} flies PX4 through its offboard link: {} at {} Hz from PX4's estimate, the position law at {} Hz",
            sc.law.kind().name(),
            match interface {
                Interface::Rates => "body rates and thrust",
                Interface::Attitude => "the attitude and thrust",
            },
            sc.rates.attitude_hz,
            sc.rates.position_hz
        );
        Ok(Self {
            position: PositionSide::new(&sc),
            attitude: AttitudeSide::new(&sc),
            sp: initial_setpoint(&sc),
            pos_due: Due::every(schedule.n_pos),
            dt_ns: schedule.dt_ns,
            last_k: None,
            t0: None,
            took_off: None,
            trajectory: sc.trajectory,
            record,
            excite: excite_rad_s.map(flight::identify::Excitation::new),
            airborne: false,
            interface,
            steps: 0,
        })
    }

    /// PX4 armed in offboard at `now` (its clock): the chain's clock starts.
    pub fn start(&mut self, now: Duration) {
        self.t0 = Some(now);
    }

    fn t(&self, now: Duration) -> Option<f64> {
        Some(now.checked_sub(self.t0?)?.as_secs_f64())
    }

    /// The judged part starts at `now`: the trajectory from its own t = 0, from here (the
    /// vehicle at rest at its first point), as the judge's reference.
    pub fn judged_from(&mut self, now: Duration) {
        if let Some(t) = self.t(now) {
            self.position.fly(Segment {
                trajectory: self.trajectory,
                start_s: t,
                from: None,
                transfer_s: 0.0,
            });
        }
    }

    /// PX4's estimate, answered at `now` (PX4's lockstep clock: the plant's), in the plant's
    /// frame: the setpoint that answers it (with the attitude on the attitude interface), or
    /// `None` before the flight or for a second estimate within one step.
    pub fn on_estimate(
        &mut self,
        now: Duration,
        x: &State,
    ) -> Option<(RateThrustSetpoint, Option<UnitQuaternion<f64>>)> {
        let t = self.t(now)?;
        let k = step_of((t * 1e9) as u64, self.dt_ns, self.last_k)?;
        self.last_k = Some(k);
        let start_z = *self.took_off.get_or_insert_with(|| {
            // From where the vehicle is (on the ground) to a hold at the trajectory's start,
            // at the transfer's bounded speed and acceleration.
            let r0 = self.trajectory.sample(0.0).p;
            let hold = position_control::TrajectoryChange::Hold.resolve(&r0);
            self.position.fly(Segment::take_off(hold, t, &x.p));
            x.p.z
        });
        // In the air: on the ground the rates do not follow their setpoints (the ground holds
        // the vehicle), so the manoeuvre and the recording an identification reads wait.
        let airborne = start_z - x.p.z > px4_link::bridge::AIRBORNE_M;
        if self.pos_due.take(k) {
            self.sp = self.position.update(k, x);
        }
        let (out, _) = self.attitude.update(x, &self.sp);
        let ts = (t * 1e9) as u64;
        let mut rates: [f64; 3] = out.omega_d.into();
        if let Some(e) = self.excite.as_mut().filter(|_| airborne) {
            e.add_to(&mut rates);
        }
        let sp = RateThrustSetpoint {
            timestamp_ns: ts,
            seq: k,
            rates_frd_rad_s: rates,
            thrust_n: out.thrust_n,
            thrust_normalised: out.thrust_normalised,
            failsafe: 0,
            flags: 0,
        };
        self.steps += 1;
        self.airborne = airborne;
        let attitude = (self.interface == Interface::Attitude).then(|| self.sp.attitude());
        Some((sp, attitude))
    }

    /// The state and the setpoint that answered it, recorded once PX4 was sent it (a
    /// setpoint the bridge held back, or sent after PX4 took over, is not the loop's input),
    /// in the air only.
    pub fn record(&mut self, x: &State, sp: &RateThrustSetpoint) {
        if !self.airborne {
            return;
        }
        if let Some(log) = self.record.as_mut() {
            let state = state_to_msg(x, sp.timestamp_ns, sp.seq);
            if let Err(e) = log
                .message(Topic::State, &state)
                .and_then(|_| log.message(Topic::RateThrustSp, sp))
            {
                tracing::warn!("recording stopped: {e}");
                self.record = None;
            }
        }
    }

    /// Whether PX4's next estimate is overdue at `now` (PX4's clock): more than two chain steps
    /// since the last one answered (or since the flight started).
    pub fn estimate_overdue(&self, now: Duration) -> bool {
        let Some(t0) = self.t0 else {
            return false;
        };
        let last = t0 + Duration::from_nanos(self.last_k.map_or(0, |k| k * self.dt_ns));
        now.saturating_sub(last) > Duration::from_nanos(2 * self.dt_ns)
    }

    /// The recording closed (its index written).
    pub fn finish(&mut self) {
        if let Some(log) = self.record.take() {
            match log.finish() {
                Ok(s) => tracing::info!(
                    "the chain's flight recorded ({} messages)",
                    s.messages.values().sum::<u64>()
                ),
                Err(e) => tracing::warn!("the recording could not be finished: {e}"),
            }
        }
    }
}

/// The chain's rates through PX4: one inner-loop step per estimate of PX4's offboard stream
/// (100 Hz, as the SIH deployment flies), the position law every other one.
pub const CHAIN_ATTITUDE_HZ: u32 = 100;
pub const CHAIN_POSITION_HZ: u32 = 50;

/// Which identified rate loop of the vehicle file the chain's inner loop and gains are
/// derived for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopSource {
    /// `[px4_sitl_rate_loop]`: PX4 SITL's loop on quadstack's plant (over HIL).
    SitlOnPlant,
    /// `[px4_rate_loop]`: the loop of the PX4 that flies the vehicle itself (its hardware, or
    /// SIH for PX4's SIH quad).
    Vehicle,
}

/// What the laws fly through PX4 with.
#[derive(Debug, Clone, Default)]
pub struct ChainGains {
    /// The law's gains as given (an identification flight, an experiment); `None`: derived
    /// for the vehicle's identified rate loop.
    pub gains: Option<position_control::LawGains>,
    /// The inner loop's k3 as given; `None`: derived with the gains.
    pub k3: Option<f64>,
}

/// The chain's scenario for `law` flying `sc` through PX4 on the plant: the chain's rates,
/// PX4's rate loop, and the inner loop's k3 and cross-term weight and the law's gains derived
/// for the rate loop the
/// vehicle file identifies (`[px4_sitl_rate_loop]`, [`flight::identify::derive_for`]: what
/// `quadstack px4 identify --deployment` writes) unless given. Refused with the reason when
/// the vehicle has no identified loop and nothing is given, or when no gains of the law keep
/// the rule book's margins in it.
pub fn chain_scenario(
    sc: &Scenario,
    law: position_control::LawKind,
    given: &ChainGains,
    source: LoopSource,
) -> Result<Scenario> {
    let mut c = sc.clone();
    c.rates.attitude_hz = CHAIN_ATTITUDE_HZ;
    c.rates.position_hz = CHAIN_POSITION_HZ;
    c.rates.plant_hz = CHAIN_ATTITUDE_HZ;
    c.rate_loop = flight::scenario::RateLoop::Px4;
    c.law = position_control::gains::GainSet::defaults().get(law);
    if let Some(g) = &given.gains {
        c.law = *g;
    }
    let identified = match source {
        LoopSource::SitlOnPlant => c.vehicle.px4_sitl_rate_loop,
        LoopSource::Vehicle => c.vehicle.px4_rate_loop,
    };
    let Some(rl) = identified else {
        let Some(k3) = given.k3 else {
            anyhow::bail!(
                "{}",
                match source {
                    LoopSource::SitlOnPlant => format!("{}: no [px4_sitl_rate_loop] in the vehicle file, so no inner loop or gains can be derived for PX4 SITL's rate loop on this plant; identify it first (px4_sim --law PID --k3 4 --record REC.mcap, then `quadstack px4 identify REC.mcap`; docs/px4-hil.md)", c.vehicle.name),
                    LoopSource::Vehicle => format!("{}: no [px4_rate_loop] in the vehicle file, so no inner loop or gains can be derived for the PX4 that flies it; identify it first (docs/px4-rate-loop.md)", c.vehicle.name),
                }
            );
        };
        // An identification flight: the loop is not known yet, so nothing can be derived.
        c.attitude.k3 = k3;
        tracing::warn!(
            "{} through PX4 with k3 = {k3} and the {} gains: the vehicle file identifies no rate loop (an identification flight)",
            law.name(),
            if given.gains.is_some() { "given" } else { "shipped" }
        );
        return Ok(c);
    };
    let d = flight::identify::derive_for(&c, rl).map_err(|e| anyhow::anyhow!("{e}"))?;
    // The rule book the chain checks changes by models the loop it flies.
    c.vehicle.px4_rate_loop = Some(rl);
    c.attitude.k3 = given.k3.unwrap_or(d.k3);
    // The cross-term weight the gains were derived with (flight::identify::cross_term_for);
    // gains given as they are fly the scenario's own.
    if given.gains.is_none() {
        c.attitude.cross_term_weight = d.cross_term_weight;
    }
    if let Some(k3) = given.k3 {
        if (k3 - d.k3).abs() > 1e-9 {
            tracing::warn!(
                "k3 = {k3} as given, not the {:.2} derived for the identified loop: the law's margins were derived for {:.2} and do not hold for it",
                d.k3,
                d.k3
            );
        }
    }
    let slowed = d
        .laws
        .iter()
        .find(|(k, _)| *k == law)
        .and_then(|(_, s)| s.as_ref());
    c.law = match (&given.gains, slowed) {
        (Some(g), _) => *g,
        (None, Some(s)) => s.gains,
        (None, None) => anyhow::bail!(
            "{}: no gains of {} keep the rule book's margins in {}, not even 20 times slower than the shipped ones",
            c.vehicle.name,
            law.name(),
            d.loop_text
        ),
    };
    tracing::info!(
        "{} through PX4's rate loop ({}): k3 = {:.2}, cross-term weight {}, {}",
        law.name(),
        d.loop_text,
        c.attitude.k3,
        c.attitude.cross_term_weight,
        match (&given.gains, slowed) {
            (None, Some(s)) => format!(
                "the gains derived for it (the shipped ones slowed by sigma = {:.2}, z by {:.2}: x,y gain margin {:.2}, phase margin {:.0} deg; z {:.2}, {:.0} deg)",
                s.sigma, s.sigma_z, s.xy_gain, s.xy_phase_deg, s.z_gain, s.z_phase_deg
            ),
            _ => "the law's gains as given".to_string(),
        }
    );
    Ok(c)
}
