//! The plant's RK4 step written once over N vehicles side by side ("lanes"): the same
//! equations as [`crate::Plant`] documents (eqs. 1-15, the motor lag, the rotor drag), each
//! value a `[f64; N]` of N vehicles. [`crate::Plant`] runs it with N = 1; the sweep's batch
//! ([`crate::PlantBatch`]) with N = 8, where the compiler turns each lane-wise operation into
//! one vector instruction.
//!
//! Every lane-wise operation is the scalar operation in the scalar order — the order
//! nalgebra evaluates the same expressions in (its 3-vector dot, its matrix-vector product as
//! column sums, its quaternion product, its unit-quaternion normalisation and rotation
//! matrix) — and Rust never fuses a multiply and an add, so a lane of the batch is the same
//! flight to the bit as the vehicle flown alone (`crate::batch::tests::lanes_equal_each_plant_alone`,
//! and `compare`/`sweep` JSON compared before and after).

pub use vehicle::lanes::{unit_rotation, L};
use vehicle::mixer::{allocate_lanes, Allocation};
use vehicle::G;

type V3<const N: usize> = [L<N>; 3];
/// Row-major 3×3: `m[row][col]`.
type M3<const N: usize> = [[L<N>; 3]; 3];
/// The state x = (p, v, q = (w, i, j, k), ω, Ω₁..Ω₄), as [`crate::Plant`] packs it.
pub type X<const N: usize> = [L<N>; 17];

/// What the vehicles are made of, and what acts on them apart from the command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params<const N: usize> {
    pub inv_mass: L<N>,
    pub inertia: V3<N>,
    pub inv_inertia: V3<N>,
    pub inv_tau_up: L<N>,
    pub inv_tau_down: L<N>,
    /// Each rotor's thrust coefficient [N s²/rad²].
    pub rotor_coefficient: [L<N>; 4],
    pub drag_coefficient: L<N>,
    /// The mixer's lever arm ℓ/√2, moment constant k_m and rotor thrust limit
    /// ([`vehicle::Mixer`]; eq. 3 forward and the allocation), and the thrust
    /// coefficient the rotor speed commands are computed with (the vehicle's, undamaged).
    pub allocation: Allocation<N>,
    pub thrust_coefficient: L<N>,
    /// External force, NED [N].
    pub external_force: V3<N>,
    /// The same for every lane of a batch.
    pub ideal_actuators: bool,
    pub drag: bool,
}

/// What is held over a step: rotor speed commands, the commanded (T, τ) (acting directly with
/// ideal actuators) and the wind (NED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs<const N: usize> {
    pub rotor_cmd: [L<N>; 4],
    pub thrust: L<N>,
    pub torque: V3<N>,
    pub wind: V3<N>,
}

/// Rotor x, y positions in units of the lever arm, and the spin sign ([`vehicle::Mixer`]).
const GEOMETRY: [(f64, f64, f64); 4] = [
    (1.0, 1.0, 1.0),
    (-1.0, -1.0, 1.0),
    (1.0, -1.0, -1.0),
    (-1.0, 1.0, -1.0),
];

/// R = rot(q/|q|) for a quaternion not yet renormalised (eq. 7 from the quaternion).
#[inline(always)]
fn rotation<const N: usize>(w: L<N>, x: L<N>, y: L<N>, z: L<N>) -> M3<N> {
    let s = L::splat(2.0) / (w * w + x * x + y * y + z * z);
    let (xx, yy, zz) = (x * x * s, y * y * s, z * z * s);
    let (xy, xz, yz) = (x * y * s, x * z * s, y * z * s);
    let (wx, wy, wz) = (w * x * s, w * y * s, w * z * s);
    let one = L::splat(1.0);
    [
        [one - yy - zz, xy - wz, xz + wy],
        [xy + wz, one - xx - zz, yz - wx],
        [xz - wy, yz + wx, one - xx - yy],
    ]
}

/// Collective thrust and body torque of the rotors (eq. 3 forward, T_n = c_T Ω_n²).
#[inline(always)]
pub fn wrench<const N: usize>(p: &Params<N>, rotor: &[L<N>; 4]) -> (L<N>, V3<N>) {
    let zero = L::splat(0.0);
    let mut total = zero;
    let mut tau = [zero; 3];
    for n in 0..4 {
        let t = p.rotor_coefficient[n] * rotor[n] * rotor[n];
        let (x, y, spin) = GEOMETRY[n];
        total = total + t;
        tau[0] = tau[0] - L::splat(y) * p.allocation.arm * t;
        tau[1] = tau[1] + L::splat(x) * p.allocation.arm * t;
        tau[2] = tau[2] + L::splat(spin) * p.allocation.moment * t;
    }
    (total, tau)
}

