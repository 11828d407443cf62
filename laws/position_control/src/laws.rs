//! The position laws. Notation of the thesis: z1 = p − p_d (eq. 36), NED, so p̈ = g e3 − u
//! with u = (T/m) r3 (eq. 17). Every law below is negative feedback on z1: the thesis prints
//! eqs. (21)-(23) without their minus signs; the forms here follow its Lyapunov derivations
//! (36)-(54), (70)-(72), (82)-(90), which give z̈1 = −(…) z1 − (…) ż1.
//!
//! The acceleration p̈ in ż2, u̇ and ṙ3d comes from the state (`State::a`, the IMU's or the
//! plant's), never from a numerical derivative.
//!
//! Each law is written per axis with diagonal gains: x and y fly its gains, z its vertical
//! ones ([`LawGains::vertical`]: the same design time-scaled by `z_time_scale`; 1, the same
//! gains, in the shipped defaults, where the laws are the thesis's as printed; PX4
//! deployments' derived files set it: `px4 identify`). The
//! derivations hold axis by axis, and ABS's α̂̇ = −γ z2ᵀF with z2 per axis.

use nalgebra::Vector3;
use vehicle::{math::e3, State, G};

use crate::gains::*;
use crate::{LawKind, Model, Reference, ThrustVectorSp};

/// Internal terms of the last update, for logging and plots.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawTerms {
    /// z1 = p − p_d [m].
    pub z1: Vector3<f64>,
    /// The law's second error: z2 of BS, s of SM, the velocity error of CASCADE [m/s].
    pub z2: Vector3<f64>,
    /// Integral state (k_i ∫z1, ν, or the velocity integral) [m/s²].
    pub integral: Vector3<f64>,
    /// ABS: the mass estimate 1/α̂ [kg]; other laws: the fixed m̂.
    pub mass_estimate_kg: f64,
}

/// The thrust-vector limits applied to every law's virtual control u = (T/m̂) r3 (the specific
/// thrust the law asks for), PX4's order of priorities (`PositionControl::_velocityControl`,
/// `ControlMath::limitTilt`): the thrust axis within [`MAX_TILT_RAD`] of vertical, no
/// inverted or vanishing thrust (u_z ≥ [`MIN_UZ`]), and ‖u‖ within what the rotors make as the
/// controller believes it, T_max/m̂ — the **vertical part first**, keeping a horizontal margin
/// of [`XY_MARGIN`] of it (PX4's MPC_THR_XY_MARG), the horizontal part gets what is left.
///
/// Why here and not only in the inner loop: eq. (48) clamps the collective with the axis kept,
/// so a saturated request loses vertical thrust exactly when it is needed (a gust pushes the
/// tilt up, the vehicle sinks); and the cross term of eq. (62), (T_d/m) z2, grows with T_d:
/// an unlimited T_d made its loop gain grow with the error (issue 9: ISM in a 5 m/s wind asked
/// for 80 N of a 28 N vehicle and flew away). Inside the limits — every trajectory of the
/// evaluation — the laws act exactly as written.
pub const MAX_TILT_RAD: f64 = 60.0 * std::f64::consts::PI / 180.0;
/// Least vertical specific thrust [m/s²].
pub const MIN_UZ: f64 = 0.1 * G;
/// Horizontal thrust margin kept when the vertical part saturates, as a share of T_max.
pub const XY_MARGIN: f64 = 0.3;

/// What [`limit_thrust`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Saturation {
    /// The tilt or the horizontal thrust was cut.
    pub horizontal: bool,
    /// The vertical part was raised to [`MIN_UZ`] or cut to the thrust left.
    pub vertical: bool,
}

impl Saturation {
    pub fn any(self) -> bool {
        self.horizontal || self.vertical
    }
}

/// Limit a specific-thrust request u [m/s²] (NED, u_z > 0 holds the vehicle up) to the tilt
/// `max_tilt`, u_z ≥ `min_uz` and ‖u‖ ≤ `n_max` = T_max/m̂, vertical first with a horizontal
/// margin `xy_margin`·n_max (PX4's `_velocityControl` saturation, with its MPC_THR_XY_MARG).
pub fn limit_thrust(
    u: Vector3<f64>,
    n_max: f64,
    min_uz: f64,
    max_tilt: f64,
    xy_margin: f64,
) -> (Vector3<f64>, Saturation) {
    let mut sat = Saturation::default();
    let h = (u.x * u.x + u.y * u.y).sqrt();
    // Vertical first, but leave the horizontal part up to the margin.
    let h_alloc = h.min(xy_margin * n_max);
    let uz_max = (n_max * n_max - h_alloc * h_alloc).max(0.0).sqrt();
    let uz = if u.z > uz_max {
        sat.vertical = true;
        uz_max
    } else if u.z < min_uz {
        sat.vertical = true;
        min_uz.min(uz_max)
    } else {
        u.z
    };
    // The horizontal part: within the tilt, and within the thrust that is left.
    let h_max = (uz * max_tilt.tan()).min((n_max * n_max - uz * uz).max(0.0).sqrt());
    let k = if h > h_max {
        sat.horizontal = true;
        h_max / h
    } else {
        1.0
    };
    (Vector3::new(u.x * k, u.y * k, uz), sat)
}

