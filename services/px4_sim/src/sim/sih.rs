//! PX4 SITL on its own plant: SIH (PX4's simulator-in-hardware, airframe 10040) flies the
//! flight's trajectory in real time, with no simulator of ours in the loop — PX4's own
//! controllers from position setpoints with velocity and acceleration feed-forward (as a
//! companion computer sends them), or quadstack's law and inner loop ([`super::LawChain`],
//! the processes' code) from PX4's estimate, body rates or attitude and thrust back, over the
//! same offboard link and the same [`px4_link::bridge::Bridge`] as the MAVLink bridge.
//!
//! Scored twice over the same judged part: on PX4's estimate (what the controller flew on,
//! what the offboard link sees of the vehicle) and on SIH's ground truth, which PX4 streams in
//! HIL_STATE_QUATERNION from its `vehicle_*_groundtruth` topics (latitude and longitude in
//! 1e-7°, about 1 cm; altitude in mm), put in PX4's local frame by the offset between the two
//! averaged on the ground before arming. Both are sampled when they arrive (on this end of
//! the link: PX4 stamps HIL_STATE_QUATERNION with no time); the truth's figures also say
//! how far PX4's estimate was from it (RMS position, velocity, attitude).

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Result;
use flight::judge::{FlightOutcome, Judge};
use flight::scenario::Scenario;
use mavlink::dialects::common::{MavMessage, HIL_STATE_QUATERNION_DATA};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use px4_link::bridge::{Event, Phase, Request};
use runtime::hil::Home;

use super::{
    fly_laws, on_offboard_event, Flight, Offboard, OffboardLaws, Px4Process, CLIMB_MAX_S, LANDING_S,
};

/// PX4's SIH quad-X airframe (PX4_SIMULATOR=sihsim, PX4_SIM_MODEL=sihsim_quadx).
pub const SIH_AIRFRAME: u32 = 10040;
/// HIL_STATE_QUATERNION's id, and the rate it is asked for [Hz].
const GROUND_TRUTH_MSG: u32 = 115;
const GROUND_TRUTH_HZ: f64 = 50.0;
/// PX4's boot until it says "Ready for takeoff" (estimator converged, GPS fix) [s].
const BOOT_TIMEOUT_S: f64 = 90.0;
/// The judged part starts this long after arming if the vehicle has not settled at the
/// trajectory's start by then [s]: SIH's climb to 2 m takes about 5 s, and PX4's own hover on
/// SIH wanders 0.2-0.3 m, wider than the settle band (5% of the trajectory's length), so the
/// lockstep runs' 30 s would be waited in every real-time flight of PX4's own.
const SIH_CLIMB_MAX_S: f64 = 15.0;
/// Armed only once PX4's heading estimate agrees with SIH's truth within this [deg] ...
const HEADING_AGREES_DEG: f64 = 1.0;
/// ... for this long [s] — or after [`CONVERGE_MAX_S`] on the ground, with a warning. PX4
/// says "Ready for takeoff" about 4 s after its start with its heading still converging:
/// armed then, its estimate stayed 15-17° off SIH's heading through the flight (PX4's log:
/// "Preflight Fail: heading estimate not stable"), 0.5 m and 0.5 m/s RMS off its position
/// and velocity, and every controller, PX4's own too, hovered 0.3-0.7 m off on its own
/// estimate. On the ground the heading converges within about 20 s of PX4's start.
const HEADING_HOLD_S: f64 = 2.0;
const CONVERGE_MAX_S: f64 = 60.0;

/// A flight on SIH, scored on PX4's estimate and on SIH's ground truth.
pub struct SihOutcome {
    pub on_estimate: Option<FlightOutcome>,
    /// `None` when PX4 sent no ground truth (a PX4 without SIH, or a stream refused).
    pub on_truth: Option<FlightOutcome>,
}

/// One of the two scorings: a judge stepped on the judge's clock (the scenario's plant rate),
/// each sample held from its arrival until the next.
struct Scored {
    judge: Judge,
    next_k: u64,
    lost: bool,
    held: Vector3<f64>,
}

impl Scored {
    fn new(judge: Judge, p0: Vector3<f64>) -> Self {
        Self {
            judge,
            next_k: 0,
            lost: false,
            held: p0,
        }
    }

