//! Typed, validated gains of every position law.
//!
//! The defaults live in `configs/gains/position.toml` (embedded at build time and parsed
//! through the same validation as a user's file); Table I of the thesis and the sliding-mode
//! parameters of its Sec. V are in `reference/seed_gains.csv`. Every struct refuses unknown
//! keys, non-finite values and values outside its range, naming the field.

use serde::{Deserialize, Serialize};
use vehicle::validate::{in_range, positive_up_to};
use vehicle::FieldError;

use crate::LawKind;

/// PD, eq. (21) without the integral: u = k_P z1 + k_D ż1 + g e3 − p̈_d.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// k_P (k1 of Table I) [1/s²].
    pub kp: f64,
    /// k_D (k2 of Table I) [1/s].
    pub kd: f64,
}

/// PID, eqs. (21), (70)-(72).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub kd: f64,
    /// k_I [1/s³].
    pub ki: f64,
    /// Anti-windup: |k_I ∫z1| per axis is held below this [m/s²].
    pub integral_limit_m_s2: f64,
}

/// Backstepping, eqs. (36)-(54).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BsGains {
    /// k1 [1/s].
    pub k1: f64,
    /// k2 [1/s].
    pub k2: f64,
}

/// Integral backstepping: z2 = ż1 + k1 z1 + k_i ∫z1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IbsGains {
    pub k1: f64,
    pub k2: f64,
    /// k_i [1/s²].
    pub ki: f64,
    pub integral_limit_m_s2: f64,
}

/// Sliding mode with tanh, eqs. (82)-(90).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmGains {
    /// λ of the surface s = λ z1 + ż1 [1/s].
    pub lambda: f64,
    /// μ of the reaching law ṡ = −μ tanh(s) [m/s²].
    pub mu: f64,
}

/// Integral sliding mode: s = ż1 + λ z1 + k_i ∫z1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsmGains {
    pub lambda: f64,
    pub mu: f64,
    /// k_i [1/s²].
    pub ki: f64,
    pub integral_limit_m_s2: f64,
}

/// Super-twisting sliding mode on s = ż1 + λ z1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StsmGains {
    pub lambda: f64,
    /// k_α of k_α √|s| sgn(s) [m^½/s^{3/2}].
    pub k_alpha: f64,
    /// k_β of ν̇ = k_β sgn(s) [m/s³].
    pub k_beta: f64,
    /// |ν| is held below this [m/s²].
    pub integral_limit_m_s2: f64,
    /// Boundary layer φ on s: sgn(s) → s/φ inside |s| < φ; 0 = pure super-twisting [m/s].
    pub boundary_layer_m_s: f64,
}

/// Adaptive backstepping (outer loop only), estimating α = 1/m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AbsGains {
    pub k1: f64,
    pub k2: f64,
    /// Adaptation gain γ of α̂̇ = −γ z2ᵀ F [kg⁻² s² m⁻²].
    pub gamma: f64,
    /// The estimate of m is kept within [min, max] × the initial estimate.
    pub mass_min_ratio: f64,
    pub mass_max_ratio: f64,
}

/// PX4's multicopter position controller (mc_pos_control PositionControl), default gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CascadeGains {
    /// MPC_XY_P [1/s].
    pub xy_p: f64,
    /// MPC_Z_P [1/s].
    pub z_p: f64,
    /// MPC_XY_VEL_P_ACC [1/s].
    pub xy_vel_p: f64,
    /// MPC_XY_VEL_I_ACC [1/s²].
    pub xy_vel_i: f64,
    /// MPC_XY_VEL_D_ACC [-].
    pub xy_vel_d: f64,
    /// MPC_Z_VEL_P_ACC [1/s].
    pub z_vel_p: f64,
    /// MPC_Z_VEL_I_ACC [1/s²].
    pub z_vel_i: f64,
    /// MPC_Z_VEL_D_ACC [-].
    pub z_vel_d: f64,
    /// MPC_XY_VEL_MAX [m/s].
    pub xy_vel_max: f64,
    /// MPC_Z_VEL_MAX_UP [m/s].
    pub z_vel_max_up: f64,
    /// MPC_Z_VEL_MAX_DN [m/s].
    pub z_vel_max_dn: f64,
    /// MPC_TILTMAX_AIR [deg].
    pub tilt_max_deg: f64,
    /// MPC_THR_MIN as a fraction of the maximum thrust [-].
    pub thrust_min_ratio: f64,
    /// MPC_VELD_LP: low-pass of the velocity derivative [Hz].
    pub vel_deriv_lp_hz: f64,
}