/// Build the setpoint from a virtual control u (eqs. 44, 53, 54, 59), within
/// [`limit_thrust`]'s limits for a vehicle of believed mass `mass` and thrust `max_thrust`.
/// The cross term the inner loop uses is (T_d/m̂) z2 with the limited T_d; while saturated
/// ṙ3d is left out (u is then not the law's, and its derivative is not u's).
fn thrust_vector(
    u: Vector3<f64>,
    u_dot: Vector3<f64>,
    mass: f64,
    max_thrust: f64,
    coupling_err: Vector3<f64>,
    r: &Reference,
) -> ThrustVectorSp {
    let (uc, sat) = limit_thrust(u, max_thrust / mass, MIN_UZ, MAX_TILT_RAD, XY_MARGIN);
    let n = uc.norm();
    let r3d = uc / n;
    let r3d_dot = if sat.any() {
        Vector3::zeros()
    } else {
        (u_dot - r3d * r3d.dot(&u_dot)) / n
    };
    ThrustVectorSp {
        td: mass * n,
        r3d,
        r3d_dot,
        coupling: coupling_err * n,
        u: uc,
        yaw: r.yaw,
        yaw_rate: r.yaw_rate,
    }
}

fn clamp_vec(v: Vector3<f64>, lim: f64) -> Vector3<f64> {
    v.map(|x| x.clamp(-lim, lim))
}

/// The integral state ξ rescaled so the term k_i ξ (held within `lim`) is kept when the
/// gains (x,y and z's k_i) go from `before` to `after`.
fn rescale(xi: &mut Vector3<f64>, before: (f64, f64), after: (f64, f64), lim: f64) {
    *xi = clamp_vec(xi.component_mul(&ax(before.0, before.1)), lim)
        .component_div(&ax(after.0, after.1));
}

/// A gain per axis: `h` on x and y, `z` on z (the law's [`LawGains::vertical`] gain).
#[inline]
fn ax(h: f64, z: f64) -> Vector3<f64> {
    Vector3::new(h, h, z)
}

/// Errors common to all laws: z1, ż1, z̈1.
#[inline]
fn errors(x: &State, r: &Reference) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    (x.p - r.p, x.v - r.v, x.a - r.a)
}

/// PD: u = k_P z1 + k_D ż1 + g e3 − p̈_d (eq. 21 without k_I, signs per eq. 72:
/// z̈1 = −k_P z1 − k_D ż1). Inner loop: eq. (81), no cross term.
#[derive(Debug, Clone)]
pub struct Pd {
    pub gains: PdGains,
    /// The gains z flies ([`PdGains::vertical`]).
    gz: PdGains,
    model: Model,
    terms: LawTerms,
}

