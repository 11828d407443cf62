//! The quadrotor plant, thesis eqs. (1)-(15), NED inertial / FRD body.
//!
//! State x = (p, v, q, ω, Ω₁..Ω₄): NED position and inertial velocity, body-to-NED attitude
//! quaternion, FRD body rates, rotor speeds. Dynamics:
//!
//! - p̈ = g e3 − (T/m) r3 + h/m                       (eq. 12; v is kept inertial)
//! - q̇ = ½ q ⊗ (0, ω)                                (eq. 5 in quaternion form)
//! - J ω̇ = −S(ω) J ω + n                              (eq. 14, n = τ_c by eq. 13)
//! - T_n = c_T Ω_n², (T, τ_c) from the T_n by eq. (3) ([`vehicle::Mixer`])
//! - Ω̇_n = (Ω_cmd,n − Ω_n)/τ, τ = τ_up or τ_down     (first-order motor lag, as Gazebo)
//! - h = Σ_n −|Ω_n| c_d R (v_air,B projected on the body x-y plane) + h_ext
//!   (Gazebo's rotor drag against the air-relative velocity, plus an external force)
//!
//! Rotor speed commands come from the commanded (T, τ) through the allocation of
//! [`Mixer::allocate`]: eq. (3) inverted within [0, Ω_max] — the thrust saturation — with
//! PX4's priorities when it does not fit (roll/pitch, then collective, then yaw). With `ideal_actuators` the commanded (T, τ) act
//! directly (no lag, no clipping).

use nalgebra::{UnitQuaternion, Vector3, Vector4};
use vehicle::{math::e3, Mixer, State, Vehicle, G};

use vehicle::mixer::Allocation;

use crate::lanes::{self, Inputs, Params, L, X};

/// What the attitude loop commands: collective thrust and body torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Collective thrust T along −z_B [N].
    pub thrust: f64,
    /// Body torque τ_c in FRD [N m].
    pub torque: Vector3<f64>,
}

impl Command {
    pub fn hover(v: &Vehicle) -> Self {
        Self {
            thrust: v.hover_thrust_n(),
            torque: Vector3::zeros(),
        }
    }
}

/// Which effects the plant models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantOptions {
    /// Bypass motor lag and rotor saturation: (T, τ) act as commanded.
    pub ideal_actuators: bool,
    /// Model rotor drag against the air-relative velocity.
    pub drag: bool,
    /// A flat ground at z = 0 the vehicle can rest on, land on and take off from.
    pub ground: bool,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self {
            ideal_actuators: false,
            drag: true,
            ground: true,
        }
    }
}

/// The full plant state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// NED position [m].
    pub p: Vector3<f64>,
    /// NED inertial velocity [m/s].
    pub v: Vector3<f64>,
    /// Body (FRD) to NED attitude.
    pub q: UnitQuaternion<f64>,
    /// FRD body rates [rad/s].
    pub w: Vector3<f64>,
    /// Rotor speeds [rad/s], PX4 order.
    pub rotor: Vector4<f64>,
}

impl PlantState {
    /// The state as one lane of [`lanes::X`]: p, v, q (w, i, j, k), ω, rotor speeds.
    fn pack(&self) -> X<1> {
        let q = self.q.quaternion();
        let v = [
            self.p.x,
            self.p.y,
            self.p.z,
            self.v.x,
            self.v.y,
            self.v.z,
            q.w,
            q.i,
            q.j,
            q.k,
            self.w.x,
            self.w.y,
            self.w.z,
            self.rotor[0],
            self.rotor[1],
            self.rotor[2],
            self.rotor[3],
        ];
        v.map(|v| L([v]))
    }

    /// Back from a lane; the quaternion is already unit ([`lanes::rk4`] renormalises it).
    fn unpack(x: &[f64; 17]) -> Self {
        Self {
            p: Vector3::new(x[0], x[1], x[2]),
            v: Vector3::new(x[3], x[4], x[5]),
            q: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(x[6], x[7], x[8], x[9])),
            w: Vector3::new(x[10], x[11], x[12]),
            rotor: Vector4::new(x[13], x[14], x[15], x[16]),
        }
    }
}

