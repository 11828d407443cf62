//! Every law linearised about hover, per axis, as the discrete map its `update` applies once
//! per position period h (the closed-loop margins of `flight::margins` are built from it).
//!
//! Input y = (z1, ż1, z̈1) of one axis (z̈1 the state's acceleration, as the laws read it);
//! the law's own states q (integrals, ν, a filter, an estimate) step as q⁺ = A q + B y and the
//! outputs are out = C q + D y, with q the state before this update (a state a law updates
//! before it uses it, as PID's ∫z1, enters through D). Outputs:
//! - horizontal: (θ_d, θ̇_d, χ): r3d's component along the axis (r3d = u/‖u‖, so
//!   θ_d = u/n̂ with n̂ the hover's ‖u‖; CASCADE's direction is (−a_sp, g)/‖·‖, so −a_sp/g),
//!   its rate ṙ3d (u̇/n̂), and the coupling the inner loop weights by c in eq. (62), n̂ z2;
//! - vertical: (δu_z, 0, 0), the change of T_d/m̂ (T_d = m̂ ‖u‖ ≈ m̂ u_z at hover).
//!
//! At hover every saturation and anti-windup is inactive, tanh(s) has slope 1 (so SM's and
//! ISM's μ tanh(s) is μ s), and F = T_d r3d has no horizontal part (ABS adapts on the vertical
//! axis only, to first order). STSM inside its boundary layer φ is linear: k_α s/√φ and
//! ν̇ = (k_β/φ) s; pure super-twisting (φ = 0) has no slope at s = 0 and is taken at the
//! describing-function gains of an oscillation of amplitude [`STSM_AMPLITUDE_M_S`] in s
//! (1.11 k_α/√a for k_α √|s| sgn s, 4 k_β/(π a) for k_β sgn s).

use nalgebra::DMatrix;

use crate::gains::LawGains;

/// The amplitude of s at which pure super-twisting (φ = 0) is linearised [m/s]: the
/// boundary layer that removes its chatter on the circle (configs/gains/position.toml).
pub const STSM_AMPLITUDE_M_S: f64 = 1.0;

/// Which axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// x or y (the laws share their gains across them; z's may be time-scaled).
    Horizontal,
    /// z (NED, down).
    Vertical,
}

/// Where the law is linearised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Operating {
    /// ‖u‖ at hover, g/b with b = m̂/(k̂ m) the ratio of the thrust the law asks for to the
    /// thrust that holds the vehicle (m̂ the mass its T_d is computed with, 1/α̂ for ABS)
    /// [m/s²].
    pub n_hat: f64,
    /// The law's period [s].
    pub h: f64,
    /// ABS: the mass estimate at the operating point, 1/α̂ [kg] (its model mass at the start,
    /// the true one once adapted).
    pub abs_mass_kg: f64,
    /// Whether z̈1 is measured (false: PX4's estimate has no acceleration, it reads 0).
    pub acceleration: bool,
}

/// q⁺ = A q + B y, out = C q + D y (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearLaw {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
}

impl LinearLaw {
    fn new(nq: usize) -> Self {
        Self {
            a: DMatrix::identity(nq, nq),
            b: DMatrix::zeros(nq, 3),
            c: DMatrix::zeros(3, nq),
            d: DMatrix::zeros(3, 3),
        }
    }

    /// The law while its thrust vector saturates: ṙ3d is left out (`laws::thrust_vector`),
    /// so the inner loop tracks θ_d without its rate.
    pub fn saturated(&self) -> Self {
        let mut l = self.clone();
        l.c.row_mut(1).fill(0.0);
        l.d.row_mut(1).fill(0.0);
        l
    }

    /// The number of the law's own states.
    pub fn states(&self) -> usize {
        self.a.nrows()
    }
}

/// A row over (q, y): the linear form of one quantity, `q` the coefficients on the law's
/// states, `y` on (z1, ż1, z̈1).
#[derive(Debug, Clone, Copy)]
struct Form<const Q: usize> {
    q: [f64; Q],
    y: [f64; 3],
}

impl<const Q: usize> Default for Form<Q> {
    fn default() -> Self {
        Self {
            q: [0.0; Q],
            y: [0.0; 3],
        }
    }
}