    /// A sample `p` (if any) arrived at `t` [s into the judged part]: the steps up to `t`
    /// judged at the sample held until now, then `p` held; PX4's rate setpoint for effort.
    fn feed(&mut self, t: f64, sc: &Scenario, p: Option<&Vector3<f64>>, rates: &Vector3<f64>) {
        let held = self.held;
        self.step_to(t, sc, &held, rates);
        if let Some(p) = p {
            self.held = *p;
        }
    }

    fn step_to(&mut self, t: f64, sc: &Scenario, p: &Vector3<f64>, rates: &Vector3<f64>) {
        let hz = sc.rates.plant_hz as f64;
        let steps = (sc.duration_s * hz).round() as u64;
        let att_every = (sc.rates.plant_hz / sc.rates.attitude_hz).max(1) as u64;
        while !self.lost && self.next_k < steps && (self.next_k + 1) as f64 / hz <= t + 1e-9 {
            let k = self.next_k;
            if k.is_multiple_of(att_every) {
                self.judge.record_command(k, 0.0, rates);
            }
            if !self.judge.step(k, p, 0.0, rates) {
                self.lost = true;
                tracing::warn!(
                    "the judge scores the flight lost at t = {:.2} s (error beyond {} m or a crash)",
                    k as f64 / hz,
                    flight::judge::DIVERGED_M
                );
            }
            self.next_k += 1;
        }
    }
}

/// SIH's ground truth in a local NED frame about its first fix.
struct GroundTruth {
    home: Option<Home>,
    last: Option<vehicle::State>,
}

impl GroundTruth {
    fn on(&mut self, g: &HIL_STATE_QUATERNION_DATA) {
        if g.lat == 0 && g.lon == 0 {
            return; // SIH not started yet
        }
        let (lat, lon, alt) = (
            g.lat as f64 * 1e-7,
            g.lon as f64 * 1e-7,
            g.alt as f64 * 1e-3,
        );
        let home = *self.home.get_or_insert(Home {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
        });
        let (n, e) = crate::hil::project(&home, lat, lon);
        let [w, x, y, z] = g.attitude_quaternion.map(|c| c as f64);
        let mut s = vehicle::State::at_rest(Vector3::new(n, e, home.alt_m - alt));
        s.v = Vector3::new(g.vx as f64, g.vy as f64, g.vz as f64) * 0.01;
        s.q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        s.w = Vector3::new(g.rollspeed as f64, g.pitchspeed as f64, g.yawspeed as f64);
        self.last = Some(s);
    }
}

/// The difference between two headings (yaw about NED's down axis) [deg, 0-180].
fn heading_error_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let (_, _, ya) = a.euler_angles();
    let (_, _, yb) = b.euler_angles();
    let d = (ya - yb).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d).to_degrees()
}

