//! The inner loop, eqs. (48), (62) and (69), written once over N vehicles side by side
//! ([`vehicle::lanes::L`]): [`crate::AttitudeController`] runs it with N = 1 (the process,
//! `sim`, `compare`), a sweep's batch with N = 8. Every operation is the scalar one lane by
//! lane, in the order nalgebra evaluated the same expressions (its matrix-vector product as
//! column sums, a skew matrix's zeros included), so a lane is the same controller to the bit.
//! `atan2` and the wrap of the yaw error are a call per lane.

use vehicle::lanes::{unit_rotation, L};

type V3<const N: usize> = [L<N>; 3];
type M3<const N: usize> = [[L<N>; 3]; 3];

/// The gains of N controllers ([`crate::AttitudeGains`], lane by lane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainLanes<const N: usize> {
    pub k3: L<N>,
    pub k4: L<N>,
    pub yaw_p: L<N>,
    pub cross_term_weight: L<N>,
    pub omega_d_dot_lp_hz: L<N>,
}

/// What the N controllers know of their vehicles, and their memory between steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lanes<const N: usize> {
    pub gains: GainLanes<N>,
    pub inertia: V3<N>,
    pub max_thrust_n: L<N>,
    /// ω_d of the last step, where there was one.
    pub has_prev: [bool; N],
    pub prev_omega_d: V3<N>,
    /// The low-passed dω_d/dt.
    pub omega_d_dot: V3<N>,
    /// The low-pass's coefficient and the (step, cut-off) it is for, per lane.
    pub lp: [(f64, f64, f64); N],
}

/// A step's input: the attitude q = (w, i, j, k) and body rates of the state, and the
/// thrust-vector setpoint ([`vehicle::ThrustVectorSp`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Input<const N: usize> {
    pub q: [L<N>; 4],
    pub w: V3<N>,
    pub td: L<N>,
    pub r3d: V3<N>,
    pub r3d_dot: V3<N>,
    pub coupling: V3<N>,
    pub yaw: L<N>,
    pub yaw_rate: L<N>,
}

/// A step's output ([`crate::AttitudeOutput`], lane by lane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output<const N: usize> {
    pub thrust_n: L<N>,
    pub thrust_normalised: L<N>,
    pub torque: V3<N>,
    pub omega_d: V3<N>,
    pub z3: V3<N>,
}

/// S(a) of eq. (6), row-major.
#[inline(always)]
fn skew<const N: usize>(a: &V3<N>) -> M3<N> {
    let z = L::splat(0.0);
    [[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]]
}

/// m v as nalgebra computes it: column by column, ((m_i0 v0) + m_i1 v1) + m_i2 v2.
#[inline(always)]
fn mul<const N: usize>(m: &M3<N>, v: &V3<N>) -> V3<N> {
    let mut y = [L::splat(0.0); 3];
    for (i, yi) in y.iter_mut().enumerate() {
        *yi = m[i][0] * v[0];
        *yi = m[i][1] * v[1] + *yi;
        *yi = m[i][2] * v[2] + *yi;
    }
    y
}

/// [`vehicle::math::wrap_pi`] lane by lane; the lanes' test first, as one vector compare
/// (a yaw error is almost always within (−π, π] already).
#[inline(always)]
fn wrap_pi<const N: usize>(a: L<N>) -> L<N> {
    use std::f64::consts::PI;
    if a.0.iter().all(|&v| v > -PI && v <= PI) {
        return a;
    }
    a.map(vehicle::math::wrap_pi)
}

#[inline(always)]
fn transpose<const N: usize>(m: &M3<N>) -> M3<N> {
    [
        [m[0][0], m[1][0], m[2][0]],
        [m[0][1], m[1][1], m[2][1]],
        [m[0][2], m[1][2], m[2][2]],
    ]
}

#[inline(always)]
fn scale<const N: usize>(v: &V3<N>, s: L<N>) -> V3<N> {
    [v[0] * s, v[1] * s, v[2] * s]
}