impl<const Q: usize> Form<Q> {
    fn y(z1: f64, z1d: f64, z1dd: f64) -> Self {
        Self {
            q: [0.0; Q],
            y: [z1, z1d, z1dd],
        }
    }
    fn q(i: usize, k: f64) -> Self {
        let mut f = Self::default();
        f.q[i] = k;
        f
    }
    fn plus(self, o: Self) -> Self {
        let mut f = self;
        for i in 0..Q {
            f.q[i] += o.q[i];
        }
        for i in 0..3 {
            f.y[i] += o.y[i];
        }
        f
    }
    fn times(self, k: f64) -> Self {
        let mut f = self;
        f.q.iter_mut().for_each(|v| *v *= k);
        f.y.iter_mut().for_each(|v| *v *= k);
        f
    }
}

/// Assemble a law of Q states from its state updates (q⁺ forms) and its linear u, u̇ and z2.
fn assemble<const Q: usize>(
    axis: Axis,
    op: &Operating,
    next: [Form<Q>; Q],
    u: Form<Q>,
    u_dot: Form<Q>,
    z2: Form<Q>,
    // Horizontal: θ_d = u/scale (n̂, or g for CASCADE).
    scale: f64,
) -> LinearLaw {
    let mut l = LinearLaw::new(Q);
    for (i, f) in next.iter().enumerate() {
        for j in 0..Q {
            l.a[(i, j)] = f.q[j];
        }
        for j in 0..3 {
            l.b[(i, j)] = f.y[j];
        }
    }
    let outs = match axis {
        Axis::Horizontal => [
            u.times(1.0 / scale),
            u_dot.times(1.0 / scale),
            z2.times(op.n_hat),
        ],
        Axis::Vertical => [u, Form::default(), Form::default()],
    };
    for (i, f) in outs.iter().enumerate() {
        for j in 0..Q {
            l.c[(i, j)] = f.q[j];
        }
        for j in 0..3 {
            l.d[(i, j)] = f.y[j];
        }
    }
    if !op.acceleration {
        l.b.column_mut(2).fill(0.0);
        l.d.column_mut(2).fill(0.0);
    }
    l
}

impl LawGains {
    /// This law's linear map on `axis` at `op` (module docs), with the gains the axis flies
    /// ([`LawGains::vertical`] on z).
    pub fn linearise(&self, axis: Axis, op: &Operating) -> LinearLaw {
        let g = match axis {
            Axis::Horizontal => *self,
            Axis::Vertical => self.vertical(),
        };
        g.linearise_as_given(axis, op)
    }

