//! What the loop waits on between cycles: its next deadline, and the events that bring
//! work before it (a new frame, a decision ready). A wake on an event serves the frame
//! or the decision at once; the setpoint still waits for its deadline.

use crate::platform::clock::{Clock, LoopNs};

/// Why a wait between cycles ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Woken {
    /// The deadline passed: time for a cycle.
    Deadline,
    /// An event came before the deadline: a new frame or a decision may be waiting.
    Event,
}

/// The loop's wait between cycles (the product: an iceoryx2 listener and the decision
/// worker's doorbell; tests: a script on a manual clock).
pub trait LoopWake {
    /// Blocks until `deadline` on `clock` has passed or an event came, whichever is
    /// first. Called only between cycles, never inside one. An event that came since
    /// the last call ends the wait at once; spurious events are allowed (the loop then
    /// finds nothing new).
    fn wait(&mut self, clock: &dyn Clock, deadline: LoopNs) -> Woken;
}

/// No events: the loop wakes on its deadlines only, by its clock's sleep.
#[derive(Clone, Copy, Debug, Default)]
pub struct Deadlines;

impl LoopWake for Deadlines {
    fn wait(&mut self, clock: &dyn Clock, deadline: LoopNs) -> Woken {
        clock.sleep_until(deadline);
        Woken::Deadline
    }
}
