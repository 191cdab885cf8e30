//! The simulator's outside: its MAVLink transport, the virtual camera's iceoryx2
//! publisher, and the record of every setpoint received.

pub mod camera;
pub mod record;
pub mod transport;
