//! Wind: a constant mean plus Dryden turbulence, MIL-F-8785C low-altitude forms, seeded.
//!
//! Low altitude (h < 1000 ft), with h in feet and W20 the wind speed at 20 ft:
//! - σ_w = 0.1 W20, σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4
//! - L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2   (lengths in ft)
//!
//! Shaping filters (V = airspeed through the frozen turbulence field):
//! - H_u(s) = σ_u √(2L_u/(πV)) / (1 + (L_u/V) s)
//! - H_v(s) = σ_v √(L_v/(πV)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²   (H_w likewise with L_w)
//!
//! |H(jω)|² is the one-sided spectrum, ∫₀^∞ |H|² dω = σ², so the filters are driven by white
//! noise of two-sided intensity π; discretised at step dt that is N(0, π/dt) samples. The
//! first-order filter is discretised exactly; the second-order ones by their exact
//! zero-order-hold transition for a repeated pole. The model is specified for 10 ft ≤ h ≤ 1000 ft:
//! below 10 ft, h is held at 10 ft (the vehicle still hovers in the lowest layer).
//!
//! Axes: u is along the mean wind (or north when it is calm), v across it, w vertical (down).
//! V is the mean wind speed (frozen turbulence carried past a vehicle that holds station),
//! at least `min_airspeed_m_s`.

use nalgebra::{Matrix2, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

const FT: f64 = 0.3048;
const KT: f64 = 0.514_444;

/// Turbulence intensities and scale lengths, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrydenParams {
    /// σ_u, σ_v, σ_w [m/s].
    pub sigma: [f64; 3],
    /// L_u, L_v, L_w [m].
    pub length: [f64; 3],
}

impl DrydenParams {
    /// MIL-F-8785C low-altitude intensities and scales at altitude `h_m` for W20 in knots.
    pub fn low_altitude(h_m: f64, w20_kt: f64) -> Self {
        let h = (h_m / FT).clamp(10.0, 1000.0);
        let sw = 0.1 * w20_kt * KT;
        let base = 0.177 + 0.000823 * h;
        let su = sw / base.powf(0.4);
        let lu = h / base.powf(1.2) * FT;
        let lw = h * FT;
        Self {
            sigma: [su, su, sw],
            length: [lu, lu, lw],
        }
    }
}

/// The Dryden gust generator: one first-order (u) and two second-order (v, w) filters.
#[derive(Debug, Clone)]
pub struct Dryden {
    rng: Pcg64Mcg,
    u: f64,
    v: Vector2<f64>,
    w: Vector2<f64>,
}

impl Dryden {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Pcg64Mcg::seed_from_u64(seed),
            u: 0.0,
            v: Vector2::zeros(),
            w: Vector2::zeros(),
        }
    }

    /// Advance by `dt` and return the gust (u, v, w) [m/s] in the wind axes.
    pub fn step(&mut self, p: &DrydenParams, airspeed: f64, dt: f64) -> [f64; 3] {
        self.step_with(&DrydenFilters::new(p, airspeed, dt))
    }

    /// Advance one step of the filters `f` ([`DrydenFilters::new`]): what [`Dryden::step`]
    /// does, its coefficients computed once (three `exp` and seven square roots a step saved;
    /// the same arithmetic in the same order, so the same gusts to the bit).
    #[inline]
    pub fn step_with(&mut self, f: &DrydenFilters) -> [f64; 3] {
        let n: [f64; 3] = [
            StandardNormal.sample(&mut self.rng),
            StandardNormal.sample(&mut self.rng),
            StandardNormal.sample(&mut self.rng),
        ];
        self.u = f.u_phi * self.u + f.u_gain * n[0];
        let v_out = f.v.step(&mut self.v, n[1]);
        let w_out = f.w.step(&mut self.w, n[2]);
        [self.u, v_out, w_out]
    }
}

/// The shaping filters' discrete coefficients for one set of intensities and scales, one
/// airspeed and one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrydenFilters {
    /// u: x' = -(V/L) x + σ √(2V/(πL)) · w(t), discretised exactly: x ← φ x + σ √(1−φ²) n.
    u_phi: f64,
    u_gain: f64,
    v: SecondOrder,
    w: SecondOrder,
}

