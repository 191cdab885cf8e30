//! The loop itself: [`ControlLoop`], which runs cycles on absolute deadlines
//! ([`ControlLoop::run`]) and serves the events between them
//! ([`ControlLoop::run_woken`]), and one cycle's stages in order (telemetry,
//! observation, decision, trajectory, setpoint, publish) with their timing.

use crate::algo::policy::{EvidenceNeed, POSE_HISTORY};
use crate::algo::rig::{Rig, ViewAngles};
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose};
use crate::msg::{FusedEstimate, MAX_VIEWS, STAGES, StageTimings};
use crate::platform::clock::{Clock, LoopNs, RealNs, ThreadUsage, monotonic_ns, thread_cpu_ns};
use crate::rt::control_loop::config::LoopConfig;
use crate::rt::control_loop::counters::{LoopCounters, OverrunCause, OverrunRecord};
use crate::rt::control_loop::failsafe::{FailsafeInput, FailsafeWatch};
use crate::rt::control_loop::io::{
    LoopIo, ObservationIo, OrbitSetpoint, OutputIo, Telemetry, VehicleIo,
};
use crate::rt::control_loop::order::{ObservationOrder, OrderVerdict};
use crate::rt::control_loop::overrun::{LateCycle, SlowDiagnosis};
use crate::rt::control_loop::phase::FramePhase;
use crate::rt::control_loop::trajectory::Trajectory;
use crate::rt::control_loop::view::{ActiveView, Phase, ViewUndo};
use crate::rt::control_loop::wake::{Deadlines, LoopWake, Woken};
use crate::rt::decisions::Decisions;

/// The loop's state. Generic over its I/O so the product and the tests run the same code.
pub struct ControlLoop<V, O, S, P, T> {
    /// First, so it is dropped (its worker joined) before the maps it may be reading:
    /// the lent observation and `view_map` (fields drop in declaration order).
    decisions: P,
    cfg: LoopConfig,
    rig: Rig,
    vehicle: V,
    observations: O,
    outputs: S,
    needs: EvidenceNeed,
    trajectory: T,
    counters: LoopCounters,
    target: ViewAngles,
    /// The active-view in progress.
    view: ActiveView,
    /// The single-target agent's previous fused estimates of the target (track 0).
    history: [Pose; POSE_HISTORY],
    /// An all-zero feature map for a view where the target was not matched.
    zero_map: Box<[f32]>,
    /// The map a pending decision reads, copied for a source that does not lend
    /// ([`ObservationIo::LENDS`]; empty for one that does).
    view_map: Box<[f32]>,
    /// What the pending decision's view changed, put back if its map is not finite.
    view_undo: Box<Option<ViewUndo>>,
    last_observation_ns: Option<LoopNs>,
    order: ObservationOrder,
    superseded: u64,
    hold_next: bool,
    /// The failsafes entered, reported to the vehicle side on each change.
    failsafes: FailsafeWatch,
    /// The last cycle's thread CPU time (real ns).
    last_cycle_cpu_ns: u64,
    /// The host's evidence on slow cycles, and the slow cycles waiting for it.
    diagnosis: SlowDiagnosis,
    fused: FusedEstimate,
    timings: StageTimings,
    /// The last cycle's telemetry, which a wake between cycles decides on.
    telemetry: Telemetry,
    /// The observation a wake since the last cycle took in, reported with the next
    /// cycle's timings.
    served: Seen,
    /// The observation and decision stages' work in the wakes since the last cycle,
    /// real ns, added to the next cycle's.
    served_ns: [u64; 2],
    /// The lock of the deadlines to the camera's frame clock.
    phase: FramePhase,
}

/// Wakes on events served per period at most; a publisher that notifies more often
/// than that is served by the period's poll for the rest of it.
pub const MAX_WAKES_PER_PERIOD: u32 = 8;

/// What the observation stage saw: whether a view is due, and the accepted
/// observation's times (0 without one).
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    take_view: bool,
    sequence: u64,
    capture_ns: LoopNs,
    publish_ns: LoopNs,
    receive_ns: LoopNs,
}

/// Saturates `ns` to the `u32` of the messages.
#[inline]
fn narrow(ns: u64) -> u32 {
    ns.min(u64::from(u32::MAX)) as u32
}

