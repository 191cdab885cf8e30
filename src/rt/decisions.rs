//! Where the loop's decisions are made: in the cycle ([`InlineDecisions`], for the
//! offline twin and tests on a manual clock) or on a worker thread
//! ([`DecisionWorker`], the product).
//!
//! The learned policy's forward pass takes 0.9 ms warm and several ms after the loop
//! idled between views or when another process shares the core, which is most of a
//! 10 ms period. On the worker the cycle only hands over the view's state (its small
//! parts copied into a preallocated request, its 400 KB feature map by reference, read
//! in place where the loop holds it) and, in a later cycle, takes the decision back; the
//! camera holds at the settled viewpoint meanwhile. The hand-over moves one boxed
//! request through two bounded `std::sync::mpsc` channels (`try_send` / `try_recv`: no
//! lock held across a decision, no allocation, never blocking the loop).
//!
//! The map is checked where it is read: a map that is not finite is not given to the
//! policy ([`DecisionDone::decision`] is `None`). Scanning and copying the map took the
//! cycle 100-500 us per view, and up to 2.5 ms in a 100,000-cycle bench (shared memory
//! written by the camera's core, read cold); the worker's forward pass reads it anyway.
//!
//! The worker rings the loop's doorbell ([`Doorbell`]) when a decision is ready, so the
//! loop's next wake takes it at once, not a period later.
//!
//! The loop tells the worker when a view is about to be taken ([`Decisions::prepare`]:
//! the camera settled at its target, or an active-view ended). From then until the
//! view's request comes, for at most `warm_for`, the worker calls
//! [`Policy::keep_warm`] back to back (the network's forward pass on a blank state), so
//! the decision runs on warm caches: on a loaded machine other work evicts the 7-9 MB of
//! weights from the shared cache within milliseconds, and a forward pass after a pause
//! took 3 to 4 times its back-to-back time.

use crate::algo::policy::{
    Decision, EvidenceNeed, POSE_HISTORY, Policy, PoseEvidence, ViewEvidence, ViewState,
};
use crate::algo::rig::Rig;
use crate::algo::skeleton::Pose;
use crate::msg::{MAX_PEOPLE, MAX_VIEWS};
use crate::platform::doorbell::Doorbell;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::time::Duration;

/// A decision the policy made, with its compute time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecisionDone {
    /// What the policy chose; `None` if the view's feature map was not finite (the
    /// policy was not asked).
    pub decision: Option<Decision>,
    /// Time the policy took to decide, ns (measured where it ran).
    pub compute_ns: u64,
}

/// The loop's access to its policy.
pub trait Decisions {
    /// The policy's short name.
    fn name(&self) -> &'static str;
    /// The evidence the policy decides on.
    fn needs(&self) -> EvidenceNeed;
    /// Asks for a decision on the `view`'s state. `starts` is `Some(first camera)` when
    /// this view is the first of a new active-view. Never blocks; false if a request is
    /// still pending (the loop makes one request at a time, so this means a broken
    /// worker). If this returns true, the view's feature map may be read in place until
    /// [`Self::poll`] has returned the decision (see [`LentView`]).
    fn request(&mut self, starts: Option<usize>, view: LentView) -> bool;
    /// The decision of the pending request once it is made. Never blocks.
    fn poll(&mut self) -> Option<DecisionDone>;
    /// A view is about to be taken: the decider may warm its policy up until the
    /// view's request. Never blocks.
    fn prepare(&mut self);
}

/// Decides in the caller's thread: `request` runs the policy, the next `poll` returns
/// its decision (the same cycle, for the loop).
#[derive(Debug)]
pub struct InlineDecisions<P> {
    policy: P,
    done: Option<DecisionDone>,
}

impl<P: Policy> InlineDecisions<P> {
    /// Wraps `policy`.
    pub fn new(policy: P) -> Self {
        Self { policy, done: None }
    }
}

impl<P: Policy> Decisions for InlineDecisions<P> {
    fn name(&self) -> &'static str {
        self.policy.name()
    }

    fn needs(&self) -> EvidenceNeed {
        self.policy.needs()
    }

    fn request(&mut self, starts: Option<usize>, view: LentView) -> bool {
        if self.done.is_some() {
            return false;
        }
        self.done = Some(decide(&mut self.policy, starts, view.state()));
        true
    }

    fn poll(&mut self) -> Option<DecisionDone> {
        self.done.take()
    }

    /// Nothing: the decision runs in the cycle that asks for it.
    fn prepare(&mut self) {}
}

