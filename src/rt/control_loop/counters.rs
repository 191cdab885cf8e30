//! The loop's counters and its log of the newest cycle overruns.

use crate::msg::STAGES;

/// Cycle overruns an [`OverrunLog`] keeps.
pub const OVERRUN_LOG: usize = 8;

/// What a cycle overrun was put down to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OverrunCause {
    /// Waiting for its CPU's stall witness.
    #[default]
    Pending,
    /// Its thread CPU time fit in the budget: the host preempted or stalled it.
    HostStall,
    /// Its CPU's stall witness was not run over the excess either.
    VmStall,
    /// Nothing from the host explains it: the loop's own work.
    Own,
}

/// One cycle overrun, as measured in the cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct OverrunRecord {
    /// The cycle's number (0-based).
    pub cycle: u64,
    /// The CPU it ran on.
    pub cpu: u32,
    /// Its wall time, ns.
    pub wall_ns: u64,
    /// Its thread CPU time, ns.
    pub cpu_ns: u64,
    /// Wall time per stage, ns, in `messages::STAGE_NAMES` order.
    pub stage_ns: [u32; STAGES],
    /// Page faults taken in it.
    pub page_faults: u32,
    /// Times the thread blocked in it (voluntary context switches).
    pub voluntary_switches: u32,
    /// Times the thread was preempted in it (involuntary context switches).
    pub involuntary_switches: u32,
    /// What it was put down to.
    pub cause: OverrunCause,
    /// How long within it its CPU's stall witness was not run although due, ns, all
    /// gaps together (`None`: no witness, or none settled). A host stall whose CPU
    /// was stopped shows it here; 0 says the guest ran something else instead.
    pub witness_not_run_ns: Option<u64>,
}

/// The newest [`OVERRUN_LOG`] cycle overruns (a fixed ring: no allocation in a cycle).
/// Serialised as a list, oldest first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OverrunLog {
    ring: [OverrunRecord; OVERRUN_LOG],
    /// Overruns ever recorded.
    recorded: u64,
}

impl OverrunLog {
    /// The kept records, oldest first.
    pub fn records(&self) -> impl Iterator<Item = &OverrunRecord> {
        let kept = self.recorded.min(OVERRUN_LOG as u64);
        (self.recorded - kept..self.recorded).map(|k| &self.ring[(k % OVERRUN_LOG as u64) as usize])
    }

    pub(super) fn push(&mut self, record: OverrunRecord) {
        self.ring[(self.recorded % OVERRUN_LOG as u64) as usize] = record;
        self.recorded += 1;
    }

    /// Sets the cause of cycle `cycle`'s record, if still kept, and the witness's
    /// figure if there is one.
    pub(super) fn settle(
        &mut self,
        cycle: u64,
        cause: OverrunCause,
        witness_not_run_ns: Option<u64>,
    ) {
        if let Some(r) = self.ring.iter_mut().find(|r| r.cycle == cycle) {
            r.cause = cause;
            r.witness_not_run_ns = witness_not_run_ns.or(r.witness_not_run_ns);
        }
    }
}

impl serde::Serialize for OverrunLog {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.records())
    }
}