/// The gains of one law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LawGains {
    Pd(PdGains),
    Pid(PidGains),
    Bs(BsGains),
    Ibs(IbsGains),
    Sm(SmGains),
    Abs(AbsGains),
    Ism(IsmGains),
    Stsm(StsmGains),
    Cascade(CascadeGains),
}

const K_MAX: f64 = 1000.0;
const LIM_MAX: f64 = 100.0;

fn lim(v: f64) -> Result<f64, FieldError> {
    positive_up_to("integral_limit_m_s2", v, LIM_MAX)
}

/// A law with a cross term, linearised about its reference (one axis, integrals and
/// estimates left out): u = kz z1 + kv ż1, and the error it hands the inner loop's cross term,
/// z2 = sz z1 + ż1. What `attitude_control::stability` needs to bound the cross-term weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearOuter {
    pub kz: f64,
    pub kv: f64,
    pub sz: f64,
}

impl LawGains {
    /// The linearisation of a law that hands the inner loop a cross term; `None` for the laws
    /// without one (PD, PID, CASCADE: eq. 81). SM's μ tanh(s) has slope μ at s = 0; STSM's
    /// k_α √|s| sgn(s) has none there, so its chord at |s| = 1 m/s (k_α), or k_α/√φ inside a
    /// boundary layer φ.
    pub fn linear_outer(&self) -> Option<LinearOuter> {
        let bs = |k1: f64, k2: f64| LinearOuter {
            kz: (k1 + k2) * k1,
            kv: k1 + k2,
            sz: k1,
        };
        let sm = |lambda: f64, mu: f64, ki: f64| LinearOuter {
            kz: mu * lambda + ki,
            kv: lambda + mu,
            sz: lambda,
        };
        match *self {
            LawGains::Pd(_) | LawGains::Pid(_) | LawGains::Cascade(_) => None,
            LawGains::Bs(g) => Some(bs(g.k1, g.k2)),
            LawGains::Abs(g) => Some(bs(g.k1, g.k2)),
            // u = (k1 + k2) z2 + (1 − k1² + k_i) z1 − …
            LawGains::Ibs(g) => {
                let mut l = bs(g.k1, g.k2);
                l.kz += 1.0 - g.k1 * g.k1 + g.ki;
                Some(l)
            }
            LawGains::Sm(g) => Some(sm(g.lambda, g.mu, 0.0)),
            LawGains::Ism(g) => Some(sm(g.lambda, g.mu, g.ki)),
            LawGains::Stsm(g) => {
                let slope = if g.boundary_layer_m_s > 0.0 {
                    g.k_alpha / g.boundary_layer_m_s.sqrt()
                } else {
                    g.k_alpha
                };
                Some(sm(g.lambda, slope, 0.0))
            }
        }
    }

    pub fn kind(&self) -> LawKind {
        match self {
            LawGains::Pd(_) => LawKind::Pd,
            LawGains::Pid(_) => LawKind::Pid,
            LawGains::Bs(_) => LawKind::Bs,
            LawGains::Ibs(_) => LawKind::Ibs,
            LawGains::Sm(_) => LawKind::Sm,
            LawGains::Abs(_) => LawKind::Abs,
            LawGains::Ism(_) => LawKind::Ism,
            LawGains::Stsm(_) => LawKind::Stsm,
            LawGains::Cascade(_) => LawKind::Cascade,
        }
    }

