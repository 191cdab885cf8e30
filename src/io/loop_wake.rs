//! The loop's wait between cycles in the product ([`LoopWake`]): its next deadline, a
//! new observation (the camera's notifier on the event service beside
//! `<prefix>/observation`) and the decision worker's [`Doorbell`], in one `ppoll`. A
//! camera that does not notify is still read by every cycle's poll.

use crate::io::transport::{Transport, TransportError, topic};
use crate::platform::clock::{Clock, LoopNs};
use crate::platform::doorbell::{Doorbell, wait_readable};
use crate::rt::control_loop::{LoopWake, Woken};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{FileDescriptorBased, ipc};
use std::os::fd::RawFd;
use std::sync::Arc;
use std::time::Duration;

/// Waits for the deadline, an observation's notification or a decision's ring.
pub struct EventWake {
    listener: Listener<ipc::Service>,
    decisions: Arc<Doorbell>,
    fds: [RawFd; 2],
    errors: u64,
}

impl EventWake {
    /// Listens beside `<prefix>/observation` and on `decisions` (the doorbell the
    /// decision worker rings).
    pub fn new(transport: &Transport, decisions: Arc<Doorbell>) -> Result<Self, TransportError> {
        let listener = transport.listener(topic::OBSERVATION)?;
        // SAFETY: the descriptor stays open while the listener (owned here) lives, and
        // is only polled, never closed or read through this copy.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        Ok(Self {
            listener,
            fds: [fd, decisions.fd()],
            decisions,
            errors: 0,
        })
    }

    /// Listener calls that failed (a broken event service).
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// Takes every event that came; true if any did.
    fn take(&mut self) -> bool {
        let rung = self.decisions.take();
        let notified = match self.listener.try_wait(|_| {}) {
            Ok(n) => n > 0,
            Err(_) => {
                self.errors += 1;
                false
            }
        };
        rung || notified
    }
}

impl LoopWake for EventWake {
    fn wait(&mut self, clock: &dyn Clock, deadline: LoopNs) -> Woken {
        // Events may have come since the last wait; after a timeout, none did.
        let mut readable = true;
        loop {
            if readable && self.take() {
                return Woken::Event;
            }
            let now = clock.now();
            if now >= deadline {
                return Woken::Deadline;
            }
            let real_ns = deadline.saturating_sub(now) as f64 / clock.time_scale();
            readable = wait_readable(&self.fds, Duration::from_nanos((real_ns as u64).max(1)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::platform::clock::{ScaledClock, thread_cpu_ns};

    #[test]
    fn a_wait_sleeps_to_its_deadline_and_a_notification_or_a_ring_ends_it_early() {
        let prefix = format!("ap-wake-{}", std::process::id());
        let transport = Transport::new(&prefix, "loop").unwrap();
        let bell = Arc::new(Doorbell::new().unwrap());
        let mut wake = EventWake::new(&transport, bell.clone()).unwrap();
        let notifier = transport.notifier(topic::OBSERVATION).unwrap();
        let clock = ScaledClock::real_time();
        // No event: it sleeps (CPU time, not a wall-time bound: a loaded machine may
        // oversleep, never spin) until the deadline.
        let (t0, cpu0) = (clock.now(), thread_cpu_ns());
        assert_eq!(wake.wait(&clock, t0 + 50 * 1_000_000), Woken::Deadline);
        assert!(clock.now() >= t0 + 50 * 1_000_000);
        let cpu = thread_cpu_ns().saturating_sub(cpu0);
        assert!(cpu < 10_000_000, "{cpu} ns of CPU in a 50 ms wait");
        // A notification, then a ring, each end a wait of an hour, once.
        let hour = 3_600 * 1_000_000_000;
        notifier.notify().unwrap();
        assert_eq!(wake.wait(&clock, clock.now() + hour), Woken::Event);
        bell.ring();
        assert_eq!(wake.wait(&clock, clock.now() + hour), Woken::Event);
        let t1 = clock.now();
        assert_eq!(wake.wait(&clock, t1 + 1_000_000), Woken::Deadline);
        assert_eq!(wake.errors(), 0);
    }
}