impl GainLanes<1> {
    pub fn of(g: &crate::AttitudeGains) -> Self {
        Self {
            k3: L([g.k3]),
            k4: L([g.k4]),
            yaw_p: L([g.yaw_p]),
            cross_term_weight: L([g.cross_term_weight]),
            omega_d_dot_lp_hz: L([g.omega_d_dot_lp_hz]),
        }
    }
}

impl Input<1> {
    pub fn of(x: &vehicle::State, sp: &vehicle::ThrustVectorSp) -> Self {
        let one = |v: f64| L([v]);
        let v3 = |v: &nalgebra::Vector3<f64>| [one(v.x), one(v.y), one(v.z)];
        let q = x.q.quaternion();
        Self {
            q: [one(q.w), one(q.i), one(q.j), one(q.k)],
            w: v3(&x.w),
            td: one(sp.td),
            r3d: v3(&sp.r3d),
            r3d_dot: v3(&sp.r3d_dot),
            coupling: v3(&sp.coupling),
            yaw: one(sp.yaw),
            yaw_rate: one(sp.yaw_rate),
        }
    }
}

impl<const N: usize> Input<N> {
    /// Lane i flies the state `x` and the setpoint `sp` from now on.
    #[inline]
    pub fn set(&mut self, i: usize, x: &vehicle::State, sp: &vehicle::ThrustVectorSp) {
        let q = x.q.quaternion();
        for (k, v) in [q.w, q.i, q.j, q.k].into_iter().enumerate() {
            self.q[k].0[i] = v;
        }
        for k in 0..3 {
            self.w[k].0[i] = x.w[k];
        }
        self.set_setpoint(i, sp);
    }

    /// Lane i flies the setpoint `sp` from now on (its attitude and rates as they are).
    #[inline]
    pub fn set_setpoint(&mut self, i: usize, sp: &vehicle::ThrustVectorSp) {
        for k in 0..3 {
            self.r3d[k].0[i] = sp.r3d[k];
            self.r3d_dot[k].0[i] = sp.r3d_dot[k];
            self.coupling[k].0[i] = sp.coupling[k];
        }
        self.td.0[i] = sp.td;
        self.yaw.0[i] = sp.yaw;
        self.yaw_rate.0[i] = sp.yaw_rate;
    }

    /// Every lane's input the same.
    pub fn splat(x: &Input<1>) -> Self {
        let s = |v: L<1>| L::splat(v.0[0]);
        Self {
            q: x.q.map(s),
            w: x.w.map(s),
            td: s(x.td),
            r3d: x.r3d.map(s),
            r3d_dot: x.r3d_dot.map(s),
            coupling: x.coupling.map(s),
            yaw: s(x.yaw),
            yaw_rate: s(x.yaw_rate),
        }
    }
}

impl<const N: usize> Output<N> {
    /// Every output `v` in every lane.
    pub fn splat(v: f64) -> Self {
        let l = L::splat(v);
        Self {
            thrust_n: l,
            thrust_normalised: l,
            torque: [l; 3],
            omega_d: [l; 3],
            z3: [l; 3],
        }
    }

    /// Lane i's output.
    #[inline]
    pub fn lane(&self, i: usize) -> crate::AttitudeOutput {
        let v3 = |v: &V3<N>| nalgebra::Vector3::new(v[0].0[i], v[1].0[i], v[2].0[i]);
        crate::AttitudeOutput {
            thrust_n: self.thrust_n.0[i],
            thrust_normalised: self.thrust_normalised.0[i],
            torque: v3(&self.torque),
            omega_d: v3(&self.omega_d),
            z3: v3(&self.z3),
        }
    }
}

