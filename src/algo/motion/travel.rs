//! How long the control loop flies between two viewpoints: the orbit planner stepped at
//! the loop's period from rest until the camera settles at the target, counted as the
//! loop counts travel (one period per cycle from the decision until a cycle sees the
//! camera settled). The offline evaluation moves its camera by these times.

use crate::algo::motion::limits::OrbitLimits;
use crate::algo::motion::motion_error::MotionError;
use crate::algo::motion::orbit_planner::OrbitPlanner;
use crate::algo::motion::settle::Settle;
use crate::algo::rig::{Rig, ViewAngles};

/// Most cycles one move may take before it counts as never settling.
const MAX_CYCLES: u32 = 100_000;

/// The loop's travel time between viewpoints of an ideal vehicle (one that follows
/// every setpoint exactly, as `eval --scene` flies it).
#[derive(Clone, Debug)]
pub struct TravelClock {
    planner: OrbitPlanner,
    period_s: f64,
    settle: Settle,
}

impl TravelClock {
    /// The loop's planner with `limits`, a cycle of `period_s` seconds (> 0, at most
    /// [`MAX_DT_S`](crate::algo::motion::MAX_DT_S)) and the settle tolerance `settle`.
    ///
    /// Errors: invalid limits.
    pub fn new(limits: OrbitLimits, period_s: f64, settle: Settle) -> Result<Self, MotionError> {
        let start = ViewAngles {
            azimuth: 0.0,
            elevation: 0.0,
        };
        Ok(Self {
            planner: OrbitPlanner::new(limits, start)?,
            period_s,
            settle,
        })
    }

    /// Seconds of travel from rest at `from` to `to` (a whole number of periods, at
    /// least one: the loop counts the decision's cycle); `None` if the planner refuses
    /// the move or it does not settle within 100,000 cycles.
    pub fn travel_s(&mut self, from: ViewAngles, to: ViewAngles) -> Option<f64> {
        self.planner.reset(from).ok()?;
        for n in 1..=MAX_CYCLES {
            let (at, status) = self.planner.step_toward(to, self.period_s);
            if status.is_error() {
                return None;
            }
            if self.settle.holds(at.angles, at.rates, to) {
                return Some(f64::from(n) * self.period_s);
            }
        }
        None
    }
}

/// Travel times between every pair of rig cameras, s.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraTravel {
    cameras: usize,
    seconds: Vec<f64>,
}

impl CameraTravel {
    /// The travel time of every move between `rig`'s cameras with `clock`.
    ///
    /// Errors: the first move the planner refuses or that never settles (from, to).
    pub fn of_rig(rig: &Rig, clock: &mut TravelClock) -> Result<Self, (usize, usize)> {
        let n = rig.len();
        let mut seconds = vec![0.0; n * n];
        for from in 0..n {
            for to in 0..n {
                seconds[from * n + to] = clock
                    .travel_s(rig.angles(from), rig.angles(to))
                    .ok_or((from, to))?;
            }
        }
        Ok(Self {
            cameras: n,
            seconds,
        })
    }

    /// Seconds from camera `from` to camera `to` (0 for a camera outside the rig).
    pub fn seconds(&self, from: usize, to: usize) -> f64 {
        if from < self.cameras && to < self.cameras {
            self.seconds[from * self.cameras + to]
        } else {
            0.0
        }
    }

    /// Mean over every move between two different cameras, s.
    pub fn mean_move_s(&self) -> f64 {
        let n = self.cameras;
        let moves = (n * n).saturating_sub(n).max(1);
        let staying: f64 = (0..n).map(|c| self.seconds(c, c)).sum();
        (self.seconds.iter().sum::<f64>() - staying) / moves as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clock() -> TravelClock {
        crate::algo::motion::test_fixtures::travel_clock(&Rig::panoptic_hd())
    }

    #[test]
    fn a_longer_move_takes_longer_and_staying_costs_one_cycle() {
        let mut c = clock();
        let a = |az: f64| ViewAngles {
            azimuth: az,
            elevation: 0.2,
        };
        assert_eq!(c.travel_s(a(0.5), a(0.5)), Some(0.01));
        let short = c.travel_s(a(0.0), a(0.5)).unwrap();
        let long = c.travel_s(a(0.0), a(2.0)).unwrap();
        assert!(short > 0.1 && long > short, "{short} {long}");
        // The short way round: 3.0 -> -3.0 is 0.28 rad.
        let wrap = c.travel_s(a(3.0), a(-3.0)).unwrap();
        assert!(wrap < short, "{wrap}");
        let rig = Rig::panoptic_hd();
        let t = CameraTravel::of_rig(&rig, &mut c).unwrap();
        assert_eq!(t.seconds(3, 3), 0.01);
        assert!((t.seconds(2, 9) - t.seconds(9, 2)).abs() <= 0.01 + 1e-9);
        assert!(t.mean_move_s() > 0.3, "{}", t.mean_move_s());
    }
}
