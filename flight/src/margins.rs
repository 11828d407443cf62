//! Stability margins of a law's gains, from the closed loop that flies them: the law's linear
//! map about hover ([`position_control::linear`]), the inner loop of eqs. (62) and (69) with
//! its dω_d/dt first difference and low-pass, the rotors' first-order lag and the plant —
//! sampled as the flight samples it (plant step dt; the law every `n_pos` steps and the inner
//! loop every `n_att`, both on the state at the step's start, their commands held over it:
//! `flight::schedule`).
//!
//! Per axis (x and y are the same loop: the laws share their gains, the inertia cancels) the
//! model is linear and periodic over L = lcm(n_pos, n_att) steps; its monodromy matrix M (the
//! product of the L step maps) decides stability: every eigenvalue inside the unit circle.
//! The rightmost pole is s = ln λ / (L dt) of the eigenvalue λ of largest modulus.
//!
//! The margins are taken where every outer path crosses one scalar, the specific force the
//! rotors make: p̈ = −k g θ (horizontal), δp̈_z = −k δ(T/m) (vertical). The gain margins are
//! the k > 1 and k < 1 nearest 1 at which the loop loses stability (an integral law loses it
//! at low gain too), the phase margin the least φ for which k = e^{−jφ} does — for a
//! continuous, single-rate loop exactly the Nyquist margins; here their multirate kin. k is
//! what a wrong mass or thrust estimate scales, so a gain margin of 2 is a thrust estimate
//! wrong by 2× in either direction before the loop is lost.

use nalgebra::{Complex, ComplexField, DMatrix, DVector};
use position_control::linear::{Axis, LinearLaw};

type C = Complex<f64>;

/// The scalars the model is built in: real for the gain margins, complex for the phase.
pub trait Field: ComplexField<RealField = f64> + Copy {
    /// The eigenvalue of largest modulus (`None`: the decomposition did not converge).
    fn dominant(m: DMatrix<Self>) -> Option<C>;
}

impl Field for f64 {
    fn dominant(m: DMatrix<f64>) -> Option<C> {
        let s = nalgebra::Schur::try_new(m, 1e-12, 10_000)?;
        s.complex_eigenvalues()
            .iter()
            .copied()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()))
    }
}

impl Field for C {
    fn dominant(m: DMatrix<C>) -> Option<C> {
        let s = nalgebra::Schur::try_new(m, 1e-12, 10_000)?;
        s.eigenvalues()?
            .iter()
            .copied()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()))
    }
}

/// The inner loop (eqs. 62 and 69) as the model needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inner {
    pub k3: f64,
    pub k4: f64,
    /// The cross-term weight c of eq. (62).
    pub cross_term_weight: f64,
    /// The dω_d/dt low-pass cut-off [Hz]; 0: the term is left out.
    pub omega_d_dot_lp_hz: f64,
}

/// The plant about hover, one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisPlant {
    /// Horizontal: linear drag on the velocity [1/s] (4 Ω_h c_d/m with rotor drag; 0 without).
    pub drag_per_s: f64,
    /// The rotors' time constant [s]; `None`: ideal actuators (the command acts at once).
    pub tau_s: Option<f64>,
    /// What the commanded torque or thrust makes of itself: horizontal 1/k̂ (the believed
    /// thrust coefficient's error), vertical b = m̂/(k̂ m) (δ(T/m) per δ(T_d/m̂)).
    pub gain: f64,
    /// Horizontal: PX4's rate controller executes ω_d (eq. 69 is not flown). Without
    /// `rate_loop` the body rate follows ω_d at once: the plant is (z1, ż1, θ) with θ̇ = ω_d
    /// held.
    pub ideal_rates: bool,
    /// With `ideal_rates`: PX4's rate loop as identified ([`vehicle::Px4RateLoop::tilt`]):
    /// θ̇ = ω, ω̇ = (ω_d(t − d) − ω)/τ, the plant (z1, ż1, θ, ω) and the dead time as
    /// round(d/dt) plant steps of the held command (a delay line of that many states).
    pub rate_loop: Option<vehicle::RateAxis>,
}

impl AxisPlant {
    /// The identified rate loop's dead time in plant steps, and its time constant.
    fn rate_lag(&self, dt: f64) -> Option<(usize, f64)> {
        self.rate_loop
            .filter(|_| self.ideal_rates)
            .map(|r| ((r.delay_s / dt).round() as usize, r.tau_s))
    }
}

/// One axis's closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisLoop {
    pub axis: Axis,
    pub law: LinearLaw,
    pub inner: Inner,
    pub plant: AxisPlant,
    /// Plant step [s].
    pub dt: f64,
    pub n_pos: u64,
    pub n_att: u64,
}

