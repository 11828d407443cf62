//! Quad-X control allocation: thesis eq. (3) for rotors at ±45°, in PX4's rotor order.
//!
//! Rotor positions in FRD (d = ℓ/√2): 1 front-right (+d, +d), 2 rear-left (−d, −d),
//! 3 front-left (+d, −d), 4 rear-right (−d, +d). Rotors 1 and 2 spin counter-clockwise seen
//! from above, so their reaction torque on the body is +k_m T_n about FRD z (down); 3 and 4
//! give −k_m T_n. A thrust T_n along −z_B at r_n gives torque r_n × (−T_n e3) = (−y_n T_n,
//! x_n T_n, 0), so
//!
//! ```text
//! [T ]   [  1   1   1   1 ] [T1]
//! [τx] = [ −d   d   d  −d ] [T2]
//! [τy]   [  d  −d   d  −d ] [T3]
//! [τz]   [  k   k  −k  −k ] [T4]
//! ```

use nalgebra::Vector3;

use crate::lanes::L;
use crate::Vehicle;

/// Thrust of each rotor [N], PX4 order.
pub type RotorThrusts = [f64; 4];

/// Allocation between (T, τ) and rotor thrusts for one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixer {
    /// Lever arm along body x and y, ℓ/√2 [m].
    pub d: f64,
    /// k_m [m].
    pub k: f64,
    /// Maximum thrust of one rotor [N].
    pub rotor_thrust_max: f64,
}

/// Rotor x, y positions in FRD in units of `d`, and the spin sign (+1 = CCW).
const GEOMETRY: [(f64, f64, f64); 4] = [
    (1.0, 1.0, 1.0),
    (-1.0, -1.0, 1.0),
    (1.0, -1.0, -1.0),
    (-1.0, 1.0, -1.0),
];

impl Mixer {
    pub fn new(v: &Vehicle) -> Self {
        Self {
            d: v.arm_m / std::f64::consts::SQRT_2,
            k: v.moment_constant_m,
            rotor_thrust_max: v.max_rotor_thrust_n(),
        }
    }

    /// Collective thrust and body torque from rotor thrusts (eq. 3, forward).
    #[inline]
    pub fn forward(&self, t: &RotorThrusts) -> (f64, Vector3<f64>) {
        let mut total = 0.0;
        let mut tau = Vector3::zeros();
        for (ti, (x, y, spin)) in t.iter().zip(GEOMETRY.iter()) {
            total += ti;
            tau.x -= y * self.d * ti;
            tau.y += x * self.d * ti;
            tau.z += spin * self.k * ti;
        }
        (total, tau)
    }

    /// Rotor thrusts for a wanted (T, τ) (eq. 3 inverted), each clipped to [0, T_max]:
    /// what is clipped is lost, from whichever axis it falls on. [`Self::allocate`] is what
    /// the plant uses; this plain inverse is kept for the identity it states.
    #[inline]
    pub fn inverse(&self, thrust: f64, tau: &Vector3<f64>) -> RotorThrusts {
        let a = thrust / 4.0;
        let bx = tau.x / (4.0 * self.d);
        let by = tau.y / (4.0 * self.d);
        let bz = tau.z / (4.0 * self.k);
        let mut out = [0.0; 4];
        for (o, (x, y, spin)) in out.iter_mut().zip(GEOMETRY.iter()) {
            let t = a - y * bx + x * by + spin * bz;
            *o = t.clamp(0.0, self.rotor_thrust_max);
        }
        out
    }

    /// Rotor thrusts for a wanted (T, τ) within the rotors' [0, T_max], with PX4's priorities
    /// when they do not fit (the multirotor mixer's desaturation, `MultirotorMixer` /
    /// `ControlAllocationSequentialDesaturation`, airmode off): roll and pitch first — the
    /// collective is moved up or down to make room for them, and only if their spread alone
    /// exceeds the rotors' range are they scaled down — then the collective within what is
    /// left, then yaw, scaled down to what fits. Inside the limits this is eq. (3) inverted
    /// exactly ([`Self::inverse`]).
    ///
    /// Why: a plain clip takes the lost thrust from whichever axis it falls on. Near full
    /// collective (a strong wind, a steep tilt) the roll/pitch torque that stops a rotation
    /// was clipped away, the vehicle kept turning past its setpoint and flipped (issue 9's
    /// sliding-mode losses in 7-10 m/s winds): attitude is what keeps a multirotor in the air,
    /// the collective is given up first.
    #[inline]
    pub fn allocate(&self, thrust: f64, tau: &Vector3<f64>) -> RotorThrusts {
        let one = |v: f64| L([v]);
        allocate_lanes(
            &Allocation {
                arm: one(self.d),
                moment: one(self.k),
                rotor_thrust_max: one(self.rotor_thrust_max),
            },
            one(thrust),
            &[one(tau.x), one(tau.y), one(tau.z)],
        )
        .map(|t| t.0[0])
    }
}

/// What the allocation needs of N vehicles: [`Mixer`]'s lever arm, moment constant and rotor
/// thrust limit, lane by lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation<const N: usize> {
    pub arm: L<N>,
    pub moment: L<N>,
    pub rotor_thrust_max: L<N>,
}

