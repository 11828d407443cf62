//! PX4's flight modes as its heartbeat carries them (`custom_mode`, px4_custom_mode.h): the
//! main mode in bits 16-23, the sub mode in bits 24-31. One table for the MAVLink bridge
//! (which asks PX4 into them and reads them back) and the supervisor's status line (which
//! shows them from `link_status`).

/// PX4's custom main modes (px4_custom_mode.h).
pub const PX4_MAIN_OFFBOARD: u8 = 6;
pub const PX4_MAIN_AUTO: u8 = 4;
/// PX4's AUTO sub modes (px4_custom_mode.h).
pub const PX4_SUB_AUTO_LOITER: u8 = 3;
pub const PX4_SUB_AUTO_LAND: u8 = 6;

/// PX4's main mode in a heartbeat's custom mode.
pub fn main_mode(custom_mode: u32) -> u8 {
    ((custom_mode >> 16) & 0xff) as u8
}

/// PX4's flight mode by name, `unknown` for none of the table (0: no heartbeat yet).
pub fn mode_name(custom_mode: u32) -> &'static str {
    let sub = ((custom_mode >> 24) & 0xff) as u8;
    match main_mode(custom_mode) {
        1 => "MANUAL",
        2 => "ALTCTL",
        3 => "POSCTL",
        PX4_MAIN_AUTO => match sub {
            1 => "AUTO.READY",
            2 => "AUTO.TAKEOFF",
            PX4_SUB_AUTO_LOITER => "AUTO.LOITER",
            4 => "AUTO.MISSION",
            5 => "AUTO.RTL",
            PX4_SUB_AUTO_LAND => "AUTO.LAND",
            8 => "AUTO.FOLLOW_TARGET",
            9 => "AUTO.PRECLAND",
            _ => "AUTO",
        },
        5 => "ACRO",
        PX4_MAIN_OFFBOARD => "OFFBOARD",
        7 => "STABILIZED",
        _ => "unknown",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_are_named_from_main_and_sub_mode() {
        assert_eq!(mode_name(0), "unknown");
        assert_eq!(mode_name(u32::from(PX4_MAIN_OFFBOARD) << 16), "OFFBOARD");
        assert_eq!(mode_name(3 << 16), "POSCTL");
        let auto = |sub: u8| (u32::from(PX4_MAIN_AUTO) << 16) | (u32::from(sub) << 24);
        assert_eq!(mode_name(auto(PX4_SUB_AUTO_LAND)), "AUTO.LAND");
        assert_eq!(mode_name(auto(PX4_SUB_AUTO_LOITER)), "AUTO.LOITER");
        assert_eq!(mode_name(auto(0)), "AUTO");
        assert_eq!(main_mode(auto(PX4_SUB_AUTO_LAND)), PX4_MAIN_AUTO);
    }
}
