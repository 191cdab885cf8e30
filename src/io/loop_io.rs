//! Application glue: the control loop's I/O sides implemented over the real adapters
//! (iceoryx2 for observations and outputs). The loop itself knows only its traits.
//!
//! Publishing goes through a thread of its own: iceoryx2 0.10 allocates a small
//! reference-counted state on every loan, which the loop's rules forbid inside a cycle,
//! so the cycle only pushes into a lock-free fixed-capacity queue ([`QueuedOutputs`])
//! that the [`OutputThread`] drains and publishes (as PX4's logger runs beside the
//! controllers). Receiving observations in place does not allocate.

use crate::io::transport::{Transport, TransportError, topic};
use crate::msg::{FusedEstimate, Observation, StageTimings};
use crate::rt::control_loop::{ObservationIo, OutputIo};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use iceoryx2::sample::Sample;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// What the [`PublisherMonitor`] saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PublisherStatus {
    /// Observation publishers alive at the last check.
    pub publishers: u64,
    /// Times the last observation publisher went away (exited or died).
    pub losses: u64,
    /// Dead nodes (crashed processes) whose resources were cleaned up.
    pub dead_nodes_cleaned: u64,
}

/// Watches, beside the loop, whether anyone publishes observations: every `interval` it
/// removes the resources of dead nodes (so a crashed camera process stops counting as a
/// publisher) and counts the observation publishers. A publisher that goes away is
/// reported once (`tracing` warning) and counted; its return is reported too. The loop
/// itself sees the same event as stale observations and holds.
pub struct PublisherMonitor {
    stop: Arc<AtomicBool>,
    status: Arc<[AtomicU64; 3]>,
    thread: Option<JoinHandle<()>>,
    /// Disconnected when the thread ends, so stopping can wait for it with a timeout.
    ended: std::sync::mpsc::Receiver<()>,
}

/// How long stopping waits for the monitor thread before leaving it behind.
const MONITOR_STOP_TIMEOUT: Duration = Duration::from_secs(2);

impl PublisherMonitor {
    /// Starts watching `<prefix>/observation` with a node of its own.
    pub fn start(prefix: &str, interval: Duration) -> Result<Self, TransportError> {
        let stop = Arc::new(AtomicBool::new(false));
        let status: Arc<[AtomicU64; 3]> = Arc::new(std::array::from_fn(|_| AtomicU64::new(0)));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (ended_tx, ended) = std::sync::mpsc::channel::<()>();
        let prefix = prefix.to_string();
        let thread = {
            let (stop, status) = (stop.clone(), status.clone());
            std::thread::Builder::new()
                .name("publisher-monitor".into())
                .spawn(move || {
                    let _ended = ended_tx;
                    // iceoryx2 nodes are not Send: create it on this thread.
                    let transport = match Transport::new(&prefix, "publisher-monitor")
                        .and_then(|t| t.publishers::<Observation>(topic::OBSERVATION).map(|_| t))
                    {
                        Ok(t) => {
                            let _ = ready_tx.send(Ok(()));
                            t
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let mut seen = false;
                    while !stop.load(Ordering::Acquire) {
                        let cleaned = transport.cleanup_dead_nodes();
                        status[2].fetch_add(cleaned, Ordering::AcqRel);
                        if cleaned > 0 {
                            tracing::warn!("removed {cleaned} dead iceoryx2 node(s)");
                        }
                        let n = transport
                            .publishers::<Observation>(topic::OBSERVATION)
                            .unwrap_or(0) as u64;
                        if seen && n == 0 {
                            status[1].fetch_add(1, Ordering::AcqRel);
                            tracing::warn!(
                                "the observation publisher on `{}/{}` is gone (exited or died)",
                                transport.prefix(),
                                topic::OBSERVATION
                            );
                        } else if !seen && n > 0 && status[1].load(Ordering::Acquire) > 0 {
                            tracing::info!("an observation publisher is back");
                        }
                        status[0].store(n, Ordering::Release);
                        seen = n > 0;
                        std::thread::park_timeout(interval);
                    }
                })
                .map_err(|e| TransportError::Node {
                    name: "publisher-monitor thread".into(),
                    message: e.to_string(),
                })?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(TransportError::Node {
                    name: "publisher-monitor thread".into(),
                    message: "exited during start-up".into(),
                });
            }
        }
        Ok(Self {
            stop,
            status,
            thread: Some(thread),
            ended,
        })
    }

    /// The status so far.
    pub fn status(&self) -> PublisherStatus {
        PublisherStatus {
            publishers: self.status[0].load(Ordering::Acquire),
            losses: self.status[1].load(Ordering::Acquire),
            dead_nodes_cleaned: self.status[2].load(Ordering::Acquire),
        }
    }

    /// Stops the thread and returns the final status.
    pub fn stop(mut self) -> PublisherStatus {
        self.halt(MONITOR_STOP_TIMEOUT);
        self.status()
    }

    /// Stops the thread, waiting up to `timeout` for it to end; the final status, or
    /// `None` if the thread was still running (and was left behind). For callers that
    /// must know the monitor no longer maps the services (tests that alter them).
    pub fn stop_within(mut self, timeout: Duration) -> Option<PublisherStatus> {
        self.halt(timeout).then(|| self.status())
    }

    /// Stops the thread; one stuck in iceoryx2 for `timeout` is left behind (and
    /// reported) so that the controller can still exit. Whether the thread ended.
    fn halt(&mut self, timeout: Duration) -> bool {
        self.stop.store(true, Ordering::Release);
        let Some(t) = self.thread.take() else {
            return true;
        };
        t.thread().unpark();
        match self.ended.recv_timeout(timeout) {
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                tracing::warn!(
                    "the publisher monitor did not stop within {timeout:?}; left behind"
                );
                false
            }
            _ => {
                let _ = t.join();
                true
            }
        }
    }
}