    /// Parse the gains of `kind` from a TOML table (unknown keys refused) and validate them.
    pub fn from_toml(kind: LawKind, table: toml::Table) -> Result<Self, FieldError> {
        let v = toml::Value::Table(table);
        fn parse<T: serde::de::DeserializeOwned>(v: toml::Value) -> Result<T, FieldError> {
            v.try_into()
                .map_err(|e: toml::de::Error| FieldError::new("", e.message().to_string()))
        }
        let g = match kind {
            LawKind::Pd => LawGains::Pd(parse(v)?),
            LawKind::Pid => LawGains::Pid(parse(v)?),
            LawKind::Bs => LawGains::Bs(parse(v)?),
            LawKind::Ibs => LawGains::Ibs(parse(v)?),
            LawKind::Sm => LawGains::Sm(parse(v)?),
            LawKind::Abs => LawGains::Abs(parse(v)?),
            LawKind::Ism => LawGains::Ism(parse(v)?),
            LawKind::Stsm => LawGains::Stsm(parse(v)?),
            LawKind::Cascade => LawGains::Cascade(parse(v)?),
        };
        g.validate()?;
        Ok(g)
    }

    /// The gains as a table, by the names of the gains file.
    pub fn to_table(&self) -> toml::Table {
        let v = match self {
            LawGains::Pd(g) => toml::Value::try_from(g),
            LawGains::Pid(g) => toml::Value::try_from(g),
            LawGains::Bs(g) => toml::Value::try_from(g),
            LawGains::Ibs(g) => toml::Value::try_from(g),
            LawGains::Sm(g) => toml::Value::try_from(g),
            LawGains::Abs(g) => toml::Value::try_from(g),
            LawGains::Ism(g) => toml::Value::try_from(g),
            LawGains::Stsm(g) => toml::Value::try_from(g),
            LawGains::Cascade(g) => toml::Value::try_from(g),
        };
        match v {
            Ok(toml::Value::Table(t)) => t,
            // Plain structs of f64 always serialise to a table.
            _ => toml::Table::new(),
        }
    }

    /// Every gain by name (sorted by name; each value carries its name, so order is
    /// irrelevant to a reader).
    pub fn named(&self) -> Vec<(String, f64)> {
        self.to_table()
            .into_iter()
            .filter_map(|(k, v)| v.as_float().map(|x| (k, x)))
            .collect()
    }

    /// These gains with some replaced, validated exactly as a gains file at load (unknown
    /// name, NaN, out of range, an unstable loop refused, naming the field); `self` is
    /// unchanged on error.
    pub fn with_overrides(&self, overrides: &toml::Table) -> Result<LawGains, FieldError> {
        let kind = self.kind();
        let mut t = self.to_table();
        for (k, v) in overrides {
            if !t.contains_key(k) {
                let known: Vec<&str> = t.keys().map(|s| s.as_str()).collect();
                return Err(FieldError::new(
                    k.clone(),
                    format!("unknown gain for {kind} (known: {})", known.join(", ")),
                ));
            }
            t.insert(k.clone(), v.clone());
        }
        LawGains::from_toml(kind, t)
    }

    /// These gains with the one named `name` set to `value` ([`LawGains::with_overrides`]).
    pub fn with_value(&self, name: &str, value: f64) -> Result<LawGains, FieldError> {
        let mut t = toml::Table::new();
        t.insert(name.into(), toml::Value::Float(value));
        self.with_overrides(&t)
    }

    /// A gain's value by its name in the gains file.
    pub fn value_of(&self, name: &str) -> Option<f64> {
        self.named()
            .into_iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
    }

