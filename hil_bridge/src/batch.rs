//! N plants stepped together: their RK4 state kept in lanes ([`crate::lanes`]) from one step
//! to the next, so a step moves only what changes — the held commands and the wind in, the
//! new state out to each [`Plant`] (which the flight reads as the truth, and where the ground,
//! the clock, the mass step and the motor faults stay). Controllers stepped in lanes too read
//! the state where it is ([`PlantBatch::state`]) and hold their commands in lanes
//! ([`PlantBatch::hold`]). The parameters are taken again only
//! from a plant whose parameters changed ([`Plant::set_mass_kg`] and the like).
//!
//! Each lane is the same flight to the bit as its plant stepped alone with [`Plant::step`]
//! (`tests::lanes_equal_each_plant_alone`). The kernel is compiled for AVX-512 and AVX2 as
//! well as the baseline, and the best the CPU has is chosen at run time.

use nalgebra::Vector3;

use vehicle::mixer::Allocation;

use crate::lanes::{self, Inputs, Params, L, X};

type V3<const N: usize> = [L<N>; 3];
use crate::plant::{Command, Plant};

/// N plants' RK4 state and parameters, lane i being `plants[i]` of [`PlantBatch::step`].
#[derive(Debug, Clone)]
pub struct PlantBatch<const N: usize> {
    params: Params<N>,
    changes: [u64; N],
    x: X<N>,
    u: Inputs<N>,
}

/// Why plants cannot share a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchError {
    /// Not N plants.
    Count { want: usize, got: usize },
    /// The options the kernel takes once for all lanes (ideal actuators, drag) differ.
    Options,
}

impl std::fmt::Display for BatchError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BatchError::Count { want, got } => {
                write!(f, "a batch of {want} plants was given {got}")
            }
            BatchError::Options => {
                write!(f, "plants in one batch must share ideal_actuators and drag")
            }
        }
    }
}

impl std::error::Error for BatchError {}

impl<const N: usize> PlantBatch<N> {
    /// The batch of these plants, as they are now.
    pub fn new(plants: &[&Plant]) -> Result<Self, BatchError> {
        if plants.len() != N {
            return Err(BatchError::Count {
                want: N,
                got: plants.len(),
            });
        }
        let (p0, _) = plants[0].params();
        if plants.iter().any(|p| {
            let (q, _) = p.params();
            q.ideal_actuators != p0.ideal_actuators || q.drag != p0.drag
        }) {
            return Err(BatchError::Options);
        }
        let zero = L::splat(0.0);
        let mut b = Self {
            params: Params {
                inv_mass: zero,
                inertia: [zero; 3],
                inv_inertia: [zero; 3],
                inv_tau_up: zero,
                inv_tau_down: zero,
                rotor_coefficient: [zero; 4],
                drag_coefficient: zero,
                allocation: Allocation {
                    arm: zero,
                    moment: zero,
                    rotor_thrust_max: zero,
                },
                thrust_coefficient: zero,
                external_force: [zero; 3],
                ideal_actuators: p0.ideal_actuators,
                drag: p0.drag,
            },
            changes: [0; N],
            x: [zero; 17],
            u: Inputs {
                rotor_cmd: [zero; 4],
                thrust: zero,
                torque: [zero; 3],
                wind: [zero; 3],
            },
        };
        for (i, p) in plants.iter().enumerate() {
            b.take_params(i, p);
            b.set_state(i, p);
        }
        Ok(b)
    }