/// The margins of one axis (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMargins {
    /// The loop as flown (k = 1) is stable.
    pub stable: bool,
    /// The least k > 1 that loses stability (`None`: none up to [`SCAN_MAX`]).
    pub gain_up: Option<f64>,
    /// The greatest k < 1 that loses stability, as its inverse 1/k (`None`: none down to
    /// 1/[`SCAN_MAX`]).
    pub gain_down: Option<f64>,
    /// The least phase lag at the edge that loses stability [deg] (`None`: none to 180°).
    pub phase_deg: Option<f64>,
    /// The rightmost closed-loop pole, continuous equivalent [1/s].
    pub pole: C,
}

impl AxisMargins {
    /// The gain margin: the smaller of the two directions (∞ if neither).
    pub fn gain(&self) -> f64 {
        self.gain_up
            .unwrap_or(f64::INFINITY)
            .min(self.gain_down.unwrap_or(f64::INFINITY))
    }
    /// The phase margin [deg] (∞ if none).
    pub fn phase(&self) -> f64 {
        self.phase_deg.unwrap_or(f64::INFINITY)
    }
}

/// The gain range the margins are looked for in (k up to this, down to its inverse).
pub const SCAN_MAX: f64 = 100.0;

/// Why a loop could not be evaluated.
#[derive(Debug, Clone, PartialEq)]
pub struct NotEvaluated(pub String);

impl AxisLoop {
    fn plant_states(&self) -> usize {
        if self.axis == Axis::Horizontal && self.plant.ideal_rates {
            return match self.plant.rate_lag(self.dt) {
                Some((n_d, _)) => 4 + n_d,
                None => 3,
            };
        }
        match (self.axis, self.plant.tau_s.is_some()) {
            (Axis::Horizontal, true) => 5,
            (Axis::Horizontal, false) => 4,
            (Axis::Vertical, true) => 3 + self.thrust_delay(),
            (Axis::Vertical, false) => 2 + self.thrust_delay(),
        }
    }

    /// Vertical, through PX4: the identified dead time in plant steps. The thrust travels in
    /// the message that carries the rates, so the link's and PX4's dead time delays it too;
    /// the rate loop's lag τ does not (PX4's rate controller is not in the thrust's path: the
    /// vehicle's motor lag is), so only d is kept — d includes the motors' own delay as the
    /// rates saw it, so the thrust's loop is modelled a little slower than it is.
    fn thrust_delay(&self) -> usize {
        match self.axis {
            Axis::Vertical => self.plant.rate_lag(self.dt).map_or(0, |(n_d, _)| n_d),
            Axis::Horizontal => 0,
        }
    }

    /// The plant's ZOH-discretised (Φ, Γ) over dt with k at the edge.
    fn plant_step<T: Field>(&self, k: T) -> (DMatrix<T>, DVector<T>) {
        let np = self.plant_states();
        let mut m = DMatrix::<T>::zeros(np + 1, np + 1);
        let one = T::one();
        let r = |v: f64| T::from_real(v);
        m[(0, 1)] = one;
        match self.axis {
            Axis::Horizontal if self.plant.ideal_rates => {
                m[(1, 1)] = r(-self.plant.drag_per_s);
                m[(1, 2)] = -k * r(vehicle::G);
                match self.plant.rate_lag(self.dt) {
                    // θ̇ = ω, ω̇ = (D_n − ω)/τ: the oldest of the delay line (held over the
                    // step: its own row is zero here), or the command itself without one.
                    Some((n_d, tau)) => {
                        m[(2, 3)] = one;
                        m[(3, 3)] = r(-1.0 / tau);
                        m[(3, if n_d > 0 { 3 + n_d } else { np })] = r(1.0 / tau);
                    }
                    None => m[(2, np)] = one,
                }
            }
            Axis::Horizontal => {
                m[(1, 1)] = r(-self.plant.drag_per_s);
                m[(1, 2)] = -k * r(vehicle::G);
                m[(2, 3)] = one;
                match self.plant.tau_s {
                    Some(tau) => {
                        m[(3, 4)] = one;
                        m[(4, 4)] = r(-1.0 / tau);
                        m[(4, np)] = r(self.plant.gain / tau);
                    }
                    None => m[(3, np)] = r(self.plant.gain),
                }
            }
            Axis::Vertical => {
                // The command, or the oldest of the delay line behind the plant's states.
                let n_d = self.thrust_delay();
                let src = |base: usize| if n_d > 0 { base + n_d - 1 } else { np };
                match self.plant.tau_s {
                    Some(tau) => {
                        m[(1, 2)] = -k;
                        m[(2, 2)] = r(-1.0 / tau);
                        m[(2, src(3))] = r(self.plant.gain / tau);
                    }
                    None => m[(1, src(2))] = -k * r(self.plant.gain),
                }
            }
        }
        let e = (m * r(self.dt)).exp();
        let mut phi = e.view((0, 0), (np, np)).into_owned();
        let mut gamma = e.view((0, np), (np, 1)).column(0).into_owned();
        let line = match self.axis {
            Axis::Horizontal => self.plant.rate_lag(self.dt).map(|(n_d, _)| (4, n_d)),
            Axis::Vertical => Some((np - self.thrust_delay(), self.thrust_delay())),
        };
        if let Some((first, n_d)) = line.filter(|(_, n)| *n > 0) {
            // The delay line steps: D_1 ← the held command, D_j ← D_{j−1}.
            for j in 0..n_d {
                let row = first + j;
                phi.row_mut(row).fill(T::zero());
                gamma[row] = T::zero();
                if j == 0 {
                    gamma[row] = one;
                } else {
                    phi[(row, row - 1)] = one;
                }
            }
        }
        (phi, gamma)
    }