/// A step's held inputs as one lane.
#[inline]
fn inputs(cmd: &Command, rotor_cmd: &Vector4<f64>, wind: &Vector3<f64>) -> Inputs<1> {
    let one = |v: f64| L([v]);
    Inputs {
        rotor_cmd: [rotor_cmd[0], rotor_cmd[1], rotor_cmd[2], rotor_cmd[3]].map(one),
        thrust: one(cmd.thrust),
        torque: [one(cmd.torque.x), one(cmd.torque.y), one(cmd.torque.z)],
        wind: [one(wind.x), one(wind.y), one(wind.z)],
    }
}

/// The RK4 step's parameters of a vehicle with these options.
pub(crate) fn params_of(vehicle: &Vehicle, options: &PlantOptions) -> Params<1> {
    let mixer = Mixer::new(vehicle);
    let j = vehicle.inertia_kg_m2;
    let one = |v: f64| L([v]);
    Params {
        inv_mass: one(1.0 / vehicle.mass_kg),
        inertia: j.map(one),
        inv_inertia: j.map(|j| one(1.0 / j)),
        inv_tau_up: one(1.0 / vehicle.motor_time_constant_up_s),
        inv_tau_down: one(1.0 / vehicle.motor_time_constant_down_s),
        rotor_coefficient: [one(vehicle.thrust_coefficient); 4],
        drag_coefficient: one(vehicle.rotor_drag_coefficient),
        allocation: Allocation {
            arm: one(mixer.d),
            moment: one(mixer.k),
            rotor_thrust_max: one(mixer.rotor_thrust_max),
        },
        thrust_coefficient: one(vehicle.thrust_coefficient),
        external_force: [one(0.0); 3],
        ideal_actuators: options.ideal_actuators,
        drag: options.drag,
    }
}

/// The plant: vehicle, options, state and the time-varying parts (mass, external force).
#[derive(Debug, Clone)]
pub struct Plant {
    vehicle: Vehicle,
    options: PlantOptions,
    state: PlantState,
    /// Current true mass [kg] (changes with a mass step).
    mass: f64,
    /// What the RK4 step reads: 1/m, J, 1/J, 1/τ_up, 1/τ_down (the derivative runs four
    /// times a step, so divisions are hoisted), each rotor's thrust coefficient (the vehicle's
    /// times what a damaged rotor keeps, [`Plant::set_rotor_thrust_ratio`]), the external
    /// force (part of h), the options — one lane of [`crate::lanes`].
    params: Params<1>,
    params_changes: u64,
    /// Acceleration at the end of the last step (NED) [m/s²].
    accel: Vector3<f64>,
    time_s: f64,
}

impl Plant {
    /// A plant at rest, level, at `p` (NED), rotors spinning at hover speed.
    pub fn new(vehicle: &Vehicle, options: PlantOptions, p: Vector3<f64>) -> Self {
        let hover_rotor = (vehicle.hover_thrust_n() / 4.0 / vehicle.thrust_coefficient).sqrt();
        Self {
            vehicle: vehicle.clone(),
            options,
            state: PlantState {
                p,
                v: Vector3::zeros(),
                q: UnitQuaternion::identity(),
                w: Vector3::zeros(),
                rotor: Vector4::repeat(hover_rotor),
            },
            mass: vehicle.mass_kg,
            params: params_of(vehicle, &options),
            params_changes: 0,
            accel: Vector3::zeros(),
            time_s: 0.0,
        }
    }

    /// Rotor `i` (the mixer's order) produces `ratio` of its thrust from now on (a damaged
    /// propeller or a weak motor: a fault). The controller is not told.
    pub fn set_rotor_thrust_ratio(&mut self, i: usize, ratio: f64) {
        if i < 4 && ratio.is_finite() {
            self.params.rotor_coefficient[i] =
                L::splat(self.vehicle.thrust_coefficient * ratio.clamp(0.0, 1.0));
            self.params_changes += 1;
        }
    }