/// Wait for PX4's "Ready for takeoff" in its log (its estimator converged on SIH's sensors).
fn wait_ready(log: &Path) -> Result<()> {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("Ready for takeoff") {
            tracing::info!(
                "PX4 SIH ready for take-off {:.1} s after its start",
                t0.elapsed().as_secs_f64()
            );
            return Ok(());
        }
        if ipc::stop_requested() {
            anyhow::bail!("stopped by signal while PX4 booted");
        }
        if t0.elapsed().as_secs_f64() > BOOT_TIMEOUT_S {
            let tail: Vec<&str> = text.lines().rev().take(6).collect();
            anyhow::bail!(
                "PX4 SIH not ready for take-off {BOOT_TIMEOUT_S} s after its start ({}); its log ends:\n{}",
                log.display(),
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Fly `sc`'s trajectory on PX4 SIH in real time (PX4 started from `binary` in `workdir`):
/// climbed to the trajectory's start, settled, the judged `duration_s`, landed.
pub fn fly_sih(
    sc: &Scenario,
    binary: &Path,
    cfg: &runtime::deployment::Mavlink,
    laws: Option<&OffboardLaws>,
    workdir: &Path,
) -> Result<SihOutcome> {
    let px4 = Px4Process::start_sih(binary, workdir)?;
    wait_ready(&px4.workdir.join("px4.log"))?;
    let hover_n = sc.vehicle.mass_kg * sc.mass_estimate_ratio * vehicle::G;
    // Offboard and arming asked for by the bridge once PX4's heading has converged.
    let mut cfg = cfg.clone();
    let auto_engage = cfg.auto_offboard && cfg.auto_arm;
    cfg.auto_offboard = false;
    cfg.auto_arm = false;
    let mut o = Offboard::open(&cfg, hover_n, sc.duration_s + CLIMB_MAX_S + LANDING_S, laws)?;
    o.climb_max_s = SIH_CLIMB_MAX_S;
    o.bridge.request(Request::Interval {
        id: GROUND_TRUTH_MSG,
        hz: GROUND_TRUTH_HZ,
    });
    let t_start = Instant::now();
    let mut flight: Option<Flight> = None;
    let mut est: Option<vehicle::State> = None;
    let mut gt = GroundTruth {
        home: None,
        last: None,
    };
    // estimate − truth, averaged on the ground before arming: the truth in PX4's frame.
    let mut align: Option<Vector3<f64>> = None;
    let mut judged_at: Option<Duration> = None;
    let mut on_est: Option<Scored> = None;
    let mut on_truth: Option<Scored> = None;
    let mut completed = false;
    let mut engaged = !auto_engage;
    let mut agrees_since: Option<Duration> = None;
    loop {
        if ipc::stop_requested() {
            tracing::info!("stopped by signal");
            break;
        }
        let (mut new_est, mut new_truth) = (false, false);
        let mut first = o.incoming.recv_timeout(Duration::from_millis(2)).ok();
        let now = t_start.elapsed();
        while let Some(m) = first.take().or_else(|| o.incoming.try_recv().ok()) {
            if let MavMessage::HIL_STATE_QUATERNION(g) = &m.msg {
                gt.on(g);
                new_truth = gt.last.is_some();
            }
            o.take(now, &m);
        }
        if o.bridge.phase != Phase::Flying && o.bridge.phase != Phase::Ended {
            if let Some(x) = est {
                o.bridge.hold = x.p;
                o.bridge.hold.z = o.bridge.hold.z.min(0.0);
            }
        }
        if !engaged && est.is_some() && gt.last.is_none() && now.as_secs_f64() > CONVERGE_MAX_S {
            engaged = true;
            o.bridge.set_auto_engage(true);
            tracing::warn!(
                "no ground truth from PX4 (HIL_STATE_QUATERNION) {CONVERGE_MAX_S} s after the link's start: armed without the heading check, scored on PX4's estimate only"
            );
        }
        if !engaged {
            if let (Some(x), Some(g)) = (est, gt.last) {
                let err = heading_error_deg(&x.q, &g.q);
                agrees_since = if err < HEADING_AGREES_DEG {
                    agrees_since.or(Some(now))
                } else {
                    None
                };
                let held = agrees_since
                    .is_some_and(|t| now.saturating_sub(t).as_secs_f64() >= HEADING_HOLD_S);
                let late = now.as_secs_f64() > CONVERGE_MAX_S;
                if held || late {
                    engaged = true;
                    o.bridge.set_auto_engage(true);
                    if held {
                        tracing::info!(
                            "PX4's heading within {HEADING_AGREES_DEG}° of SIH's for {HEADING_HOLD_S} s ({err:.2}° now), {:.1} s after the link's start: offboard and arming",
                            now.as_secs_f64()
                        );
                    } else {
                        tracing::warn!(
                            "PX4's heading still {err:.1}° off SIH's {CONVERGE_MAX_S} s after the link's start: flown anyway"
                        );
                    }
                }
            }
        }
        o.bridge.tick(now, &mut o.events);
        let mut events = std::mem::take(&mut o.events);
        for e in events.drain(..) {
            match e {
                Event::Estimate { state, .. } => {
                    est = Some(state);
                    new_est = true;
                    if flight.is_none() {
                        if let Some(g) = gt.last {
                            let d = state.p - g.p;
                            align = Some(match align {
                                Some(a) => a + (d - a) * 0.1,
                                None => d,
                            });
                        }
                    } else if o.laws.is_some() {
                        // The laws fly PX4's estimate in PX4's frame, where the reference is.
                        o.latest = Some(state);
                    }
                }
                other => {
                    let here = est.unwrap_or(vehicle::State::at_rest(Vector3::zeros()));
                    on_offboard_event(other, &mut o, &mut flight, sc, 0, now, &here);
                }
            }
        }
        o.events = events;
        fly_laws(&mut o, &mut flight, now);
        if let (Some(f), Some(x)) = (flight.as_mut().filter(|f| f.ended_at_s.is_none()), est) {
            let t_now = now.as_secs_f64();
            if judged_at.is_none() {
                f.start_when_settled(sc, &x, t_now, 0);
                if let Some(judge) = f.judge.take() {
                    judged_at = Some(now);
                    on_est = Some(Scored::new(judge, x.p));
                    if let Some(c) = o.laws.as_mut() {
                        c.judged_from(now);
                    }
                    match (gt.last, align) {
                        (Some(g), Some(a)) => {
                            on_truth = Some(Scored::new(Judge::new(sc, None, g.p + a), g.p + a))
                        }
                        _ => tracing::warn!(
                            "no ground truth from PX4 (HIL_STATE_QUATERNION) before the judged part: scored on PX4's estimate only"
                        ),
                    }
                }
            }
            let t = judged_at.map(|t0| now.saturating_sub(t0).as_secs_f64());
            if let (Some(t), Some(s)) = (t, on_est.as_mut()) {
                // Each scoring steps when its sample arrives; at the end both are judged to
                // the duration's last step with what they hold.
                let end = t >= sc.duration_s;
                if new_est || end {
                    s.feed(t, sc, new_est.then_some(&x.p), &o.rates_sp);
                }
                f.lost = s.lost;
                if let (Some(s), Some(g), Some(a)) = (on_truth.as_mut(), gt.last, align) {
                    if new_truth || end {
                        let mut g = g;
                        g.p += a;
                        s.feed(t, sc, new_truth.then_some(&g.p), &o.rates_sp);
                        if new_truth && !s.lost {
                            s.judge.record_estimate(&x, &g);
                        }
                    }
                }
                if end {
                    f.ended_at_s = Some(t_now);
                    completed = !f.lost;
                    o.bridge.request(Request::Land);
                    tracing::info!(
                        "the flight's {} s are over: PX4 is asked to land",
                        sc.duration_s
                    );
                }
            }
            if f.ended_at_s.is_none() && o.laws.is_none() {
                let (r, v, a) = match t {
                    Some(t) => {
                        let r = f.segment.sample(t);
                        (r.p, r.v, r.a)
                    }
                    None => (
                        sc.trajectory.sample(0.0).p,
                        Vector3::zeros(),
                        Vector3::zeros(),
                    ),
                };
                if let Some(m) = o.bridge.on_position(now, &r, &v, &a) {
                    o.send(&m);
                }
            }
        }
        if let Some(end) = flight.as_ref().and_then(|f| f.ended_at_s) {
            let disarmed = o.bridge.px4.is_some_and(|p| !p.armed);
            if disarmed || now.as_secs_f64() - end > LANDING_S {
                break;
            }
        }
        if o.bridge.phase == Phase::Ended && flight.is_none() {
            break;
        }
        if flight.is_none() && now.as_secs_f64() > CONVERGE_MAX_S + CLIMB_MAX_S {
            anyhow::bail!(
                "PX4 SIH did not arm in offboard within {} s of the link's start",
                CONVERGE_MAX_S + CLIMB_MAX_S
            );
        }
    }
    if let Some(c) = o.laws.as_mut() {
        c.finish();
        tracing::info!("the laws answered {} of PX4's estimates", c.steps);
    }
    let wall = t_start.elapsed().as_secs_f64();
    let Some(f) = flight else {
        return Ok(SihOutcome {
            on_estimate: None,
            on_truth: None,
        });
    };
    // A flight lost on either scoring is lost (PX4's estimate can stay near the reference
    // while the vehicle flies off).
    let lost_any = f.lost || on_truth.as_ref().is_some_and(|s| s.lost);
    let outcome = |judge: Judge, lost: bool, what: &str| {
        let flown_s = judge.judged_s();
        let (result, _) = judge.finish();
        let m = &result.metrics;
        tracing::info!(
            "scored on {what}: MAE x/y/z {:.3}/{:.3}/{:.3} m, IAE {:.2}/{:.2}/{:.2} m s, max {:.3}/{:.3}/{:.3} m, rate-setpoint chatter {:.3} rad/s{}{}",
            m.x.mae, m.y.mae, m.z.mae, m.x.iae, m.y.iae, m.z.iae, m.x.max, m.y.max, m.z.max,
            result.effort.chatter_rad_s,
            result.estimation.as_ref().map_or(String::new(), |e| format!(
                "; PX4's estimate off it by {:.3} m, {:.3} m/s, {:.2} deg RMS",
                e.position_rms_m, e.velocity_rms_m_s, e.attitude_rms_deg
            )),
            if lost { ", LOST" } else { "" }
        );
        FlightOutcome {
            result,
            completed: completed && !lost_any && f.early.is_none(),
            flown_s,
            ended_early: f.early.clone(),
            wall_s: wall,
            realtime_factor: 1.0,
            end_to_end_us: None,
            faults: None,
        }
    };
    let lost = f.lost;
    let on_estimate = on_est.map(|s| {
        outcome(
            s.judge,
            lost,
            "PX4's estimate (what the controller flew on)",
        )
    });
    let on_truth = on_truth
        .filter(|_| on_estimate.is_some())
        .map(|s| outcome(s.judge, s.lost || lost, "SIH's ground truth"));
    drop(px4);
    Ok(SihOutcome {
        on_estimate,
        on_truth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(north_m: f64, east_m: f64, up_m: f64, home: &Home) -> HIL_STATE_QUATERNION_DATA {
        let (lat, lon) = crate::hil::reproject(home, north_m, east_m);
        // 30° of yaw: q = (cos 15°, 0, 0, sin 15°).
        let h = 15f64.to_radians();
        HIL_STATE_QUATERNION_DATA {
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((home.alt_m + up_m) * 1e3).round() as i32,
            vx: 100,
            vy: -50,
            vz: -20,
            attitude_quaternion: [h.cos() as f32, 0.0, 0.0, h.sin() as f32],
            ..Default::default()
        }
    }

    #[test]
    fn sih_ground_truth_is_ned_about_its_first_fix_to_a_centimetre() {
        let home = runtime::hil::PX4_HOME;
        let mut g = GroundTruth {
            home: None,
            last: None,
        };
        // Before SIH has a position PX4 sends zeros: no sample, no home.
        g.on(&HIL_STATE_QUATERNION_DATA::default());
        assert!(g.last.is_none() && g.home.is_none());
        g.on(&sample(0.0, 0.0, 0.0, &home));
        let s = g.last.expect("a sample");
        assert!(s.p.norm() < 1e-9, "{:?}", s.p);
        g.on(&sample(3.0, -2.0, 2.5, &home));
        let s = g.last.expect("a sample");
        // 1e-7° of latitude is 1.1 cm, of longitude 0.75 cm here; altitude in mm.
        assert!((s.p.x - 3.0).abs() < 0.012, "{:?}", s.p);
        assert!((s.p.y + 2.0).abs() < 0.012, "{:?}", s.p);
        assert!((s.p.z + 2.5).abs() < 1e-3, "{:?}", s.p);
        assert!(
            (s.v - Vector3::new(1.0, -0.5, -0.2)).norm() < 1e-9,
            "{:?}",
            s.v
        );
        let (_, _, yaw) = s.q.euler_angles();
        assert!((yaw - 30f64.to_radians()).abs() < 1e-6, "{yaw}");
    }

    #[test]
    fn the_heading_error_wraps_at_180_degrees() {
        let yaw = |d: f64| UnitQuaternion::from_euler_angles(0.0, 0.0, f64::to_radians(d));
        assert!((heading_error_deg(&yaw(10.0), &yaw(-5.0)) - 15.0).abs() < 1e-9);
        assert!((heading_error_deg(&yaw(179.0), &yaw(-179.0)) - 2.0).abs() < 1e-9);
        assert!((heading_error_deg(&yaw(-90.0), &yaw(90.0)) - 180.0).abs() < 1e-9);
        // Roll and pitch do not count.
        let tilted = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.0);
        assert!(heading_error_deg(&tilted, &yaw(0.0)) < 1e-9);
    }
}
