//! The land detector ([`LandDetector`]: PX4's three stages, ground contact → maybe landed →
//! landed).

use super::*;

/// The land detector's stages (PX4's land_detector), in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum LandStage {
    #[default]
    Airborne,
    /// Commanded down, but not moving vertically or horizontally (and near the ground where
    /// its height is known): the landing thrust spools down.
    GroundContact,
    /// And the thrust commanded is low and the vehicle does not rotate.
    MaybeLanded,
    /// Maybe-landed held for another stage: the motors may stop.
    Landed,
}

/// PX4's multicopter land detector, in three stages each held for a third of
/// [`LAND_TRIGGER_S`]: ground contact (no vertical motion, [`LAND_Z_VEL_MAX`]; no horizontal
/// motion, [`LAND_XY_VEL_MAX`]; near the ground where that is known) → maybe landed (and the
/// commanded thrust under [`LAND_LOW_THRUST`] of the trim, no rotation under
/// [`LAND_ROT_MAX`]) → landed (maybe landed held on). A condition that stops holding drops the
/// stage at once. Run only while a descent is commanded (PX4's `_in_descend`).
#[derive(Debug, Clone, Copy, Default)]
pub struct LandDetector {
    pub stage: LandStage,
    since: Option<u64>,
}

impl LandDetector {
    /// The stage after step `k` (steps of `dt` s): `x` the state, `thrust_n` the thrust
    /// commanded at the step before, `trim_n` the trim it is judged against, `height_known`
    /// whether z = 0 is the ground.
    pub fn update(
        &mut self,
        k: u64,
        dt: f64,
        x: &State,
        thrust_n: f64,
        trim_n: f64,
        height_known: bool,
    ) -> LandStage {
        let contact = x.v.z.abs() < LAND_Z_VEL_MAX
            && x.v.xy().norm() < LAND_XY_VEL_MAX
            && (!height_known || -x.p.z < LAND_NEAR_GROUND_M);
        let maybe = contact && thrust_n < LAND_LOW_THRUST * trim_n && x.w.norm() < LAND_ROT_MAX;
        let holds = if maybe {
            LandStage::MaybeLanded
        } else if contact {
            LandStage::GroundContact
        } else {
            LandStage::Airborne
        };
        if holds < self.stage && self.stage != LandStage::Landed {
            self.stage = holds;
            self.since = None;
        }
        let next = match self.stage {
            LandStage::Airborne => Some((LandStage::GroundContact, contact)),
            LandStage::GroundContact => Some((LandStage::MaybeLanded, maybe)),
            LandStage::MaybeLanded => Some((LandStage::Landed, maybe)),
            LandStage::Landed => None,
        };
        match next {
            Some((to, true)) => {
                let s = *self.since.get_or_insert(k);
                if (k - s) as f64 * dt >= LAND_TRIGGER_S / 3.0 {
                    self.stage = to;
                    self.since = None;
                }
            }
            _ => self.since = None,
        }
        self.stage
    }

    /// Back to airborne (a landing ended before it was down).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}