fn decide<P: Policy + ?Sized>(
    policy: &mut P,
    starts: Option<usize>,
    state: &ViewState,
) -> DecisionDone {
    let t0 = crate::platform::clock::monotonic_ns();
    let finite = state.evidence.is_none_or(|e| all_finite(e.features));
    let decision = finite.then(|| {
        if let Some(first) = starts {
            policy.start_active_view(state.rig, first);
        }
        policy.decide(state)
    });
    DecisionDone {
        decision,
        compute_ns: crate::platform::clock::monotonic_ns().saturating_sub(t0),
    }
}

/// Whether every value is finite: none has all its exponent bits set. An integer OR
/// over all values, without an early exit, so it vectorises (a float sum would be one
/// dependent chain of 100,000 additions).
fn all_finite(values: &[f32]) -> bool {
    const EXPONENT: u32 = 0x7f80_0000;
    values.iter().fold(0u32, |bad, v| {
        bad | u32::from(v.to_bits() & EXPONENT == EXPONENT)
    }) == 0
}

/// A view's state handed to [`Decisions::request`] with its feature map lent: the
/// lender keeps the map allocated and unchanged until the request's decision is back, so
/// a worker reads it in place after `request` has returned (no copy of its 400 KB in the
/// cycle). Building one is the only unsafe step of a request; `MapRef` is how the
/// worker holds the map meanwhile.
#[derive(Clone, Copy)]
pub struct LentView<'s, 'a> {
    state: &'s ViewState<'a>,
}

impl<'s, 'a> LentView<'s, 'a> {
    /// Lends `state`'s feature map.
    ///
    /// # Safety
    /// If [`Decisions::request`] accepts this view (returns true), the evidence's
    /// feature map stays allocated and unchanged until [`Decisions::poll`] has returned
    /// the request's decision (forever if it never does).
    pub unsafe fn new(state: &'s ViewState<'a>) -> Self {
        Self { state }
    }

    /// A state without evidence, so without a map to keep; `None` if it has evidence.
    pub fn without_map(state: &'s ViewState<'a>) -> Option<Self> {
        state.evidence.is_none().then_some(Self { state })
    }

    /// The view's state.
    pub fn state(&self) -> &'s ViewState<'a> {
        self.state
    }
}

/// A lent feature map as the worker holds it: taken from a [`LentView`] by
/// [`MapRef::lent`], read by [`MapRef::get`] while the request is out.
#[derive(Clone, Copy)]
struct MapRef {
    ptr: *const f32,
    len: usize,
}

impl MapRef {
    /// No map (a valid empty slice).
    const EMPTY: Self = Self {
        ptr: std::ptr::NonNull::dangling().as_ptr(),
        len: 0,
    };

    /// The feature map of `view`'s evidence (empty without evidence).
    fn lent(view: &LentView) -> Self {
        view.state.evidence.map_or(Self::EMPTY, |ev| Self {
            ptr: ev.features.as_ptr(),
            len: ev.features.len(),
        })
    }