/// p̈ (eq. 12) and the body torque at velocity `v`, attitude `r` and rotor speeds `rotor`.
#[inline(always)]
fn accel<const N: usize>(
    p: &Params<N>,
    v: &V3<N>,
    r: &M3<N>,
    rotor: &[L<N>; 4],
    u: &Inputs<N>,
) -> (V3<N>, V3<N>) {
    let (thrust, torque) = if p.ideal_actuators {
        (u.thrust, u.torque)
    } else {
        wrench(p, rotor)
    };
    let mut h = p.external_force;
    if p.drag {
        let a = [v[0] - u.wind[0], v[1] - u.wind[1], v[2] - u.wind[2]];
        // Rᵀ a: each column's dot with a, (c0 a0 + c1 a1) + c2 a2.
        let dot = |c: usize| r[0][c] * a[0] + r[1][c] * a[1] + r[2][c] * a[2];
        let (bx, by) = (dot(0), dot(1));
        let speed_sum =
            L::splat(0.0) + rotor[0].abs() + rotor[1].abs() + rotor[2].abs() + rotor[3].abs();
        let s = -speed_sum * p.drag_coefficient;
        let f = [bx * s, by * s, L::splat(0.0) * s];
        // R f as column sums: ((r_i0 f0) + r_i1 f1) + r_i2 f2.
        for (i, hi) in h.iter_mut().enumerate() {
            let rf = r[i][2] * f[2] + (r[i][1] * f[1] + r[i][0] * f[0]);
            *hi = *hi + rf;
        }
    }
    let e3g = [L::splat(0.0 * G), L::splat(0.0 * G), L::splat(G)];
    let mut acc = [L::splat(0.0); 3];
    for i in 0..3 {
        acc[i] = e3g[i] + (h[i] - r[i][2] * thrust) * p.inv_mass; // eq. (12)
    }
    (acc, torque)
}

/// x' = f(x) for a held command and wind.
#[inline(always)]
fn derivative<const N: usize>(p: &Params<N>, x: &X<N>, u: &Inputs<N>) -> X<N> {
    let v = [x[3], x[4], x[5]];
    let (qw, qi, qj, qk) = (x[6], x[7], x[8], x[9]);
    let w = [x[10], x[11], x[12]];
    let rotor = [x[13], x[14], x[15], x[16]];
    let r = rotation(qw, qi, qj, qk);
    let (acc, torque) = accel(p, &v, &r, &rotor, u);

    // q̇ = q ⊗ (0, ω) · ½, nalgebra's Hamilton product order.
    let zero = L::splat(0.0);
    let (rw, ri, rj, rk) = (zero, w[0], w[1], w[2]);
    let dw = (qw * rw - qi * ri - qj * rj - qk * rk) * 0.5;
    let di = (qw * ri + qi * rw + qj * rk - qk * rj) * 0.5;
    let dj = (qw * rj - qi * rk + qj * rw + qk * ri) * 0.5;
    let dk = (qw * rk + qi * rj - qj * ri + qk * rw) * 0.5;

    // J ω̇ = τ − ω × Jω (eq. 14).
    let jw = [
        p.inertia[0] * w[0],
        p.inertia[1] * w[1],
        p.inertia[2] * w[2],
    ];
    let cross = [
        w[1] * jw[2] - w[2] * jw[1],
        w[2] * jw[0] - w[0] * jw[2],
        w[0] * jw[1] - w[1] * jw[0],
    ];
    let wdot = [
        (torque[0] - cross[0]) * p.inv_inertia[0],
        (torque[1] - cross[1]) * p.inv_inertia[1],
        (torque[2] - cross[2]) * p.inv_inertia[2],
    ];

    let mut rdot = [zero; 4];
    if !p.ideal_actuators {
        for i in 0..4 {
            // τ_up when spinning up, τ_down when spinning down, without a branch.
            let up = u.rotor_cmd[i].gt01(rotor[i]);
            let inv_tau = p.inv_tau_down + up * (p.inv_tau_up - p.inv_tau_down);
            rdot[i] = (u.rotor_cmd[i] - rotor[i]) * inv_tau;
        }
    }
    [
        v[0], v[1], v[2], acc[0], acc[1], acc[2], dw, di, dj, dk, wdot[0], wdot[1], wdot[2],
        rdot[0], rdot[1], rdot[2], rdot[3],
    ]
}