    fn take_params(&mut self, i: usize, plant: &Plant) {
        let (p, changes) = plant.params();
        let b = &mut self.params;
        let one = |dst: &mut L<N>, src: &L<1>| dst.0[i] = src.0[0];
        one(&mut b.inv_mass, &p.inv_mass);
        for k in 0..3 {
            one(&mut b.inertia[k], &p.inertia[k]);
            one(&mut b.inv_inertia[k], &p.inv_inertia[k]);
            one(&mut b.external_force[k], &p.external_force[k]);
        }
        one(&mut b.inv_tau_up, &p.inv_tau_up);
        one(&mut b.inv_tau_down, &p.inv_tau_down);
        for k in 0..4 {
            one(&mut b.rotor_coefficient[k], &p.rotor_coefficient[k]);
        }
        one(&mut b.drag_coefficient, &p.drag_coefficient);
        one(&mut b.allocation.arm, &p.allocation.arm);
        one(&mut b.allocation.moment, &p.allocation.moment);
        one(
            &mut b.allocation.rotor_thrust_max,
            &p.allocation.rotor_thrust_max,
        );
        one(&mut b.thrust_coefficient, &p.thrust_coefficient);
        self.changes[i] = changes;
    }

    fn set_state(&mut self, i: usize, plant: &Plant) {
        for (lane, v) in self.x.iter_mut().zip(plant.packed()) {
            lane.0[i] = v;
        }
    }

    /// Advance every plant by `dt` with its command and wind (NED) held, as
    /// [`Plant::step`] does each alone.
    pub fn step(
        &mut self,
        plants: &mut [&mut Plant; N],
        cmds: &[Command; N],
        winds: &[Vector3<f64>; N],
        dt: f64,
    ) {
        for (i, cmd) in cmds.iter().enumerate() {
            let u = &mut self.u;
            u.thrust.0[i] = cmd.thrust;
            for k in 0..3 {
                u.torque[k].0[i] = cmd.torque[k];
            }
        }
        self.step_held(plants, winds, dt);
    }

    /// The lanes' state now, x = (p, v, q = (w, i, j, k), ω, Ω₁..Ω₄) as [`Plant`] packs it:
    /// lane i is `plants[i]`'s state after the last step, to the bit (where the ground moved
    /// a plant, its state was taken again).
    pub fn state(&self) -> &X<N> {
        &self.x
    }

    /// Hold this collective thrust [N] and body torque [N m] in every lane from now on: the
    /// command of [`Self::step`], given in lanes (by controllers stepped in lanes).
    pub fn hold(&mut self, thrust: L<N>, torque: V3<N>) {
        self.u.thrust = thrust;
        self.u.torque = torque;
    }

    /// Advance every plant by `dt` with the command last held ([`Self::hold`], [`Self::step`])
    /// and this wind (NED).
    pub fn step_held(&mut self, plants: &mut [&mut Plant; N], winds: &[Vector3<f64>; N], dt: f64) {
        for (i, (plant, wind)) in plants.iter().zip(winds).enumerate() {
            if plant.params().1 != self.changes[i] {
                self.take_params(i, plant);
            }
            for k in 0..3 {
                self.u.wind[k].0[i] = wind[k];
            }
        }
        let a = step_best(&self.params, &mut self.x, &mut self.u, dt);
        for (i, plant) in plants.iter_mut().enumerate() {
            let x: [f64; 17] = std::array::from_fn(|k| self.x[k].0[i]);
            let acc = [a[0].0[i], a[1].0[i], a[2].0[i]];
            if plant.finish_step(&x, &acc, dt) {
                // The ground moved it: the lanes take its state again.
                self.set_state(i, plant);
            }
        }
    }
}

