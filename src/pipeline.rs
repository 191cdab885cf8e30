//! Application glue: the control loop's I/O sides implemented over the real adapters
//! (iceoryx2 for observations and outputs). The loop itself knows only its traits.
//!
//! Publishing goes through a thread of its own: iceoryx2 0.10 allocates a small
//! reference-counted state on every loan, which the loop's rules forbid inside a cycle,
//! so the cycle only pushes into a lock-free fixed-capacity queue ([`QueuedOutputs`])
//! that the [`OutputThread`] drains and publishes (as PX4's logger runs beside the
//! controllers). Receiving observations in place does not allocate.

use crate::control_loop::{ObservationIo, OutputIo};
use crate::messages::{FusedEstimate, Observation, StageTimings};
use crate::transport::{Transport, TransportError, topic};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use iceoryx2::sample::Sample;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Observations from iceoryx2, read in place: the newest sample is held (borrowed from
/// shared memory) until a newer one arrives.
pub struct IceoryxObservations {
    subscriber: Subscriber<ipc::Service, Observation, ()>,
    current: Option<Sample<ipc::Service, Observation, ()>>,
    receive_errors: u64,
    superseded: u64,
}

impl IceoryxObservations {
    /// Subscribes to `<prefix>/observation`.
    pub fn new(transport: &Transport) -> Result<Self, TransportError> {
        Ok(Self {
            subscriber: transport.subscriber::<Observation>(topic::OBSERVATION)?,
            current: None,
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
        for _ in 0..=crate::transport::SUBSCRIBER_BUFFER {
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
        fresh
    }

    fn current(&self) -> Option<&Observation> {
        self.current.as_ref().map(|s| s.payload())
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
