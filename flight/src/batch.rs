//! Several flights at once on one core: each flight's estimator, position loop and judge run
//! as they do alone ([`crate::sim::fly`], the same code), and their plants are stepped
//! together by [`hil_bridge::PlantBatch`], [`LANES`] vehicles side by side in vector
//! registers. Where every flight of a batch flies the truth at one inner-loop rate, their
//! inner loops step in lanes too ([`attitude_control::lanes`]) on the attitude the batch
//! holds, and their commands go to the batch in lanes: only the setpoints (when a position
//! loop ran) and the judge's thrust and ω_d cross between the flights and the lanes. Each
//! result is the one the flight gives alone, to the bit (`tests::a_batch_flies_as_each_alone`);
//! what changes is the time.
//!
//! `quadstack sweep` flies its draws this way. A flight that cannot share a batch — faults
//! the in-process injector handles, failsafe limits, a plant rate or plant options unlike the
//! others' — flies alone.

use attitude_control::lanes::{Input, Lanes, Output};
use estimator::EstimatorKind;
use hil_bridge::lanes::{L, X};
use hil_bridge::{Command, Plant, PlantBatch};
use nalgebra::Vector3;

use crate::judge::RunResult;
use crate::scenario::Scenario;
use crate::sim::{self, NoTap, Nominal};

/// Vehicles per batch: one AVX-512 register of f64 (two AVX2 registers).
pub const LANES: usize = 8;

/// Fly every scenario; result i is what [`sim::run`] gives scenario i alone.
pub fn run_all(scenarios: &[Scenario]) -> Vec<RunResult> {
    let mut out = Vec::with_capacity(scenarios.len());
    for chunk in scenarios.chunks(LANES) {
        if shareable(chunk) {
            out.extend(fly_lanes(chunk));
        } else {
            out.extend(chunk.iter().map(|s| sim::run(s, None).0));
        }
    }
    out
}

/// Whether these flights can share a batch: each flies the nominal loop, and their plants
/// step at one rate with the options the kernel takes once for all lanes.
fn shareable(chunk: &[Scenario]) -> bool {
    let nominal = |s: &Scenario| !(s.faults.iter().any(|f| f.in_process()) || s.limits.any());
    let first = &chunk[0];
    chunk.iter().all(|s| {
        nominal(s)
            && s.rates.plant_hz == first.rates.plant_hz
            && s.plant.ideal_actuators == first.plant.ideal_actuators
            && s.plant.drag == first.plant.drag
    })
}

/// Whether these flights' inner loops can step in lanes on the batch's state: each flies the
/// truth (so its estimate is its plant's state, which the batch holds in lanes) and all at one
/// inner-loop rate (so their inner loops are due at the same steps).
fn inner_shareable(chunk: &[Scenario]) -> bool {
    let first = &chunk[0];
    chunk.iter().all(|s| {
        s.estimator == EstimatorKind::Truth
            && s.rates.plant_hz == first.rates.plant_hz
            && s.rates.attitude_hz == first.rates.attitude_hz
    })
}

/// The inner loops of a batch, stepped in lanes: their controllers, their inputs (the
/// setpoints taken when a position loop ran, the attitude from the batch's state) and the
/// command's scale per lane.
struct Inner {
    lanes: Lanes<LANES>,
    input: Input<LANES>,
    thrust_scale: L<LANES>,
    dt: f64,
    /// The last step's outputs.
    out: Output<LANES>,
}

impl Inner {
    fn new(flights: &[Nominal; LANES]) -> Self {
        let each: [Lanes<1>; LANES] =
            std::array::from_fn(|i| flights[i].attitude().controller().lane());
        // The attitude and rates are taken from the batch at every step; the setpoints here.
        let input = Input::<LANES>::splat(&Input::of(
            &flights[0].sides.plant.truth(),
            flights[0].setpoint(),
        ));
        let mut inner = Self {
            lanes: Lanes::gather(&each.each_ref()),
            input,
            thrust_scale: L(std::array::from_fn(|i| {
                flights[i].attitude().thrust_scale()
            })),
            dt: flights[0].attitude().dt_att(),
            out: Output::splat(0.0),
        };
        for (i, f) in flights.iter().enumerate() {
            inner.input.set_setpoint(i, f.setpoint());
        }
        inner
    }