    /// Indices: plant, law states, held law outputs, inner-loop states.
    fn layout(&self) -> (usize, usize, usize, usize) {
        let np = self.plant_states();
        let nq = self.law.states();
        let held = np + nq;
        let n = match self.axis {
            // θ_d, θ̇_d, χ; then ω_d of the last inner step, the low-passed dω_d/dt, α_c.
            Axis::Horizontal => held + 6,
            // δu_z.
            Axis::Vertical => held + 1,
        };
        (np, nq, held, n)
    }

    /// The monodromy matrix over one period with k at the edge.
    pub fn monodromy<T: Field>(&self, k: T) -> DMatrix<T> {
        let (np, nq, held, n) = self.layout();
        let r = |v: f64| T::from_real(v);
        let (phi, gamma) = self.plant_step(k);
        // y = (z1, ż1, z̈1) as rows over the state.
        let mut y = DMatrix::<T>::zeros(3, n);
        y[(0, 0)] = r(1.0);
        y[(1, 1)] = r(1.0);
        match self.axis {
            Axis::Horizontal => {
                y[(2, 2)] = -k * r(vehicle::G);
                y[(2, 1)] = r(-self.plant.drag_per_s);
            }
            Axis::Vertical => match (self.plant.tau_s, self.thrust_delay()) {
                (Some(_), _) => y[(2, 2)] = -k,
                (None, 0) => y[(2, held)] = -k * r(self.plant.gain),
                (None, n_d) => y[(2, 1 + n_d)] = -k * r(self.plant.gain),
            },
        }
        let cast = |m: &DMatrix<f64>| m.map(r);
        let (a, b, c, d) = (
            cast(&self.law.a),
            cast(&self.law.b),
            cast(&self.law.c),
            cast(&self.law.d),
        );
        // The position update: q⁺ = A q + B y and the outputs C q + D y, from the old state.
        let n_out = if self.axis == Axis::Horizontal { 3 } else { 1 };
        let mut pos = Rows::new(np..np + nq, n);
        pos.rows.extend(held..held + n_out);
        pos.m = DMatrix::<T>::zeros(nq + n_out, n);
        if nq > 0 {
            let mut q_rows = &b * &y;
            for i in 0..nq {
                for j in 0..nq {
                    q_rows[(i, np + j)] += a[(i, j)];
                }
            }
            pos.m.view_mut((0, 0), (nq, n)).copy_from(&q_rows);
        }
        let mut outs = &d * &y;
        for i in 0..3 {
            for j in 0..nq {
                outs[(i, np + j)] += c[(i, j)];
            }
        }
        pos.m
            .view_mut((nq, 0), (n_out, n))
            .copy_from(&outs.view((0, 0), (n_out, n)));
        // The inner-loop update (horizontal): e = θ − θ_d, ω_d = θ̇_d − k3 e + c χ,
        // f ← f + a ((ω_d − ω_d,prev)/dt_att − f), α_c = −e − k4 (ω − ω_d) + f.
        let mut att = Rows::new(0..0, n);
        let input = if self.axis == Axis::Horizontal {
            let g = self.inner;
            let (td, tdd, chi, prev, f, ac) =
                (held, held + 1, held + 2, held + 3, held + 4, held + 5);
            let dt_att = self.n_att as f64 * self.dt;
            let mut e = DVector::<T>::zeros(n);
            e[2] = r(1.0);
            e[td] = r(-1.0);
            let mut wd = e.map(|v| v * r(-g.k3));
            wd[tdd] += r(1.0);
            wd[chi] += r(g.cross_term_weight);
            let mut f_next = DVector::<T>::zeros(n);
            if g.omega_d_dot_lp_hz > 0.0 {
                let al = 1.0 - (-2.0 * std::f64::consts::PI * g.omega_d_dot_lp_hz * dt_att).exp();
                f_next = wd.map(|v| v * r(al / dt_att));
                f_next[prev] -= r(al / dt_att);
                f_next[f] += r(1.0 - al);
            }
            att.rows = vec![prev, f, ac];
            att.m = DMatrix::<T>::zeros(3, n);
            att.m.row_mut(0).copy_from(&wd.transpose());
            if self.plant.ideal_rates {
                // The held command is ω_d itself (the `prev` slot); f and α_c are not flown.
                prev
            } else {
                let mut w = DVector::<T>::zeros(n);
                w[3] = r(1.0);
                let ac_next = -&e - (w - &wd).map(|v| v * r(g.k4)) + &f_next;
                att.m.row_mut(1).copy_from(&f_next.transpose());
                att.m.row_mut(2).copy_from(&ac_next.transpose());
                ac
            }
        } else {
            held
        };
        // The plant step, its input held.
        let mut step = Rows::new(0..np, n);
        step.m.view_mut((0, 0), (np, np)).copy_from(&phi);
        for i in 0..np {
            step.m[(i, input)] = gamma[i];
        }
        // The period's steps: the plant after the loops due at each (each map the identity
        // but on its own rows, so applied row by row).
        let (n_pos, n_att) = (self.n_pos.max(1), self.n_att.max(1));
        let mut m = DMatrix::<T>::identity(n, n);
        for kk in 0..lcm(n_pos, n_att) {
            if kk % n_pos == 0 {
                pos.apply(&mut m);
            }
            if kk % n_att == 0 {
                att.apply(&mut m);
            }
            step.apply(&mut m);
        }
        m
    }