/// Counters the loop keeps (all visible in status and reports).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoopCounters {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose wall time exceeded the cycle budget.
    pub cycle_overruns: u64,
    /// Of those, the ones whose thread CPU time stayed within the budget: the host
    /// stalled the cycle (preempted it, or the hypervisor stole its CPU), its own work
    /// did not overrun.
    pub host_stall_overruns: u64,
    /// Of those, the ones over whose excess the top-priority witness on the loop's CPU
    /// was not run either ([`crate::platform::stall_witness`]): the host stopped that virtual CPU
    /// (or the whole VM), charging the lost time to the cycle as CPU time. The rest
    /// (see [`Self::own_cycle_overruns`]) are the loop's own.
    pub vm_stall_overruns: u64,
    /// The largest thread CPU time of one cycle, ns, and that cycle's number.
    pub max_cycle_cpu_ns: u64,
    /// The cycle of `max_cycle_cpu_ns`.
    pub max_cycle_cpu_at: u64,
    /// Page faults taken inside cycles (a fault costs the cycle microseconds).
    pub cycle_page_faults: u64,
    /// Cycles that took at least one page fault.
    pub cycles_with_page_faults: u64,
    /// Stage budget overruns, per stage.
    pub stage_overruns: [u64; STAGES],
    /// The newest cycle overruns, each with what it spent where, for diagnosis.
    pub overrun_log: OverrunLog,
    /// Deadlines skipped because a cycle ended after the next deadline.
    pub missed_deadlines: u64,
    /// Of those, the ones whose cycle took less than a period of wall time: the thread
    /// was woken (or scheduled) late, by the OS or a hypervisor, not overrun by its work.
    pub late_start_misses: u64,
    /// Of those, the ones whose cycle took more than a period of wall time but less than
    /// a period of its thread's CPU time: the host stalled the cycle. The rest
    /// (see [`Self::own_missed_deadlines`]) are the loop's own.
    pub host_stall_misses: u64,
    /// Of those, the ones during which the hypervisor stole the loop's CPU (its
    /// `/proc/stat` steal count moved; see [`crate::platform::steal`]), which CPU time cannot
    /// show on a kernel without paravirt steal accounting.
    pub steal_misses: u64,
    /// Of those, the ones over whose excess the top-priority witness on the loop's CPU
    /// was not run either ([`crate::platform::stall_witness`]): the host stopped that virtual CPU
    /// (or the whole VM).
    pub vm_stall_misses: u64,
    /// Observations taken in.
    pub observations: u64,
    /// Observations dropped as invalid ([`Observation::validate`]: counts, map shape,
    /// camera index, pose, non-finite or out-of-range values).
    pub invalid_observations: u64,
    /// Observations dropped because they repeat the sequence number of the last
    /// accepted one.
    pub duplicate_observations: u64,
    /// Observations dropped because they were captured before the last accepted one
    /// (time going backwards).
    pub out_of_order_observations: u64,
    /// Observations dropped because they claim a capture time more than
    /// `observation_timeout_s` after the loop's clock (a stamp from the future would
    /// make every later, honest frame look out of order).
    pub future_observations: u64,
    /// Frames the publisher numbered but the controller never saw: sequence numbers
    /// skipped between two accepted observations, less the frames in between that
    /// were seen and dropped or superseded in the transport. The later frame is
    /// accepted.
    pub lost_frames: u64,
    /// Accepted observations whose sequence number went backwards while their capture
    /// time moved forwards: the publisher restarted and numbers from scratch.
    pub sequence_restarts: u64,
    /// Frames ignored because the camera had not settled when they were captured.
    pub frames_in_motion: u64,
    /// Views not taken because the feature map the policy would read (the whole image,
    /// or the target's crop) holds a NaN or an infinity; the next frame is tried.
    pub invalid_feature_maps: u64,
    /// Views taken (fused).
    pub views: u64,
    /// Views whose frame came from a free camera rather than a rig camera (for an
    /// orbital rig replay this means the camera was not at a target).
    pub free_camera_views: u64,
    /// Active-views finished.
    pub active_views: u64,
    /// Cycles in which the vehicle did not fly our setpoints (not in offboard, control
    /// lost): the trajectory restarted from the vehicle's position.
    pub not_following_cycles: u64,
    /// Cycles spent holding because observations were stale.
    pub stale_hold_cycles: u64,
    /// Cycles in which no setpoint was sent (vehicle lost or setpoint refused).
    pub setpoints_withheld: u64,
    /// Cycles whose trajectory step the planner refused (a target or state it cannot
    /// plan): the setpoint held where the trajectory was, at rest.
    pub trajectory_errors: u64,
    /// Cycles spent waiting for the policy's decision (on a worker thread).
    pub decision_wait_cycles: u64,
    /// Decision requests the policy side refused (a stopped worker); each ended its
    /// active-view there.
    pub decisions_refused: u64,
    /// Wakes between deadlines on an event (a new frame, a decision ready), each
    /// served at once.
    pub event_wakes: u64,
    /// Cycles run while the deadlines were locked to the camera's frame clock
    /// (`[loop] frame_lock`).
    pub frame_locked_cycles: u64,
    /// The deadlines' moves toward the frame clock, summed as magnitudes, ns of the
    /// loop's clock.
    pub frame_lock_slew_ns: u64,
}

impl LoopCounters {
    /// The missed deadlines that no late start, host stall, steal or VM stall
    /// explains: the loop's own.
    pub fn own_missed_deadlines(&self) -> u64 {
        self.missed_deadlines.saturating_sub(
            self.late_start_misses
                + self.host_stall_misses
                + self.steal_misses
                + self.vm_stall_misses,
        )
    }

    /// The cycle overruns that no host stall or VM stall explains: the loop's own.
    pub fn own_cycle_overruns(&self) -> u64 {
        self.cycle_overruns
            .saturating_sub(self.host_stall_overruns + self.vm_stall_overruns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_overrun_log_keeps_the_newest_records_oldest_first() {
        let mut log = OverrunLog::default();
        assert_eq!(log.records().count(), 0);
        for cycle in 0..OVERRUN_LOG as u64 + 3 {
            log.push(OverrunRecord {
                cycle,
                ..OverrunRecord::default()
            });
        }
        let kept: Vec<u64> = log.records().map(|r| r.cycle).collect();
        assert_eq!(kept, (3..OVERRUN_LOG as u64 + 3).collect::<Vec<_>>());
        log.settle(5, OverrunCause::HostStall, Some(7));
        log.settle(1, OverrunCause::Own, None); // no longer kept: nothing changes
        let causes: Vec<_> = log.records().map(|r| r.cause).collect();
        assert_eq!(causes[2], OverrunCause::HostStall);
        assert_eq!(
            causes
                .iter()
                .filter(|&&c| c == OverrunCause::Pending)
                .count(),
            7
        );
        let json = serde_json::to_value(log).unwrap();
        assert_eq!(json.as_array().unwrap().len(), OVERRUN_LOG);
        assert_eq!(json[0]["cycle"], 3);
        assert_eq!(json[2]["cause"], "host_stall");
        assert_eq!(json[2]["witness_not_run_ns"], 7);
        assert!(json[3]["witness_not_run_ns"].is_null());
    }
}