    /// Every lane's inner-loop step on the attitude and rates of `state` (the batch's), and
    /// the rotor command of each ([`sim::rotor_command`], as [`sim::AttitudeSide::update`]).
    fn step(&mut self, state: &X<LANES>) -> (L<LANES>, [L<LANES>; 3]) {
        self.input.q = [state[6], state[7], state[8], state[9]];
        self.input.w = [state[10], state[11], state[12]];
        inner_best(&mut self.lanes, &self.input, self.dt, &mut self.out);
        let out = &self.out;
        sim::rotor_command(out.thrust_n, &out.torque, self.input.td, self.thrust_scale)
    }
}

/// Up to [`LANES`] shareable flights in one batch; lanes beyond them fly a copy of the last,
/// unjudged (with their inner loops in lanes, on its first setpoint), and are dropped. Where
/// the flights fly the truth, their inner loops step in lanes too ([`Inner`]), on the state
/// the batch holds.
fn fly_lanes(chunk: &[Scenario]) -> Vec<RunResult> {
    let n = chunk.len();
    let mut tap = NoTap;
    let mut flights: [Nominal; LANES] =
        std::array::from_fn(|i| Nominal::new(&chunk[i.min(n - 1)], None, &mut tap));
    let plants: [&Plant; LANES] = std::array::from_fn(|i| flights[i].sides.plant.plant());
    let Ok(mut batch) = PlantBatch::<LANES>::new(&plants) else {
        // `shareable` checked what the batch needs; fly alone if it still refuses.
        return chunk.iter().map(|s| sim::run(s, None).0).collect();
    };
    let mut inner = inner_shareable(chunk).then(|| Inner::new(&flights));
    let dt = flights[0].sides.sched.dt;
    let steps: [u64; LANES] = std::array::from_fn(|i| flights[i].sides.sched.steps);
    let mut flying: [bool; LANES] = std::array::from_fn(|i| i < n && steps[i] > 0);
    let mut cmds = [Command::hover(&chunk[0].vehicle); LANES];
    let mut winds = [Vector3::zeros(); LANES];
    let mut k = 0;
    while flying.iter().any(|f| *f) {
        let mut inner_due = false;
        for (i, f) in flights.iter_mut().enumerate() {
            if flying[i] {
                match inner.as_mut() {
                    None => cmds[i] = f.control(k, &mut tap),
                    Some(inner) => {
                        let o = f.outer(k, &mut tap);
                        if o.position_ran {
                            inner.input.set_setpoint(i, f.setpoint());
                        }
                        inner_due |= o.attitude_due;
                    }
                }
                winds[i] = f.sides.plant.disturb(k);
            }
        }
        match inner.as_mut() {
            None => {
                let mut plants = flights.each_mut().map(|f| f.sides.plant.plant_mut());
                batch.step(&mut plants, &cmds, &winds, dt);
            }
            Some(inner) => {
                if inner_due {
                    let (thrust, torque) = inner.step(batch.state());
                    batch.hold(thrust, torque);
                    let out = &inner.out;
                    for (i, f) in flights.iter_mut().enumerate() {
                        if flying[i] {
                            let w = Vector3::new(
                                out.omega_d[0].0[i],
                                out.omega_d[1].0[i],
                                out.omega_d[2].0[i],
                            );
                            f.commanded(k, out.thrust_n.0[i], w);
                        }
                    }
                }
                let mut plants = flights.each_mut().map(|f| f.sides.plant.plant_mut());
                batch.step_held(&mut plants, &winds, dt);
            }
        }
        for (i, f) in flights.iter_mut().enumerate() {
            if flying[i] {
                let p = f.sides.plant.plant().state().p;
                flying[i] = f.judge(k, &p) && k + 1 < steps[i];
            }
        }
        k += 1;
    }
    flights
        .into_iter()
        .take(n)
        .map(|f| f.finish().result)
        .collect()
}