impl Pd {
    pub fn update(&mut self, x: &State, r: &Reference, _dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (kp, kd) = (ax(g.kp, v.kp), ax(g.kd, v.kd));
        let (z1, z1d, z1dd) = errors(x, r);
        let u = z1.component_mul(&kp) + z1d.component_mul(&kd) + e3() * G - r.a;
        let u_dot = z1d.component_mul(&kp) + z1dd.component_mul(&kd) - r.j;
        self.terms = LawTerms {
            z1,
            z2: z1d,
            integral: Vector3::zeros(),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(
            u,
            u_dot,
            self.model.mass_kg,
            self.model.max_thrust_n,
            Vector3::zeros(),
            r,
        )
    }
}

/// PID, eqs. (70)-(72): u = k_P z1 + k_D ż1 + k_I z_i + g e3 − p̈_d with z_i = ∫z1, so that
/// ẋ = A x with A of eq. (72). Inner loop: eq. (81).
#[derive(Debug, Clone)]
pub struct Pid {
    pub gains: PidGains,
    /// The gains z flies ([`PidGains::vertical`]).
    gz: PidGains,
    model: Model,
    zi: Vector3<f64>,
    terms: LawTerms,
}

impl Pid {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (kp, kd, ki) = (ax(g.kp, v.kp), ax(g.kd, v.kd), ax(g.ki, v.ki));
        let (z1, z1d, z1dd) = errors(x, r);
        self.zi += z1 * dt;
        // Anti-windup: hold |k_I z_i| within the limit.
        self.zi = clamp_vec(self.zi.component_mul(&ki), g.integral_limit_m_s2).component_div(&ki);
        let u =
            z1.component_mul(&kp) + z1d.component_mul(&kd) + self.zi.component_mul(&ki) + e3() * G
                - r.a;
        let u_dot = z1d.component_mul(&kp) + z1dd.component_mul(&kd) + z1.component_mul(&ki) - r.j;
        self.terms = LawTerms {
            z1,
            z2: z1d,
            integral: self.zi.component_mul(&ki),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(
            u,
            u_dot,
            self.model.mass_kg,
            self.model.max_thrust_n,
            Vector3::zeros(),
            r,
        )
    }
}

/// Backstepping, eqs. (36)-(54): z2 = k1 z1 + ż1 (40), u = (k1 + k2) z2 + g e3 − p̈_d (51),
/// T_d = m ‖u‖ (53), r3d = u/‖u‖ (54). V̇2 = −k1³|z1|² − k2|z2|² + cross term (52), which the
/// inner loop cancels through (T_d/m) z2 in eq. (62).
#[derive(Debug, Clone)]
pub struct Bs {
    pub gains: BsGains,
    /// The gains z flies ([`BsGains::vertical`]).
    gz: BsGains,
    model: Model,
    terms: LawTerms,
}

impl Bs {
    pub fn update(&mut self, x: &State, r: &Reference, _dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (k1, k12) = (ax(g.k1, v.k1), ax(g.k1 + g.k2, v.k1 + v.k2));
        let (z1, z1d, z1dd) = errors(x, r);
        let z2 = z1.component_mul(&k1) + z1d;
        let z2d = z1d.component_mul(&k1) + z1dd;
        let u = z2.component_mul(&k12) + e3() * G - r.a;
        let u_dot = z2d.component_mul(&k12) - r.j;
        self.terms = LawTerms {
            z1,
            z2,
            integral: Vector3::zeros(),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(u, u_dot, self.model.mass_kg, self.model.max_thrust_n, z2, r)
    }
}

/// Integral backstepping. With ξ = ∫z1, V1 = ½|z1|² + ½k_i|ξ|² and z2 = ż1 + k1 z1 + k_i ξ:
/// V̇1 = −k1|z1|² + z1ᵀz2. Choosing u = (k1 + k2) z2 + (1 − k1² + k_i) z1 − k1 k_i ξ + g e3 − p̈_d
/// gives V̇2 = −k1|z1|² − k2|z2|² (r3 = r3d); closed loop s³ + (k1+k2)s² + (k1k2+1+k_i)s + k2k_i.
#[derive(Debug, Clone)]
pub struct Ibs {
    pub gains: IbsGains,
    /// The gains z flies ([`IbsGains::vertical`]).
    gz: IbsGains,
    model: Model,
    xi: Vector3<f64>,
    terms: LawTerms,
}

impl Ibs {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (k1, ki) = (ax(g.k1, v.k1), ax(g.ki, v.ki));
        let k12 = ax(g.k1 + g.k2, v.k1 + v.k2);
        let (z1, z1d, z1dd) = errors(x, r);
        self.xi += z1 * dt;
        self.xi = clamp_vec(self.xi.component_mul(&ki), g.integral_limit_m_s2).component_div(&ki);
        let z2 = z1d + z1.component_mul(&k1) + self.xi.component_mul(&ki);
        let z2d = z1dd + z1d.component_mul(&k1) + z1.component_mul(&ki);
        let c = Vector3::repeat(1.0) - k1.component_mul(&k1) + ki;
        let k1ki = k1.component_mul(&ki);
        let u = z2.component_mul(&k12) + z1.component_mul(&c) - self.xi.component_mul(&k1ki)
            + e3() * G
            - r.a;
        let u_dot = z2d.component_mul(&k12) + z1d.component_mul(&c) - z1.component_mul(&k1ki) - r.j;
        self.terms = LawTerms {
            z1,
            z2,
            integral: self.xi.component_mul(&ki),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(u, u_dot, self.model.mass_kg, self.model.max_thrust_n, z2, r)
    }
}

/// Sliding mode, eqs. (82)-(90): s = λ z1 + ż1, u = λ ż1 + g e3 − p̈_d + μ tanh(s), so that
/// ṡ = −μ tanh(s) (89) when r3 = r3d. The cross term of eq. (91) is (T_d/m) s.
#[derive(Debug, Clone)]
pub struct Sm {
    pub gains: SmGains,
    /// The gains z flies ([`SmGains::vertical`]).
    gz: SmGains,
    model: Model,
    terms: LawTerms,
}

impl Sm {
    pub fn update(&mut self, x: &State, r: &Reference, _dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (lambda, mu) = (ax(g.lambda, v.lambda), ax(g.mu, v.mu));
        let (z1, z1d, z1dd) = errors(x, r);
        let s = z1.component_mul(&lambda) + z1d;
        let sd = z1d.component_mul(&lambda) + z1dd;
        let th = s.map(f64::tanh);
        let u = z1d.component_mul(&lambda) + e3() * G - r.a + th.component_mul(&mu);
        let sech2 = th.map(|t| 1.0 - t * t);
        let u_dot = z1dd.component_mul(&lambda) - r.j + sech2.component_mul(&sd).component_mul(&mu);
        self.terms = LawTerms {
            z1,
            z2: s,
            integral: Vector3::zeros(),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(u, u_dot, self.model.mass_kg, self.model.max_thrust_n, s, r)
    }
}

/// Integral sliding mode (the thesis's conclusion: "SM ... with an integral term"):
/// s = ż1 + λ z1 + k_i ∫z1, u = λ ż1 + k_i z1 + g e3 − p̈_d + μ tanh(s), so ṡ = −μ tanh(s);
/// on s = 0 the error obeys z̈1 + λ ż1 + k_i z1 = 0.
#[derive(Debug, Clone)]
pub struct Ism {
    pub gains: IsmGains,
    /// The gains z flies ([`IsmGains::vertical`]).
    gz: IsmGains,
    model: Model,
    xi: Vector3<f64>,
    terms: LawTerms,
}

impl Ism {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (lambda, mu, ki) = (ax(g.lambda, v.lambda), ax(g.mu, v.mu), ax(g.ki, v.ki));
        let (z1, z1d, z1dd) = errors(x, r);
        self.xi += z1 * dt;
        self.xi = clamp_vec(self.xi.component_mul(&ki), g.integral_limit_m_s2).component_div(&ki);
        let s = z1d + z1.component_mul(&lambda) + self.xi.component_mul(&ki);
        let sd = z1dd + z1d.component_mul(&lambda) + z1.component_mul(&ki);
        let th = s.map(f64::tanh);
        let u = z1d.component_mul(&lambda) + z1.component_mul(&ki) + e3() * G - r.a
            + th.component_mul(&mu);
        let sech2 = th.map(|t| 1.0 - t * t);
        let u_dot = z1dd.component_mul(&lambda) + z1d.component_mul(&ki) - r.j
            + sech2.component_mul(&sd).component_mul(&mu);
        self.terms = LawTerms {
            z1,
            z2: s,
            integral: self.xi.component_mul(&ki),
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(u, u_dot, self.model.mass_kg, self.model.max_thrust_n, s, r)
    }
}

/// Super-twisting sliding mode (second-order SM, the thesis's "[22]" remedy for chattering)
/// on s = ż1 + λ z1: u = λ ż1 + g e3 − p̈_d + k_α √|s| sgn(s) + ν, ν̇ = k_β sgn(s) (per axis),
/// so ṡ = −k_α √|s| sgn(s) − ν + d: the discontinuity is integrated, u stays continuous, and
/// ν absorbs a constant (or Lipschitz) disturbance d. ṙ3d uses the smooth part of u̇ only.
/// With `boundary_layer_m_s` = φ > 0, sgn(s) becomes s/φ inside |s| < φ (the boundary-layer
/// remedy the thesis cites); φ = 0 is the pure super-twisting algorithm.
#[derive(Debug, Clone)]
pub struct Stsm {
    pub gains: StsmGains,
    /// The gains z flies ([`StsmGains::vertical`]).
    gz: StsmGains,
    model: Model,
    nu: Vector3<f64>,
    terms: LawTerms,
}

impl Stsm {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let (g, w) = (self.gains, self.gz);
        let lambda = ax(g.lambda, w.lambda);
        let (k_alpha, k_beta) = (ax(g.k_alpha, w.k_alpha), ax(g.k_beta, w.k_beta));
        let (z1, z1d, z1dd) = errors(x, r);
        let s = z1d + z1.component_mul(&lambda);
        // sgn(s), or s/φ inside an optional boundary layer |s| < φ.
        let phi = ax(g.boundary_layer_m_s, w.boundary_layer_m_s);
        let sgn = s.zip_map(&phi, |v, phi| {
            if phi > 0.0 && v.abs() < phi {
                v / phi
            } else if v > 0.0 {
                1.0
            } else if v < 0.0 {
                -1.0
            } else {
                0.0
            }
        });
        self.nu += sgn.component_mul(&(k_beta * dt));
        self.nu = clamp_vec(self.nu, g.integral_limit_m_s2);
        // k_α √|s| sgn(s); inside the boundary layer k_α √φ · s/φ (continuous at |s| = φ).
        let twist = s
            .zip_map(&phi, |v, phi| {
                if phi > 0.0 && v.abs() < phi {
                    v / phi.sqrt()
                } else {
                    v.abs().sqrt() * v.signum()
                }
            })
            .component_mul(&k_alpha);
        let u = z1d.component_mul(&lambda) + e3() * G - r.a + twist + self.nu;
        let u_dot = z1dd.component_mul(&lambda) - r.j;
        self.terms = LawTerms {
            z1,
            z2: s,
            integral: self.nu,
            mass_estimate_kg: self.model.mass_kg,
        };
        thrust_vector(u, u_dot, self.model.mass_kg, self.model.max_thrust_n, s, r)
    }
}

/// Adaptive backstepping, outer loop only, estimating α = 1/m (Sec. VI of the thesis gives
/// no equations; this is the standard certainty-equivalence design on eqs. 40-51).
/// With F = T_d r3d the thrust vector, p̈ = g e3 − α F; the law applies F = u_BS / α̂ with
/// u_BS of eq. (51). With V = V2 + α̃²/(2γ), α̃ = α − α̂: ż2 = −k2 z2 − k1² z1 + k1 z2 …
/// − α̃ F, and the update α̂̇ = −γ z2ᵀ F gives V̇ = −k1³|z1|² − k2|z2|². α̂ is projected onto
/// [1/(m̂₀ max_ratio), 1/(m̂₀ min_ratio)] so the estimate stays bounded.
#[derive(Debug, Clone)]
pub struct Abs {
    pub gains: AbsGains,
    /// The gains z flies ([`AbsGains::vertical`]).
    gz: AbsGains,
    model: Model,
    alpha_hat: f64,
    terms: LawTerms,
}

impl Abs {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let (g, v) = (self.gains, self.gz);
        let (k1, k12) = (ax(g.k1, v.k1), ax(g.k1 + g.k2, v.k1 + v.k2));
        let (z1, z1d, z1dd) = errors(x, r);
        let z2 = z1.component_mul(&k1) + z1d;
        let z2d = z1d.component_mul(&k1) + z1dd;
        let u = z2.component_mul(&k12) + e3() * G - r.a;
        let u_dot = z2d.component_mul(&k12) - r.j;
        let mass = 1.0 / self.alpha_hat;
        let sp = thrust_vector(u, u_dot, mass, self.model.max_thrust_n, z2, r);
        // Adapt with the thrust vector actually requested.
        let f = sp.r3d * sp.td;
        let a_min = 1.0 / (self.model.mass_kg * g.mass_max_ratio);
        let a_max = 1.0 / (self.model.mass_kg * g.mass_min_ratio);
        self.alpha_hat = (self.alpha_hat - g.gamma * z2.dot(&f) * dt).clamp(a_min, a_max);
        self.terms = LawTerms {
            z1,
            z2,
            integral: Vector3::zeros(),
            mass_estimate_kg: mass,
        };
        sp
    }

