//! The fixed-period control loop (docs/realtime.md): the application layer
//! that wires vehicle I/O, observations, the policy and the trajectory.
//!
//! Each cycle, in order and with bounded work: read telemetry; take the newest
//! observation; if a view is due (a frame captured after the camera settled at the
//! target), match -> fuse -> hand the state to the policy ([`Decisions`]: in the cycle
//! or on a worker thread, whose decision a later wake takes; the camera holds at the
//! settled viewpoint meanwhile); advance the jerk-limited trajectory and send
//! the setpoint; record stage timings. Deadlines are absolute (`start + k * period`); a
//! late cycle never tries to catch up: missed deadlines are skipped and counted, and the
//! next cycle holds the current target instead of deciding. Between deadlines the loop
//! wakes on a new frame or a decision ready ([`LoopWake`]) and serves it at once (the
//! observation and decision stages; the setpoint waits for its deadline), and, for a
//! camera whose frame interval is a whole number of periods, moves its deadlines by a
//! bounded slew until one falls just after each frame's publication ([`FramePhase`]). No
//! allocation after [`ControlLoop::new`].
//!
//! | module | holds |
//! |---|---|
//! | `config` | [`LoopConfig`] and its checks |
//! | `io` | the I/O sides ([`VehicleIo`], [`ObservationIo`], [`OutputIo`]) and what crosses them |
//! | `trajectory` | the [`Trajectory`] the loop advances, on the orbit planner |
//! | `counters` | [`LoopCounters`] and the [`OverrunLog`] |
//! | `order` | the [`ObservationOrder`] of accepted observations |
//! | `view` | the active-view in progress: tracks, visited cameras, what a view changes |
//! | `failsafe` | the [`FailsafeWatch`] that reports failsafes entered and left |
//! | `overrun` | what a missed deadline or an overrun is put down to |
//! | `wake` | what the loop waits on between cycles ([`LoopWake`]) |
//! | `phase` | the [`FramePhase`] lock of the deadlines to the camera's frame clock |
//! | `cycle` | [`ControlLoop`]: its run on deadlines, its wakes and one cycle's stages |
//!
//! [`Decisions`]: crate::rt::decisions::Decisions

mod config;
mod counters;
mod cycle;
mod failsafe;
mod io;
mod order;
mod overrun;
mod phase;
mod trajectory;
mod view;
mod wake;

pub use config::{LoopConfig, LoopConfigError};
pub use counters::{LoopCounters, OVERRUN_LOG, OverrunCause, OverrunLog, OverrunRecord};
pub use cycle::{ControlLoop, MAX_WAKES_PER_PERIOD};
pub use failsafe::{
    Failsafe, FailsafeInput, FailsafeNotice, FailsafeWatch, MAX_NOTICES, OVERRUN_NOTICE_INTERVAL_NS,
};
pub use io::{LoopIo, ObservationIo, OrbitSetpoint, OutputIo, Telemetry, VehicleIo};
pub use order::{ObservationOrder, OrderVerdict};
pub use phase::{FramePhase, LEAD_WINDOW, PhaseSettings};
pub use trajectory::Trajectory;
pub use wake::{Deadlines, LoopWake, Woken};