    /// The eigenvalue of largest modulus of the monodromy with k at the edge.
    pub fn dominant<T: Field>(&self, k: T) -> Result<C, NotEvaluated> {
        let m = self.monodromy(k);
        if m.iter().any(|v| !v.is_finite()) {
            return Err(NotEvaluated("the loop's matrix is not finite".into()));
        }
        T::dominant(without_zero_columns(m))
            .ok_or_else(|| NotEvaluated("its eigenvalues did not converge".into()))
    }

    fn period_s(&self) -> f64 {
        lcm(self.n_pos.max(1), self.n_att.max(1)) as f64 * self.dt
    }

    fn stable_at<T: Field>(&self, k: T) -> Result<bool, NotEvaluated> {
        Ok(inside(self.dominant(k)?))
    }

    /// Whether the loop is stable with a gain margin of at least `gain` both ways and a
    /// phase margin of at least `phase_deg`: stable at k = 1, at √G, G, 1/√G and 1/G and at
    /// e^{−jP} — the cheap test of the rule book (a loop that loses stability inside the band
    /// and regains it before its end would pass; the sweep's laws do not).
    pub fn meets(&self, gain: f64, phase_deg: f64) -> Result<bool, NotEvaluated> {
        Ok(self.stable()?
            && (gain <= 1.0 || self.meets_gain(gain)?)
            && (phase_deg <= 0.0 || self.meets_phase(phase_deg)?))
    }