    fn linearise_as_given(&self, axis: Axis, op: &Operating) -> LinearLaw {
        let h = op.h;
        let n = op.n_hat;
        let z1 = Form::<1>::y(1.0, 0.0, 0.0);
        let z1d = Form::<1>::y(0.0, 1.0, 0.0);
        let z1dd = Form::<1>::y(0.0, 0.0, 1.0);
        // An integral ∫z1 updated before use: ξ⁺ = ξ + h z1.
        let xi_next = Form::<1>::q(0, 1.0).plus(z1.times(h));
        match *self {
            LawGains::Pd(g) => {
                let u = z1.times(g.kp).plus(z1d.times(g.kd));
                let u_dot = z1d.times(g.kp).plus(z1dd.times(g.kd));
                stateless(axis, op, u, u_dot, Form::default())
            }
            LawGains::Pid(g) => {
                let u = z1
                    .times(g.kp)
                    .plus(z1d.times(g.kd))
                    .plus(xi_next.times(g.ki));
                let u_dot = z1d.times(g.kp).plus(z1dd.times(g.kd)).plus(z1.times(g.ki));
                assemble(axis, op, [xi_next], u, u_dot, Form::default(), n)
            }
            LawGains::Bs(g) => {
                let z2 = z1.times(g.k1).plus(z1d);
                let u = z2.times(g.k1 + g.k2);
                let u_dot = z1d.times(g.k1).plus(z1dd).times(g.k1 + g.k2);
                stateless(axis, op, u, u_dot, z2)
            }
            LawGains::Ibs(g) => {
                let z2 = z1d.plus(z1.times(g.k1)).plus(xi_next.times(g.ki));
                let c = 1.0 - g.k1 * g.k1 + g.ki;
                let u = z2
                    .times(g.k1 + g.k2)
                    .plus(z1.times(c))
                    .plus(xi_next.times(-g.k1 * g.ki));
                let u_dot = z1dd
                    .plus(z1d.times(g.k1))
                    .plus(z1.times(g.ki))
                    .times(g.k1 + g.k2)
                    .plus(z1d.times(c))
                    .plus(z1.times(-g.k1 * g.ki));
                assemble(axis, op, [xi_next], u, u_dot, z2, n)
            }
            LawGains::Sm(g) => {
                let s = z1.times(g.lambda).plus(z1d);
                let u = z1d.times(g.lambda).plus(s.times(g.mu));
                let s_dot = z1d.times(g.lambda).plus(z1dd);
                let u_dot = z1dd.times(g.lambda).plus(s_dot.times(g.mu));
                stateless(axis, op, u, u_dot, s)
            }
            LawGains::Ism(g) => {
                let s = z1d.plus(z1.times(g.lambda)).plus(xi_next.times(g.ki));
                let u = z1d.times(g.lambda).plus(z1.times(g.ki)).plus(s.times(g.mu));
                let s_dot = z1dd.plus(z1d.times(g.lambda)).plus(z1.times(g.ki));
                let u_dot = z1dd
                    .times(g.lambda)
                    .plus(z1d.times(g.ki))
                    .plus(s_dot.times(g.mu));
                assemble(axis, op, [xi_next], u, u_dot, s, n)
            }
            LawGains::Stsm(g) => {
                let s = z1d.plus(z1.times(g.lambda));
                let phi = g.boundary_layer_m_s;
                let (k_twist, k_sgn) = if phi > 0.0 {
                    (g.k_alpha / phi.sqrt(), 1.0 / phi)
                } else {
                    let a = STSM_AMPLITUDE_M_S;
                    (
                        1.113 * g.k_alpha / a.sqrt(),
                        4.0 / (std::f64::consts::PI * a),
                    )
                };
                // ν⁺ = ν + k_β h sgn(s), before use.
                let nu_next = Form::<1>::q(0, 1.0).plus(s.times(g.k_beta * h * k_sgn));
                let u = z1d.times(g.lambda).plus(s.times(k_twist)).plus(nu_next);
                let u_dot = z1dd.times(g.lambda);
                assemble(axis, op, [nu_next], u, u_dot, s, n)
            }
            LawGains::Abs(g) => {
                let z2 = z1.times(g.k1).plus(z1d);
                let u = z2.times(g.k1 + g.k2);
                let u_dot = z1d.times(g.k1).plus(z1dd).times(g.k1 + g.k2);
                match axis {
                    Axis::Horizontal => stateless(axis, op, u, u_dot, z2),
                    Axis::Vertical => {
                        // T_d = ‖u‖/α̂; with w = m_a δα̂ (m_a = 1/α̂ at the operating point),
                        // δT_d/m_a = δu_z − n̂ w, and α̂ is adapted after the setpoint is built:
                        // δα̂⁺ = δα̂ − γ h z2 F_z, F_z = m_a n̂, so w⁺ = w − γ h m_a² n̂ z2.
                        let m = op.abs_mass_kg;
                        let w = Form::<1>::q(0, 1.0);
                        let w_next = w.plus(z2.times(-g.gamma * h * m * m * n));
                        let out = u.plus(w.times(-n));
                        assemble(axis, op, [w_next], out, Form::default(), z2, n)
                    }
                }
            }
            LawGains::Cascade(g) => {
                let (kp, kv, ki, kd) = match axis {
                    Axis::Horizontal => (g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d),
                    Axis::Vertical => (g.z_p, g.z_vel_p, g.z_vel_i, g.z_vel_d),
                };
                // q = (vel_int, vel_dot_lp). e = v_sp − v = −kp z1 − ż1; the low-pass on
                // z̈1 is updated before use, the integral after it.
                let a = 1.0 - (-2.0 * std::f64::consts::PI * g.vel_deriv_lp_hz * h).exp();
                let e = Form::<2>::y(-kp, -1.0, 0.0);
                let lp_next = Form::<2>::q(1, 1.0 - a).plus(Form::<2>::y(0.0, 0.0, a));
                let int_next = Form::<2>::q(0, 1.0).plus(e.times(ki * h));
                let a_sp = e
                    .times(kv)
                    .plus(Form::<2>::q(0, 1.0))
                    .plus(lp_next.times(-kd));
                // u = −a_sp (g e3 − p̈); θ̇_d from the P terms only: −ȧ_sp = kv (kp ż1 + z̈1).
                let u = a_sp.times(-1.0);
                let u_dot = Form::<2>::y(0.0, kv * kp, kv);
                assemble(
                    axis,
                    op,
                    [int_next, lp_next],
                    u,
                    u_dot,
                    Form::default(),
                    vehicle::G,
                )
            }
        }
    }
}