    /// Range checks; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            LawGains::Pd(g) => {
                positive_up_to("kp", g.kp, K_MAX)?;
                positive_up_to("kd", g.kd, K_MAX)?;
            }
            LawGains::Pid(g) => {
                positive_up_to("kp", g.kp, K_MAX)?;
                positive_up_to("kd", g.kd, K_MAX)?;
                positive_up_to("ki", g.ki, K_MAX)?;
                lim(g.integral_limit_m_s2)?;
                // Routh-Hurwitz for s³ + kd s² + kp s + ki.
                if g.kd * g.kp <= g.ki {
                    return Err(FieldError::new(
                        "ki",
                        format!(
                            "the loop is unstable: ki ({}) must be below kp·kd ({})",
                            g.ki,
                            g.kp * g.kd
                        ),
                    ));
                }
            }
            LawGains::Bs(g) => {
                positive_up_to("k1", g.k1, K_MAX)?;
                positive_up_to("k2", g.k2, K_MAX)?;
            }
            LawGains::Ibs(g) => {
                positive_up_to("k1", g.k1, K_MAX)?;
                positive_up_to("k2", g.k2, K_MAX)?;
                positive_up_to("ki", g.ki, K_MAX)?;
                lim(g.integral_limit_m_s2)?;
            }
            LawGains::Sm(g) => {
                positive_up_to("lambda", g.lambda, K_MAX)?;
                positive_up_to("mu", g.mu, K_MAX)?;
            }
            LawGains::Ism(g) => {
                positive_up_to("lambda", g.lambda, K_MAX)?;
                positive_up_to("mu", g.mu, K_MAX)?;
                positive_up_to("ki", g.ki, K_MAX)?;
                lim(g.integral_limit_m_s2)?;
            }
            LawGains::Stsm(g) => {
                positive_up_to("lambda", g.lambda, K_MAX)?;
                positive_up_to("k_alpha", g.k_alpha, K_MAX)?;
                positive_up_to("k_beta", g.k_beta, K_MAX)?;
                lim(g.integral_limit_m_s2)?;
                in_range("boundary_layer_m_s", g.boundary_layer_m_s, 0.0, 10.0)?;
            }
            LawGains::Abs(g) => {
                positive_up_to("k1", g.k1, K_MAX)?;
                positive_up_to("k2", g.k2, K_MAX)?;
                in_range("gamma", g.gamma, 0.0, 10.0)?;
                in_range("mass_min_ratio", g.mass_min_ratio, 0.05, 1.0)?;
                in_range("mass_max_ratio", g.mass_max_ratio, 1.0, 20.0)?;
            }
            LawGains::Cascade(g) => {
                positive_up_to("xy_p", g.xy_p, K_MAX)?;
                positive_up_to("z_p", g.z_p, K_MAX)?;
                positive_up_to("xy_vel_p", g.xy_vel_p, K_MAX)?;
                in_range("xy_vel_i", g.xy_vel_i, 0.0, K_MAX)?;
                in_range("xy_vel_d", g.xy_vel_d, 0.0, K_MAX)?;
                positive_up_to("z_vel_p", g.z_vel_p, K_MAX)?;
                in_range("z_vel_i", g.z_vel_i, 0.0, K_MAX)?;
                in_range("z_vel_d", g.z_vel_d, 0.0, K_MAX)?;
                positive_up_to("xy_vel_max", g.xy_vel_max, 100.0)?;
                positive_up_to("z_vel_max_up", g.z_vel_max_up, 100.0)?;
                positive_up_to("z_vel_max_dn", g.z_vel_max_dn, 100.0)?;
                in_range("tilt_max_deg", g.tilt_max_deg, 1.0, 89.0)?;
                in_range("thrust_min_ratio", g.thrust_min_ratio, 0.0, 0.5)?;
                positive_up_to("vel_deriv_lp_hz", g.vel_deriv_lp_hz, 1000.0)?;
            }
        }
        Ok(())
    }
}

/// The default gains file, embedded (`configs/gains/position.toml`).
pub const DEFAULT_GAINS_TOML: &str = include_str!("../../../configs/gains/position.toml");

/// Gains for every law, as in a gains file with one table per law name.
#[derive(Debug, Clone, PartialEq)]
pub struct GainSet {
    gains: std::collections::BTreeMap<LawKind, LawGains>,
}

impl GainSet {
    /// Parse a gains file: one table per law (`[PD]`, `[PID]`, ...); every law must be present,
    /// unknown tables and keys are refused.
    pub fn from_toml_str(text: &str) -> Result<Self, FieldError> {
        let root: toml::Table =
            toml::from_str(text).map_err(|e| FieldError::new("", e.message().to_string()))?;
        let mut gains = std::collections::BTreeMap::new();
        for (name, value) in root {
            let kind =
                LawKind::parse(&name).map_err(|e| FieldError::new(name.clone(), e.to_string()))?;
            let toml::Value::Table(t) = value else {
                return Err(FieldError::new(name, "must be a table of gains"));
            };
            let g = LawGains::from_toml(kind, t).map_err(|e| e.within(&name))?;
            gains.insert(kind, g);
        }
        for k in LawKind::ALL {
            if !gains.contains_key(&k) {
                return Err(FieldError::new(
                    k.name(),
                    "missing: every law needs its gains",
                ));
            }
        }
        Ok(Self { gains })
    }