impl<const N: usize> Lanes<N> {
    /// N controllers side by side, lane i being `each[i]` as it is now.
    pub fn gather(each: &[&Lanes<1>; N]) -> Self {
        let l = |f: &dyn Fn(&Lanes<1>) -> L<1>| L(std::array::from_fn(|i| f(each[i]).0[0]));
        let v = |f: &dyn Fn(&Lanes<1>) -> V3<1>| {
            [0, 1, 2].map(|k| L(std::array::from_fn(|i| f(each[i])[k].0[0])))
        };
        Self {
            gains: GainLanes {
                k3: l(&|c| c.gains.k3),
                k4: l(&|c| c.gains.k4),
                yaw_p: l(&|c| c.gains.yaw_p),
                cross_term_weight: l(&|c| c.gains.cross_term_weight),
                omega_d_dot_lp_hz: l(&|c| c.gains.omega_d_dot_lp_hz),
            },
            inertia: v(&|c| c.inertia),
            max_thrust_n: l(&|c| c.max_thrust_n),
            has_prev: std::array::from_fn(|i| each[i].has_prev[0]),
            prev_omega_d: v(&|c| c.prev_omega_d),
            omega_d_dot: v(&|c| c.omega_d_dot),
            lp: std::array::from_fn(|i| each[i].lp[0]),
        }
    }