    /// The map, read in place. A map other than `EMPTY` is held only while the request
    /// that carries it is out (from `fill` to the `poll` that returns its decision).
    fn get(&self) -> &[f32] {
        // SAFETY: `EMPTY` is a valid empty slice; any other map was taken from a
        // `LentView`, whose lender keeps it allocated and unchanged until the decision
        // of the request carrying it is back, which is after this read.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

// SAFETY: a MapRef is only read, by one thread at a time (the worker, while the request
// is in its hands), from memory a `LentView`'s contract keeps alive and unchanged.
unsafe impl Send for MapRef {}

/// A view's state: what crosses to the worker (allocated once, reused).
struct Request {
    starts: Option<usize>,
    current: usize,
    visited: heapless::Vec<usize, MAX_VIEWS>,
    has_evidence: bool,
    features: MapRef,
    people_detected: usize,
    people: heapless::Vec<Pose, MAX_PEOPLE>,
    first_of_sequence: bool,
    pose: Option<OwnedPoses>,
    confidence: Option<f32>,
    done: Option<DecisionDone>,
}

#[derive(Clone, Copy)]
struct OwnedPoses {
    current: Pose,
    partial: Pose,
    history: [Pose; POSE_HISTORY],
}

impl Request {
    fn new() -> Box<Self> {
        Box::new(Self {
            starts: None,
            current: 0,
            visited: heapless::Vec::new(),
            has_evidence: false,
            features: MapRef::EMPTY,
            people_detected: 0,
            people: heapless::Vec::new(),
            first_of_sequence: false,
            pose: None,
            confidence: None,
            done: None,
        })
    }

    /// Copies `state` in, its feature map by reference (its oracle is not carried: the
    /// worker serves the product).
    fn fill(&mut self, starts: Option<usize>, view: LentView) {
        let state = view.state();
        self.starts = starts;
        self.current = state.current;
        self.visited.clear();
        for &v in state.visited.iter().take(MAX_VIEWS) {
            let _ = self.visited.push(v);
        }
        self.done = None;
        self.has_evidence = state.evidence.is_some();
        self.features = MapRef::lent(&view);
        let Some(ev) = state.evidence else {
            self.pose = None;
            return;
        };
        self.people_detected = ev.people_detected;
        self.people.clear();
        for p in ev.people.iter().take(MAX_PEOPLE) {
            let _ = self.people.push(*p);
        }
        self.first_of_sequence = ev.first_of_sequence;
        self.confidence = ev.confidence;
        self.pose = ev.pose.map(|p| OwnedPoses {
            current: *p.current,
            partial: *p.partial,
            history: *p.history,
        });
    }

    /// Runs `policy` on the carried state and stores its decision.
    fn decide(&mut self, policy: &mut dyn Policy, rig: &Rig) {
        let pose = self.pose.as_ref().map(|p| PoseEvidence {
            current: &p.current,
            partial: &p.partial,
            history: &p.history,
        });
        let evidence = ViewEvidence {
            features: self.features.get(),
            people_detected: self.people_detected,
            people: &self.people,
            first_of_sequence: self.first_of_sequence,
            pose,
            confidence: self.confidence,
        };
        let state = ViewState {
            rig,
            current: self.current,
            visited: &self.visited,
            evidence: self.has_evidence.then_some(&evidence),
            oracle: None,
        };
        self.done = Some(decide(policy, self.starts, &state));
    }
}

/// What the loop sends the worker.
enum ToWorker {
    /// Keep the policy warm until the next request (or for the warm time).
    Warm,
    /// Decide on the carried view.
    Decide(Box<Request>),
}

/// The policy on its own thread. Dropping it stops and joins the thread.
pub struct DecisionWorker {
    name: &'static str,
    needs: EvidenceNeed,
    /// The request buffer while no request is pending.
    spare: Option<Box<Request>>,
    to_worker: Option<SyncSender<ToWorker>>,
    from_worker: Receiver<Box<Request>>,
    thread: Option<std::thread::JoinHandle<()>>,
    lost: bool,
    /// A warm-up hint was sent since the last request (so at most one hint and one
    /// request are ever queued).
    hinted: bool,
}

impl std::fmt::Debug for DecisionWorker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DecisionWorker")
            .field("name", &self.name)
            .field("pending", &self.spare.is_none())
            .finish()
    }
}