/// The inner loops' step ([`Lanes::update`]) compiled for the widest vectors the CPU has.
#[inline]
fn inner_best(l: &mut Lanes<LANES>, x: &Input<LANES>, dt: f64, out: &mut Output<LANES>) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { inner_avx512(l, x, dt, out) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { inner_avx2(l, x, dt, out) };
        }
    }
    *out = l.update(x, dt);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn inner_avx512(l: &mut Lanes<LANES>, x: &Input<LANES>, dt: f64, out: &mut Output<LANES>) {
    *out = l.update(x, dt);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn inner_avx2(l: &mut Lanes<LANES>, x: &Input<LANES>, dt: f64, out: &mut Output<LANES>) {
    *out = l.update(x, dt);
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Eleven flights (a full batch, its inner loops in lanes, and a part one whose inner
    /// loops step flight by flight; then three in a part batch in lanes): laws, vehicles,
    /// trajectories, winds with turbulence, model errors, a mass step and the estimator
    /// differ from lane to lane; one lands (ground contact, motors off) and two are lost and
    /// stop early, one in each batch. Each result equals the flight flown alone, field by
    /// field.
    #[test]
    fn a_batch_flies_as_each_alone() {
        let laws = [
            "PID", "SM", "BS", "ABS", "ISM", "PD", "STSM", "CASCADE", "IBS",
        ];
        let vehicles = ["iris", "x500", "thesis"];
        let scenarios: Vec<Scenario> = (0..11)
            .map(|i| {
                // Flight 3 lands: the ground takes its state and its motors stop (T_d = 0).
                let trajectory = if i == 3 {
                    "{ kind = \"land\", altitude_m = 1.0, descent_rate_m_s = 0.7 }"
                } else if i % 2 == 0 {
                    "{ kind = \"circular\", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }"
                } else {
                    "{ kind = \"hover\", altitude_m = 2.0 }"
                };
                // Flights 7 and 9 believe their rotors give three times the thrust they do:
                // they sink to the ground and are lost there, before the others end.
                let ratio = if i == 7 || i == 9 {
                    3.0
                } else {
                    0.95 + 0.01 * i as f64
                };
                let mass_step = if i == 4 {
                    "mass_step = { at_s = 3.0, ratio = 1.2 }"
                } else {
                    ""
                };
                // Flight 10 estimates its state: its batch (flights 8-10) steps its inner
                // loops flight by flight, the first batch in lanes.
                let estimator = if i == 10 { "complementary" } else { "truth" };
                let text = format!(
                    "vehicle = \"{}\"\nlaw = \"{}\"\nduration_s = 6.0\nestimator = \"{estimator}\"\n\
                     mass_estimate_ratio = {}\nthrust_coefficient_ratio = {ratio}\n\
                     trajectory = {trajectory}\n[disturbances]\n\
                     wind = {{ mean_ned_m_s = [{}, {}, 0.0], turbulence_w20_kt = {}, seed = {i} }}\n\
                     {mass_step}\n",
                    vehicles[i % 3],
                    laws[i % laws.len()],
                    0.85 + 0.03 * i as f64,
                    0.7 * i as f64,
                    -0.3 * i as f64,
                    3.0 * i as f64,
                );
                Scenario::from_toml_str(&text, Path::new("batch-test.toml"))
                    .unwrap_or_else(|e| panic!("{e}\n{text}"))
            })
            .collect();
        assert!(inner_shareable(&scenarios[..LANES]));
        assert!(!inner_shareable(&scenarios[LANES..]));
        let together = run_all(&scenarios);
        assert_eq!(together.len(), scenarios.len());
        for (i, (s, r)) in scenarios.iter().zip(&together).enumerate() {
            let alone = sim::run(s, None).0;
            assert_eq!(format!("{alone:?}"), format!("{r:?}"), "flight {i}");
        }
        assert!(
            together[7].diverged && together[9].diverged,
            "7 and 9 were meant to be lost"
        );
        assert!(!together[3].diverged, "flight 3 was meant to land");
        // T_d = 0 once down: the inner loop's thrust is then 0 (the motors stopped).
        assert_eq!(
            together[3].effort.thrust_min_n, 0.0,
            "flight 3 stops its motors"
        );
        assert!(together.iter().filter(|r| !r.diverged).count() >= 9);
        // A part batch with its inner loops in lanes: five padding lanes beside three flights.
        assert!(inner_shareable(&scenarios[..3]));
        for (i, r) in run_all(&scenarios[..3]).iter().enumerate() {
            assert_eq!(
                format!("{r:?}"),
                format!("{:?}", together[i]),
                "part batch, flight {i}"
            );
        }
    }
}