/// A law without states of its own (its forms carry no state coefficient).
fn stateless(axis: Axis, op: &Operating, u: Form<1>, u_dot: Form<1>, z2: Form<1>) -> LinearLaw {
    let y = |f: Form<1>| Form::<0>::y(f.y[0], f.y[1], f.y[2]);
    assemble(axis, op, [], y(u), y(u_dot), y(z2), op.n_hat)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::GainSet;
    use crate::{Law, LawKind, Model, Reference};
    use nalgebra::{DVector, Vector3};
    use vehicle::{State, G};

    /// Each law's linear map against its own `update` about hover (zero error, ‖u‖ = g: the
    /// law's model mass is the vehicle's), driven on one axis by small inputs that excite its
    /// states: θ_d, θ̇_d and the coupling (horizontal) and T_d/m̂ (vertical) agree to 0.1% of
    /// the input's size and the output's (second order: the inputs are 1e-4).
    #[test]
    fn every_law_linearised_follows_its_own_update_about_hover() {
        let set = GainSet::defaults();
        let h = 0.004;
        let model = Model {
            mass_kg: 1.5,
            max_thrust_n: 4.0 * 1.5 * G,
        };
        let mut laws: Vec<(String, LawGains)> = LawKind::ALL
            .iter()
            .map(|k| (k.name().to_string(), set.get(*k)))
            .collect();
        // STSM inside a boundary layer is linear (pure super-twisting is not: no slope).
        if let LawGains::Stsm(mut g) = set.get(LawKind::Stsm) {
            g.boundary_layer_m_s = 0.5;
            laws.push(("STSM φ 0.5".into(), LawGains::Stsm(g)));
        }
        for (name, gains) in laws {
            if name == "STSM" {
                continue;
            }
            for axis in [Axis::Horizontal, Axis::Vertical] {
                let op = Operating {
                    n_hat: G,
                    h,
                    abs_mass_kg: model.mass_kg,
                    acceleration: true,
                };
                let lin = gains.linearise(axis, &op);
                let mut law = Law::new(gains, model);
                let r = Reference::hold(Vector3::new(0.0, 0.0, -2.0));
                let mut q = DVector::<f64>::zeros(lin.states());
                let i = match axis {
                    Axis::Horizontal => 0,
                    Axis::Vertical => 2,
                };
                let eps = 1e-4;
                let mut worst = 0.0_f64;
                for k in 0..200 {
                    let t = k as f64 * h;
                    let y = DVector::from_vec(vec![
                        eps * (1.0 + (3.0 * t).sin()),
                        eps * (2.0 * t).cos(),
                        eps * (5.0 * t).sin(),
                    ]);
                    let mut x = State::at_rest(r.p);
                    x.p[i] += y[0];
                    x.v[i] += y[1];
                    x.a[i] += y[2];
                    let sp = law.update(&x, &r, h);
                    let out = &lin.c * &q + &lin.d * &y;
                    q = &lin.a * &q + &lin.b * &y;
                    let real = match axis {
                        Axis::Horizontal => [sp.r3d.x, sp.r3d_dot.x, sp.coupling.x],
                        Axis::Vertical => [sp.td / model.mass_kg - G, 0.0, 0.0],
                    };
                    for j in 0..3 {
                        let e = (real[j] - out[j]).abs();
                        assert!(
                            e < 1e-3 * (eps + real[j].abs()),
                            "{name} {axis:?} step {k} output {j}: law {} linear {}",
                            real[j],
                            out[j]
                        );
                        worst = worst.max(e);
                    }
                }
                eprintln!("{name} {axis:?}: worst {worst:.2e}");
            }
        }
    }
}