impl DecisionWorker {
    /// Starts the worker thread with `policy` and its own copy of `rig`. With
    /// `realtime_priority` > 0 the thread runs under SCHED_FIFO at that priority (give
    /// it one below the loop's, so the loop preempts it on a shared core); a refusal
    /// is logged and it runs on the normal scheduler. After each
    /// [`Decisions::prepare`] it calls [`Policy::keep_warm`] back to back until the
    /// next request comes or `warm_for` has passed (never with `None`). It rings
    /// `ready` (if given) after each decision, once the decision can be polled.
    pub fn spawn(
        policy: Box<dyn Policy>,
        rig: Rig,
        realtime_priority: u8,
        warm_for: Option<Duration>,
        ready: Option<Arc<Doorbell>>,
    ) -> std::io::Result<Self> {
        let name = policy.name();
        let needs = policy.needs();
        // Room for a request and a warm-up hint: neither send ever waits.
        let (to_worker, requests) = sync_channel::<ToWorker>(2);
        let (replies, from_worker) = sync_channel::<Box<Request>>(1);
        let thread = std::thread::Builder::new()
            .name("decisions".into())
            .spawn(move || {
                let mut policy = policy;
                crate::platform::clock::set_realtime_priority(realtime_priority);
                crate::platform::clock::flush_denormals_to_zero();
                let warm_ns =
                    warm_for.map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
                // While warming: when the warm-up ends (monotonic ns).
                let mut warm_until: Option<u64> = None;
                loop {
                    let next = match warm_until {
                        Some(until) => match requests.try_recv() {
                            Err(TryRecvError::Empty) => {
                                if crate::platform::clock::monotonic_ns().get() < until {
                                    policy.keep_warm();
                                } else {
                                    warm_until = None;
                                }
                                continue;
                            }
                            next => next.ok(),
                        },
                        None => requests.recv().ok(),
                    };
                    let mut req = match next {
                        Some(ToWorker::Warm) => {
                            warm_until = (warm_ns > 0).then(|| {
                                crate::platform::clock::monotonic_ns()
                                    .get()
                                    .saturating_add(warm_ns)
                            });
                            continue;
                        }
                        Some(ToWorker::Decide(req)) => req,
                        None => break,
                    };
                    warm_until = None;
                    req.decide(policy.as_mut(), &rig);
                    if replies.send(req).is_err() {
                        break;
                    }
                    if let Some(bell) = &ready {
                        bell.ring();
                    }
                }
            })?;
        Ok(Self {
            name,
            needs,
            spare: Some(Request::new()),
            to_worker: Some(to_worker),
            from_worker,
            thread: Some(thread),
            lost: false,
            hinted: false,
        })
    }
}

impl Decisions for DecisionWorker {
    fn name(&self) -> &'static str {
        self.name
    }

    fn needs(&self) -> EvidenceNeed {
        self.needs
    }

    fn request(&mut self, starts: Option<usize>, view: LentView) -> bool {
        let (Some(mut req), Some(tx)) = (self.spare.take(), self.to_worker.as_ref()) else {
            return false;
        };
        req.fill(starts, view);
        match tx.try_send(ToWorker::Decide(req)) {
            Ok(()) => {
                self.hinted = false;
                true
            }
            Err(TrySendError::Full(m) | TrySendError::Disconnected(m)) => {
                // Unreachable while the worker lives (one request and one hint at most
                // in a channel of two).
                if let ToWorker::Decide(r) = m {
                    self.spare = Some(r);
                }
                false
            }
        }
    }

    fn poll(&mut self) -> Option<DecisionDone> {
        match self.from_worker.try_recv() {
            Ok(mut req) => {
                // The map is no longer lent: drop the reference to it.
                req.features = MapRef::EMPTY;
                let done = req.done.take();
                self.spare = Some(req);
                done
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                if !std::mem::replace(&mut self.lost, true) {
                    tracing::error!("the decision worker stopped: the loop holds its target");
                }
                None
            }
        }
    }

    /// Hands the worker a warm-up hint, once between two requests and only while
    /// none is pending.
    fn prepare(&mut self) {
        if let (Some(tx), Some(_), false) = (&self.to_worker, &self.spare, self.hinted) {
            self.hinted = tx.try_send(ToWorker::Warm).is_ok();
        }
    }
}

impl Drop for DecisionWorker {
    fn drop(&mut self) {
        self.to_worker = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::policy::RandomPolicy;
    use crate::algo::rig::Rig;
    use std::time::{Duration, Instant};

    fn wait(w: &mut DecisionWorker) -> DecisionDone {
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(d) = w.poll() {
                return d;
            }
            assert!(Instant::now() < until, "no decision within 10 s");
            std::thread::yield_now();
        }
    }

    #[test]
    fn the_worker_decides_as_the_policy_does_inline() {
        let rig = Rig::panoptic_hd();
        let mut inline = InlineDecisions::new(RandomPolicy::new(4, 7));
        let mut worker = DecisionWorker::spawn(
            Box::new(RandomPolicy::new(4, 7)),
            rig.clone(),
            0,
            None,
            None,
        )
        .unwrap();
        assert_eq!(worker.name(), inline.name());
        let mut visited: Vec<usize> = vec![3];
        for k in 0..12 {
            let starts = (k % 4 == 0).then_some(3);
            if starts.is_some() {
                visited = vec![3];
            }
            let state = ViewState {
                rig: &rig,
                current: *visited.last().unwrap(),
                visited: &visited,
                evidence: None,
                oracle: None,
            };
            assert!(ask(&mut inline, starts, &state));
            assert!(!ask(&mut inline, starts, &state), "one request at a time");
            assert!(ask(&mut worker, starts, &state));
            assert!(!ask(&mut worker, starts, &state), "one request at a time");
            let a = inline.poll().expect("inline decides at once");
            let b = wait(&mut worker);
            assert_eq!(a.decision, b.decision, "request {k}");
            if let Some(Decision::Next(to)) = a.decision {
                visited.push(rig.nearest_camera(to));
            }
        }
    }