impl Drop for PublisherMonitor {
    fn drop(&mut self) {
        self.halt(MONITOR_STOP_TIMEOUT);
    }
}

/// Observations from iceoryx2, read in place: the newest sample is held (borrowed from
/// shared memory) until a newer one arrives, and one lent to a pending decision until
/// it is back.
pub struct IceoryxObservations {
    subscriber: Subscriber<ipc::Service, Observation, ()>,
    current: Option<Sample<ipc::Service, Observation, ()>>,
    lent: Option<Sample<ipc::Service, Observation, ()>>,
    receive_errors: u64,
    superseded: u64,
}

impl IceoryxObservations {
    /// Subscribes to `<prefix>/observation`.
    pub fn new(transport: &Transport) -> Result<Self, TransportError> {
        Ok(Self {
            subscriber: transport.subscriber::<Observation>(topic::OBSERVATION)?,
            current: None,
            lent: None,
            receive_errors: 0,
            superseded: 0,
        })
    }

    /// Receive calls that failed (the connection was broken).
    pub fn receive_errors(&self) -> u64 {
        self.receive_errors
    }

    /// Observations that arrived but were replaced by a newer one before the loop used
    /// them (frames the loop skipped).
    pub fn superseded(&self) -> u64 {
        self.superseded
    }
}

impl ObservationIo for IceoryxObservations {
    fn receive(&mut self) -> bool {
        let mut fresh = false;
        // Bounded: the subscriber buffers at most SUBSCRIBER_BUFFER samples.
        for _ in 0..=crate::io::transport::SUBSCRIBER_BUFFER {
            if self.lent.is_some() {
                // Two may be borrowed (`subscriber_max_borrowed_samples`): with one lent,
                // the current one goes before the next is taken (if there is one).
                match self.subscriber.has_samples() {
                    Ok(true) => self.current = None,
                    Ok(false) => break,
                    Err(_) => {
                        self.receive_errors += 1;
                        break;
                    }
                }
            }
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if fresh {
                        self.superseded += 1;
                    }
                    // Release the old sample before holding the new one.
                    self.current = None;
                    self.current = Some(sample);
                    fresh = true;
                }
                Ok(None) => break,
                Err(_) => {
                    self.receive_errors += 1;
                    break;
                }
            }
        }
        // A newer one taken back by the publisher (safe overflow) after `has_samples`
        // leaves none: lost, as its sequence number will show.
        fresh && self.current.is_some()
    }

    fn current(&self) -> Option<&Observation> {
        self.current.as_ref().map(|s| s.payload())
    }

    fn superseded(&self) -> u64 {
        self.superseded
    }

    /// A sample's payload stays where it is in shared memory, unused by the publisher,
    /// while the sample is held.
    const LENDS: bool = true;

    fn lend_current(&mut self) {
        self.lent = self.current.take();
    }

    fn release_lent(&mut self) {
        self.lent = None;
    }
}

/// Fused estimates and stage timings published over iceoryx2.
pub struct IceoryxOutputs {
    fused: Publisher<ipc::Service, FusedEstimate, ()>,
    timings: Publisher<ipc::Service, StageTimings, ()>,
    send_errors: u64,
}

