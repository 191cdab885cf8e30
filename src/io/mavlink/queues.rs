//! The lock-free SPSC queues between the link's threads and the control loop: their
//! capacities, and the heap allocation both ends of one queue share.

use std::ptr::NonNull;

/// Slots of the receive queue (heapless keeps one slot free).
pub(super) const RX_QUEUE_SLOTS: usize = 512;

/// Messages the receive queue holds before new ones are dropped (and counted as
/// [`LinkCounters::queue_overflow`](super::LinkCounters::queue_overflow)). At 100 Hz
/// polling this absorbs a burst of about 51,000 messages/s.
pub const RX_QUEUE_CAPACITY: usize = RX_QUEUE_SLOTS - 1;

/// Slots of the send queue (heapless keeps one slot free).
pub(super) const TX_QUEUE_SLOTS: usize = 64;

/// Frames the send queue holds; a frame sent when it is full is dropped and counted
/// ([`LinkCounters::send_queue_full`](super::LinkCounters::send_queue_full)). A cycle sends
/// at most 3.
pub const TX_QUEUE_CAPACITY: usize = TX_QUEUE_SLOTS - 1;

/// The heap allocation of one SPSC queue (receive or send), shared by its producer
/// and consumer threads for the lifetime of a [`MavlinkLink`](super::MavlinkLink).
pub(super) struct QueueAllocation<T, const N: usize>(NonNull<heapless::spsc::Queue<T, N>>);

impl<T, const N: usize> QueueAllocation<T, N> {
    /// Allocates an empty queue and splits it. The endpoints claim `'static`; the
    /// caller must drop both of them (join the thread owning one end) before the
    /// returned allocation.
    pub(super) fn new() -> (
        Self,
        heapless::spsc::Producer<'static, T>,
        heapless::spsc::Consumer<'static, T>,
    ) {
        let queue: &'static mut heapless::spsc::Queue<T, N> =
            Box::leak(Box::new(heapless::spsc::Queue::new()));
        let ptr = NonNull::from(&mut *queue);
        let (producer, consumer) = queue.split();
        (Self(ptr), producer, consumer)
    }
}

impl<T, const N: usize> Drop for QueueAllocation<T, N> {
    fn drop(&mut self) {
        // SAFETY: the pointer came from `Box::leak` in `new` and is freed only here,
        // once. `MavlinkLink` declares its consumer and producer before these fields
        // (so they are dropped first) and joins the receive and send threads, which own
        // the other ends, in its own `Drop` before any field is dropped; `open` keeps
        // the same order on its error path. No reference into the queue outlives this
        // call.
        unsafe { drop(Box::from_raw(self.0.as_ptr())) };
    }
}

// SAFETY: the allocation is only reached through the producer and consumer endpoints,
// which heapless makes `Send` for `Send` items, and freed once in `Drop`; moving the
// owner to another thread moves no shared access with it.
unsafe impl<T: Send, const N: usize> Send for QueueAllocation<T, N> {}