    /// The current estimate α̂ = 1/m̂ [1/kg].
    pub fn alpha_hat(&self) -> f64 {
        self.alpha_hat
    }
}

/// PX4's multicopter position controller (PX4-Autopilot
/// `src/modules/mc_pos_control/PositionControl/PositionControl.cpp`, `_positionControl`,
/// `_velocityControl`, `_accelerationControl`; defaults from
/// `multicopter_position_control_gain_params.c`, PX4 v1.14+):
///
/// ```text
/// v_sp  = v_d + K_p ∘ (p_d − p)                 xy norm ≤ XY_VEL_MAX, z in [−Z_VEL_MAX_UP, Z_VEL_MAX_DN]
/// a_sp  = a_d + K_v ∘ (v_sp − v) + ∫K_i ∘ (v_sp − v) − K_d ∘ v̇_lp    (v̇ low-passed at MPC_VELD_LP)
/// r3d   = normalize(−a_sp,x, −a_sp,y, g), tilt ≤ MPC_TILTMAX_AIR   (MPC_ACC_DECOUPLE = 1)
/// T_d   = m̂ (g − a_sp,z) / r3d,z, ≥ MPC_THR_MIN·T_max, ≤ T_max
/// ```
/// with the integral's z part held within ±g and frozen while the thrust saturates in the
/// direction of the error (PX4's vertical anti-windup). The hover thrust is m̂ g (PX4's hover
/// thrust estimator is not modelled). The thrust vector is saturated as PX4 does, vertical
/// first with MPC_THR_XY_MARG ([`limit_thrust`]), with PX4's horizontal tracking anti-windup
/// (gain 2/MPC_XY_VEL_P_ACC) while the horizontal part is cut.
#[derive(Debug, Clone)]
pub struct Cascade {
    pub gains: CascadeGains,
    model: Model,
    vel_int: Vector3<f64>,
    vel_dot_lp: Vector3<f64>,
    terms: LawTerms,
}

impl Cascade {
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        let g = self.gains;
        let kp = Vector3::new(g.xy_p, g.xy_p, g.z_p);
        let kv = Vector3::new(g.xy_vel_p, g.xy_vel_p, g.z_vel_p);
        let ki = Vector3::new(g.xy_vel_i, g.xy_vel_i, g.z_vel_i);
        let kd = Vector3::new(g.xy_vel_d, g.xy_vel_d, g.z_vel_d);

