//! Adapters to the outside: MAVLink, the iceoryx2 transport and the loop's I/O and
//! wake over both, Panoptic files, the replay-store loader and SVG plots.

pub mod loop_io;
pub mod loop_wake;
pub mod mavlink;
pub mod panoptic;
pub mod plot;
pub mod replay_store;
pub mod transport;
pub mod vehicle_io;