/// `$body` for `$i` = 0..17, written out: a loop here would be vectorised across the state's
/// components (gathers with a stride of N) instead of across the lanes.
macro_rules! each17 {
    ($i:ident => $body:expr) => {{
        each17!(@ $i $body; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16)
    }};
    (@ $i:ident $body:expr; $($n:literal)*) => {{
        $( { let $i: usize = $n; $body; } )*
    }};
}

#[inline(always)]
fn axpy<const N: usize>(x: &X<N>, k: &X<N>, h: f64) -> X<N> {
    let mut o = *x;
    each17!(i => o[i] = o[i] + k[i] * h);
    o
}

/// One classical RK4 step of `dt` with the inputs held; the quaternion renormalised after.
/// Returns the acceleration (NED) the IMU would see at the new state, the command still held.
#[inline(always)]
pub fn rk4<const N: usize>(p: &Params<N>, x: &mut X<N>, u: &Inputs<N>, dt: f64) -> V3<N> {
    let k1 = derivative(p, x, u);
    let k2 = derivative(p, &axpy(x, &k1, 0.5 * dt), u);
    let k3 = derivative(p, &axpy(x, &k2, 0.5 * dt), u);
    let k4 = derivative(p, &axpy(x, &k3, dt), u);
    let h = dt / 6.0;
    each17!(i => x[i] = x[i] + (k1[i] + k2[i] * 2.0 + k3[i] * 2.0 + k4[i]) * h);
    // |q| as nalgebra takes it over (i, j, k, w): (i² + k²) + (j² + w²); then q / |q|.
    let (w, i, j, k) = (x[6], x[7], x[8], x[9]);
    let n = (L::splat(0.0) + ((i * i + k * k) + (j * j + w * w))).sqrt();
    let (w, i, j, k) = (w / n, i / n, j / n, k / n);
    x[6] = w;
    x[7] = i;
    x[8] = j;
    x[9] = k;
    let r = unit_rotation(w, i, j, k);
    let v = [x[3], x[4], x[5]];
    let rotor = [x[13], x[14], x[15], x[16]];
    accel(p, &v, &r, &rotor, u).0
}

/// Rotor speed commands for a commanded (T, τ): the allocation within the rotor limits, roll
/// and pitch first ([`vehicle::Mixer::allocate`]), then Ω = √(T_n / c_T). None with ideal
/// actuators (the command then acts directly).
#[inline(always)]
pub fn rotor_commands<const N: usize>(p: &Params<N>, thrust: L<N>, torque: &V3<N>) -> [L<N>; 4] {
    if p.ideal_actuators {
        return [L::splat(0.0); 4];
    }
    let t = allocate_lanes(&p.allocation, thrust, torque);
    // Written out, not `array::map`: its closure is not always inlined into the vector
    // kernel (then called per step, compiled without the kernel's target features).
    let mut w = [L::splat(0.0); 4];
    for (w, t) in w.iter_mut().zip(t) {
        *w = (t / p.thrust_coefficient).sqrt();
    }
    w
}

/// One step with the (T, τ) command held: its rotor speed commands, then [`rk4`].
#[inline(always)]
pub fn step_commanded<const N: usize>(
    p: &Params<N>,
    x: &mut X<N>,
    u: &mut Inputs<N>,
    dt: f64,
) -> V3<N> {
    u.rotor_cmd = rotor_commands(p, u.thrust, &u.torque);
    rk4(p, x, u, dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, UnitQuaternion};

    fn m(r: &M3<1>) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| r[i][j].0[0])
    }

    #[test]
    fn rotation_matches_nalgebra() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1);
        let s = q.into_inner() * 1.3;
        let r = rotation(L([s.w]), L([s.i]), L([s.j]), L([s.k]));
        assert!((m(&r) - q.to_rotation_matrix().into_inner()).norm() < 1e-12);
        // The unit form is nalgebra's own, to the bit.
        let u = q.into_inner();
        let r = unit_rotation(L([u.w]), L([u.i]), L([u.j]), L([u.k]));
        assert_eq!(m(&r), q.to_rotation_matrix().into_inner());
    }
}