    /// Set every rotor's speed (e.g. 0 for a bare plant at rest).
    pub fn set_rotor_speeds(&mut self, omega: f64) {
        self.state.rotor = Vector4::repeat(omega);
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    pub fn state(&self) -> &PlantState {
        &self.state
    }
    pub fn set_state(&mut self, s: PlantState) {
        self.state = s;
    }
    pub fn time_s(&self) -> f64 {
        self.time_s
    }
    pub fn mass_kg(&self) -> f64 {
        self.mass
    }
    /// Change the true mass (a payload picked up or dropped). The inertia is kept: the payload
    /// is taken to sit at the centre of mass.
    pub fn set_mass_kg(&mut self, m: f64) {
        self.mass = m;
        self.params.inv_mass = L::splat(1.0 / m);
        self.params_changes += 1;
    }
    /// Set the external disturbance force (NED, N), added to the drag in h.
    pub fn set_external_force(&mut self, f: Vector3<f64>) {
        self.params.external_force = [L::splat(f.x), L::splat(f.y), L::splat(f.z)];
        self.params_changes += 1;
    }

    /// The state as a perfect estimator would report it.
    pub fn truth(&self) -> State {
        State {
            p: self.state.p,
            v: self.state.v,
            a: self.accel,
            q: self.state.q,
            w: self.state.w,
        }
    }

    /// Collective thrust and torque the rotors produce now (eq. 3 forward, [`lanes::wrench`]).
    pub fn rotor_wrench(&self) -> (f64, Vector3<f64>) {
        let r = self.state.rotor;
        let (t, tau) = lanes::wrench(&self.params, &[r[0], r[1], r[2], r[3]].map(|w| L([w])));
        (t.0[0], Vector3::new(tau[0].0[0], tau[1].0[0], tau[2].0[0]))
    }

    /// Rotor speed commands for a (T, τ) command: the allocation within the rotor limits,
    /// roll/pitch first ([`Mixer::allocate`]).
    #[inline]
    fn rotor_commands(&self, cmd: &Command) -> Vector4<f64> {
        let one = |v: f64| L([v]);
        let torque = [one(cmd.torque.x), one(cmd.torque.y), one(cmd.torque.z)];
        let r = lanes::rotor_commands(&self.params, one(cmd.thrust), &torque);
        Vector4::new(r[0].0[0], r[1].0[0], r[2].0[0], r[3].0[0])
    }

    /// Advance by `dt` seconds with the command and the wind velocity (NED, m/s) held: one
    /// classical RK4 step, then the quaternion is renormalised. No allocation.
    pub fn step(&mut self, cmd: &Command, wind_ned: &Vector3<f64>, dt: f64) {
        let rotor_cmd = self.rotor_commands(cmd);
        self.integrate(cmd, &rotor_cmd, wind_ned, dt);
    }

    /// Advance by `dt` with rotor speed commands Ω_cmd held (PX4 as the controller: its
    /// actuator outputs mapped to rotor speeds, HIL_ACTUATOR_CONTROLS): each is clipped to
    /// [0, Ω_max] and reached through the motor lag. Needs real actuators (with
    /// `ideal_actuators` a rotor command has no meaning; the plant then holds its rotors).
    pub fn step_rotors(&mut self, rotor_cmd: &Vector4<f64>, wind_ned: &Vector3<f64>, dt: f64) {
        let max = self.vehicle.rotor_speed_max_rad_s;
        let rotor_cmd = rotor_cmd.map(|w| {
            if w.is_finite() {
                w.clamp(0.0, max)
            } else {
                0.0
            }
        });
        // With ideal actuators the wrench would be the (T, τ) command's: the rotors' own.
        let (thrust, torque) = self.rotor_wrench();
        self.integrate(&Command { thrust, torque }, &rotor_cmd, wind_ned, dt);
    }

    fn integrate(
        &mut self,
        cmd: &Command,
        rotor_cmd: &Vector4<f64>,
        wind_ned: &Vector3<f64>,
        dt: f64,
    ) {
        let u = inputs(cmd, rotor_cmd, wind_ned);
        let mut x = self.state.pack();
        let a = lanes::rk4(&self.params, &mut x, &u, dt);
        self.finish_step(&x.map(|v| v.0[0]), &a.map(|v| v.0[0]), dt);
    }

    /// Take the RK4 step's new state and acceleration (from [`Self::integrate`] or a lane of
    /// [`crate::PlantBatch`]): then the ground, then the clock. Returns whether the ground
    /// changed the state.
    #[inline]
    pub(crate) fn finish_step(&mut self, x: &[f64; 17], accel: &[f64; 3], dt: f64) -> bool {
        self.state = PlantState::unpack(x);
        // The acceleration the IMU would see at the new state with the command still held.
        self.accel = Vector3::from(*accel);
        let touched = self.ground_contact();
        self.time_s += dt;
        touched
    }

    /// The RK4 step's parameters, and how many times they have changed (a mass step, a
    /// motor loss, a new external force): a batch takes them again when this moves.
    pub(crate) fn params(&self) -> (&Params<1>, u64) {
        (&self.params, self.params_changes)
    }

    /// The state as the RK4 step packs it.
    pub(crate) fn packed(&self) -> [f64; 17] {
        self.state.pack().map(|v| v.0[0])
    }

    /// The ground, flat at z = 0 (NED): an inelastic contact. A vehicle that reaches it stops
    /// there (no sinking, no bounce): the velocity into the ground and along it is removed
    /// (friction), the body rates too (it rests on its legs), and the ground's normal force
    /// cancels whatever would push it further down, so the accelerometer reads the specific
    /// force of standing still. No flight of the comparison comes near it; a `land` does.
    fn ground_contact(&mut self) -> bool {
        if !self.options.ground || self.state.p.z < 0.0 {
            return false;
        }
        self.state.p.z = 0.0;
        if self.accel.z >= 0.0 || self.state.v.z >= 0.0 {
            self.state.v = Vector3::zeros();
            self.state.w = Vector3::zeros();
            self.accel = Vector3::new(0.0, 0.0, self.accel.z.min(0.0));
        }
        true
    }

    /// Whether the vehicle is resting on the ground.
    pub fn on_ground(&self) -> bool {
        self.options.ground && self.state.p.z >= 0.0
    }

    /// Specific force in FRD [m/s²] as an accelerometer measures it: R^T (p̈ − g e3).
    pub fn specific_force_body(&self) -> Vector3<f64> {
        self.state
            .q
            .inverse_transform_vector(&(self.accel - e3() * G))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ground_stops_a_falling_vehicle_and_holds_it() {
        let v = iris();
        let mut p = Plant::new(&v, PlantOptions::default(), Vector3::new(0.0, 0.0, -2.0));
        let off = Command {
            thrust: 0.0,
            torque: Vector3::zeros(),
        };
        for _ in 0..3000 {
            p.step(&off, &Vector3::zeros(), 0.001);
        }
        assert!(p.on_ground());
        assert_eq!(p.state().p.z, 0.0);
        assert_eq!(p.state().v, Vector3::zeros());
        // Resting: the accelerometer reads −g along body z (FRD), not free fall.
        let f = p.specific_force_body();
        assert!((f.z + G).abs() < 1e-9 && f.x.abs() < 1e-9, "{f}");
        // Thrust above the weight lifts it off again.
        let up = Command {
            thrust: 2.0 * v.mass_kg * G,
            torque: Vector3::zeros(),
        };
        for _ in 0..500 {
            p.step(&up, &Vector3::zeros(), 0.001);
        }
        assert!(p.state().p.z < -0.01 && !p.on_ground());
    }

    #[test]
    fn rotor_speed_commands_rest_climb_and_clip() {
        let v = iris();
        let mut p = Plant::new(&v, PlantOptions::default(), Vector3::zeros());
        p.set_rotor_speeds(0.0);
        for _ in 0..1000 {
            p.step_rotors(&Vector4::zeros(), &Vector3::zeros(), 0.001);
        }
        assert!(p.on_ground() && p.state().p.z == 0.0);
        assert!((p.specific_force_body().z + G).abs() < 1e-9);
        // Commands beyond Ω_max are clipped: full speed, the thrust of the rotor limit.
        let full = Vector4::repeat(2.0 * v.rotor_speed_max_rad_s);
        for _ in 0..1000 {
            p.step_rotors(&full, &Vector3::zeros(), 0.001);
        }
        assert!(p.state().rotor.max() <= v.rotor_speed_max_rad_s + 1e-9);
        let (t, tau) = p.rotor_wrench();
        assert!(
            (t - v.max_thrust_n()).abs() < 0.01 * v.max_thrust_n(),
            "{t}"
        );
        assert!(tau.norm() < 1e-6);
        assert!(
            p.state().p.z < -0.5,
            "climbs at full speed: {}",
            p.state().p.z
        );
        // A NaN command is a stopped rotor, never a NaN state.
        p.step_rotors(&Vector4::repeat(f64::NAN), &Vector3::zeros(), 0.001);
        assert!(p.state().p.iter().all(|x| x.is_finite()));
    }

    fn iris() -> Vehicle {
        Vehicle::from_toml_str(include_str!("../../configs/vehicles/iris.toml")).unwrap()
    }

    fn bare(v: &Vehicle, ideal: bool, drag: bool) -> Plant {
        Plant::new(
            v,
            PlantOptions {
                ideal_actuators: ideal,
                drag,
                ground: false,
            },
            Vector3::new(0.0, 0.0, -2.0),
        )
    }

    #[test]
    fn hover_equilibrium_with_t_equal_mg() {
        let v = iris();
        for ideal in [true, false] {
            let mut p = bare(&v, ideal, true);
            for _ in 0..10_000 {
                p.step(&Command::hover(&v), &Vector3::zeros(), 1e-3);
            }
            let s = p.state();
            assert!(
                (s.p - Vector3::new(0.0, 0.0, -2.0)).norm() < 1e-9,
                "ideal={ideal}: {:?}",
                s.p
            );
            assert!(s.v.norm() < 1e-9 && s.w.norm() < 1e-12);
        }
    }

    #[test]
    fn free_fall_is_g() {
        let v = iris();
        let mut p = bare(&v, true, false);
        let cmd = Command {
            thrust: 0.0,
            torque: Vector3::zeros(),
        };
        for _ in 0..1000 {
            p.step(&cmd, &Vector3::zeros(), 1e-3);
        }
        // z(t) = z0 + g t²/2 after 1 s
        assert!((p.state().p.z - (-2.0 + 0.5 * G)).abs() < 1e-9);
        assert!((p.state().v.z - G).abs() < 1e-9);
        assert!((p.truth().a.z - G).abs() < 1e-12);
        // The accelerometer reads zero in free fall.
        assert!(p.specific_force_body().norm() < 1e-9);
    }

    #[test]
    fn pure_torque_gives_j_inverse_tau() {
        let v = iris();
        let mut p = bare(&v, true, false);
        let tau = Vector3::new(0.01, -0.02, 0.005);
        let cmd = Command {
            thrust: v.hover_thrust_n(),
            torque: tau,
        };
        let dt = 1e-4;
        p.step(&cmd, &Vector3::zeros(), dt);
        let expect = tau.component_div(&Vector3::from(v.inertia_kg_m2));
        let got = p.state().w / dt;
        assert!(
            (got - expect).norm() < 1e-6 * expect.norm(),
            "{got:?} vs {expect:?}"
        );
    }

    #[test]
    fn mixer_drag_torque_yaws() {
        // Speed up the CCW rotors (1, 2) and slow the CW ones: the body yaws clockwise seen
        // from above, i.e. +z in FRD, at k_m (T1+T2-T3-T4)/Jz.
        let v = iris();
        let mut p = bare(&v, false, false);
        let hover = (v.hover_thrust_n() / 4.0 / v.thrust_coefficient).sqrt();
        let mut s = *p.state();
        s.rotor = Vector4::new(hover * 1.05, hover * 1.05, hover * 0.95, hover * 0.95);
        p.set_state(s);
        let (_, tau) = p.rotor_wrench();
        let c = v.thrust_coefficient;
        let expect = v.moment_constant_m
            * c
            * hover
            * hover
            * (2.0 * 1.05f64.powi(2) - 2.0 * 0.95f64.powi(2));
        assert!((tau.z - expect).abs() < 1e-12 && tau.z > 0.0);
        assert!(tau.x.abs() < 1e-12 && tau.y.abs() < 1e-12);
    }

    #[test]
    fn energy_and_momentum_without_drag() {
        // Torque-free spin: kinetic rotational energy and the inertial angular momentum
        // R J ω are conserved; translation under constant thrust keeps total energy.
        let v = iris();
        let mut p = bare(&v, true, false);
        let mut s = *p.state();
        s.w = Vector3::new(1.0, 0.5, -2.0);
        p.set_state(s);
        let zero = Command {
            thrust: 0.0,
            torque: Vector3::zeros(),
        };
        let j = Vector3::from(v.inertia_kg_m2);
        let energy = |p: &Plant| 0.5 * p.state().w.dot(&j.component_mul(&p.state().w));
        let momentum = |p: &Plant| p.state().q.transform_vector(&j.component_mul(&p.state().w));
        // Gravity: mechanical energy ½ m v² + m g (−z)... with z down: E = ½ m v² − m g z.
        let mech = |p: &Plant| {
            0.5 * v.mass_kg * p.state().v.norm_squared() - v.mass_kg * G * p.state().p.z
        };
        let (e0, l0, m0) = (energy(&p), momentum(&p), mech(&p));
        for _ in 0..5000 {
            p.step(&zero, &Vector3::zeros(), 1e-3);
        }
        assert!((energy(&p) - e0).abs() < 1e-9 * e0, "energy drift");
        assert!(
            (momentum(&p) - l0).norm() < 1e-9 * l0.norm(),
            "momentum drift"
        );
        assert!(
            (mech(&p) - m0).abs() < 1e-6 * m0.abs().max(1.0),
            "mechanical energy drift"
        );
        assert!((p.state().q.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rk4_is_fourth_order() {
        // Integrate a torque-free tumble for 2 s at dt and dt/2 against a fine reference; the
        // error ratio is ~2^4 = 16 for a fourth-order method.
        let v = iris();
        let run = |dt: f64| {
            let mut p = bare(&v, true, false);
            let mut s = *p.state();
            s.w = Vector3::new(3.0, 1.0, -2.0);
            s.v = Vector3::new(1.0, 0.0, 0.0);
            p.set_state(s);
            let cmd = Command {
                thrust: 10.0,
                torque: Vector3::new(0.01, 0.0, 0.0),
            };
            let n = (2.0 / dt).round() as usize;
            for _ in 0..n {
                p.step(&cmd, &Vector3::zeros(), dt);
            }
            *p.state()
        };
        let reference = run(1e-4);
        let err =
            |s: PlantState| (s.p - reference.p).norm() + (s.q.coords - reference.q.coords).norm();
        let e1 = err(run(0.02));
        let e2 = err(run(0.01));
        let order = (e1 / e2).log2();
        assert!(
            order > 3.6 && order < 4.6,
            "observed order {order} (e1 {e1:e}, e2 {e2:e})"
        );
    }

    #[test]
    fn motor_lag_is_first_order_with_up_constant() {
        let v = iris();
        let mut p = bare(&v, false, false);
        p.set_rotor_speeds(0.0);
        let cmd = Command {
            thrust: v.hover_thrust_n(),
            torque: Vector3::zeros(),
        };
        let target = (v.hover_thrust_n() / 4.0 / v.thrust_coefficient).sqrt();
        let dt = 1e-4;
        let n = (v.motor_time_constant_up_s / dt).round() as usize;
        for _ in 0..n {
            p.step(&cmd, &Vector3::zeros(), dt);
        }
        let frac = p.state().rotor[0] / target;
        assert!(
            (frac - (1.0 - (-1.0f64).exp())).abs() < 1e-3,
            "after one τ: {frac}"
        );
    }

    #[test]
    fn thrust_saturates_at_rotor_limit() {
        let v = iris();
        let mut p = bare(&v, false, false);
        let cmd = Command {
            thrust: 10.0 * v.max_thrust_n(),
            torque: Vector3::zeros(),
        };
        for _ in 0..2000 {
            p.step(&cmd, &Vector3::zeros(), 1e-3);
        }
        let (t, _) = p.rotor_wrench();
        assert!((t - v.max_thrust_n()).abs() < 1e-6 * t);
    }

    #[test]
    fn drag_opposes_air_relative_velocity() {
        let v = iris();
        let mut p = bare(&v, false, true);
        // Still air, vehicle at rest, wind 4 m/s towards +x: pushed towards +x.
        p.step(&Command::hover(&v), &Vector3::new(4.0, 0.0, 0.0), 1e-3);
        assert!(p.truth().a.x > 0.0);
        let hover = (v.hover_thrust_n() / 4.0 / v.thrust_coefficient).sqrt();
        let expect = 4.0 * hover * v.rotor_drag_coefficient * 4.0 / v.mass_kg;
        assert!(
            (p.truth().a.x - expect).abs() < 0.02 * expect,
            "{} vs {expect}",
            p.truth().a.x
        );
    }
}
