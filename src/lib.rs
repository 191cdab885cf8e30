//! active-pose: a real-time Pose-DRL controller that flies one camera to the viewpoints
//! from which a 3D human pose is estimated best, plus the world it is tested in.
//!
//! The crate is layered; a module imports only from its own layer and the layers below
//! it (`tests/layers.rs` checks this, see `docs/architecture.md`):
//!
//! | layer | holds | may import |
//! |---|---|---|
//! | [`msg`] | the messages between processes and their sizes | nothing |
//! | [`platform`] | clocks, real-time thread set-up, steal and stall witnesses | nothing |
//! | [`algo`] | pure algorithms: no I/O, no clock | `msg` |
//! | [`rt`] | the real-time core: control loop, decision worker, latency figures | `msg`, `algo`, `platform` |
//! | [`io`] | adapters: MAVLink, iceoryx2, Panoptic files, replay-store loader, plots | the above |
//! | [`sim`] | the synthetic world, virtual camera, store export, headless loop | the above |
//! | [`train`] | REINFORCE training and the Table-1 evaluation (candle only here) | the above |
//! | [`app`] | the CLI, the controller config, the wiring of the subcommands | everything |

pub mod algo;
pub mod app;
pub mod io;
pub mod msg;
pub mod platform;
pub mod rt;
pub mod sim;
pub mod train;