    #[test]
    fn a_worker_that_stopped_leaves_the_loop_waiting() {
        struct Panics;
        impl Policy for Panics {
            fn name(&self) -> &'static str {
                "panics"
            }
            fn decide(&mut self, _: &ViewState) -> Decision {
                panic!("policy failure (expected by the test)")
            }
        }
        let rig = Rig::panoptic_hd();
        let mut worker =
            DecisionWorker::spawn(Box::new(Panics), rig.clone(), 0, None, None).unwrap();
        let state = ViewState {
            rig: &rig,
            current: 0,
            visited: &[0],
            evidence: None,
            oracle: None,
        };
        assert!(ask(&mut worker, Some(0), &state));
        let until = Instant::now() + Duration::from_secs(10);
        while !worker.lost {
            assert_eq!(worker.poll(), None);
            assert!(Instant::now() < until, "the stop was not noticed");
            std::thread::yield_now();
        }
        assert!(
            !ask(&mut worker, None, &state),
            "no request without a worker"
        );
    }

    /// Counts its warm-ups; stops at every decision.
    struct Warmed(Arc<std::sync::atomic::AtomicUsize>);

    impl Policy for Warmed {
        fn name(&self) -> &'static str {
            "warmed"
        }
        fn decide(&mut self, _: &ViewState) -> Decision {
            Decision::Stop
        }
        fn keep_warm(&mut self) {
            self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
    }

    /// Waits (a watchdog, not a timing) until `count` has reached `n`.
    fn reaches(count: &std::sync::atomic::AtomicUsize, n: usize) {
        let until = Instant::now() + Duration::from_secs(10);
        while count.load(std::sync::atomic::Ordering::SeqCst) < n {
            assert!(
                Instant::now() < until,
                "fewer than {n} warm-ups within 10 s"
            );
            std::thread::yield_now();
        }
    }

    #[test]
    fn a_prepared_worker_keeps_its_policy_warm_until_the_request() {
        use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};
        let rig = Rig::panoptic_hd();
        let count = Arc::new(AtomicUsize::new(0));
        let mut worker = DecisionWorker::spawn(
            Box::new(Warmed(count.clone())),
            rig.clone(),
            0,
            Some(Duration::from_secs(600)),
            None,
        )
        .unwrap();
        let state = ViewState {
            rig: &rig,
            current: 0,
            visited: &[0],
            evidence: None,
            oracle: None,
        };
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(count.load(SeqCst), 0, "no warm-up before a hint");
        for round in 0..3 {
            // Hints beyond the first are dropped: the request still finds room.
            for _ in 0..4 {
                worker.prepare();
            }
            reaches(&count, (round + 1) * 1000);
            assert!(ask(&mut worker, Some(0), &state), "round {round}");
            worker.prepare();
            assert_eq!(wait(&mut worker).decision, Some(Decision::Stop));
            // The request ended the warm-up, and a hint while it was pending was dropped.
            let after = count.load(SeqCst);
            std::thread::sleep(Duration::from_millis(20));
            assert_eq!(
                count.load(SeqCst),
                after,
                "round {round}: warmed after the request"
            );
        }
    }

    #[test]
    fn the_warm_up_ends_after_its_time_without_a_request() {
        use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};
        let rig = Rig::panoptic_hd();
        let count = Arc::new(AtomicUsize::new(0));
        let mut worker = DecisionWorker::spawn(
            Box::new(Warmed(count.clone())),
            rig.clone(),
            0,
            Some(Duration::from_millis(2)),
            None,
        )
        .unwrap();
        worker.prepare();
        reaches(&count, 1);
        // Past its 2 ms the worker waits for requests again: the count stays.
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            let before = count.load(SeqCst);
            std::thread::sleep(Duration::from_millis(50));
            if count.load(SeqCst) == before {
                break;
            }
            assert!(
                Instant::now() < until,
                "still warming 10 s after a 2 ms warm-up"
            );
        }
        let state = ViewState {
            rig: &rig,
            current: 0,
            visited: &[0],
            evidence: None,
            oracle: None,
        };
        assert!(ask(&mut worker, Some(0), &state));
        assert_eq!(wait(&mut worker).decision, Some(Decision::Stop));
    }

    #[test]
    fn a_decision_rings_the_doorbell_once_it_can_be_taken() {
        let rig = Rig::panoptic_hd();
        let bell = Arc::new(Doorbell::new().unwrap());
        let mut worker = DecisionWorker::spawn(
            Box::new(RandomPolicy::new(4, 7)),
            rig.clone(),
            0,
            None,
            Some(bell.clone()),
        )
        .unwrap();
        let state = ViewState {
            rig: &rig,
            current: 3,
            visited: &[3],
            evidence: None,
            oracle: None,
        };
        for k in 0..5 {
            assert!(!bell.take(), "request {k}: no ring before the request");
            assert!(ask(&mut worker, Some(3), &state));
            // A watchdog, not a timing: the ring ends the wait as soon as it comes.
            let fds = [bell.fd()];
            assert!(crate::platform::doorbell::wait_readable(
                &fds,
                Duration::from_secs(30)
            ));
            assert!(bell.take());
            assert!(
                worker.poll().is_some(),
                "request {k}: rung before the decision could be taken"
            );
        }
    }

    /// Requests a decision on a state without evidence (no map to keep alive).
    fn ask(d: &mut impl Decisions, starts: Option<usize>, state: &ViewState) -> bool {
        assert!(state.evidence.is_none());
        d.request(starts, LentView::without_map(state).expect("no map"))
    }

    #[test]
    fn a_map_is_finite_unless_a_value_is_nan_or_infinite() {
        let mut map = vec![0.5f32; crate::msg::MAP_LEN];
        map[3] = -f32::MAX;
        map[4] = f32::MIN_POSITIVE / 4.0;
        map[5] = -0.0;
        assert!(all_finite(&map));
        assert!(all_finite(&[]));
        for bad in [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for at in [0, 17, crate::msg::MAP_LEN - 1] {
                let keep = std::mem::replace(&mut map[at], bad);
                assert!(!all_finite(&map), "{bad} at {at}");
                map[at] = keep;
            }
        }
    }

    /// Counts the map's values above zero, so the decision says what it read.
    struct CountsMap;

    impl Policy for CountsMap {
        fn name(&self) -> &'static str {
            "counts-map"
        }
        fn needs(&self) -> EvidenceNeed {
            EvidenceNeed::MultiTarget
        }
        fn decide(&mut self, s: &ViewState) -> Decision {
            let e = s.evidence.expect("evidence");
            let n = e.features.iter().filter(|&&v| v > 0.0).count();
            Decision::Next(crate::algo::rig::ViewAngles {
                azimuth: n as f64,
                elevation: 0.0,
            })
        }
    }

    #[test]
    fn the_worker_reads_the_map_in_place_and_refuses_one_that_is_not_finite() {
        let rig = Rig::panoptic_hd();
        let mut worker =
            DecisionWorker::spawn(Box::new(CountsMap), rig.clone(), 0, None, None).unwrap();
        let mut map = crate::msg::resident_map();
        map[..5].fill(1.0);
        for (k, bad) in [0.0, f32::NAN, 2.0, f32::INFINITY, f32::NEG_INFINITY]
            .into_iter()
            .enumerate()
        {
            map[crate::msg::MAP_LEN - 1] = bad;
            let evidence = ViewEvidence {
                features: &map,
                people_detected: 1,
                people: &[],
                first_of_sequence: false,
                pose: None,
                confidence: None,
            };
            let state = ViewState {
                rig: &rig,
                current: 0,
                visited: &[0],
                evidence: Some(&evidence),
                oracle: None,
            };
            // SAFETY: `map` is neither changed nor dropped before `wait` has the decision.
            let view = unsafe { LentView::new(&state) };
            assert!(worker.request(None, view));
            let done = wait(&mut worker);
            let expected = match k {
                0 => Some(5.0),
                2 => Some(6.0),
                _ => None,
            };
            let got = done.decision.map(|d| match d {
                Decision::Next(a) => a.azimuth,
                Decision::Stop => f64::NAN,
            });
            assert_eq!(got, expected, "map {k} ends in {bad}");
        }
    }
}
