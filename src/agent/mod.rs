//! The Pose-DRL agent (POSE_DRL.md): its state, network, actions, rewards, the offline
//! environment it is trained and evaluated in, REINFORCE training and the Table 1
//! evaluation.
//!
//! Real-time parts (allocation-free): [`state`], [`network`], [`von_mises`],
//! [`pose_drl`]. Offline parts: [`env`], [`rewards`], [`train`] and [`train_net`]
//! (candle), [`eval`].

pub mod config;
pub mod env;
pub mod eval;
pub mod network;
pub mod pose_drl;
pub mod rewards;
pub mod state;
pub mod train;
pub mod train_net;
pub mod von_mises;

pub use config::{AgentConfig, Mode};
pub use pose_drl::{Acting, PoseDrlAgent};
