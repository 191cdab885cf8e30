//! What the loop needs from the operating system and the host: clocks (real, scaled,
//! manual), real-time thread set-up, the doorbell that wakes a waiting thread, and the
//! witnesses that tell the loop's own slow cycles from the host's (steal time, stall
//! witnesses).

pub mod clock;
pub mod doorbell;
pub mod stall_witness;
pub mod steal;