impl IceoryxOutputs {
    /// Publishers on `<prefix>/fused_estimate` and `<prefix>/stage_timings`.
    pub fn new(transport: &Transport) -> Result<Self, TransportError> {
        Ok(Self {
            fused: transport.publisher::<FusedEstimate>(topic::FUSED_ESTIMATE)?,
            timings: transport.publisher::<StageTimings>(topic::STAGE_TIMINGS)?,
            send_errors: 0,
        })
    }

    /// Publishes that failed (no loan available or a broken connection).
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }
}

impl OutputIo for IceoryxOutputs {
    fn fused(&mut self, estimate: &FusedEstimate) {
        let ok = self
            .fused
            .loan_uninit()
            .map(|s| s.write_payload(*estimate).send().is_ok());
        if !matches!(ok, Ok(true)) {
            self.send_errors += 1;
        }
    }

    fn timings(&mut self, timings: &StageTimings) {
        let ok = self
            .timings
            .loan_uninit()
            .map(|s| s.write_payload(*timings).send().is_ok());
        if !matches!(ok, Ok(true)) {
            self.send_errors += 1;
        }
    }
}

/// Capacity of the queue between the loop and the output thread (1 s of cycles at
/// 100 Hz plus estimates).
pub const OUTPUT_QUEUE: usize = 256;

/// One message for the output thread.
#[derive(Clone, Copy, Debug)]
#[allow(clippy::large_enum_variant)] // both are small, fixed-size, copied by value on purpose
pub enum OutputMessage {
    /// A fused estimate.
    Fused(FusedEstimate),
    /// One cycle's timings.
    Timings(StageTimings),
}

type OutputQueue = heapless::spsc::Queue<OutputMessage, OUTPUT_QUEUE>;

/// The loop's output side: pushes into the lock-free queue, never blocks or allocates;
/// a full queue drops the message and counts it.
pub struct QueuedOutputs {
    producer: heapless::spsc::Producer<'static, OutputMessage>,
    dropped: Arc<AtomicU64>,
}

impl QueuedOutputs {
    /// Messages dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl OutputIo for QueuedOutputs {
    fn fused(&mut self, estimate: &FusedEstimate) {
        if self
            .producer
            .enqueue(OutputMessage::Fused(*estimate))
            .is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn timings(&mut self, timings: &StageTimings) {
        if self
            .producer
            .enqueue(OutputMessage::Timings(*timings))
            .is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The thread that publishes what the loop queued. Stops (after draining) when dropped.
pub struct OutputThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<u64, TransportError>>>,
}

impl OutputThread {
    /// Starts the output thread on `<prefix>` and returns it with the loop's side of
    /// the queue. The queue is allocated here, once, and lives for the process.
    pub fn start(prefix: &str) -> Result<(Self, QueuedOutputs), TransportError> {
        let queue: &'static mut OutputQueue = Box::leak(Box::new(OutputQueue::new()));
        let (producer, mut consumer) = queue.split();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let prefix = prefix.to_string();
        let stop_flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("outputs".into())
            .spawn(move || {
                // iceoryx2 ports are not Send: create them on this thread.
                let made = Transport::new(&prefix, "controller-outputs")
                    .and_then(|t| IceoryxOutputs::new(&t).map(|o| (t, o)));
                let (_transport, mut outputs) = match made {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return Ok(0);
                    }
                };
                loop {
                    let stopping = stop_flag.load(Ordering::Acquire);
                    while let Some(m) = consumer.dequeue() {
                        match m {
                            OutputMessage::Fused(e) => outputs.fused(&e),
                            OutputMessage::Timings(t) => outputs.timings(&t),
                        }
                    }
                    if stopping {
                        return Ok(outputs.send_errors());
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            })
            .map_err(|e| TransportError::Node {
                name: "outputs thread".into(),
                message: e.to_string(),
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(TransportError::Node {
                    name: "outputs thread".into(),
                    message: "exited during start-up".into(),
                });
            }
        }
        let outputs = QueuedOutputs {
            producer,
            dropped: Arc::new(AtomicU64::new(0)),
        };
        Ok((
            Self {
                stop,
                handle: Some(handle),
            },
            outputs,
        ))
    }

    /// Drains the queue, stops the thread and returns the publish errors it counted.
    pub fn stop(mut self) -> u64 {
        self.join()
    }

    fn join(&mut self) -> u64 {
        self.stop.store(true, Ordering::Release);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .and_then(Result::ok)
            .unwrap_or(0)
    }
}

impl Drop for OutputThread {
    fn drop(&mut self) {
        self.join();
    }
}
