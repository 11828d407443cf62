//! `position_control` library: the outer loop.
//!
//! Each law turns the vehicle state and the reference into a thrust-vector setpoint
//! ([`ThrustVectorSp`]: Td, r3d, ṙ3d and the cross term the inner loop of eq. (62) needs)
//! through one plain call, `update(&mut self, state, reference, dt)`. No IPC, no clock, no
//! config parsing inside: the in-process comparison (`quadstack compare`) and the
//! `position_control` process run this same code. [`controller`] holds what a running stack
//! changes: gains of any law, the active law (switched bumplessly), applied at a loop boundary.
//!
//! Laws (names as on the command line and in JSON): PD, PID, BS, IBS, SM, ABS, ISM, STSM,
//! CASCADE — see [`laws`]. Trajectories: [`trajectory`]. Gains: [`gains`].

pub mod controller;
pub mod gains;
pub mod laws;
pub mod linear;
pub mod trajectory;

use serde::{Deserialize, Serialize};

pub use controller::{PositionController, Refused};
pub use gains::{gain_range, GainRange, LawGains};
pub use laws::{Law, LawTerms};
pub use trajectory::{Reference, Trajectory, TrajectoryChange};
pub use vehicle::ThrustVectorSp;

/// The position laws, by the names used in the CLI and in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum LawKind {
    #[serde(rename = "PD")]
    Pd,
    #[serde(rename = "PID")]
    Pid,
    #[serde(rename = "BS")]
    Bs,
    #[serde(rename = "IBS")]
    Ibs,
    #[serde(rename = "SM")]
    Sm,
    #[serde(rename = "ABS")]
    Abs,
    #[serde(rename = "ISM")]
    Ism,
    #[serde(rename = "STSM")]
    Stsm,
    #[serde(rename = "CASCADE")]
    Cascade,
}

impl LawKind {
    /// Every law, in the order of the comparison tables.
    pub const ALL: [LawKind; 9] = [
        LawKind::Pd,
        LawKind::Pid,
        LawKind::Bs,
        LawKind::Ibs,
        LawKind::Sm,
        LawKind::Abs,
        LawKind::Ism,
        LawKind::Stsm,
        LawKind::Cascade,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LawKind::Pd => "PD",
            LawKind::Pid => "PID",
            LawKind::Bs => "BS",
            LawKind::Ibs => "IBS",
            LawKind::Sm => "SM",
            LawKind::Abs => "ABS",
            LawKind::Ism => "ISM",
            LawKind::Stsm => "STSM",
            LawKind::Cascade => "CASCADE",
        }
    }

    /// Parse an exact law name (PD, PID, BS, IBS, SM, ABS, ISM, STSM, CASCADE).
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }

    /// Parse an exact law name; the error names it and lists the laws ([`UnknownLaw`]) —
    /// the one place a law name is read, wherever it comes from (a file, the command line,
    /// a ground-station request).
    pub fn parse(s: &str) -> Result<Self, UnknownLaw> {
        Self::from_name(s).ok_or_else(|| UnknownLaw(s.to_string()))
    }

    /// Laws with integral action (or an adaptive/integrating term) that can remove a
    /// constant force error.
    pub fn has_integral_action(self) -> bool {
        matches!(
            self,
            LawKind::Pid
                | LawKind::Ibs
                | LawKind::Ism
                | LawKind::Stsm
                | LawKind::Cascade
                | LawKind::Abs
        )
    }
}

/// A law name that is none of [`LawKind::ALL`]: `unknown law `X` (expected one of PD, PID,
/// ...)`, the list from the laws themselves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownLaw(pub String);

impl std::fmt::Display for UnknownLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = LawKind::ALL.iter().map(|k| k.name()).collect();
        write!(
            f,
            "unknown law `{}` (expected one of {})",
            self.0,
            names.join(", ")
        )
    }
}

impl std::error::Error for UnknownLaw {}

impl std::str::FromStr for LawKind {
    type Err = UnknownLaw;
    fn from_str(s: &str) -> Result<Self, UnknownLaw> {
        Self::parse(s)
    }
}

impl std::fmt::Display for LawKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What the controller believes about the vehicle (its model, deliberately imperfect: see
/// `mass_estimate_ratio` in the scenario).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    /// Mass estimate m̂ [kg].
    pub mass_kg: f64,
    /// The thrust the vehicle can make, as the controller believes [N].
    pub max_thrust_n: f64,
}

#[cfg(test)]
mod tests {
    use super::LawKind;

    #[test]
    fn every_law_parses_by_its_name_and_an_unknown_one_is_named_with_the_laws_listed() {
        for k in LawKind::ALL {
            assert_eq!(LawKind::parse(k.name()), Ok(k));
            assert_eq!(k.name().parse::<LawKind>(), Ok(k));
        }
        let e = LawKind::parse("LQR").unwrap_err().to_string();
        assert!(e.starts_with("unknown law `LQR` (expected one of "), "{e}");
        for k in LawKind::ALL {
            assert!(e.contains(k.name()), "{e} does not list {k}");
        }
        // Exact names only: no case folding, no surrounding space.
        assert!(LawKind::parse("pid").is_err() && LawKind::parse(" PID").is_err());
    }
}