impl<V: VehicleIo, O: ObservationIo, S: OutputIo, P: Decisions, T: Trajectory>
    ControlLoop<V, O, S, P, T>
{
    /// Builds the loop; every buffer is allocated here. `start` is the viewpoint the
    /// camera is at; the first view is taken at rig camera `first_camera` (Pose-DRL:
    /// the very first view of a sequence is random, so callers draw it).
    pub fn new(
        cfg: LoopConfig,
        rig: Rig,
        io: LoopIo<V, O, S>,
        decisions: P,
        mut trajectory: T,
        start: ViewAngles,
        first_camera: usize,
    ) -> Self {
        trajectory.reset(start);
        let target = rig.angles(first_camera.min(rig.len().saturating_sub(1)));
        Self {
            failsafes: FailsafeWatch::new((cfg.observation_timeout_s * 1e9) as u64),
            phase: FramePhase::new(cfg.phase()),
            cfg,
            rig,
            vehicle: io.vehicle,
            observations: io.observations,
            outputs: io.outputs,
            needs: decisions.needs(),
            decisions,
            trajectory,
            counters: LoopCounters::default(),
            target,
            view: ActiveView::new(),
            history: [Pose::missing(); POSE_HISTORY],
            zero_map: crate::msg::resident_map(),
            view_map: if O::LENDS {
                Box::new([])
            } else {
                crate::msg::resident_map()
            },
            view_undo: Box::new(None),
            last_observation_ns: None,
            order: ObservationOrder::default(),
            superseded: 0,
            hold_next: false,
            last_cycle_cpu_ns: 0,
            diagnosis: SlowDiagnosis::new(),
            fused: FusedEstimate {
                active_view: 0,
                frame: 0,
                last_frame: 0,
                start_ns: 0,
                done_ns: 0,
                travel_ns: 0,
                views: 0,
                people: 0,
                view_cameras: [0; MAX_VIEWS],
                view_angles: [[0.0; 2]; MAX_VIEWS],
                poses: [[[f32::NAN; 3]; JOINTS]; MAX_PEOPLE],
                person_views: [0; MAX_PEOPLE],
            },
            timings: StageTimings {
                cycle: 0,
                deadline_ns: 0,
                start_ns: 0,
                stage_ns: [0; STAGES],
                overruns: 0,
                observation_capture_ns: 0,
                observation_publish_ns: 0,
                observation_receive_ns: 0,
                setpoint_sent_ns: 0,
                setpoint_sequence: -1,
                decision_compute_ns: 0,
                decision_wait_ns: 0,
            },
            telemetry: Telemetry::default(),
            served: Seen::default(),
            served_ns: [0; 2],
        }
    }

    /// The counters so far.
    pub fn counters(&self) -> &LoopCounters {
        &self.counters
    }

    /// The outputs (e.g. to read what a test recorder collected).
    pub fn outputs(&self) -> &S {
        &self.outputs
    }

    /// The vehicle I/O.
    pub fn vehicle(&self) -> &V {
        &self.vehicle
    }

    /// The vehicle I/O, for commands outside the cycle (e.g. releasing control).
    pub fn vehicle_mut(&mut self) -> &mut V {
        &mut self.vehicle
    }

    /// The observation side.
    pub fn observations(&self) -> &O {
        &self.observations
    }

    /// The lock of the deadlines to the camera's frame clock.
    pub fn frame_phase(&self) -> &FramePhase {
        &self.phase
    }

    /// Checks the loop's own missed deadlines against the hypervisor's steal count of
    /// its CPU ([`crate::platform::steal`]): a miss during which the count moved is counted in
    /// [`LoopCounters::steal_misses`].
    pub fn check_steal(&mut self, probe: crate::platform::steal::StealProbe) {
        self.diagnosis.check_steal(probe);
    }

    /// Checks the loop's own missed deadlines and overruns against the stall witness of
    /// the loop's CPU ([`crate::platform::stall_witness`]): one over whose excess that witness
    /// was not run either is counted in [`LoopCounters::vm_stall_misses`] or
    /// [`LoopCounters::vm_stall_overruns`].
    pub fn check_witness(&mut self, probe: crate::platform::stall_witness::WitnessProbe) {
        self.diagnosis.check_witness(probe);
    }

    /// Runs cycles on absolute deadlines until `stop` returns true (checked between
    /// cycles). The only blocking call is the sleep between cycles (and, after the
    /// last, a wait of at most a second for the host's evidence on a slow cycle).
    pub fn run(&mut self, clock: &dyn Clock, stop: impl FnMut(&LoopCounters) -> bool) {
        self.run_woken(clock, &mut Deadlines, stop);
    }

    /// Runs cycles on absolute deadlines as [`Self::run`] does, waiting between them on
    /// `wake`: a wake on an event before the deadline takes a new frame in (a view due
    /// on it goes to the policy at once) and takes a decision that is ready, so neither
    /// waits for the next cycle; the setpoints keep the period. At most
    /// [`MAX_WAKES_PER_PERIOD`] wakes per period; `stop` is also checked between wakes.
    pub fn run_woken(
        &mut self,
        clock: &dyn Clock,
        wake: &mut dyn LoopWake,
        mut stop: impl FnMut(&LoopCounters) -> bool,
    ) {
        let period = (1e9 / self.cfg.rate_hz) as u64;
        let mut deadline = clock.now();
        let mut wakes = 0;
        while !stop(&self.counters) {
            if wakes < MAX_WAKES_PER_PERIOD {
                if wake.wait(clock, deadline) == Woken::Event && clock.now() < deadline {
                    wakes += 1;
                    self.serve(clock, deadline);
                    continue;
                }
            } else {
                clock.sleep_until(deadline);
            }
            wakes = 0;
            let woke = clock.now();
            let woke_real = monotonic_ns();
            self.diagnosis.resolve(&mut self.counters, woke_real);
            let cpu = crate::platform::steal::current_cpu();
            let steal_at_wake = self.diagnosis.steal_ticks(cpu);
            self.cycle(clock, deadline);
            deadline += period;
            // Toward the camera's frame clock, by a bounded slew.
            let slew = self.phase.slew();
            deadline = LoopNs::new(deadline.get().saturating_add_signed(slew));
            self.counters.frame_lock_slew_ns += slew.unsigned_abs();
            let now = clock.now();
            if now > deadline {
                // Never catch up: skip to the next deadline in the future.
                let missed = now.saturating_sub(deadline) / period + 1;
                self.counters.missed_deadlines += missed;
                let late = LateCycle {
                    missed,
                    period,
                    wall: now.saturating_sub(woke),
                    cpu_ns: self.last_cycle_cpu_ns,
                    cpu,
                    steal_at_wake,
                    woke_real,
                    ended_real: monotonic_ns(),
                };
                self.diagnosis.late(&mut self.counters, &late);
                deadline += missed * period;
                self.hold_next = true;
            }
        }
        // Settle a slow stretch of the last cycles (bounded by `judge`'s second).
        while self.diagnosis.pending() {
            std::thread::sleep(std::time::Duration::from_millis(1));
            self.diagnosis.resolve(&mut self.counters, monotonic_ns());
        }
    }

    /// One cycle at `deadline` (public for tests that drive time themselves).
    /// Decisions use `clock`'s time; stage durations are measured on the real
    /// monotonic clock (work time, whatever the time scale).
    pub fn cycle(&mut self, clock: &dyn Clock, deadline: LoopNs) {
        let work = monotonic_ns;
        let start = clock.now();
        let dt = 1.0 / self.cfg.rate_hz;
        let mut marks = [RealNs::default(); STAGES + 1];
        let cpu_start = thread_cpu_ns();
        let usage_start = crate::platform::clock::thread_usage();
        let cpu_id = crate::platform::steal::current_cpu();
        marks[0] = work();
        // 1. Telemetry.
        let tel = self.vehicle.poll(start);
        self.telemetry = tel;
        marks[1] = work();
        // 2. Newest observation; 3. decision when a view is due.
        let holding = std::mem::take(&mut self.hold_next);
        let now = clock.now();
        let settled = self.update_settled(&tel, now);
        let seen = self.observe(now, settled);
        self.follow_frame(&seen, deadline);
        self.counters.frame_locked_cycles += u64::from(self.phase.locked());
        marks[2] = work();
        let stale = self.decide(&tel, now, holding, seen.take_view, true);
        marks[3] = work();
        // 4. Trajectory (hold = keep the current target; a vehicle that does not
        // follow sets where the trajectory starts).
        let sp = self.advance(&tel, dt);
        marks[4] = work();
        // 5. Setpoint out (never while the vehicle is lost); failsafe changes reported.
        self.send_setpoint(clock, &tel, &sp);
        let input = FailsafeInput {
            stale,
            alive: tel.alive,
            held: holding,
        };
        for notice in self.failsafes.update(now, input) {
            self.vehicle.failsafe(now, notice);
        }
        marks[5] = work();
        // 6. Timings.
        let end = self.publish_timings(deadline, start, &seen, &marks);
        self.account(cpu_start, &usage_start, cpu_id, marks[0], end);
    }

    /// A wake between cycles: the observation and decision stages on the last cycle's
    /// telemetry, without a setpoint (those keep the period). What they took in and
    /// their work are reported with the next cycle's timings.
    fn serve(&mut self, clock: &dyn Clock, deadline: LoopNs) {
        self.counters.event_wakes += 1;
        let t0 = monotonic_ns();
        let now = clock.now();
        let tel = self.telemetry;
        let settled = self.update_settled(&tel, now);
        let seen = self.observe(now, settled);
        self.follow_frame(&seen, deadline);
        let t1 = monotonic_ns();
        self.decide(&tel, now, self.hold_next, seen.take_view, false);
        if seen.receive_ns.get() > 0 {
            self.served = seen;
        }
        self.served_ns[0] += t1.saturating_sub(t0);
        self.served_ns[1] += monotonic_ns().saturating_sub(t1);
    }

    /// Feeds an accepted frame's stamps to the frame lock; `deadline` is one of the
    /// loop's deadlines as they are now.
    #[inline]
    fn follow_frame(&mut self, seen: &Seen, deadline: LoopNs) {
        if seen.receive_ns.get() > 0 {
            self.phase
                .frame(seen.sequence, seen.capture_ns, seen.publish_ns, deadline);
        }
    }

    /// Stage 2: takes in the newest observation, drops it if invalid or out of order,
    /// and says whether a view is due on it.
    #[inline]
    fn observe(&mut self, now: LoopNs, settled: Option<LoopNs>) -> Seen {
        let mut out = Seen::default();
        let rig_len = self.rig.len();
        let fresh = self.observations.receive();
        let superseded = self.observations.superseded();
        self.order
            .seen_dropped(superseded.saturating_sub(self.superseded));
        self.superseded = superseded;
        let horizon_ns = (self.cfg.observation_timeout_s * 1e9) as u64;
        let seen = self.observations.current().filter(|_| fresh).map(|obs| {
            // The stamps arrive as the message's plain ns of the shared (loop) clock.
            let (cap, published) = (LoopNs::new(obs.capture_ns), LoopNs::new(obs.publish_ns));
            let verdict = match obs.validate(rig_len) {
                Ok(()) => Some(self.order.check(obs.sequence, cap, now, horizon_ns)),
                Err(_) => None,
            };
            (verdict, cap, published, obs.frame, obs.sequence)
        });
        if let Some((verdict, cap, published, frame, sequence)) = seen {
            self.counters.observations += 1;
            if self.accept(verdict) {
                (out.capture_ns, out.publish_ns, out.receive_ns) = (cap, published, now);
                out.sequence = sequence;
                self.last_observation_ns = Some(now);
                out.take_view = self.view_due(frame, cap, settled);
            }
        }
        out
    }

    /// Counts an observation's verdict (`None`: invalid); true if it is accepted.
    #[inline]
    fn accept(&mut self, verdict: Option<OrderVerdict>) -> bool {
        let c = &mut self.counters;
        match verdict {
            None => {
                c.invalid_observations += 1;
                self.order.seen_dropped(1);
                false
            }
            Some(OrderVerdict::Duplicate) => {
                c.duplicate_observations += 1;
                false
            }
            Some(OrderVerdict::Backwards) => {
                c.out_of_order_observations += 1;
                false
            }
            Some(OrderVerdict::Future) => {
                c.future_observations += 1;
                false
            }
            Some(OrderVerdict::Accept { lost, restart }) => {
                c.lost_frames += lost;
                c.sequence_restarts += u64::from(restart);
                true
            }
        }
    }

    /// Whether an accepted frame `frame` captured at `cap` is due as a view: the first
    /// of a new active-view at the settled camera, or one captured after the camera
    /// settled at the next view's target.
    #[inline]
    fn view_due(&mut self, frame: u64, cap: LoopNs, settled: Option<LoopNs>) -> bool {
        match self.view.phase {
            Phase::AwaitFirst { after_frame } => {
                settled.is_some() && after_frame.is_none_or(|f| frame > f)
            }
            Phase::Moving {
                settled_ns: Some(s),
            } => cap >= s,
            Phase::Moving { settled_ns: None } => {
                self.counters.frames_in_motion += 1;
                false
            }
            Phase::Deciding { .. } => false,
        }
    }

    /// Stage 3: holds on stale observations, takes a due view (unless holding), and
    /// takes the pending decision once it is made. Returns whether observations are
    /// stale. `cycle`: a cycle's stage, not a wake's (only cycles are counted).
    #[inline]
    fn decide(
        &mut self,
        tel: &Telemetry,
        now: LoopNs,
        holding: bool,
        take_view: bool,
        cycle: bool,
    ) -> bool {
        let stale = self
            .last_observation_ns
            .is_none_or(|t| now.saturating_sub(t) as f64 > self.cfg.observation_timeout_s * 1e9);
        if stale && cycle {
            self.counters.stale_hold_cycles += 1;
        }
        if take_view && !holding && !stale && tel.following {
            self.take_view(now);
        }
        if let (Phase::Deciding { requested_ns }, false) = (self.view.phase, holding) {
            match self.decisions.poll() {
                Some(done) => {
                    self.observations.release_lent();
                    self.timings.decision_compute_ns = narrow(done.compute_ns.max(1));
                    self.timings.decision_wait_ns =
                        narrow(monotonic_ns().saturating_sub(requested_ns).max(1));
                    match done.decision {
                        Some(decision) => self.apply(decision, now),
                        None => self.untake_view(),
                    }
                }
                None => self.counters.decision_wait_cycles += u64::from(cycle),
            }
        }
        stale
    }

    /// Stage 4: advances the trajectory toward the target (restarting it where the
    /// vehicle is while the vehicle does not follow).
    #[inline]
    fn advance(&mut self, tel: &Telemetry, dt: f64) -> OrbitSetpoint {
        if let (false, Some(at)) = (tel.following, tel.angles) {
            self.trajectory.reset(at);
            self.counters.not_following_cycles += 1;
        }
        let (sp, status) = self.trajectory.step(self.target, dt);
        if status.is_error() {
            // The setpoint already holds (`Trajectory::step`); the refusal is counted.
            self.counters.trajectory_errors += 1;
        }
        if !matches!(
            self.view.phase,
            Phase::Moving {
                settled_ns: Some(_)
            }
        ) && matches!(self.view.phase, Phase::Moving { .. })
        {
            self.view.travel_ns += (dt * 1e9) as u64;
        }
        sp
    }

    /// Stage 5: sends the setpoint (never while the vehicle is lost).
    #[inline]
    fn send_setpoint(&mut self, clock: &dyn Clock, tel: &Telemetry, sp: &OrbitSetpoint) {
        let sent = tel.alive && self.vehicle.send(clock.now(), sp);
        if sent {
            self.timings.setpoint_sent_ns = clock.now().get();
            self.timings.setpoint_sequence = self.vehicle.sent_sequence().map_or(-1, i32::from);
        } else {
            self.counters.setpoints_withheld += 1;
            self.timings.setpoint_sent_ns = 0;
            self.timings.setpoint_sequence = -1;
        }
    }

    /// Stage 6: fills in the cycle's timings from the stage `marks` (and the work and
    /// observation of the wakes since the last cycle), counts stage overruns and
    /// publishes the timings; returns when publishing ended.
    #[inline]
    fn publish_timings(
        &mut self,
        deadline: LoopNs,
        start: LoopNs,
        seen: &Seen,
        marks: &[RealNs; STAGES + 1],
    ) -> RealNs {
        self.counters.cycles += 1;
        self.timings.cycle = self.counters.cycles - 1;
        self.timings.deadline_ns = deadline.get();
        self.timings.start_ns = start.get();
        let served = std::mem::take(&mut self.served);
        let seen = if seen.receive_ns.get() > 0 {
            seen
        } else {
            &served
        };
        self.timings.observation_capture_ns = seen.capture_ns.get();
        self.timings.observation_publish_ns = seen.publish_ns.get();
        self.timings.observation_receive_ns = seen.receive_ns.get();
        let [served_observation, served_decision] = std::mem::take(&mut self.served_ns);
        let mut overruns = 0u32;
        for s in 0..STAGES - 1 {
            let served = match s {
                1 => served_observation,
                2 => served_decision,
                _ => 0,
            };
            let d = marks[s + 1].saturating_sub(marks[s]) + served;
            self.timings.stage_ns[s] = narrow(d);
            if d > u64::from(self.cfg.stage_budget_us[s]) * 1000 {
                overruns |= 1 << s;
                self.counters.stage_overruns[s] += 1;
            }
        }
        let before_publish = monotonic_ns();
        self.timings.overruns = overruns;
        self.outputs.timings(&self.timings);
        self.timings.decision_compute_ns = 0;
        self.timings.decision_wait_ns = 0;
        let end = monotonic_ns();
        let publish = end.saturating_sub(before_publish);
        self.timings.stage_ns[STAGES - 1] = narrow(publish);
        if publish > u64::from(self.cfg.stage_budget_us[STAGES - 1]) * 1000 {
            self.counters.stage_overruns[STAGES - 1] += 1;
        }
        end
    }

    /// The cycle's cost, from `begin` to `end` on CPU `cpu_id`: its CPU time and page
    /// faults, and an overrun of the cycle budget (which holds the next cycle).
    #[inline]
    fn account(
        &mut self,
        cpu_start: RealNs,
        usage_start: &ThreadUsage,
        cpu_id: usize,
        begin: RealNs,
        end: RealNs,
    ) {
        let cpu = thread_cpu_ns().saturating_sub(cpu_start);
        let usage = crate::platform::clock::thread_usage().since(usage_start);
        let faults = usage.page_faults;
        if faults > 0 {
            self.counters.cycle_page_faults += faults;
            self.counters.cycles_with_page_faults += 1;
        }
        let wall = end.saturating_sub(begin);
        self.last_cycle_cpu_ns = cpu;
        if cpu > self.counters.max_cycle_cpu_ns {
            self.counters.max_cycle_cpu_ns = cpu;
            self.counters.max_cycle_cpu_at = self.counters.cycles - 1;
        }
        let budget = u64::from(self.cfg.cycle_budget_us) * 1000;
        if wall > budget {
            // Held either way: the cycle's data is late, whoever stretched it.
            let record = OverrunRecord {
                cycle: self.counters.cycles - 1,
                cpu: cpu_id as u32,
                wall_ns: wall,
                cpu_ns: cpu,
                stage_ns: self.timings.stage_ns,
                page_faults: narrow(usage.page_faults),
                voluntary_switches: narrow(usage.voluntary_switches),
                involuntary_switches: narrow(usage.involuntary_switches),
                cause: OverrunCause::Pending,
                witness_not_run_ns: None,
            };
            self.diagnosis
                .overrun(&mut self.counters, record, cpu_id, (begin, end), budget);
            self.hold_next = true;
        }
    }

    /// Updates the settled state from telemetry; returns when the camera settled. The
    /// moment it settles at a view's target, the decider is told a view is coming.
    #[inline]
    fn update_settled(&mut self, tel: &Telemetry, now: LoopNs) -> Option<LoopNs> {
        let settle = self.cfg.settle();
        let at_target = tel
            .angles
            .is_some_and(|a| settle.holds(a, tel.rates, self.target));
        match &mut self.view.phase {
            Phase::Moving { settled_ns } => {
                if at_target {
                    if settled_ns.is_none() {
                        self.decisions.prepare();
                    }
                    settled_ns.get_or_insert(now);
                } else {
                    *settled_ns = None;
                }
                *settled_ns
            }
            Phase::AwaitFirst { .. } => at_target.then_some(now),
            Phase::Deciding { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests;
mod view_taking;
#[cfg(test)]
mod wake_tests;