/// [`Mixer::allocate`] for N vehicles at once (lane n of the result is vehicle n's rotor
/// thrusts): every branch of the scalar form is taken lane by lane, as a selection between
/// both sides, so each lane is what [`Mixer::allocate`] gives that vehicle alone.
#[inline(always)]
pub fn allocate_lanes<const N: usize>(
    m: &Allocation<N>,
    thrust: L<N>,
    tau: &[L<N>; 3],
) -> [L<N>; 4] {
    let t_max = m.rotor_thrust_max;
    let bx = tau[0] / (m.arm * 4.0);
    let by = tau[1] / (m.arm * 4.0);
    let bz = tau[2] / (m.moment * 4.0);
    let mut rp = [L::splat(0.0); 4];
    let mut yw = [L::splat(0.0); 4];
    for ((r, w), (x, y, spin)) in rp.iter_mut().zip(yw.iter_mut()).zip(GEOMETRY.iter()) {
        *r = bx * -y + by * *x;
        *w = bz * *spin;
    }
    // Roll and pitch: scale down only if their spread exceeds the rotors' range.
    let (lo, hi) = min_max(&rp);
    let spread = hi - lo;
    let k = t_max / spread;
    for r in rp.iter_mut() {
        *r = (*r * k).if_gt(spread, t_max, *r);
    }
    let (lo, hi) = min_max(&rp);
    // The collective per rotor, moved into the range roll and pitch leave: [−lo, t_max − hi].
    // (max/min, not clamp: after the scaling the bounds may cross by a rounding error.)
    let a = (thrust / 4.0).max(-lo).min(t_max - hi);
    // Yaw: the largest share k ∈ [0, 1] of it that keeps every rotor in range.
    let zero = L::splat(0.0);
    let mut k = L::splat(1.0);
    for (r, w) in rp.iter().zip(yw.iter()) {
        let base = a + *r;
        let down = k.min(base / -*w).if_gt(zero, *w, k);
        k = k.min((t_max - base) / *w).if_gt(*w, zero, down);
    }
    let k = k.max(zero);
    let mut out = [zero; 4];
    for (o, (r, w)) in out.iter_mut().zip(rp.iter().zip(yw.iter())) {
        *o = (a + *r + *w * k).clamp(zero, t_max);
    }
    out
}

fn min_max<const N: usize>(v: &[L<N>; 4]) -> (L<N>, L<N>) {
    v.iter().fold(
        (L::splat(f64::INFINITY), L::splat(f64::NEG_INFINITY)),
        |(lo, hi), x| (lo.min(*x), hi.max(*x)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iris() -> Vehicle {
        Vehicle::from_toml_str(include_str!("../../configs/vehicles/iris.toml")).unwrap()
    }

    #[test]
    fn inverse_then_forward_is_identity_inside_limits() {
        let m = Mixer::new(&iris());
        let tau = Vector3::new(0.1, -0.2, 0.05);
        let t = m.inverse(15.0, &tau);
        let (total, back) = m.forward(&t);
        assert!((total - 15.0).abs() < 1e-12);
        assert!((back - tau).norm() < 1e-12);
    }

    #[test]
    fn front_right_rotor_rolls_left_and_pitches_up() {
        let m = Mixer::new(&iris());
        let (_, tau) = m.forward(&[1.0, 0.0, 0.0, 0.0]);
        assert!(
            tau.x < 0.0,
            "right rotor lifting rolls left (negative roll)"
        );
        assert!(
            tau.y > 0.0,
            "front rotor lifting pitches nose up (positive pitch in FRD)"
        );
        assert!(
            tau.z > 0.0,
            "CCW rotor pushes the body clockwise seen from above (+z FRD)"
        );
    }

    #[test]
    fn allocation_is_the_inverse_inside_limits() {
        let m = Mixer::new(&iris());
        let tau = Vector3::new(0.1, -0.2, 0.05);
        let (a, b) = (m.allocate(15.0, &tau), m.inverse(15.0, &tau));
        assert!(
            a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() < 1e-12),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn allocation_keeps_roll_and_pitch_before_collective_and_yaw() {
        let m = Mixer::new(&iris());
        let t_max = 4.0 * m.rotor_thrust_max;
        // Near full collective with a roll torque the clip would cut: the roll torque stays,
        // the collective is what gives way.
        let tau = Vector3::new(0.8, 0.0, 0.0);
        let (t_clip, tau_clip) = m.forward(&m.inverse(0.98 * t_max, &tau));
        let (t_alloc, tau_alloc) = m.forward(&m.allocate(0.98 * t_max, &tau));
        assert!(
            tau_clip.x < 0.6 * tau.x,
            "the plain clip loses roll: {tau_clip}"
        );
        assert!((tau_alloc.x - tau.x).abs() < 1e-9, "roll kept: {tau_alloc}");
        assert!(
            t_alloc < t_clip,
            "the collective gives way: {t_alloc} vs {t_clip}"
        );
        // Yaw is what is scaled when roll/pitch and the collective fill the range.
        let tau = Vector3::new(0.8, 0.0, 0.5);
        let (_, tau_alloc) = m.forward(&m.allocate(0.98 * t_max, &tau));
        assert!((tau_alloc.x - tau.x).abs() < 1e-9);
        assert!(
            tau_alloc.z < tau.z && tau_alloc.z >= 0.0,
            "yaw scaled: {tau_alloc}"
        );
        // A roll/pitch demand beyond the rotors' range is scaled with its direction kept.
        let tau = Vector3::new(50.0, -25.0, 0.0);
        let t = m.allocate(0.5 * t_max, &tau);
        assert!(t.iter().all(|x| (0.0..=m.rotor_thrust_max).contains(x)));
        let (_, back) = m.forward(&t);
        assert!(
            (back.x / back.y - tau.x / tau.y).abs() < 1e-9,
            "direction kept: {back}"
        );
    }

    #[test]
    fn saturates() {
        let m = Mixer::new(&iris());
        let t = m.inverse(1000.0, &Vector3::zeros());
        assert!(t.iter().all(|x| (*x - m.rotor_thrust_max).abs() < 1e-12));
        let t = m.allocate(1000.0, &Vector3::zeros());
        assert!(t.iter().all(|x| (*x - m.rotor_thrust_max).abs() < 1e-12));
    }
}