    /// The shipped defaults.
    pub fn defaults() -> Self {
        // The embedded file is checked by this crate's tests; failing here is a build defect.
        Self::from_toml_str(DEFAULT_GAINS_TOML)
            .unwrap_or_else(|e| panic!("configs/gains/position.toml: {e}"))
    }

    pub fn get(&self, kind: LawKind) -> LawGains {
        self.gains[&kind]
    }

    /// These gains with a partial gains file's tables applied (`[SM]`, `[PID]`, ...: each
    /// overrides keys of its law, e.g. what `quadstack tune` writes). Unknown laws and keys,
    /// NaN and out-of-range values are refused naming `LAW.key`; nothing is changed on error.
    pub fn with_tables(&self, root: &toml::Table) -> Result<Self, FieldError> {
        let mut out = self.clone();
        for (name, value) in root {
            let kind =
                LawKind::parse(name).map_err(|e| FieldError::new(name.clone(), e.to_string()))?;
            let toml::Value::Table(t) = value else {
                return Err(FieldError::new(name.clone(), "must be a table of gains"));
            };
            let g = self
                .get(kind)
                .with_overrides(t)
                .map_err(|e| e.within(name))?;
            out.gains.insert(kind, g);
        }
        Ok(out)
    }

    /// The gains of `kind` with some keys replaced (e.g. a scenario's `[gains]` table).
    /// Unknown keys, NaN and out-of-range values are refused; nothing is changed on error.
    pub fn with_overrides(
        &self,
        kind: LawKind,
        overrides: &toml::Table,
    ) -> Result<LawGains, FieldError> {
        self.get(kind).with_overrides(overrides)
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    use super::*;
    pub fn defaults() -> Vec<(LawKind, LawGains)> {
        let s = GainSet::defaults();
        LawKind::ALL.iter().map(|k| (*k, s.get(*k))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_load_and_match_table_one() {
        let s = GainSet::defaults();
        let LawGains::Pd(pd) = s.get(LawKind::Pd) else {
            panic!()
        };
        assert_eq!((pd.kp, pd.kd), (5.0, 10.0));
        let LawGains::Pid(pid) = s.get(LawKind::Pid) else {
            panic!()
        };
        assert_eq!((pid.kp, pid.kd, pid.ki), (5.0, 10.0, 5.0));
        let LawGains::Bs(bs) = s.get(LawKind::Bs) else {
            panic!()
        };
        assert_eq!((bs.k1, bs.k2), (1.0, 6.0));
        let LawGains::Sm(sm) = s.get(LawKind::Sm) else {
            panic!()
        };
        assert_eq!((sm.lambda, sm.mu), (5.0, 5.0));
    }

    #[test]
    fn overrides_are_validated_and_atomic() {
        let s = GainSet::defaults();
        let mut t = toml::Table::new();
        t.insert("kp".into(), toml::Value::Float(3.0));
        let LawGains::Pd(g) = s.with_overrides(LawKind::Pd, &t).unwrap() else {
            panic!()
        };
        assert_eq!(g.kp, 3.0);
        t.insert("kq".into(), toml::Value::Float(3.0));
        let e = s.with_overrides(LawKind::Pd, &t).unwrap_err();
        assert_eq!(e.field, "kq");
        let mut t = toml::Table::new();
        t.insert("kd".into(), toml::Value::Float(f64::NAN));
        assert_eq!(s.with_overrides(LawKind::Pd, &t).unwrap_err().field, "kd");
        let mut t = toml::Table::new();
        t.insert("ki".into(), toml::Value::Float(60.0));
        assert_eq!(
            s.with_overrides(LawKind::Pid, &t).unwrap_err().field,
            "ki",
            "unstable PID refused"
        );
        // The set itself is unchanged.
        assert_eq!(s, GainSet::defaults());
    }

    #[test]
    fn unknown_law_and_missing_law_refused() {
        let e =
            GainSet::from_toml_str(&format!("{DEFAULT_GAINS_TOML}\n[LQR]\nk = 1\n")).unwrap_err();
        assert_eq!(e.field, "LQR");
        let e = GainSet::from_toml_str("[PD]\nkp = 1.0\nkd = 1.0\n").unwrap_err();
        assert!(e.field == "PID" || e.field == "BS", "{e}");
    }
}
