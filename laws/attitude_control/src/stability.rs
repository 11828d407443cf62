//! How large the cross-term weight c of eq. (62) may be, from a linear model of the loop it
//! closes with the rate loop and the motors.
//!
//! The cross term c (T_d/m) S(r3) z2 turns the outer loop's error z2 (z2 of BS, s of SM) into
//! a rotation of the thrust axis towards it. With ideal rates it only exchanges energy
//! between z2 and z3 (that is what cancels the coupling in V̇3, thesis eq. 62 with ρ = 1/c);
//! through the rate loop and the motor lag it is a loop like any other, and its gain is
//! c (T_d/m)². Per horizontal axis, small angles, e = the tilt not following r3d, ε = ω − ω_d
//! (z4), β = ε̇:
//!
//! ```text
//! ż2 = −p z2 − n e                       (the law's own pole p; n = T_d/m)
//! ė  = c n z2 − k3 e + ε                 (eq. 62)
//! ε̇  = β
//! τ β̇ = −e − k4 ε − β                    (eq. 69 through a first-order motor lag τ)
//! ```
//!
//! [`critical_weight`] is the c at which this loop loses stability. It falls as 1/n²: a
//! weight fine at hover is not at full thrust, which is why the outer loop limits T_d to
//! what the rotors make (`position_control::laws::limit_thrust`) — with an unlimited T_d
//! the loop gain grew with the error itself. The shipped weight must stay below half the
//! critical weight at n_max = T_max/m̂ with the slower motor time constant
//! ([`weight_bound`]); a flight's set-up (`flight::scenario`) refuses one that does not.

use nalgebra::SMatrix;

/// The linear loop of the module docs: one horizontal axis about hover, small angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossLoop {
    /// The outer law, linearised: u = kz z1 + kv ż1 [1/s², 1/s] ...
    pub kz: f64,
    pub kv: f64,
    /// ... and the error it hands the cross term, z2 = sz z1 + ż1 [1/s].
    pub sz: f64,
    /// n = T_d/m [m/s²].
    pub n: f64,
    /// k3 of eq. (62) [1/s].
    pub k3: f64,
    /// k4 of eq. (69) [1/s].
    pub k4: f64,
    /// Motor time constant [s].
    pub tau_s: f64,
    /// Cut-off of the low-pass on dω_d/dt in eq. (69) [Hz]; 0 leaves the term out.
    pub omega_d_dot_lp_hz: f64,
}

impl CrossLoop {
    /// The state matrix for weight `c`. State x = (z1, ż1, θ, ω, α, f): tilt θ (the thrust
    /// axis's horizontal part), body rate ω, angular acceleration α (after the motor lag),
    /// f the low-passed dω_d/dt. p̈ = −n θ; θ_d = u/n; θ̇_d from p̈ (the state's acceleration,
    /// as the laws compute ṙ3d); ω_d = θ̇_d − k3 (θ − θ_d) + c n z2 (eq. 62);
    /// α_c = −k4 (ω − ω_d) + f − (θ − θ_d) (eq. 69); τ α̇ = α_c − α.
    pub fn matrix(&self, c: f64) -> SMatrix<f64, 6, 6> {
        let n = self.n;
        // Rows of ẋ that do not depend on α_c: ż1 = ż1, z̈1 = −n θ, θ̇ = ω, ω̇ = α.
        // θ_d = (kz z1 + kv ż1)/n, θ̇_d = (kz ż1 − kv n θ)/n.
        let theta_d = [self.kz / n, self.kv / n, 0.0, 0.0, 0.0, 0.0];
        let theta_d_dot = [0.0, self.kz / n, -self.kv, 0.0, 0.0, 0.0];
        let mut e = [0.0; 6];
        let mut omega_d = [0.0; 6];
        for i in 0..6 {
            e[i] = if i == 2 { 1.0 } else { 0.0 } - theta_d[i];
            omega_d[i] = theta_d_dot[i] - self.k3 * e[i];
        }
        omega_d[0] += c * n * self.sz;
        omega_d[1] += c * n;
        // dω_d/dt = ω_d · ẋ, and ẋ's first four rows are known: (ż1, −nθ, ω, α).
        let mut omega_d_dot = [0.0; 6];
        omega_d_dot[1] += omega_d[0];
        omega_d_dot[2] += -n * omega_d[1];
        omega_d_dot[3] += omega_d[2];
        omega_d_dot[4] += omega_d[3];
        let mut a = SMatrix::<f64, 6, 6>::zeros();
        a[(0, 1)] = 1.0;
        a[(1, 2)] = -n;
        a[(2, 3)] = 1.0;
        a[(3, 4)] = 1.0;
        let wlp = 2.0 * std::f64::consts::PI * self.omega_d_dot_lp_hz;
        for i in 0..6 {
            let w = if i == 3 { 1.0 } else { 0.0 };
            let f = if i == 5 { 1.0 } else { 0.0 };
            let alpha = if i == 4 { 1.0 } else { 0.0 };
            let alpha_c = -self.k4 * (w - omega_d[i]) + f - e[i];
            a[(4, i)] = (alpha_c - alpha) / self.tau_s;
            a[(5, i)] = if wlp > 0.0 {
                wlp * (omega_d_dot[i] - f)
            } else {
                0.0
            };
        }
        if wlp == 0.0 {
            a[(5, 5)] = -1.0;
        }
        a
    }