        let mut v_sp = r.v + kp.component_mul(&(r.p - x.p));
        let h = (v_sp.x * v_sp.x + v_sp.y * v_sp.y).sqrt();
        if h > g.xy_vel_max {
            v_sp.x *= g.xy_vel_max / h;
            v_sp.y *= g.xy_vel_max / h;
        }
        v_sp.z = v_sp.z.clamp(-g.z_vel_max_up, g.z_vel_max_dn);

        let alpha = 1.0 - (-2.0 * std::f64::consts::PI * g.vel_deriv_lp_hz * dt).exp();
        self.vel_dot_lp += (x.a - self.vel_dot_lp) * alpha;

        let e = v_sp - x.v;
        let a_sp = r.a + kv.component_mul(&e) + self.vel_int - kd.component_mul(&self.vel_dot_lp);

        let tilt = g.tilt_max_deg.to_radians();
        // Direction from the decoupled vector (−a_x, −a_y, g); magnitude from the z part.
        let dir_src = Vector3::new(-a_sp.x, -a_sp.y, G);
        let mut dir = dir_src.normalize();
        let cos_max = tilt.cos();
        if dir.z < cos_max {
            let hz = Vector3::new(dir.x, dir.y, 0.0).normalize();
            dir = Vector3::z() * cos_max + hz * tilt.sin();
        }
        let m = self.model.mass_kg;
        let t_max = self.model.max_thrust_n;
        let t_min = g.thrust_min_ratio * t_max;
        let td_raw = m * (G - a_sp.z) / dir.z;
        // The thrust vector, then PX4's saturation: vertical first with the horizontal margin
        // (`_velocityControl`); the collective never below MPC_THR_MIN.
        let f = dir * (td_raw.max(t_min) / m);
        let (uc, sat) = limit_thrust(f, t_max / m, t_min * cos_max / m, tilt, XY_MARGIN);
        let n = uc.norm();
        let r3d = uc / n;
        let td = m * n;