/// [`lanes::step_commanded`] (the rotor allocation, then RK4) compiled for the widest vectors
/// the CPU has.
#[inline]
fn step_best<const N: usize>(p: &Params<N>, x: &mut X<N>, u: &mut Inputs<N>, dt: f64) -> V3<N> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { step_avx512(p, x, u, dt) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { step_avx2(p, x, u, dt) };
        }
    }
    lanes::step_commanded(p, x, u, dt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn step_avx512<const N: usize>(p: &Params<N>, x: &mut X<N>, u: &mut Inputs<N>, dt: f64) -> V3<N> {
    lanes::step_commanded(p, x, u, dt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn step_avx2<const N: usize>(p: &Params<N>, x: &mut X<N>, u: &mut Inputs<N>, dt: f64) -> V3<N> {
    lanes::step_commanded(p, x, u, dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::PlantOptions;
    use vehicle::Vehicle;

    fn vehicles() -> Vec<Vehicle> {
        [
            include_str!("../../configs/vehicles/iris.toml"),
            include_str!("../../configs/vehicles/x500.toml"),
            include_str!("../../configs/vehicles/thesis.toml"),
        ]
        .iter()
        .map(|t| Vehicle::from_toml_str(t).unwrap())
        .collect()
    }

    /// Eight different plants — three vehicles, commands from hover to saturation, winds,
    /// a mass step and a motor loss in flight, one falling to the ground — stepped in a batch
    /// and each alone: the same states to the bit.
    #[test]
    fn lanes_equal_each_plant_alone() {
        let vs = vehicles();
        let opts = PlantOptions::default();
        let mut alone: Vec<Plant> = (0..8)
            .map(|i| {
                let v = &vs[i % 3];
                Plant::new(v, opts, Vector3::new(i as f64, -0.5 * i as f64, -2.0))
            })
            .collect();
        let mut batched = alone.clone();
        let refs: Vec<&Plant> = batched.iter().collect();
        let mut batch = PlantBatch::<8>::new(&refs).unwrap();
        for k in 0..3000u32 {
            let t = f64::from(k) * 1e-3;
            let cmds: Vec<Command> = (0..8)
                .map(|i| {
                    let v = &vs[i % 3];
                    let f = i as f64 / 4.0; // 0 (falls) .. 1.75 × hover (saturates)
                    Command {
                        thrust: v.hover_thrust_n() * f * (1.0 + 0.1 * (3.0 * t).sin()),
                        torque: Vector3::new(0.02 * (t + i as f64).sin(), -0.01, 0.005 * f),
                    }
                })
                .collect();
            let winds: Vec<Vector3<f64>> = (0..8)
                .map(|i| Vector3::new(i as f64, -(i as f64) * 0.5, 0.3 * (t * 5.0).cos()))
                .collect();
            if k == 1000 {
                alone[3].set_mass_kg(2.0);
                batched[3].set_mass_kg(2.0);
                alone[5].set_rotor_thrust_ratio(2, 0.6);
                batched[5].set_rotor_thrust_ratio(2, 0.6);
            }
            for ((p, c), w) in alone.iter_mut().zip(&cmds).zip(&winds) {
                p.step(c, w, 1e-3);
            }
            let mut refs = batched.iter_mut();
            let mut refs: [&mut Plant; 8] = std::array::from_fn(|_| refs.next().unwrap());
            let (cmds, winds) = (
                &cmds[..].try_into().unwrap(),
                &winds[..].try_into().unwrap(),
            );
            batch.step(&mut refs, cmds, winds, 1e-3);
        }
        for (i, (a, b)) in alone.iter().zip(&batched).enumerate() {
            assert_eq!(a.state(), b.state(), "lane {i}");
            assert_eq!(a.truth(), b.truth(), "lane {i}");
        }
        assert!(
            alone[0].on_ground(),
            "the lane without thrust reached the ground"
        );
        assert!(alone[7].state().p.z < -2.5, "the lane above hover climbed");
    }

    #[test]
    fn plants_of_other_options_are_refused() {
        let vs = vehicles();
        let a = Plant::new(&vs[0], PlantOptions::default(), Vector3::zeros());
        let b = Plant::new(
            &vs[0],
            PlantOptions {
                drag: false,
                ..PlantOptions::default()
            },
            Vector3::zeros(),
        );
        assert_eq!(
            PlantBatch::<2>::new(&[&a, &b]).unwrap_err(),
            BatchError::Options
        );
        assert_eq!(
            PlantBatch::<2>::new(&[&a]).unwrap_err(),
            BatchError::Count { want: 2, got: 1 }
        );
    }
}
