//! active-pose: a real-time Pose-DRL controller that flies one camera to the viewpoints
//! from which a 3D human pose is estimated best, plus the world it is tested in.
//!
//! Layers (arrows point down only):
//! - application: the `active-pose` binary (`src/main.rs`, [`cli`]);
//! - adapters that touch the outside: [`panoptic`] (data files), [`config`] (TOML),
//!   [`plot`] (SVG output);
//! - pure algorithms: [`skeleton`], [`rig`], [`fusion`], [`world`].

pub mod agent;
pub mod cli;
pub mod clock;
pub mod config;
pub mod control_loop;
pub mod decisions;
pub mod evaluation;
pub mod fusion;
pub mod headless;
pub mod latency;
pub mod matching;
pub mod mavlink_link;
pub mod messages;
pub mod motion;
pub mod panoptic;
pub mod pipeline;
pub mod plot;
pub mod policy;
pub mod replay_store;
pub mod rig;
pub mod signing;
pub mod skeleton;
pub mod stall_witness;
pub mod steal;
pub mod transport;
pub mod virtual_camera;
pub mod world;