    /// Whether the loop is stable at √G, G, 1/√G and 1/G (part of [`AxisLoop::meets`]).
    pub fn meets_gain(&self, gain: f64) -> Result<bool, NotEvaluated> {
        for k in [gain.sqrt(), gain] {
            if !self.stable_at(k)? || !self.stable_at(1.0 / k)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Whether the loop is stable at e^{−jP} (part of [`AxisLoop::meets`]).
    pub fn meets_phase(&self, phase_deg: f64) -> Result<bool, NotEvaluated> {
        self.stable_at(C::from_polar(1.0, -phase_deg.to_radians()))
    }

    /// The gain margins up and down (as in [`AxisMargins`]), for a loop stable at k = 1.
    pub fn gain_margins(&self) -> Result<(Option<f64>, Option<f64>), NotEvaluated> {
        Ok((
            self.edge(|x| x, 1.0, SCAN_MAX, true)?,
            self.edge(|x| 1.0 / x, 1.0, SCAN_MAX, true)?,
        ))
    }

    /// The rightmost pole (continuous equivalent) [1/s].
    pub fn pole(&self) -> Result<C, NotEvaluated> {
        Ok(self.pole_of(self.dominant(1.0)?))
    }

    /// The continuous equivalent s = ln λ / (L dt) of the monodromy's eigenvalue λ.
    fn pole_of(&self, l: C) -> C {
        l.ln() / C::new(self.period_s(), 0.0)
    }

    /// Whether the loop is stable as flown (k = 1).
    pub fn stable(&self) -> Result<bool, NotEvaluated> {
        self.stable_at(1.0)
    }

    /// The margins (module docs): a scan, then a bisection to 2% (1° of phase).
    pub fn margins(&self) -> Result<AxisMargins, NotEvaluated> {
        let mut m = self.phase_only()?;
        (m.gain_up, m.gain_down) = if m.stable {
            self.gain_margins()?
        } else {
            (Some(1.0), Some(1.0))
        };
        Ok(m)
    }

    /// The phase margin alone [deg] (`None`: none to 180°), for a loop stable at k = 1.
    pub fn phase_margin(&self) -> Result<Option<f64>, NotEvaluated> {
        self.edge(
            |deg: f64| C::from_polar(1.0, -deg.to_radians()),
            0.0,
            180.0,
            false,
        )
    }

    /// Stability, the rightmost pole and the phase margin, without the gain margins (the
    /// saturated loop's report).
    pub fn phase_only(&self) -> Result<AxisMargins, NotEvaluated> {
        let l = self.dominant(1.0)?;
        let stable = inside(l);
        Ok(AxisMargins {
            stable,
            gain_up: None,
            gain_down: None,
            phase_deg: if stable {
                self.phase_margin()?
            } else {
                Some(0.0)
            },
            pole: self.pole_of(l),
        })
    }

    /// The least x in (from, to] with the loop unstable at k(x), stable at `from`: a scan
    /// (6 geometric steps over the gains, 4 of 45° over the phase) then bisection to 2% (1°).
    fn edge<T: Field>(
        &self,
        k: impl Fn(f64) -> T,
        from: f64,
        to: f64,
        geometric: bool,
    ) -> Result<Option<f64>, NotEvaluated> {
        let steps: usize = if geometric { 6 } else { 4 };
        let tol = |hi: f64| if geometric { 0.02 * hi } else { 1.0 };
        let at = |i: usize| {
            let t = i as f64 / steps as f64;
            if geometric {
                from * (to / from).powf(t)
            } else {
                from + (to - from) * t
            }
        };
        let mut lo = from;
        for i in 1..=steps {
            let x = at(i);
            if !self.stable_at(k(x))? {
                let mut hi = x;
                while (hi - lo) > tol(hi) {
                    let mid = 0.5 * (lo + hi);
                    if self.stable_at(k(mid))? {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return Ok(Some(hi));
            }
            lo = x;
        }
        Ok(None)
    }
}

/// A map of the state that is the identity but on `rows`, which it sets to `m` times the
/// state.
struct Rows<T: Field> {
    rows: Vec<usize>,
    m: DMatrix<T>,
}

impl<T: Field> Rows<T> {
    fn new(rows: std::ops::Range<usize>, n: usize) -> Self {
        let len = rows.len();
        Self {
            rows: rows.collect(),
            m: DMatrix::zeros(len, n),
        }
    }

    /// x ← S x for every column x of `acc` (the product S · acc).
    fn apply(&self, acc: &mut DMatrix<T>) {
        if self.rows.is_empty() {
            return;
        }
        let new = &self.m * &*acc;
        for (i, &r) in self.rows.iter().enumerate() {
            acc.row_mut(r).copy_from(&new.row(i));
        }
    }
}

/// `m` without the states whose column is zero — a value the period overwrites before it
/// reads it (the held law outputs, α_c): with column j zero, m is block-triangular after a
/// permutation, and its eigenvalues are those of m without row and column j, and 0. The
/// dominant eigenvalue is unchanged (or 0 from the empty matrix); the decomposition is
/// smaller.
fn without_zero_columns<T: Field>(mut m: DMatrix<T>) -> DMatrix<T> {
    while let Some(j) = (0..m.ncols()).find(|&j| m.column(j).iter().all(|v| *v == T::zero())) {
        if m.ncols() == 1 {
            break;
        }
        m = m.remove_row(j).remove_column(j);
    }
    m
}

/// An eigenvalue of the monodromy inside the unit circle: a decaying mode.
fn inside(l: C) -> bool {
    l.norm() < 1.0 - 1e-12
}

fn lcm(a: u64, b: u64) -> u64 {
    fn gcd(a: u64, b: u64) -> u64 {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }
    a / gcd(a, b) * b
}
