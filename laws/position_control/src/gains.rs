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

/// Declares a law's gains: the struct (every field an `f64` gain, unknown keys refused) and
/// the order of its gains, which is a gain's index in a [`GainPatch`] and on the wire.
macro_rules! law_gains {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $f:ident,)+ }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            $($(#[$fm])* pub $f: f64,)+
        }

        impl $name {
            /// The gains' names in their order (a gain's index).
            pub const NAMES: &'static [&'static str] = &[$(stringify!($f)),+];

            /// The gain at `index` in [`Self::NAMES`].
            fn slot(&mut self, index: usize) -> Option<&mut f64> {
                [$(&mut self.$f),+].into_iter().nth(index)
            }

            /// The gains in their order.
            fn values(&self) -> impl Iterator<Item = f64> {
                [$(self.$f),+].into_iter()
            }

            /// Every gain scaled by `s` to the power of its time dimension
            /// ([`LawGains::time_exponent`] of `kind`), unvalidated.
            pub fn scaled_in_time(&self, kind: LawKind, s: f64) -> Self {
                let mut g = *self;
                for (i, name) in Self::NAMES.iter().enumerate() {
                    if let Some(x) = g.slot(i) {
                        *x *= s.powf(LawGains::time_exponent(kind, name));
                    }
                }
                g
            }
        }
    };
}

