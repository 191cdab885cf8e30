//! MAVLink adapter of the controller: one connection to one vehicle (a PX4-like
//! autopilot, a gimbal manager and a gimbal device), MAVLink 2 only, every message
//! encoded and decoded by the `mavlink` crate's generated common dialect.
//!
//! [`MavlinkLink`] (module `link`) owns the connection and its receive and send
//! threads; the control loop polls it into a [`VehicleState`] (`vehicle_state`).
//! Received bytes are framed (`framing`), checked for signatures ([`signing`]), routed
//! (`routing`, `receive`) and counted (`counters`); what is sent is built in `builders`,
//! and what a ground station is told (STATUSTEXT) in `status_text`.
//!
//! ```no_run
//! use active_pose::io::mavlink::{LinkConfig, MavlinkLink, VehicleState};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let config = LinkConfig::default(); // udpout:127.0.0.1:14580, vehicle 1
//! let mut link = MavlinkLink::open(&config)?;
//! let mut state = VehicleState::new(link.ids());
//! link.send_heartbeat()?;
//! link.poll(0, &mut state);
//! # Ok(())
//! # }
//! ```

mod builders;
mod config;
mod counters;
mod discovery;
mod error;
mod framing;
mod gimbal_angles;
mod link;
pub mod px4;
mod queues;
mod receive;
mod routing;
pub mod signing;
mod status_text;
mod transport;
mod vehicle_state;

pub use builders::{POSITION_TARGET_TYPE_MASK, PositionTarget};
pub use config::{LinkConfig, LinkConfigError, LinkIds};
pub use counters::LinkCounters;
pub use discovery::{
    GimbalManagers, MAX_GIMBAL_MANAGERS, ManagerChoiceError, choose_gimbal_manager,
};
pub use error::{LinkError, SendError};
pub use framing::{DatagramFrames, FrameReject, Framed, MAX_FRAME_LEN, StreamFrames};
pub use gimbal_angles::{
    angular_velocity_from_rates, pitch_yaw_from_quaternion, quaternion_from_pitch_yaw,
    rates_from_angular_velocity,
};
pub use link::{MavlinkLink, TX_POLL};
pub use queues::{RX_QUEUE_CAPACITY, TX_QUEUE_CAPACITY};
pub use receive::{receive_bytes, receive_bytes_signed};
pub use routing::{DropReason, RxEvent, classify, route, route_raw};
pub use status_text::{
    MAX_STATUS_TEXT, STATUS_TEXT_LEN, failsafe_text, fits_one_status_text, status_text_messages,
};
pub use vehicle_state::{
    Applied, Attitude, AutopilotVersion, CommandAck, GimbalAttitude, GimbalManagerInfo,
    GimbalManagerStatus, Heartbeat, LocalPosition, VehicleState, YawFrame,
};

#[cfg(test)]
mod test_support;