impl DrydenFilters {
    pub fn new(p: &DrydenParams, airspeed: f64, dt: f64) -> Self {
        let a = airspeed / p.length[0];
        let phi = (-a * dt).exp();
        Self {
            u_phi: phi,
            u_gain: p.sigma[0] * (1.0 - phi * phi).sqrt(),
            v: SecondOrder::new(p.sigma[1], p.length[1], airspeed, dt),
            w: SecondOrder::new(p.sigma[2], p.length[2], airspeed, dt),
        }
    }
}

/// H(s) = K (1 + √3 T s)/(1 + T s)², T = L/V, K = σ √(L/(πV)), as x' = A x + B w with
/// A = [[0, 1], [−1/T², −2/T]], B = [0, 1], y = (K/T²) (x₁ + √3 T x₂), and white noise
/// w of two-sided intensity π. The noise is applied as an exactly-integrated constant
/// over the step (zero-order hold of N(0, π/dt)): at dt ≪ T the output variance is σ².
#[derive(Debug, Clone, Copy, PartialEq)]
struct SecondOrder {
    /// Transition for the repeated pole at −λ, λ = 1/T.
    phi: Matrix2<f64>,
    /// Input integral ∫₀^dt e^{Aτ} B dτ for B = [0, 1].
    g: Vector2<f64>,
    /// √(π/dt): a standard normal sample to the held noise's level.
    noise: f64,
    /// K λ² and √3 T of the output.
    out: f64,
    lead: f64,
}

impl SecondOrder {
    fn new(sigma: f64, length: f64, airspeed: f64, dt: f64) -> Self {
        let t = length / airspeed;
        let lam = 1.0 / t;
        let e = (-lam * dt).exp();
        let k = sigma * (length / (std::f64::consts::PI * airspeed)).sqrt();
        Self {
            phi: Matrix2::new(
                e * (1.0 + lam * dt),
                e * dt,
                -lam * lam * e * dt,
                e * (1.0 - lam * dt),
            ),
            g: Vector2::new((1.0 - e * (1.0 + lam * dt)) / (lam * lam), dt * e),
            noise: (std::f64::consts::PI / dt).sqrt(),
            out: k * lam * lam,
            lead: 3f64.sqrt() * t,
        }
    }

    #[inline]
    fn step(&self, x: &mut Vector2<f64>, n: f64) -> f64 {
        let w = n * self.noise;
        *x = self.phi * *x + self.g * w;
        self.out * (x[0] + self.lead * x[1])
    }
}

/// Wind as configured in a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WindConfig {
    /// Mean wind velocity in NED [m/s] (the direction the air moves towards).
    #[serde(default)]
    pub mean_ned_m_s: [f64; 3],
    /// Dryden light/moderate/severe is set by the wind speed at 20 ft, W20 [kt]; 0 = none.
    #[serde(default)]
    pub turbulence_w20_kt: f64,
    /// Seed of the turbulence generator.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Lowest airspeed used to advect the frozen turbulence field [m/s].
    #[serde(default = "default_min_airspeed")]
    pub min_airspeed_m_s: f64,
}

fn default_seed() -> u64 {
    1
}
fn default_min_airspeed() -> f64 {
    1.0
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            mean_ned_m_s: [0.0; 3],
            turbulence_w20_kt: 0.0,
            seed: default_seed(),
            min_airspeed_m_s: default_min_airspeed(),
        }
    }
}

impl WindConfig {
    pub fn validate(&self) -> Result<(), vehicle::FieldError> {
        use vehicle::validate::*;
        finite3("mean_ned_m_s", self.mean_ned_m_s)?;
        in_range("turbulence_w20_kt", self.turbulence_w20_kt, 0.0, 100.0)?;
        positive_up_to("min_airspeed_m_s", self.min_airspeed_m_s, 100.0)?;
        if Vector3::from(self.mean_ned_m_s).norm() > 50.0 {
            return Err(vehicle::FieldError::new(
                "mean_ned_m_s",
                "mean wind above 50 m/s",
            ));
        }
        Ok(())
    }
}

/// The wind at the vehicle: mean plus turbulence, advanced once per plant step.
#[derive(Debug, Clone)]
pub struct Wind {
    cfg: WindConfig,
    dryden: Dryden,
    /// Unit vectors of the u and v gust axes in NED.
    axis_u: Vector3<f64>,
    axis_v: Vector3<f64>,
    airspeed: f64,
    current: Vector3<f64>,
    /// The altitude and step the filters were computed for (recomputed when the altitude
    /// moves by more than [`PARAMS_REFRESH_M`] or the step changes).
    filters: Option<(f64, f64, DrydenFilters)>,
}