law_gains! {
    /// PD, eq. (21) without the integral: u = k_P z1 + k_D ż1 + g e3 − p̈_d.
    PdGains {
        /// k_P (k1 of Table I) [1/s²].
        kp,
        /// k_D (k2 of Table I) [1/s].
        kd,
        /// The vertical loop's time scale against the horizontal one [-]: z flies these gains
        /// time-scaled by it ([`LawGains::vertical`]); 1 (the default) flies the same gains
        /// on every axis. What `px4 identify` derives where the tilt loop must be slower
        /// than the thrust's (PX4's rate loop executes the tilt, not the thrust).
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// PID, eqs. (21), (70)-(72).
    PidGains {
        kp,
        kd,
        /// k_I [1/s³].
        ki,
        /// Anti-windup: |k_I ∫z1| per axis is held below this [m/s²].
        integral_limit_m_s2,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Backstepping, eqs. (36)-(54).
    BsGains {
        /// k1 [1/s].
        k1,
        /// k2 [1/s].
        k2,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Integral backstepping: z2 = ż1 + k1 z1 + k_i ∫z1.
    IbsGains {
        k1,
        k2,
        /// k_i [1/s²].
        ki,
        integral_limit_m_s2,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Sliding mode with tanh, eqs. (82)-(90).
    SmGains {
        /// λ of the surface s = λ z1 + ż1 [1/s].
        lambda,
        /// μ of the reaching law ṡ = −μ tanh(s) [m/s²].
        mu,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Integral sliding mode: s = ż1 + λ z1 + k_i ∫z1.
    IsmGains {
        lambda,
        mu,
        /// k_i [1/s²].
        ki,
        integral_limit_m_s2,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Super-twisting sliding mode on s = ż1 + λ z1.
    StsmGains {
        lambda,
        /// k_α of k_α √|s| sgn(s) [m^½/s^{3/2}].
        k_alpha,
        /// k_β of ν̇ = k_β sgn(s) [m/s³].
        k_beta,
        /// |ν| is held below this [m/s²].
        integral_limit_m_s2,
        /// Boundary layer φ on s: sgn(s) → s/φ inside |s| < φ; 0 = pure super-twisting [m/s].
        boundary_layer_m_s,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// Adaptive backstepping (outer loop only), estimating α = 1/m.
    AbsGains {
        k1,
        k2,
        /// Adaptation gain γ of α̂̇ = −γ z2ᵀ F [kg⁻² s² m⁻²].
        gamma,
        /// The estimate of m is kept within [min, max] × the initial estimate.
        mass_min_ratio,
        mass_max_ratio,
        /// z's time scale against x and y's ([`PdGains::z_time_scale`]) [-].
        #[serde(default = "one")]
        z_time_scale,
    }
}

law_gains! {
    /// PX4's multicopter position controller (mc_pos_control PositionControl), default gains.
    CascadeGains {
        /// MPC_XY_P [1/s].
        xy_p,
        /// MPC_Z_P [1/s].
        z_p,
        /// MPC_XY_VEL_P_ACC [1/s].
        xy_vel_p,
        /// MPC_XY_VEL_I_ACC [1/s²].
        xy_vel_i,
        /// MPC_XY_VEL_D_ACC [-].
        xy_vel_d,
        /// MPC_Z_VEL_P_ACC [1/s].
        z_vel_p,
        /// MPC_Z_VEL_I_ACC [1/s²].
        z_vel_i,
        /// MPC_Z_VEL_D_ACC [-].
        z_vel_d,
        /// MPC_XY_VEL_MAX [m/s].
        xy_vel_max,
        /// MPC_Z_VEL_MAX_UP [m/s].
        z_vel_max_up,
        /// MPC_Z_VEL_MAX_DN [m/s].
        z_vel_max_dn,
        /// MPC_TILTMAX_AIR [deg].
        tilt_max_deg,
        /// MPC_THR_MIN as a fraction of the maximum thrust [-].
        thrust_min_ratio,
        /// MPC_VELD_LP: low-pass of the velocity derivative [Hz].
        vel_deriv_lp_hz,
    }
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

/// serde's default of [`PdGains::z_time_scale`] and its kin.
fn one() -> f64 {
    1.0
}

/// The range of `z_time_scale`: the time scales `px4 identify` searches, 1/20 to 1, either way.
const Z_TIME_SCALE: (f64, f64) = (0.05, 20.0);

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

    /// Every gain by name (sorted by name; each value carries its name, so order is
    /// irrelevant to a reader).
    pub fn named(&self) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = self
            .kind()
            .gain_names()
            .iter()
            .zip(self.values())
            .map(|(n, x)| (n.to_string(), x))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// The gains in their order ([`LawKind::gain_names`]).
    fn values(&self) -> Vec<f64> {
        match self {
            LawGains::Pd(g) => g.values().collect(),
            LawGains::Pid(g) => g.values().collect(),
            LawGains::Bs(g) => g.values().collect(),
            LawGains::Ibs(g) => g.values().collect(),
            LawGains::Sm(g) => g.values().collect(),
            LawGains::Abs(g) => g.values().collect(),
            LawGains::Ism(g) => g.values().collect(),
            LawGains::Stsm(g) => g.values().collect(),
            LawGains::Cascade(g) => g.values().collect(),
        }
    }

    fn slot(&mut self, index: usize) -> Option<&mut f64> {
        match self {
            LawGains::Pd(g) => g.slot(index),
            LawGains::Pid(g) => g.slot(index),
            LawGains::Bs(g) => g.slot(index),
            LawGains::Ibs(g) => g.slot(index),
            LawGains::Sm(g) => g.slot(index),
            LawGains::Abs(g) => g.slot(index),
            LawGains::Ism(g) => g.slot(index),
            LawGains::Stsm(g) => g.slot(index),
            LawGains::Cascade(g) => g.slot(index),
        }
    }

    /// These gains with `patch`'s set, validated once, exactly as a gains file at load
    /// (NaN, out of range, an unstable loop refused, naming the field); `self` is unchanged
    /// on error. The one way a change's gains become a law's.
    pub fn patched(&self, patch: &GainPatch) -> Result<LawGains, FieldError> {
        if patch.law != self.kind() {
            return Err(FieldError::new(
                "",
                format!("gains of {} given for {}", patch.law, self.kind()),
            ));
        }
        let mut g = *self;
        for (i, _, v) in patch.iter() {
            if let Some(slot) = g.slot(i) {
                *slot = v;
            }
        }
        g.validate()?;
        Ok(g)
    }

    /// These gains with some replaced from a file's table ([`GainPatch::from_toml`],
    /// [`LawGains::patched`]); `self` is unchanged on error.
    pub fn with_overrides(&self, overrides: &toml::Table) -> Result<LawGains, FieldError> {
        self.patched(&GainPatch::from_toml(self.kind(), overrides)?)
    }

    /// These gains with the one named `name` set to `value` ([`LawGains::patched`]).
    pub fn with_value(&self, name: &str, value: f64) -> Result<LawGains, FieldError> {
        let mut p = GainPatch::new(self.kind());
        p.set(name, value)?;
        self.patched(&p)
    }

    /// The time exponent n of the gain `name` of `kind`: slowing the closed loop down by σ
    /// (t → t/σ: positions kept, velocities ×σ, accelerations ×σ², so u = p̈-like terms
    /// ×σ²) scales the gain by σⁿ — kp 2, kd and λ 1, an integral gain 3 (PID, on ∫z1) or
    /// 2 (IBS, ISM: it enters as z1's), STSM's k_α 3/2 and k_β 3, its boundary layer (a
    /// speed) 1, a low-pass frequency 1. Limits, ratios and bounds of the vehicle (the
    /// integral's clamp, the mass projection, speeds and tilt PX4 allows, ABS's γ whose
    /// α̂̇ ∝ z2ᵀF already scales) are 0: they are the vehicle's, not the loop's time.
    pub fn time_exponent(kind: LawKind, name: &str) -> f64 {
        match (kind, name) {
            (LawKind::Pd | LawKind::Pid, "kp") => 2.0,
            (LawKind::Pid, "ki") => 3.0,
            (LawKind::Ibs | LawKind::Ism, "ki") => 2.0,
            (LawKind::Stsm, "k_alpha") => 1.5,
            (LawKind::Stsm, "k_beta") => 3.0,
            (LawKind::Cascade, "xy_vel_i" | "z_vel_i") => 2.0,
            (LawKind::Cascade, "xy_vel_d" | "z_vel_d") => 0.0,
            (_, "kd" | "k1" | "k2" | "lambda" | "mu" | "boundary_layer_m_s") => 1.0,
            (_, "xy_p" | "z_p" | "xy_vel_p" | "z_vel_p" | "vel_deriv_lp_hz") => 1.0,
            _ => 0.0,
        }
    }

    /// These gains for a loop σ times as fast in time ([`LawGains::time_exponent`]): the
    /// same design, its margins kept in a loop whose every lag is 1/σ as long. Validated.
    pub fn time_scaled(&self, sigma: f64) -> Result<LawGains, FieldError> {
        let kind = self.kind();
        let mut p = GainPatch::new(kind);
        for (name, v) in self.named() {
            p.set(&name, v * sigma.powf(Self::time_exponent(kind, &name)))?;
        }
        self.patched(&p)
    }

    /// A gain's value by its name in the gains file.
    pub fn value_of(&self, name: &str) -> Option<f64> {
        let i = self.kind().gain_names().iter().position(|n| *n == name)?;
        self.values().get(i).copied()
    }

    /// The vertical loop's time scale against the horizontal ([`PdGains::z_time_scale`]);
    /// 1 for CASCADE, whose z gains are its own.
    pub fn z_time_scale(&self) -> f64 {
        match self {
            LawGains::Pd(g) => g.z_time_scale,
            LawGains::Pid(g) => g.z_time_scale,
            LawGains::Bs(g) => g.z_time_scale,
            LawGains::Ibs(g) => g.z_time_scale,
            LawGains::Sm(g) => g.z_time_scale,
            LawGains::Abs(g) => g.z_time_scale,
            LawGains::Ism(g) => g.z_time_scale,
            LawGains::Stsm(g) => g.z_time_scale,
            LawGains::Cascade(_) => 1.0,
        }
    }

    /// The gains the vertical axis flies: these, time-scaled by `z_time_scale`
    /// ([`LawGains::time_exponent`]) — the same design on z, faster or slower than on x and
    /// y. Themselves when it is 1 (the shipped defaults) and for CASCADE.
    pub fn vertical(&self) -> LawGains {
        let s = self.z_time_scale();
        if s == 1.0 {
            return *self;
        }
        match self {
            LawGains::Pd(g) => LawGains::Pd(g.vertical()),
            LawGains::Pid(g) => LawGains::Pid(g.vertical()),
            LawGains::Bs(g) => LawGains::Bs(g.vertical()),
            LawGains::Ibs(g) => LawGains::Ibs(g.vertical()),
            LawGains::Sm(g) => LawGains::Sm(g.vertical()),
            LawGains::Abs(g) => LawGains::Abs(g.vertical()),
            LawGains::Ism(g) => LawGains::Ism(g.vertical()),
            LawGains::Stsm(g) => LawGains::Stsm(g.vertical()),
            LawGains::Cascade(_) => *self,
        }
    }

    /// Range checks, of these gains and of the vertical ones `z_time_scale` makes of them;
    /// the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.validate_ranges()?;
        let s = self.z_time_scale();
        GainRange::closed(Z_TIME_SCALE.0, Z_TIME_SCALE.1).check("z_time_scale", s)?;
        if s != 1.0 {
            self.vertical().validate_ranges().map_err(|e| {
                FieldError::new(
                    "z_time_scale",
                    format!(
                        "{s} makes a vertical {} out of range: {}",
                        e.field, e.reason
                    ),
                )
            })?;
        }
        Ok(())
    }

    fn validate_ranges(&self) -> Result<(), FieldError> {
        let kind = self.kind();
        for (name, value) in kind.gain_names().iter().zip(self.values()) {
            // z's time scale is checked once, on the gains as given ([`LawGains::validate`]).
            if *name == "z_time_scale" {
                continue;
            }
            gain_range(name)
                .ok_or_else(|| FieldError::new(*name, "has no stated range".to_string()))?
                .check(name, value)?;
        }
        if let LawGains::Pid(g) = *self {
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
        Ok(())
    }
}

/// The range a gain must lie in: `(0, hi]` for a gain that must be strictly positive,
/// `[lo, hi]` otherwise. What load, `[[changes]]` and the ground link refuse outside of, and
/// what a ground station shows beside the gain's field; the stability margins
/// (`flight::rules`) are checked on top of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GainRange {
    pub lo: f64,
    pub hi: f64,
    /// The lower bound itself is refused (`(0, hi]`).
    pub lo_open: bool,
}

impl GainRange {
    const fn positive(hi: f64) -> Self {
        Self {
            lo: 0.0,
            hi,
            lo_open: true,
        }
    }

    const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            hi,
            lo_open: false,
        }
    }

    /// `value`, or the refusal naming `field` (outside the range, or NaN).
    pub fn check(&self, field: &str, value: f64) -> Result<f64, FieldError> {
        if self.lo_open {
            positive_up_to(field, value, self.hi)
        } else {
            in_range(field, value, self.lo, self.hi)
        }
    }
}

/// A gain's range by its name: one table for every law (a name means the same quantity in
/// each law that has it). `None` for a name no law has.
pub fn gain_range(name: &str) -> Option<GainRange> {
    Some(match name {
        "kp" | "kd" | "ki" | "k1" | "k2" | "lambda" | "mu" | "k_alpha" | "k_beta" => {
            GainRange::positive(K_MAX)
        }
        "integral_limit_m_s2" => GainRange::positive(LIM_MAX),
        "z_time_scale" => GainRange::closed(Z_TIME_SCALE.0, Z_TIME_SCALE.1),
        "boundary_layer_m_s" => GainRange::closed(0.0, 10.0),
        "gamma" => GainRange::closed(0.0, 10.0),
        "mass_min_ratio" => GainRange::closed(0.05, 1.0),
        "mass_max_ratio" => GainRange::closed(1.0, 20.0),
        // CASCADE (PX4's parameters).
        "xy_p" | "z_p" | "xy_vel_p" | "z_vel_p" => GainRange::positive(K_MAX),
        "xy_vel_i" | "xy_vel_d" | "z_vel_i" | "z_vel_d" => GainRange::closed(0.0, K_MAX),
        "xy_vel_max" | "z_vel_max_up" | "z_vel_max_dn" => GainRange::positive(100.0),
        "tilt_max_deg" => GainRange::closed(1.0, 89.0),
        "thrust_min_ratio" => GainRange::closed(0.0, 0.5),
        "vel_deriv_lp_hz" => GainRange::positive(1000.0),
        _ => return None,
    })
}

/// The vertical gains of the laws that share one design across the axes.
macro_rules! vertical_gains {
    ($($name:ident: $kind:ident),+) => {$(
        impl $name {
            /// The gains z flies: these time-scaled by `z_time_scale` ([`LawGains::vertical`]).
            pub fn vertical(&self) -> Self {
                self.scaled_in_time(LawKind::$kind, self.z_time_scale)
            }
        }
    )+};
}

vertical_gains!(
    PdGains: Pd,
    PidGains: Pid,
    BsGains: Bs,
    IbsGains: Ibs,
    SmGains: Sm,
    AbsGains: Abs,
    IsmGains: Ism,
    StsmGains: Stsm
);

/// Most gains a law has (CASCADE's 14); a [`GainPatch`] holds a slot for each.
pub const MAX_LAW_GAINS: usize = 16;
// Every law's gains fit a patch (whose bits are a u16).
const _: () = {
    let n = [
        PdGains::NAMES.len(),
        PidGains::NAMES.len(),
        BsGains::NAMES.len(),
        IbsGains::NAMES.len(),
        SmGains::NAMES.len(),
        AbsGains::NAMES.len(),
        IsmGains::NAMES.len(),
        StsmGains::NAMES.len(),
        CascadeGains::NAMES.len(),
    ];
    let mut i = 0;
    while i < n.len() {
        assert!(n[i] <= MAX_LAW_GAINS);
        i += 1;
    }
    assert!(MAX_LAW_GAINS <= 16);
};

impl LawKind {
    /// The law's gains in their order: a gain's index in a [`GainPatch`] and on the wire.
    pub fn gain_names(self) -> &'static [&'static str] {
        match self {
            LawKind::Pd => PdGains::NAMES,
            LawKind::Pid => PidGains::NAMES,
            LawKind::Bs => BsGains::NAMES,
            LawKind::Ibs => IbsGains::NAMES,
            LawKind::Sm => SmGains::NAMES,
            LawKind::Abs => AbsGains::NAMES,
            LawKind::Ism => IsmGains::NAMES,
            LawKind::Stsm => StsmGains::NAMES,
            LawKind::Cascade => CascadeGains::NAMES,
        }
    }
}

/// Some gains of one law, each by its index in the law's gains ([`LawKind::gain_names`]):
/// a live or scripted change's gains, from the ground station's JSON, a `[[changes]]` table
/// or a `GainsRequest`, to the law. Built only with gains its law has; its values are
/// validated once, when applied ([`LawGains::patched`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainPatch {
    law: LawKind,
    /// Bit i: gain i is set, to `values[i]`.
    set: u16,
    values: [f64; MAX_LAW_GAINS],
}

impl GainPatch {
    /// No gains of `law` set.
    pub fn new(law: LawKind) -> Self {
        Self {
            law,
            set: 0,
            values: [0.0; MAX_LAW_GAINS],
        }
    }

    pub fn law(&self) -> LawKind {
        self.law
    }

    /// Set the gain named `name` (as in the gains file); an unknown name is refused, naming
    /// it and the law's gains.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), FieldError> {
        let names = self.law.gain_names();
        let Some(i) = names.iter().position(|n| *n == name) else {
            let mut known = names.to_vec();
            known.sort_unstable();
            return Err(FieldError::new(
                name,
                format!(
                    "unknown gain for {} (known: {})",
                    self.law,
                    known.join(", ")
                ),
            ));
        };
        self.put(i, value);
        Ok(())
    }

    fn put(&mut self, index: usize, value: f64) {
        self.set |= 1 << index;
        self.values[index] = value;
    }

    /// Set the gain at `index` ([`LawKind::gain_names`]); refused when the law has none
    /// there.
    pub fn set_index(&mut self, index: usize, value: f64) -> Result<(), FieldError> {
        let names = self.law.gain_names();
        if index >= names.len() {
            return Err(FieldError::new(
                format!("gains[{index}]"),
                format!(
                    "{} has {} gains ({})",
                    self.law,
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        self.put(index, value);
        Ok(())
    }

    /// The gains set: index, name, value, in the law's order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, &'static str, f64)> + '_ {
        let names = self.law.gain_names();
        names
            .iter()
            .enumerate()
            .filter(|(i, _)| self.set & (1 << i) != 0)
            .map(|(i, n)| (i, *n, self.values[i]))
    }

    pub fn is_empty(&self) -> bool {
        self.set == 0
    }

    /// A file's table of some gains of `law` (`{ kp = 6.0 }`): each a number (an integer is a
    /// float gain, `kp = 6`) and a gain of the law, refused naming the key.
    pub fn from_toml(law: LawKind, t: &toml::Table) -> Result<Self, FieldError> {
        let mut numbers = Vec::with_capacity(t.len());
        for (k, v) in t {
            numbers.push(match v {
                toml::Value::Float(x) => (k, *x),
                toml::Value::Integer(i) => (k, *i as f64),
                _ => return Err(FieldError::new(k.clone(), "must be a number")),
            });
        }
        let mut p = Self::new(law);
        for (k, x) in numbers {
            p.set(k, x)?;
        }
        Ok(p)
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

    /// This set with `g` as its law's gains.
    pub fn with(&self, g: LawGains) -> Self {
        let mut out = self.clone();
        out.gains.insert(g.kind(), g);
        out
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

    /// The range table is what validation refuses by: for every law's every gain, a value
    /// just above its range, and its lower bound (open) or just below it (closed), is refused
    /// naming that gain.
    #[test]
    fn every_gain_has_a_range_and_is_refused_outside_it() {
        for (kind, g) in tests_support::defaults() {
            for name in kind.gain_names() {
                let r = gain_range(name).unwrap_or_else(|| panic!("{kind:?} {name}: no range"));
                assert!(r.lo < r.hi, "{name}: {r:?}");
                let below = if r.lo_open {
                    r.lo
                } else {
                    r.lo - (r.lo.abs() * 0.01 + 1e-6)
                };
                for v in [r.hi * 1.01 + 1e-9, below] {
                    let mut p = GainPatch::new(kind);
                    p.set(name, v).unwrap();
                    let e = g.patched(&p).expect_err(&format!("{kind:?} {name} = {v}"));
                    assert_eq!(e.field, *name, "{kind:?} {name} = {v}: {}", e.reason);
                }
            }
        }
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
    fn a_patch_holds_only_its_laws_gains_and_is_validated_when_applied() {
        let mut p = GainPatch::new(LawKind::Pid);
        let e = p.set("kq", 1.0).unwrap_err();
        assert_eq!(e.field, "kq");
        assert_eq!(
            e.reason,
            "unknown gain for PID (known: integral_limit_m_s2, kd, ki, kp, z_time_scale)"
        );
        let e = p.set_index(5, 1.0).unwrap_err();
        assert_eq!(e.field, "gains[5]");
        assert!(p.is_empty(), "a refused gain is not set");
        p.set("ki", 2.0).unwrap();
        p.set_index(0, 6.0).unwrap();
        assert!(p.iter().eq([(0, "kp", 6.0), (2, "ki", 2.0)]));
        let s = GainSet::defaults();
        let LawGains::Pid(g) = s.get(LawKind::Pid).patched(&p).unwrap() else {
            panic!()
        };
        assert_eq!((g.kp, g.kd, g.ki), (6.0, 10.0, 2.0));
        // Validated when applied: NaN and an unstable loop refused, naming the gain.
        p.set("kd", f64::NAN).unwrap();
        assert_eq!(s.get(LawKind::Pid).patched(&p).unwrap_err().field, "kd");
        let mut p = GainPatch::new(LawKind::Pid);
        p.set("ki", 60.0).unwrap();
        assert_eq!(s.get(LawKind::Pid).patched(&p).unwrap_err().field, "ki");
        // Another law's patch is not applied.
        assert!(s.get(LawKind::Pd).patched(&p).is_err());
        // Every law's gains fit a patch, in the order their struct declares them.
        for k in LawKind::ALL {
            assert!(k.gain_names().len() <= MAX_LAW_GAINS, "{k}");
            let named: Vec<String> = s.get(k).named().into_iter().map(|(n, _)| n).collect();
            let mut names: Vec<String> = k.gain_names().iter().map(|n| n.to_string()).collect();
            names.sort();
            assert_eq!(named, names, "{k}");
        }
    }

    /// A gain's index (its place in the law's struct, what a `GainsRequest` carries) is its
    /// place in the law's table of the shipped gains file, as the recorder's docs say.
    #[test]
    fn the_gain_order_is_the_gains_files() {
        let mut law: Option<LawKind> = None;
        let mut keys: Vec<(LawKind, Vec<String>)> = Vec::new();
        for line in DEFAULT_GAINS_TOML.lines().map(str::trim) {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                law = Some(LawKind::parse(name).unwrap());
                keys.push((law.unwrap(), Vec::new()));
            } else if let (Some(_), Some((k, _))) = (law, line.split_once('=')) {
                if !line.starts_with('#') {
                    keys.last_mut().unwrap().1.push(k.trim().to_string());
                }
            }
        }
        assert_eq!(keys.len(), LawKind::ALL.len());
        for (k, names) in keys {
            assert_eq!(names, k.gain_names(), "{k}");
        }
    }

    #[test]
    fn time_scaling_slows_each_gain_by_its_dimension_and_keeps_the_vehicles_bounds() {
        let set = GainSet::defaults();
        let pid = set.get(LawKind::Pid).time_scaled(0.5).unwrap();
        let d = set.get(LawKind::Pid);
        let v = |g: &LawGains, n: &str| g.value_of(n).unwrap();
        assert_eq!(v(&pid, "kp"), v(&d, "kp") * 0.25);
        assert_eq!(v(&pid, "kd"), v(&d, "kd") * 0.5);
        assert_eq!(v(&pid, "ki"), v(&d, "ki") * 0.125);
        assert_eq!(v(&pid, "integral_limit_m_s2"), v(&d, "integral_limit_m_s2"));
        let stsm = set.get(LawKind::Stsm).time_scaled(0.25).unwrap();
        let d = set.get(LawKind::Stsm);
        assert_eq!(v(&stsm, "k_alpha"), v(&d, "k_alpha") * 0.125);
        assert_eq!(v(&stsm, "k_beta"), v(&d, "k_beta") / 64.0);
        let c = set.get(LawKind::Cascade).time_scaled(0.5).unwrap();
        let d = set.get(LawKind::Cascade);
        assert_eq!(v(&c, "xy_vel_max"), v(&d, "xy_vel_max"));
        assert_eq!(v(&c, "xy_vel_i"), v(&d, "xy_vel_i") * 0.25);
        // σ = 1 is the design itself; a σ that makes a gain invalid is refused.
        for (_, g) in super::tests_support::defaults() {
            assert_eq!(g.time_scaled(1.0).unwrap(), g);
        }
        assert!(set.get(LawKind::Pd).time_scaled(f64::NAN).is_err());
    }

    /// z flies the design time-scaled by `z_time_scale`; a file without the key flies the
    /// same gains on every axis; a scale out of its range, or one that takes a vertical gain
    /// out of its range, is refused naming `z_time_scale`.
    #[test]
    fn z_flies_the_design_time_scaled_and_a_bad_scale_is_refused() {
        let set = GainSet::defaults();
        let pid = set.get(LawKind::Pid);
        assert_eq!(pid.z_time_scale(), 1.0);
        assert_eq!(pid.vertical(), pid);
        let fast_z = pid.with_value("z_time_scale", 2.0).unwrap();
        let v = fast_z.vertical();
        let x = |g: &LawGains, n: &str| g.value_of(n).unwrap();
        assert_eq!(x(&v, "kp"), 4.0 * x(&pid, "kp"));
        assert_eq!(x(&v, "kd"), 2.0 * x(&pid, "kd"));
        assert_eq!(x(&v, "ki"), 8.0 * x(&pid, "ki"));
        assert_eq!(x(&v, "integral_limit_m_s2"), x(&pid, "integral_limit_m_s2"));
        // The horizontal gains are the file's.
        assert_eq!(x(&fast_z, "kp"), x(&pid, "kp"));
        // Missing from a file: 1.
        let mut t = toml::Table::new();
        t.insert("kp".into(), toml::Value::Float(5.0));
        t.insert("kd".into(), toml::Value::Float(10.0));
        let pd = LawGains::from_toml(LawKind::Pd, t).unwrap();
        assert_eq!(pd.z_time_scale(), 1.0);
        for bad in [0.0, -1.0, 25.0, f64::NAN] {
            let e = pid.with_value("z_time_scale", bad).unwrap_err();
            assert_eq!(e.field, "z_time_scale", "{bad}");
        }
        // kp 5 × 15² = 1125 is above kp's 1000.
        let e = pid.with_value("z_time_scale", 15.0).unwrap_err();
        assert_eq!(e.field, "z_time_scale");
        assert!(e.reason.contains("vertical kp"), "{e}");
        // CASCADE has its own z gains and no scale.
        assert!(set
            .get(LawKind::Cascade)
            .with_value("z_time_scale", 2.0)
            .is_err());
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
