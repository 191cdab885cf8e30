//! Offline learning: the environment the agent is trained and evaluated in, its rewards,
//! REINFORCE training (candle, used only in this layer), the Table-1 evaluation and the
//! learnability probe.

pub mod env;
pub mod equal_time;
pub mod eval;
pub mod flight;
pub mod net;
pub mod probe;
pub mod reinforce;
pub mod rewards;
pub mod throughput;
pub mod tune;