/// Altitude change that triggers a recomputation of the Dryden intensities and scales [m].
pub const PARAMS_REFRESH_M: f64 = 0.05;

impl Wind {
    pub fn new(cfg: WindConfig) -> Self {
        let mean = Vector3::from(cfg.mean_ned_m_s);
        let horiz = Vector3::new(mean.x, mean.y, 0.0);
        let axis_u = if horiz.norm() > 1e-9 {
            horiz.normalize()
        } else {
            Vector3::x()
        };
        let axis_v = Vector3::z().cross(&axis_u);
        Self {
            dryden: Dryden::new(cfg.seed),
            axis_u,
            axis_v,
            airspeed: mean.norm().max(cfg.min_airspeed_m_s),
            current: mean,
            filters: None,
            cfg,
        }
    }

    /// A calm air mass.
    pub fn calm() -> Self {
        Self::new(WindConfig::default())
    }

    /// Advance by `dt` at altitude `altitude_m` (= −z) and return the wind velocity (NED).
    #[inline]
    pub fn step(&mut self, altitude_m: f64, dt: f64) -> Vector3<f64> {
        let mean = Vector3::from(self.cfg.mean_ned_m_s);
        if self.cfg.turbulence_w20_kt <= 0.0 {
            self.current = mean;
            return mean;
        }
        let fresh = matches!(self.filters,
            Some((h, at, _)) if (h - altitude_m).abs() <= PARAMS_REFRESH_M && at == dt);
        let filters = match &mut self.filters {
            // Taken where they are (not copied out: ~20 coefficients a step).
            Some((_, _, f)) if fresh => &*f,
            slot => {
                let p = DrydenParams::low_altitude(altitude_m, self.cfg.turbulence_w20_kt);
                &slot
                    .insert((altitude_m, dt, DrydenFilters::new(&p, self.airspeed, dt)))
                    .2
            }
        };
        let g = self.dryden.step_with(filters);
        self.current = mean + self.axis_u * g[0] + self.axis_v * g[1] + Vector3::z() * g[2];
        self.current
    }

    pub fn current(&self) -> Vector3<f64> {
        self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn std_of(xs: &[f64]) -> f64 {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
    }

    #[test]
    fn gust_standard_deviation_matches_request() {
        // 2 h of gusts at 1 kHz, light turbulence (W20 = 15 kt) at 2 m, 4 m/s mean wind.
        let p = DrydenParams::low_altitude(2.0, 15.0);
        let mut d = Dryden::new(7);
        let n = 7_200_000;
        let (mut u, mut v, mut w) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for _ in 0..n {
            let g = d.step(&p, 4.0, 1e-3);
            u.push(g[0]);
            v.push(g[1]);
            w.push(g[2]);
        }
        for (name, xs, want) in [
            ("u", &u, p.sigma[0]),
            ("v", &v, p.sigma[1]),
            ("w", &w, p.sigma[2]),
        ] {
            let got = std_of(xs);
            assert!(
                (got / want - 1.0).abs() < 0.15,
                "σ_{name}: got {got:.4} want {want:.4}"
            );
        }
    }

    #[test]
    fn low_altitude_formulas() {
        // At 10 ft (the floor) with W20 = 15 kt: σ_w = 1.5 kt; σ_u = σ_w / 0.18523^0.4.
        let p = DrydenParams::low_altitude(0.5, 15.0);
        let sw = 1.5 * KT;
        assert!((p.sigma[2] - sw).abs() < 1e-12);
        assert!((p.sigma[0] - sw / (0.177f64 + 0.00823).powf(0.4)).abs() < 1e-12);
        assert!((p.length[2] - 10.0 * FT).abs() < 1e-12);
    }

    #[test]
    fn calm_is_exactly_the_mean() {
        let mut w = Wind::new(WindConfig {
            mean_ned_m_s: [4.0, 0.0, 0.0],
            ..Default::default()
        });
        assert_eq!(w.step(2.0, 1e-3), Vector3::new(4.0, 0.0, 0.0));
    }

    #[test]
    fn seeded_is_repeatable() {
        let cfg = WindConfig {
            mean_ned_m_s: [4.0, 0.0, 0.0],
            turbulence_w20_kt: 15.0,
            seed: 3,
            ..Default::default()
        };
        let (mut a, mut b) = (Wind::new(cfg), Wind::new(cfg));
        for _ in 0..100 {
            assert_eq!(a.step(2.0, 1e-3), b.step(2.0, 1e-3));
        }
    }
}