    /// One inner-loop step of every lane (see [`crate::AttitudeController::update`]). Every
    /// lane steps: a batch gives each the input of its own flight.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // the axes index several arrays at once
    pub fn update(&mut self, x: &Input<N>, dt: f64) -> Output<N> {
        let g = self.gains;
        let r = unit_rotation(x.q[0], x.q[1], x.q[2], x.q[3]);
        let r3 = [r[0][2], r[1][2], r[2][2]];
        let z3 = [r3[0] - x.r3d[0], r3[1] - x.r3d[1], r3[2] - x.r3d[2]];
        let s_r3 = skew(&r3);

        // Eq. (62), the cross term weighted by c (eq. 81 with no cross term).
        let a = scale(&mul(&s_r3, &x.coupling), g.cross_term_weight);
        let b = mul(&skew(&x.r3d), &x.r3d_dot);
        let c = scale(&mul(&s_r3, &z3), g.k3);
        let w_i = [a[0] + b[0] - c[0], a[1] + b[1] - c[1], a[2] + b[2] - c[2]];
        let rt = transpose(&r);
        let mut omega_d = mul(&rt, &w_i);

        // Yaw: ψ̇ = ψ̇_d − k_ψ (ψ − ψ_d), mapped to the body z rate by eqs. (8)-(9).
        let ctheta = (r[2][1] * r[2][1] + r[2][2] * r[2][2])
            .sqrt()
            .max(L::splat(1e-6));
        let (sr, cr) = (r[2][1] / ctheta, r[2][2] / ctheta);
        let psi = r[1][0].zip(r[0][0], f64::atan2); // yaw of eq. (7), vehicle::math::yaw
        let err = wrap_pi(psi - x.yaw);
        let psi_dot = x.yaw_rate - g.yaw_p * err;
        omega_d[2] = (ctheta * psi_dot - sr * omega_d[1]) / cr.max(L::splat(0.1));

        // dω_d/dt for eq. (69): first difference, low-passed, in the lanes that have a last
        // step and a cut-off.
        let mut on = L::splat(0.0);
        for i in 0..N {
            let hz = g.omega_d_dot_lp_hz.0[i];
            if hz > 0.0 && self.has_prev[i] {
                on.0[i] = 1.0;
                if self.lp[i].0 != dt || self.lp[i].1 != hz {
                    let a = 1.0 - (-2.0 * std::f64::consts::PI * hz * dt).exp();
                    self.lp[i] = (dt, hz, a);
                }
            }
        }
        let lp_a = L(std::array::from_fn(|i| self.lp[i].2));
        for k in 0..3 {
            let raw = (omega_d[k] - self.prev_omega_d[k]) / dt;
            let next = self.omega_d_dot[k] + (raw - self.omega_d_dot[k]) * lp_a;
            self.omega_d_dot[k] = next.if_gt(on, L::splat(0.0), self.omega_d_dot[k]);
        }
        self.prev_omega_d = omega_d;
        self.has_prev = [true; N];

        // Eq. (69): n = J(−Rᵀ S(r3) z3 − k4 z4 + ω̇_d) + S(ω) J ω, z4 = ω − ω_d.
        let w = x.w;
        let z4 = [w[0] - omega_d[0], w[1] - omega_d[1], w[2] - omega_d[2]];
        let j = self.inertia;
        let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
        let back = mul(&rt, &mul(&s_r3, &z3));
        let mut torque = [L::splat(0.0); 3];
        for k in 0..3 {
            let wdot = -back[k] - z4[k] * g.k4 + self.omega_d_dot[k];
            torque[k] = j[k] * wdot;
        }
        let cross = [
            w[1] * jw[2] - w[2] * jw[1],
            w[2] * jw[0] - w[0] * jw[2],
            w[0] * jw[1] - w[1] * jw[0],
        ];
        for k in 0..3 {
            torque[k] = torque[k] + cross[k];
        }

        // Eq. (48): T = T_d r3ᵀ r3d.
        let dot = r3[0] * x.r3d[0] + r3[1] * x.r3d[1] + r3[2] * x.r3d[2];
        let thrust = (x.td * dot).clamp(L::splat(0.0), self.max_thrust_n);
        Output {
            thrust_n: thrust,
            thrust_normalised: thrust / self.max_thrust_n,
            torque,
            omega_d,
            z3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AttitudeController, AttitudeGains};
    use nalgebra::{UnitQuaternion, Vector3};
    use vehicle::{State, ThrustVectorSp, Vehicle};

    /// Eight controllers — three vehicles, other gains (one without the dω_d/dt low-pass, one
    /// without the cross term), attitudes up to a steep tilt and yaw errors across ±π —
    /// stepped in lanes and each alone: the same outputs to the bit, step after step.
    #[test]
    fn lanes_equal_each_controller_alone() {
        let vehicles = [
            include_str!("../../../configs/vehicles/iris.toml"),
            include_str!("../../../configs/vehicles/x500.toml"),
            include_str!("../../../configs/vehicles/thesis.toml"),
        ]
        .map(|t| Vehicle::from_toml_str(t).unwrap());
        let mut alone: Vec<AttitudeController> = (0..8)
            .map(|i| {
                let mut g = AttitudeGains::defaults();
                g.k3 *= 1.0 + 0.1 * i as f64;
                g.yaw_p += 0.2 * i as f64;
                if i == 2 {
                    g.omega_d_dot_lp_hz = 0.0;
                }
                if i == 5 {
                    g.cross_term_weight = 0.0;
                }
                AttitudeController::new(g, &vehicles[i % 3])
            })
            .collect();
        let each: Vec<Lanes<1>> = alone.iter().map(|c| c.lane()).collect();
        let mut lanes = Lanes::<8>::gather(&std::array::from_fn(|i| &each[i]));
        let mut input = Input::<8>::splat(&Input::of(
            &State::at_rest(Vector3::zeros()),
            &ThrustVectorSp::level(10.0),
        ));
        for k in 0..200 {
            let t = k as f64 * 1e-3;
            let mut want = Vec::new();
            for (i, c) in alone.iter_mut().enumerate() {
                let f = i as f64;
                let mut x = State::at_rest(Vector3::zeros());
                x.q = UnitQuaternion::from_euler_angles(0.1 * f * t, -0.9 * t, 3.1 - f);
                x.w = Vector3::new(0.3 * f, -0.2, 0.1 * t);
                let mut sp = ThrustVectorSp::level(12.0 + f);
                sp.r3d = Vector3::new(0.2 * (f - 4.0), 0.1, 1.0).normalize();
                sp.r3d_dot = Vector3::new(0.01 * f, -0.02, 0.0);
                sp.coupling = Vector3::new(0.5, -0.3 * f, 0.2);
                sp.yaw = -3.0 + 0.8 * f;
                sp.yaw_rate = 0.1 * f;
                want.push(c.update(&x, &sp, 1e-3));
                input.set(i, &x, &sp);
            }
            let got = lanes.update(&input, 1e-3);
            for (i, w) in want.iter().enumerate() {
                assert_eq!(*w, got.lane(i), "step {k}, lane {i}");
            }
        }
    }
}
