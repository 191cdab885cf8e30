//! The loop's failsafes as events: [`FailsafeWatch`] turns each cycle's state (stale
//! observations, vehicle lost, a held cycle after an overrun) into the
//! [`FailsafeNotice`]s the vehicle side reports ([`VehicleIo::failsafe`]), once per
//! change, never once per cycle.
//!
//! [`VehicleIo::failsafe`]: crate::rt::control_loop::VehicleIo::failsafe

use crate::platform::clock::LoopNs;

/// A lasting failsafe of the loop (docs/safety.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failsafe {
    /// No fresh observation for `observation_timeout_s`: the camera holds.
    NoObservations,
    /// The vehicle is lost (no fresh heartbeat, or it does not take setpoints): the
    /// setpoint stream stops.
    VehicleLost,
}

/// A failsafe entered or left.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailsafeNotice {
    /// The failsafe took over.
    Entered(Failsafe),
    /// Its cause is gone.
    Cleared(Failsafe),
    /// A cycle overran its budget or missed its deadline, so the next one held (a
    /// one-cycle failsafe: never cleared).
    Overrun,
}

/// Between two [`FailsafeNotice::Overrun`]s at least this long (loop clock), so a
/// slow stretch does not flood the link.
pub const OVERRUN_NOTICE_INTERVAL_NS: u64 = 10_000_000_000;

/// Most notices one cycle gives (one per failsafe).
pub const MAX_NOTICES: usize = 3;

/// One cycle's failsafe state, as [`FailsafeWatch::update`] takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FailsafeInput {
    /// No fresh observation for the timeout (the loop's own test).
    pub stale: bool,
    /// Whether setpoints may be streamed ([`Telemetry::alive`]).
    ///
    /// [`Telemetry::alive`]: crate::rt::control_loop::Telemetry::alive
    pub alive: bool,
    /// This cycle holds because the previous one overran or missed its deadline.
    pub held: bool,
}

/// Follows the failsafes from cycle to cycle. Stale observations count only once the
/// timeout has passed since the first cycle too: a loop that just started has had no
/// time to receive one.
#[derive(Clone, Copy, Debug)]
pub struct FailsafeWatch {
    timeout_ns: u64,
    first_ns: Option<LoopNs>,
    stale: bool,
    lost: bool,
    next_overrun_ns: u64,
}

impl FailsafeWatch {
    /// A watch whose observations go stale after `timeout_ns`.
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            timeout_ns,
            first_ns: None,
            stale: false,
            lost: false,
            next_overrun_ns: 0,
        }
    }

    /// The notices of the cycle at `now` with state `input`, in the order vehicle,
    /// observations, overrun.
    pub fn update(
        &mut self,
        now: LoopNs,
        input: FailsafeInput,
    ) -> heapless::Vec<FailsafeNotice, MAX_NOTICES> {
        let mut out = heapless::Vec::new();
        let first = *self.first_ns.get_or_insert(now);
        let edge = |was: &mut bool, is: bool, f: Failsafe| {
            let notice = match (*was, is) {
                (false, true) => Some(FailsafeNotice::Entered(f)),
                (true, false) => Some(FailsafeNotice::Cleared(f)),
                _ => None,
            };
            *was = is;
            notice
        };
        let stale = input.stale && now.saturating_sub(first) > self.timeout_ns;
        let notices = [
            edge(&mut self.lost, !input.alive, Failsafe::VehicleLost),
            edge(&mut self.stale, stale, Failsafe::NoObservations),
            (input.held && now.get() >= self.next_overrun_ns).then(|| {
                self.next_overrun_ns = now.get().saturating_add(OVERRUN_NOTICE_INTERVAL_NS);
                FailsafeNotice::Overrun
            }),
        ];
        for n in notices.into_iter().flatten() {
            // At most one per failsafe: the capacity holds them all.
            let _ = out.push(n);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn input(stale: bool, alive: bool, held: bool) -> FailsafeInput {
        FailsafeInput { stale, alive, held }
    }

    #[test]
    fn a_lost_vehicle_is_entered_once_and_cleared_once() {
        let mut w = FailsafeWatch::new(500 * MS);
        let at = |k: u64| LoopNs::new(1_000 * MS + k * 10 * MS);
        assert!(w.update(at(0), input(false, true, false)).is_empty());
        let lost = w.update(at(1), input(false, false, false));
        assert_eq!(
            lost.as_slice(),
            [FailsafeNotice::Entered(Failsafe::VehicleLost)]
        );
        for k in 2..50 {
            assert!(w.update(at(k), input(false, false, false)).is_empty());
        }
        let back = w.update(at(50), input(false, true, false));
        assert_eq!(
            back.as_slice(),
            [FailsafeNotice::Cleared(Failsafe::VehicleLost)]
        );
    }

    #[test]
    fn observations_are_not_stale_before_the_timeout_has_passed_since_the_start() {
        let mut w = FailsafeWatch::new(500 * MS);
        let t0 = 7_000 * MS;
        for k in 0..=50 {
            let n = w.update(LoopNs::new(t0 + k * 10 * MS), input(true, true, false));
            assert!(n.is_empty(), "cycle {k}: {n:?}");
        }
        let n = w.update(LoopNs::new(t0 + 510 * MS), input(true, true, false));
        assert_eq!(
            n.as_slice(),
            [FailsafeNotice::Entered(Failsafe::NoObservations)]
        );
        let n = w.update(LoopNs::new(t0 + 520 * MS), input(false, true, false));
        assert_eq!(
            n.as_slice(),
            [FailsafeNotice::Cleared(Failsafe::NoObservations)]
        );
    }

    #[test]
    fn overruns_are_noticed_at_most_once_per_interval() {
        let mut w = FailsafeWatch::new(500 * MS);
        let mut noticed = Vec::new();
        // A held cycle every 10 ms for 25 s.
        for k in 0..2_500u64 {
            let now = LoopNs::new(k * 10 * MS);
            if !w.update(now, input(false, true, true)).is_empty() {
                noticed.push(now.get() / MS);
            }
        }
        assert_eq!(noticed, [0, 10_000, 20_000]);
    }

    #[test]
    fn every_failsafe_at_once_gives_one_notice_each_in_order() {
        let mut w = FailsafeWatch::new(0);
        let _ = w.update(LoopNs::new(0), input(false, true, false));
        let n = w.update(LoopNs::new(10 * MS), input(true, false, true));
        assert_eq!(
            n.as_slice(),
            [
                FailsafeNotice::Entered(Failsafe::VehicleLost),
                FailsafeNotice::Entered(Failsafe::NoObservations),
                FailsafeNotice::Overrun,
            ]
        );
    }
}
