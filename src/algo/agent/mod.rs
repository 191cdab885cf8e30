//! The Pose-DRL agent's real-time parts (allocation-free): its configuration, state
//! encoder, policy network and von Mises actions, behind the common
//! [`Policy`](crate::algo::policy::Policy) interface. Training and evaluation live in
//! [`crate::train`].

pub mod candidates;
pub mod config;
pub mod network;
pub mod pose_drl;
pub mod state;
pub mod view_canvases;
pub mod von_mises;

pub use config::{AgentConfig, Mode};
pub use pose_drl::{Acting, PoseDrlAgent};