        // Vertical anti-windup (PX4): do not integrate further into a saturated thrust.
        let mut e_int = e;
        if (td_raw <= t_min && e.z >= 0.0) || ((td_raw >= t_max || f.z > uc.z) && e.z <= 0.0) {
            e_int.z = 0.0;
        }
        // Horizontal tracking anti-windup (PX4, after Rundqwist 1990): while the horizontal
        // acceleration is cut, the integrator is driven back by the part not produced.
        if sat.horizontal {
            let a_xy = nalgebra::Vector2::new(a_sp.x, a_sp.y);
            let produced = nalgebra::Vector2::new(-uc.x, -uc.y);
            let limited = if a_xy.norm_squared() > produced.norm_squared() {
                produced
            } else {
                a_xy
            };
            let arw = (a_xy - limited) * (2.0 / g.xy_vel_p);
            e_int.x -= arw.x;
            e_int.y -= arw.y;
        }
        self.vel_int += ki.component_mul(&e_int) * dt;
        self.vel_int.z = self.vel_int.z.clamp(-G, G);

        // ṙ3d from the smooth part of ȧ_sp (feedforward jerk and the P terms).
        let v_sp_dot = r.a + kp.component_mul(&(r.v - x.v));
        let a_sp_dot = r.j + kv.component_mul(&(v_sp_dot - x.a));
        let src_dot = Vector3::new(-a_sp_dot.x, -a_sp_dot.y, 0.0);
        let r3d_dot = if sat.any() {
            Vector3::zeros()
        } else {
            (src_dot - r3d * r3d.dot(&src_dot)) / dir_src.norm()
        };

        self.terms = LawTerms {
            z1: x.p - r.p,
            z2: -e,
            integral: self.vel_int,
            mass_estimate_kg: self.model.mass_kg,
        };
        ThrustVectorSp {
            td,
            r3d,
            r3d_dot,
            coupling: Vector3::zeros(),
            u: uc,
            yaw: r.yaw,
            yaw_rate: r.yaw_rate,
        }
    }
}

/// Any position law, dispatched without allocation.
#[derive(Debug, Clone)]
pub enum Law {
    Pd(Pd),
    Pid(Pid),
    Bs(Bs),
    Ibs(Ibs),
    Sm(Sm),
    Abs(Abs),
    Ism(Ism),
    Stsm(Stsm),
    Cascade(Cascade),
}

impl Law {
    /// A law with its gains and the controller's model of the vehicle.
    pub fn new(gains: LawGains, model: Model) -> Self {
        let terms = LawTerms {
            mass_estimate_kg: model.mass_kg,
            ..Default::default()
        };
        let z = Vector3::zeros();
        match gains {
            LawGains::Pd(gains) => Law::Pd(Pd {
                gains,
                gz: gains.vertical(),
                model,
                terms,
            }),
            LawGains::Pid(gains) => Law::Pid(Pid {
                gains,
                gz: gains.vertical(),
                model,
                zi: z,
                terms,
            }),
            LawGains::Bs(gains) => Law::Bs(Bs {
                gains,
                gz: gains.vertical(),
                model,
                terms,
            }),
            LawGains::Ibs(gains) => Law::Ibs(Ibs {
                gains,
                gz: gains.vertical(),
                model,
                xi: z,
                terms,
            }),
            LawGains::Sm(gains) => Law::Sm(Sm {
                gains,
                gz: gains.vertical(),
                model,
                terms,
            }),
            LawGains::Abs(gains) => Law::Abs(Abs {
                gains,
                gz: gains.vertical(),
                model,
                alpha_hat: 1.0 / model.mass_kg,
                terms,
            }),
            LawGains::Ism(gains) => Law::Ism(Ism {
                gains,
                gz: gains.vertical(),
                model,
                xi: z,
                terms,
            }),
            LawGains::Stsm(gains) => Law::Stsm(Stsm {
                gains,
                gz: gains.vertical(),
                model,
                nu: z,
                terms,
            }),
            LawGains::Cascade(gains) => Law::Cascade(Cascade {
                gains,
                model,
                vel_int: z,
                vel_dot_lp: z,
                terms,
            }),
        }
    }

