//! Several flights at once on one core: each flight's loops, estimator and judge run as they
//! do alone ([`crate::sim::fly`], the same code), and their plants are stepped together by
//! [`hil_bridge::PlantBatch`], [`LANES`] vehicles side by side in vector registers. Each
//! result is the one the flight gives alone, to the bit (`tests::a_batch_flies_as_each_alone`);
//! what changes is the time: the plant's RK4 step is most of a flight's.
//!
//! `quadstack sweep` flies its draws this way. A flight that cannot share a batch — faults
//! the in-process injector handles, failsafe limits, a plant rate or plant options unlike the
//! others' — flies alone.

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

/// Up to [`LANES`] shareable flights in one batch; lanes beyond them fly a copy of the first,
/// uncontrolled and unjudged, and are dropped.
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
    let dt = flights[0].sides.sched.dt;
    let steps: [u64; LANES] = std::array::from_fn(|i| flights[i].sides.sched.steps);
    let mut flying: [bool; LANES] = std::array::from_fn(|i| i < n && steps[i] > 0);
    let mut cmds = [Command::hover(&chunk[0].vehicle); LANES];
    let mut winds = [Vector3::zeros(); LANES];
    let mut k = 0;
    while flying.iter().any(|f| *f) {
        for (i, f) in flights.iter_mut().enumerate() {
            if flying[i] {
                cmds[i] = f.control(k, &mut tap);
                winds[i] = f.sides.plant.disturb(k);
            }
        }
        let mut plants = flights.each_mut().map(|f| f.sides.plant.plant_mut());
        batch.step(&mut plants, &cmds, &winds, dt);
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Eleven flights (a full batch and a part one): laws, vehicles, trajectories, winds with
    /// turbulence, model errors and a mass step differ from lane to lane, and one is lost and
    /// stops early; each result equals the flight flown alone, field by field.
    #[test]
    fn a_batch_flies_as_each_alone() {
        let laws = [
            "PID", "SM", "BS", "ABS", "ISM", "PD", "STSM", "CASCADE", "IBS",
        ];
        let vehicles = ["iris", "x500", "thesis"];
        let scenarios: Vec<Scenario> = (0..11)
            .map(|i| {
                let trajectory = if i % 2 == 0 {
                    "{ kind = \"circular\", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }"
                } else {
                    "{ kind = \"hover\", altitude_m = 2.0 }"
                };
                // Lane 9 believes its rotors give three times the thrust they do: it sinks
                // to the ground and is lost there, before the others end.
                let ratio = if i == 9 { 3.0 } else { 0.95 + 0.01 * i as f64 };
                let mass_step = if i == 4 {
                    "mass_step = { at_s = 3.0, ratio = 1.2 }"
                } else {
                    ""
                };
                let text = format!(
                    "vehicle = \"{}\"\nlaw = \"{}\"\nduration_s = 6.0\n\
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
        let together = run_all(&scenarios);
        assert_eq!(together.len(), scenarios.len());
        for (i, (s, r)) in scenarios.iter().zip(&together).enumerate() {
            let alone = sim::run(s, None).0;
            assert_eq!(format!("{alone:?}"), format!("{r:?}"), "flight {i}");
        }
        assert!(together[9].diverged, "lane 9 was meant to be lost");
        assert!(together.iter().filter(|r| !r.diverged).count() >= 9);
    }
}