    /// All eigenvalues in the open left half plane with weight `c`.
    pub fn is_stable(&self, c: f64) -> bool {
        self.matrix(c)
            .complex_eigenvalues()
            .iter()
            .all(|l| l.re < 0.0)
    }
}

/// The weight c at which [`CrossLoop`] loses stability (bisection on [0, 100]; 100 if it
/// never does, 0 if it is unstable even without the cross term).
pub fn critical_weight(l: &CrossLoop) -> f64 {
    if !l.is_stable(0.0) {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0_f64, 100.0_f64);
    if l.is_stable(hi) {
        return hi;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if l.is_stable(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The largest weight the design allows for this loop: half its [`critical_weight`]. Give
/// it the most thrust the outer loop may ask for (n = T_max/m̂, which the outer loop's thrust
/// limit makes a bound) and the slower motor time constant.
pub fn weight_bound(l: &CrossLoop) -> f64 {
    0.5 * critical_weight(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sm(n: f64) -> CrossLoop {
        // SM, λ = μ = 5: u = λ ż1 + μ (λ z1 + ż1).
        CrossLoop {
            kz: 25.0,
            kv: 10.0,
            sz: 5.0,
            n,
            k3: 7.0,
            k4: 25.0,
            tau_s: 0.025,
            omega_d_dot_lp_hz: 20.0,
        }
    }

    #[test]
    fn the_critical_weight_falls_with_thrust_and_motor_lag() {
        for n in [9.81, 14.0, 18.4, 23.0] {
            for tau in [0.0125, 0.025, 0.05] {
                let l = CrossLoop {
                    tau_s: tau,
                    ..sm(n)
                };
                let c = critical_weight(&l);
                let bs = critical_weight(&CrossLoop {
                    kz: 7.0,
                    kv: 7.0,
                    sz: 1.0,
                    ..l
                });
                eprintln!(
                    "n {n:5.2} tau {tau}: SM c_crit {c:.3} (c n^2 {:.0}), BS {bs:.3}",
                    c * n * n
                );
            }
        }
        let hover = critical_weight(&sm(9.81));
        let full = critical_weight(&sm(18.4));
        let slow = critical_weight(&CrossLoop {
            tau_s: 0.05,
            ..sm(9.81)
        });
        assert!(hover > 0.0 && hover < 100.0, "{hover}");
        assert!(full < hover && slow < hover, "{hover} {full} {slow}");
        let l = sm(9.81);
        assert!(l.is_stable(0.99 * hover) && !l.is_stable(1.01 * hover));
    }
}