    pub fn kind(&self) -> LawKind {
        match self {
            Law::Pd(_) => LawKind::Pd,
            Law::Pid(_) => LawKind::Pid,
            Law::Bs(_) => LawKind::Bs,
            Law::Ibs(_) => LawKind::Ibs,
            Law::Sm(_) => LawKind::Sm,
            Law::Abs(_) => LawKind::Abs,
            Law::Ism(_) => LawKind::Ism,
            Law::Stsm(_) => LawKind::Stsm,
            Law::Cascade(_) => LawKind::Cascade,
        }
    }

    /// One outer-loop step: state and reference in, thrust-vector setpoint out.
    #[inline]
    pub fn update(&mut self, x: &State, r: &Reference, dt: f64) -> ThrustVectorSp {
        match self {
            Law::Pd(l) => l.update(x, r, dt),
            Law::Pid(l) => l.update(x, r, dt),
            Law::Bs(l) => l.update(x, r, dt),
            Law::Ibs(l) => l.update(x, r, dt),
            Law::Sm(l) => l.update(x, r, dt),
            Law::Abs(l) => l.update(x, r, dt),
            Law::Ism(l) => l.update(x, r, dt),
            Law::Stsm(l) => l.update(x, r, dt),
            Law::Cascade(l) => l.update(x, r, dt),
        }
    }

    /// The terms of the last update.
    pub fn terms(&self) -> LawTerms {
        match self {
            Law::Pd(l) => l.terms,
            Law::Pid(l) => l.terms,
            Law::Bs(l) => l.terms,
            Law::Ibs(l) => l.terms,
            Law::Sm(l) => l.terms,
            Law::Abs(l) => l.terms,
            Law::Ism(l) => l.terms,
            Law::Stsm(l) => l.terms,
            Law::Cascade(l) => l.terms,
        }
    }

    /// Forget integrals and estimates (back to the initial model).
    pub fn reset(&mut self) {
        let model = match self {
            Law::Pd(l) => l.model,
            Law::Pid(l) => l.model,
            Law::Bs(l) => l.model,
            Law::Ibs(l) => l.model,
            Law::Sm(l) => l.model,
            Law::Abs(l) => l.model,
            Law::Ism(l) => l.model,
            Law::Stsm(l) => l.model,
            Law::Cascade(l) => l.model,
        };
        *self = Law::new(self.gains(), model);
    }

    /// Replace the gains (same law), keeping its integrators and adaptive estimate: the
    /// integral *term* each law adds to u (k_I ∫z1, k_i ξ, ν, the velocity integral) and ABS's
    /// α̂ stay as they were, so a gain change does not kick the setpoint through the integral.
    /// Returns false (and changes nothing) for another law's gains.
    pub fn set_gains(&mut self, gains: LawGains) -> bool {
        match (self, gains) {
            (Law::Pd(l), LawGains::Pd(g)) => (l.gains, l.gz) = (g, g.vertical()),
            (Law::Pid(l), LawGains::Pid(g)) => {
                let gz = g.vertical();
                rescale(
                    &mut l.zi,
                    (l.gains.ki, l.gz.ki),
                    (g.ki, gz.ki),
                    g.integral_limit_m_s2,
                );
                (l.gains, l.gz) = (g, gz);
            }
            (Law::Bs(l), LawGains::Bs(g)) => (l.gains, l.gz) = (g, g.vertical()),
            (Law::Ibs(l), LawGains::Ibs(g)) => {
                let gz = g.vertical();
                rescale(
                    &mut l.xi,
                    (l.gains.ki, l.gz.ki),
                    (g.ki, gz.ki),
                    g.integral_limit_m_s2,
                );
                (l.gains, l.gz) = (g, gz);
            }
            (Law::Sm(l), LawGains::Sm(g)) => (l.gains, l.gz) = (g, g.vertical()),
            (Law::Abs(l), LawGains::Abs(g)) => {
                let a_min = 1.0 / (l.model.mass_kg * g.mass_max_ratio);
                let a_max = 1.0 / (l.model.mass_kg * g.mass_min_ratio);
                l.alpha_hat = l.alpha_hat.clamp(a_min, a_max);
                (l.gains, l.gz) = (g, g.vertical());
            }
            (Law::Ism(l), LawGains::Ism(g)) => {
                let gz = g.vertical();
                rescale(
                    &mut l.xi,
                    (l.gains.ki, l.gz.ki),
                    (g.ki, gz.ki),
                    g.integral_limit_m_s2,
                );
                (l.gains, l.gz) = (g, gz);
            }
            (Law::Stsm(l), LawGains::Stsm(g)) => {
                l.nu = clamp_vec(l.nu, g.integral_limit_m_s2);
                (l.gains, l.gz) = (g, g.vertical());
            }
            (Law::Cascade(l), LawGains::Cascade(g)) => l.gains = g,
            _ => return false,
        }
        true
    }

