//! PX4's encoding of its flight modes in `HEARTBEAT.custom_mode` and
//! `MAV_CMD_DO_SET_MODE` (main mode in bits 16-23, sub mode in bits 24-31).

/// Main mode MANUAL.
pub const MAIN_MODE_MANUAL: u8 = 1;
/// Main mode POSCTL (position control).
pub const MAIN_MODE_POSCTL: u8 = 3;
/// Main mode AUTO (sub modes below).
pub const MAIN_MODE_AUTO: u8 = 4;
/// Main mode OFFBOARD (setpoints streamed over MAVLink).
pub const MAIN_MODE_OFFBOARD: u8 = 6;
/// AUTO sub mode LOITER ("Hold"), the offboard-loss failsafe of a multicopter.
pub const SUB_MODE_AUTO_LOITER: u8 = 3;

/// `custom_mode` of a HEARTBEAT for a main and sub mode.
pub const fn custom_mode(main: u8, sub: u8) -> u32 {
    ((main as u32) << 16) | ((sub as u32) << 24)
}

/// The main mode of a HEARTBEAT `custom_mode`.
pub const fn main_mode(custom_mode: u32) -> u8 {
    ((custom_mode >> 16) & 0xff) as u8
}

/// The sub mode of a HEARTBEAT `custom_mode`.
pub const fn sub_mode(custom_mode: u32) -> u8 {
    ((custom_mode >> 24) & 0xff) as u8
}

#[cfg(test)]
mod tests {
    use crate::io::mavlink::px4;

    #[test]
    fn px4_modes_round_trip_through_custom_mode() {
        let m = px4::custom_mode(px4::MAIN_MODE_AUTO, px4::SUB_MODE_AUTO_LOITER);
        assert_eq!(m, 0x0304_0000);
        assert_eq!((px4::main_mode(m), px4::sub_mode(m)), (4, 3));
        assert_eq!(px4::custom_mode(px4::MAIN_MODE_OFFBOARD, 0), 393_216);
    }
}
