//! The real-time core: the fixed-period control loop, the decision worker beside it,
//! and the latency figures of both. It touches the outside only through the loop's I/O
//! traits, which `io` and `sim` implement.

pub mod control_loop;
pub mod decisions;
pub mod latency;