    /// Move `du` [m/s²] of virtual control into the law's integrator, where it has one that
    /// adds linearly to u, within its anti-windup limit; returns the part taken. Used to
    /// start a law bumplessly in place of another ([`crate::controller`]).
    pub fn absorb(&mut self, du: Vector3<f64>) -> Vector3<f64> {
        match self {
            Law::Pid(l) => {
                let ki = ax(l.gains.ki, l.gz.ki);
                let before = l.zi.component_mul(&ki);
                let after = clamp_vec(before + du, l.gains.integral_limit_m_s2);
                l.zi = after.component_div(&ki);
                after - before
            }
            // u contains (k1 + k2) k_i ξ − k1 k_i ξ = k2 k_i ξ.
            Law::Ibs(l) => {
                let (g, v) = (l.gains, l.gz);
                let (ki, k2) = (ax(g.ki, v.ki), ax(g.k2, v.k2));
                let before = l.xi.component_mul(&ki);
                let after = clamp_vec(before + du.component_div(&k2), g.integral_limit_m_s2);
                l.xi = after.component_div(&ki);
                (after - before).component_mul(&k2)
            }
            Law::Stsm(l) => {
                let before = l.nu;
                l.nu = clamp_vec(l.nu + du, l.gains.integral_limit_m_s2);
                l.nu - before
            }
            // u = (−a_x, −a_y, g − a_z) and a_sp contains the velocity integral.
            Law::Cascade(l) => {
                let before = l.vel_int;
                l.vel_int -= du;
                l.vel_int.z = l.vel_int.z.clamp(-G, G);
                before - l.vel_int
            }
            // ISM's integral acts through tanh(s); the others have none.
            _ => Vector3::zeros(),
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> LawGains {
        match self {
            Law::Pd(l) => LawGains::Pd(l.gains),
            Law::Pid(l) => LawGains::Pid(l.gains),
            Law::Bs(l) => LawGains::Bs(l.gains),
            Law::Ibs(l) => LawGains::Ibs(l.gains),
            Law::Sm(l) => LawGains::Sm(l.gains),
            Law::Abs(l) => LawGains::Abs(l.gains),
            Law::Ism(l) => LawGains::Ism(l.gains),
            Law::Stsm(l) => LawGains::Stsm(l.gains),
            Law::Cascade(l) => LawGains::Cascade(l.gains),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn model() -> Model {
        Model {
            mass_kg: 1.5,
            max_thrust_n: 28.0,
        }
    }

    fn state(p: Vector3<f64>) -> State {
        State {
            p,
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            q: UnitQuaternion::identity(),
            w: Vector3::zeros(),
        }
    }

    /// With `z_time_scale` the vertical axis flies the design time-scaled, the horizontal
    /// ones the file's gains: the z command of a law with scale s on an error e equals the
    /// same law's, with its vertical gains on every axis, on that error.
    #[test]
    fn z_flies_its_own_time_scale_and_x_y_the_files_gains() {
        for (kind, g) in crate::gains::tests_support::defaults() {
            if kind == LawKind::Cascade {
                continue;
            }
            let scaled = g.with_value("z_time_scale", 2.5).unwrap();
            let r = Reference::hold(Vector3::new(0.0, 0.0, -2.0));
            // Small errors: every law inside its thrust limits.
            let mut x = state(Vector3::new(0.03, -0.02, -1.99));
            x.v = Vector3::new(0.01, 0.005, -0.02);
            let (mut a, mut b, mut c) = (
                Law::new(scaled, model()),
                Law::new(g.time_scaled(2.5).unwrap(), model()),
                Law::new(g, model()),
            );
            for _ in 0..3 {
                let (sa, sb, sc) = (
                    a.update(&x, &r, 0.004),
                    b.update(&x, &r, 0.004),
                    c.update(&x, &r, 0.004),
                );
                assert!((sa.u.z - sb.u.z).abs() < 1e-12, "{kind}: z {sa:?} {sb:?}");
                assert!((sa.u.x - sc.u.x).abs() < 1e-12, "{kind}: x {sa:?} {sc:?}");
                assert!((sa.u.y - sc.u.y).abs() < 1e-12, "{kind}: y");
                assert!((sa.u.z - sc.u.z).abs() > 1e-6, "{kind}: z unchanged");
            }
        }
    }

    #[test]
    fn every_law_pushes_back_towards_the_reference() {
        // Below the target (z1,z > 0 in NED) the thrust rises above hover; east of it, the
        // thrust axis tilts west (r3d,y < 0 means the thrust −r3d points east? no: the thrust
        // force is −T r3, so r3d,y > 0 pushes towards −y).
        let defaults = crate::gains::tests_support::defaults();
        for (kind, g) in defaults {
            let mut law = Law::new(g, model());
            let r = Reference::hold(Vector3::new(0.0, 0.0, -2.0));
            let low = law.update(&state(Vector3::new(0.0, 0.0, -1.5)), &r, 0.004);
            assert!(
                low.td > model().mass_kg * G,
                "{kind}: below target must climb"
            );
            law.reset();
            let east = law.update(&state(Vector3::new(0.0, 0.5, -2.0)), &r, 0.004);
            assert!(
                east.r3d.y > 0.0,
                "{kind}: east of the target the force must point west"
            );
            assert!(east.is_finite());
        }
    }
}
