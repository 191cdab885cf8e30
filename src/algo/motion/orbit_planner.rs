//! The orbit planner: time-optimal, jerk-limited trajectories in angle space, planned
//! with rsruckig without allocating per update.

use crate::algo::motion::angles::{Angles, wrap_angle};
use crate::algo::motion::limits::OrbitLimits;
use crate::algo::motion::motion_error::{MotionError, PlannerFailure};
use crate::algo::motion::planner_io::{
    MotionState, MotionStatus, OrbitInput, OrbitOutput, StepStatus,
};
use rsruckig::prelude::{
    DataArrayOrVec, InputParameter, OutputParameter, Ruckig, RuckigError, RuckigErrorHandler,
    RuckigResult,
};

/// Largest time step (s) one [`OrbitPlanner::update`] advances by; larger steps are
/// clamped to it (as PX4 clamps `dt`), so a stalled loop cannot make the setpoint jump.
pub const MAX_DT_S: f64 = 0.1;

/// rsruckig error policy: invalid input stops the calculation (as an `Err`, carrying no
/// message, so nothing more is allocated), calculation failures come back as result
/// codes. Every rsruckig calculator error site returns its code right after the call.
#[derive(Clone, Copy, Debug, Default)]
struct CodesOnly;

impl RuckigErrorHandler for CodesOnly {
    fn handle_validation_error(_message: &str) -> Result<(), RuckigError> {
        Err(RuckigError::ValidationError(String::new()))
    }

    fn handle_calculator_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
}

/// The part of the planner's rsruckig input a re-plan changes, to undo a failed one.
#[derive(Clone, Copy, Debug)]
struct PlanSnapshot {
    current_azimuth: f64,
    target: [f64; 2],
    bounds: Option<[f64; 2]>,
    planned: Option<(Angles, Angles)>,
    relaxed: bool,
}

/// Time-optimal, jerk-limited trajectories in angle space (axis 0 = azimuth, axis 1 =
/// elevation), both axes time-synchronised so they arrive together.
///
/// - Azimuth wraps: a target is unwrapped to its equivalent nearest to the current
///   position, so the planner takes the short way round; the internal state stays
///   continuous and the output is wrapped to (-pi, pi].
/// - Elevation targets are clamped into [elevation_min, elevation_max], and the range is
///   a position limit of the trajectory (widened to include the current elevation if it
///   is outside, e.g. after [`OrbitPlanner::reset`]), so re-targeting mid-flight does not
///   overshoot it.
/// - A new target re-plans from the current position, velocity and acceleration; an
///   unchanged target only advances along the trajectory.
/// - All storage is allocated in [`OrbitPlanner::new`]; `update` does not allocate
///   (rsruckig formats an error message on its failure paths only).
#[derive(Clone, Debug)]
pub struct OrbitPlanner {
    otg: Ruckig<2, CodesOnly>,
    input: InputParameter<2>,
    output: OutputParameter<2>,
    limits: OrbitLimits,
    /// The last target requested (azimuth wrapped, elevation as given) and the target
    /// planned for it (elevation clamped); None forces a re-plan.
    planned: Option<(Angles, Angles)>,
    relaxed: bool,
}

impl OrbitPlanner {
    /// A planner at rest at `start` (azimuth wrapped to (-pi, pi]).
    ///
    /// Errors: invalid limits, or a non-finite start.
    pub fn new(limits: OrbitLimits, start: Angles) -> Result<Self, MotionError> {
        let mut planner = Self {
            otg: Ruckig::new(None, MAX_DT_S),
            input: InputParameter::new(None),
            output: OutputParameter::new(None),
            limits,
            planned: None,
            relaxed: false,
        };
        planner.set_limits(limits)?;
        planner.reset(start)?;
        Ok(planner)
    }

    /// The limits in force.
    pub fn limits(&self) -> &OrbitLimits {
        &self.limits
    }

    /// Replaces the limits; the next update re-plans from the current state. If the
    /// current velocity or acceleration exceed the new limits, rsruckig brakes into them
    /// first (the limits are exceeded only during that brake).
    ///
    /// Errors: invalid limits (the old ones stay in force).
    pub fn set_limits(&mut self, limits: OrbitLimits) -> Result<(), MotionError> {
        limits.validate()?;
        let (az, el) = (limits.azimuth, limits.elevation);
        self.input.max_velocity = DataArrayOrVec::Stack([az.max_velocity, el.max_velocity]);
        self.input.max_acceleration =
            DataArrayOrVec::Stack([az.max_acceleration, el.max_acceleration]);
        self.input.max_jerk = DataArrayOrVec::Stack([az.max_jerk, el.max_jerk]);
        self.limits = limits;
        self.planned = None;
        Ok(())
    }

    /// Puts the state at rest at `position` (azimuth wrapped to (-pi, pi]; an elevation
    /// outside the range is kept, and the next trajectory leads back into it). The next
    /// update re-plans.
    ///
    /// Errors: a non-finite position (the state is unchanged).
    pub fn reset(&mut self, position: Angles) -> Result<(), MotionError> {
        if !(position.azimuth.is_finite() && position.elevation.is_finite()) {
            return Err(MotionError::NonFinitePosition {
                azimuth: position.azimuth,
                elevation: position.elevation,
            });
        }
        let p = [wrap_angle(position.azimuth), position.elevation];
        self.input.current_position = DataArrayOrVec::Stack(p);
        self.input.current_velocity = DataArrayOrVec::Stack([0.0; 2]);
        self.input.current_acceleration = DataArrayOrVec::Stack([0.0; 2]);
        self.input.target_position = DataArrayOrVec::Stack(p);
        self.planned = None;
        self.relaxed = false;
        self.otg.reset();
        Ok(())
    }

    /// The current position (rad), azimuth wrapped to (-pi, pi].
    pub fn position(&self) -> Angles {
        Angles {
            azimuth: wrap_angle(self.input.current_position[0]),
            elevation: self.input.current_position[1],
        }
    }

    /// The current angle rates (rad/s), `[azimuth, elevation]`.
    pub fn velocity(&self) -> [f64; 2] {
        [
            self.input.current_velocity[0],
            self.input.current_velocity[1],
        ]
    }

    /// The current angle accelerations (rad/s²), `[azimuth, elevation]`.
    pub fn acceleration(&self) -> [f64; 2] {
        [
            self.input.current_acceleration[0],
            self.input.current_acceleration[1],
        ]
    }

    /// Advances the state by `dt_s` seconds toward `input.target` and writes the new
    /// state to `output`.
    ///
    /// `dt_s` is the time since the previous update, injected by the caller's clock; it
    /// is clamped to [0, [`MAX_DT_S`]] (NaN counts as 0), as reported in the status. A
    /// target different from the previous one re-plans from the current state.
    ///
    /// Errors: a non-finite target, or no trajectory found. After an error the state and
    /// `output` are unchanged, and the next update plans again from the current state.
    pub fn update(
        &mut self,
        input: &OrbitInput,
        dt_s: f64,
        output: &mut OrbitOutput,
    ) -> Result<MotionStatus, MotionError> {
        let requested = input.target;
        if !(requested.azimuth.is_finite() && requested.elevation.is_finite()) {
            return Err(MotionError::NonFiniteTarget {
                azimuth: requested.azimuth,
                elevation: requested.elevation,
            });
        }
        let dt = if dt_s.is_nan() {
            0.0
        } else {
            dt_s.clamp(0.0, MAX_DT_S)
        };
        let dt_clamped = dt != dt_s;
        let requested = Angles {
            azimuth: wrap_angle(requested.azimuth),
            elevation: requested.elevation,
        };
        let target = Angles {
            azimuth: requested.azimuth,
            elevation: requested
                .elevation
                .clamp(self.limits.elevation_min, self.limits.elevation_max),
        };
        let elevation_clamped = target.elevation != requested.elevation;

        let result = if self.planned.map(|(r, _)| r) == Some(requested) {
            self.step(dt)
        } else {
            let snapshot = self.snapshot();
            self.prepare_plan(target);
            self.planned = Some((requested, target));
            let mut result = self.step(dt);
            if result == Err(PlannerFailure::PositionLimits) && !self.relaxed {
                self.input.min_position = None;
                self.input.max_position = None;
                self.relaxed = true;
                result = self.step(dt);
            }
            if result.is_err() {
                self.restore(&snapshot);
            }
            result
        };
        let finished = match result {
            Ok(finished) => finished,
            Err(failure) => {
                self.otg.reset();
                return Err(MotionError::Planner(failure));
            }
        };

        let o = &self.output;
        // rsruckig meets position limits to its precision (~1e-8); report them exactly.
        let elevation = match (&self.input.min_position, &self.input.max_position) {
            (Some(lo), Some(hi)) => o.new_position[1].clamp(lo[1], hi[1]),
            _ => o.new_position[1],
        };
        output.position = Angles {
            azimuth: wrap_angle(o.new_position[0]),
            elevation,
        };
        output.velocity = [o.new_velocity[0], o.new_velocity[1]];
        output.acceleration = [o.new_acceleration[0], o.new_acceleration[1]];
        output.target = self.planned.map_or(target, |(_, t)| t);
        output.new_calculation = o.new_calculation;
        output.calculation_us = o.calculation_duration;
        output.duration_s = o.trajectory.get_duration();
        output.time_left_s = (output.duration_s - o.time).max(0.0);
        output.finished = finished;
        Ok(MotionStatus {
            finished,
            elevation_clamped,
            dt_clamped,
            elevation_bounds_relaxed: self.relaxed,
        })
    }

    /// One control cycle: [`OrbitPlanner::update`] toward `target` by `dt_s`, returning
    /// the position (rad) and angle rates (rad/s) to command with the step's status. When
    /// the planner refuses the step ([`StepStatus::Error`]) its state is unchanged and the
    /// command holds: the current position, at rest.
    pub fn step_toward(&mut self, target: Angles, dt_s: f64) -> (MotionState, StepStatus) {
        let mut out = OrbitOutput::at_rest(self.position());
        let result = self.update(&OrbitInput { target }, dt_s, &mut out);
        let status = StepStatus::of(&result);
        match result {
            Ok(_) => (
                MotionState {
                    angles: out.position,
                    rates: out.velocity,
                    accelerations: out.acceleration,
                },
                status,
            ),
            Err(_) => (MotionState::at_rest(self.position()), status),
        }
    }

    /// Sets up a re-plan toward `target`: re-bases the current azimuth to (-pi, pi] (a
    /// multiple of 2 pi, invisible outside), unwraps the target azimuth to the nearest
    /// equivalent, and sets the elevation range, widened to the current elevation, as a
    /// position limit.
    fn prepare_plan(&mut self, target: Angles) {
        let azimuth = wrap_angle(self.input.current_position[0]);
        let elevation = self.input.current_position[1];
        self.input.current_position[0] = azimuth;
        self.input.target_position = DataArrayOrVec::Stack([
            azimuth + wrap_angle(target.azimuth - azimuth),
            target.elevation,
        ]);
        let lo = self.limits.elevation_min.min(elevation);
        let hi = self.limits.elevation_max.max(elevation);
        self.input.min_position = Some(DataArrayOrVec::Stack([f64::NEG_INFINITY, lo]));
        self.input.max_position = Some(DataArrayOrVec::Stack([f64::INFINITY, hi]));
        self.relaxed = false;
    }

    /// One rsruckig update by `dt` seconds; on success the new state becomes the current
    /// one and the result tells whether the trajectory has ended.
    fn step(&mut self, dt: f64) -> Result<bool, PlannerFailure> {
        self.otg.delta_time = dt;
        let finished = match self.otg.update(&self.input, &mut self.output) {
            Ok(RuckigResult::Working) => false,
            Ok(RuckigResult::Finished) => true,
            Ok(code) => return Err(code.into()),
            Err(_) => return Err(PlannerFailure::InvalidInput),
        };
        let o = &self.output;
        let state = [o.new_position[0], o.new_position[1]]
            .into_iter()
            .chain(o.new_velocity.iter().copied())
            .chain(o.new_acceleration.iter().copied());
        if !state.into_iter().all(f64::is_finite) {
            return Err(PlannerFailure::Unclassified);
        }
        self.output.pass_to_input(&mut self.input);
        Ok(finished)
    }

    /// What a re-plan changes.
    fn snapshot(&self) -> PlanSnapshot {
        let bounds = match (&self.input.min_position, &self.input.max_position) {
            (Some(lo), Some(hi)) => Some([lo[1], hi[1]]),
            _ => None,
        };
        PlanSnapshot {
            current_azimuth: self.input.current_position[0],
            target: [self.input.target_position[0], self.input.target_position[1]],
            bounds,
            planned: self.planned,
            relaxed: self.relaxed,
        }
    }

    /// Undoes a failed re-plan.
    fn restore(&mut self, s: &PlanSnapshot) {
        self.input.current_position[0] = s.current_azimuth;
        self.input.target_position = DataArrayOrVec::Stack(s.target);
        match s.bounds {
            Some([lo, hi]) => {
                self.input.min_position = Some(DataArrayOrVec::Stack([f64::NEG_INFINITY, lo]));
                self.input.max_position = Some(DataArrayOrVec::Stack([f64::INFINITY, hi]));
            }
            None => {
                self.input.min_position = None;
                self.input.max_position = None;
            }
        }
        self.planned = s.planned;
        self.relaxed = s.relaxed;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::motion::test_fixtures::{EPS, angles, axis, limits};
    use rand::prelude::*;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::{PI, TAU};

    fn random_limits(rng: &mut ChaCha8Rng) -> OrbitLimits {
        let mut ax = || {
            axis(
                rng.random_range(0.3..3.0),
                rng.random_range(0.5..10.0),
                rng.random_range(2.0..100.0),
            )
        };
        let (azimuth, elevation) = (ax(), ax());
        let elevation_min = rng.random_range(-1.5..0.5);
        OrbitLimits {
            azimuth,
            elevation,
            elevation_min,
            elevation_max: rng.random_range(elevation_min + 0.1..1.5),
        }
    }

    /// Checks one step from `prev` to `next` over `dt`: limits, elevation bounds, and
    /// that the step is what a jerk bounded by the limits produces (continuity of
    /// position, velocity and acceleration: a Taylor bound with |jerk| <= j_max).
    fn check_step(l: &OrbitLimits, prev: &OrbitOutput, next: &OrbitOutput, dt: f64) {
        let p0 = [prev.position.azimuth, prev.position.elevation];
        let p1 = [next.position.azimuth, next.position.elevation];
        for (i, ax) in [l.azimuth, l.elevation].iter().enumerate() {
            let (v, a) = (next.velocity[i], next.acceleration[i]);
            assert!(
                v.abs() <= ax.max_velocity * (1.0 + EPS) + EPS,
                "v {v} {ax:?}"
            );
            assert!(
                a.abs() <= ax.max_acceleration * (1.0 + EPS) + EPS,
                "a {a} {ax:?}"
            );
            let dp = if i == 0 {
                wrap_angle(p1[0] - p0[0])
            } else {
                p1[1] - p0[1]
            };
            let (v0, a0) = (prev.velocity[i], prev.acceleration[i]);
            let j = ax.max_jerk;
            let p_err = (dp - v0 * dt - a0 * dt * dt / 2.0).abs();
            let v_err = (v - v0 - a0 * dt).abs();
            assert!(
                p_err <= j * dt.powi(3) / 6.0 + 1e-9,
                "axis {i} p_err {p_err}"
            );
            assert!(v_err <= j * dt * dt / 2.0 + 1e-9, "axis {i} v_err {v_err}");
            assert!((a - a0).abs() <= j * dt + 1e-9, "axis {i} jerk");
        }
        assert!(next.position.azimuth > -PI && next.position.azimuth <= PI);
        let (lo, hi) = (l.elevation_min, l.elevation_max);
        let el = next.position.elevation;
        assert!(
            el >= lo - EPS && el <= hi + EPS,
            "elevation {el} outside [{lo}, {hi}]"
        );
    }

    /// Runs until finished with random steps of 1..10 ms, checking every step; returns
    /// the last output and the signed azimuth travelled.
    fn run_to_finish(
        planner: &mut OrbitPlanner,
        target: Angles,
        rng: &mut ChaCha8Rng,
        out: &mut OrbitOutput,
        max_steps: usize,
    ) -> f64 {
        let l = *planner.limits();
        let input = OrbitInput { target };
        let mut travelled = 0.0;
        for _ in 0..max_steps {
            let dt = rng.random_range(0.001..=0.01);
            let prev = *out;
            let status = planner.update(&input, dt, out).unwrap();
            check_step(&l, &prev, out, dt);
            travelled += wrap_angle(out.position.azimuth - prev.position.azimuth);
            if status.finished {
                return travelled;
            }
        }
        panic!("not finished after {max_steps} steps toward {target:?}");
    }

    #[test]
    fn random_trajectories_reach_the_target_stop_and_respect_limits_and_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for case in 0..2000 {
            let l = random_limits(&mut rng);
            let start = angles(
                rng.random_range(-PI..PI),
                rng.random_range(l.elevation_min..=l.elevation_max),
            );
            let target = angles(
                rng.random_range(-10.0..10.0),
                rng.random_range(l.elevation_min - 0.3..l.elevation_max + 0.3),
            );
            let mut planner = OrbitPlanner::new(l, start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let travelled = run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
            let el = target.elevation.clamp(l.elevation_min, l.elevation_max);
            assert!(out.finished, "case {case}");
            assert!(out.velocity.iter().all(|v| v.abs() < 1e-8), "case {case}");
            assert!(
                out.acceleration.iter().all(|a| a.abs() < 1e-8),
                "case {case}"
            );
            assert!(wrap_angle(out.position.azimuth - target.azimuth).abs() < 1e-7);
            assert!((out.position.elevation - el).abs() < 1e-7, "case {case}");
            assert_eq!(out.target, angles(wrap_angle(target.azimuth), el));
            // The short way round: the signed travel is the wrapped difference.
            let short = wrap_angle(target.azimuth - start.azimuth);
            assert!(
                (travelled - short).abs() < 1e-6,
                "case {case}: {travelled} vs {short}"
            );
            assert_eq!(out.time_left_s, 0.0);
        }
    }

    #[test]
    fn random_retargeting_mid_flight_is_continuous_and_within_limits() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for case in 0..1000 {
            let l = random_limits(&mut rng);
            let start = angles(rng.random_range(-PI..PI), l.elevation_min);
            let mut planner = OrbitPlanner::new(l, start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let mut retargets = 0;
            for _ in 0..rng.random_range(1..5) {
                let target = angles(
                    rng.random_range(-PI..=PI),
                    rng.random_range(l.elevation_min - 0.2..l.elevation_max + 0.2),
                );
                let input = OrbitInput { target };
                for step in 0..rng.random_range(1..400) {
                    let dt = rng.random_range(0.001..=0.01);
                    let prev = out;
                    planner.update(&input, dt, &mut out).unwrap();
                    check_step(&l, &prev, &out, dt);
                    assert_eq!(out.new_calculation, step == 0, "case {case}");
                }
                retargets += 1;
            }
            assert!(retargets >= 1);
            // Whatever the state, a last target is still reached.
            let target = angles(rng.random_range(-PI..=PI), l.elevation_max + 1.0);
            run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
            assert!((out.position.elevation - l.elevation_max).abs() < 1e-7);
        }
    }

    #[test]
    fn retargeting_toward_the_elevation_bound_at_speed_does_not_overshoot_it() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut planner = OrbitPlanner::new(l, angles(0.0, l.elevation_min)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let far = OrbitInput {
            target: angles(0.0, l.elevation_max),
        };
        // Climb until fast and close to the top, then ask for the top again via a clamp.
        while out.velocity[1] < 0.99 * l.elevation.max_velocity
            || out.position.elevation < l.elevation_max - 0.3
        {
            let prev = out;
            planner.update(&far, 0.005, &mut out).unwrap();
            check_step(&l, &prev, &out, 0.005);
        }
        let top = angles(0.0, l.elevation_max + 0.5);
        let mut travelled_max = out.position.elevation;
        for _ in 0..2000 {
            let prev = out;
            let s = planner
                .update(&OrbitInput { target: top }, 0.005, &mut out)
                .unwrap();
            assert!(s.elevation_clamped && !s.elevation_bounds_relaxed);
            check_step(&l, &prev, &out, 0.005);
            travelled_max = travelled_max.max(out.position.elevation);
            if s.finished {
                break;
            }
        }
        assert!(out.finished);
        assert!(travelled_max <= l.elevation_max + EPS);
        run_to_finish(&mut planner, angles(1.0, 0.0), &mut rng, &mut out, 10_000);
    }

    #[test]
    fn azimuth_takes_the_short_way_across_pi() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (from, to) in [(3.0, -3.0), (-3.0, 3.0), (PI, -PI + 0.1), (2.5, 2.5 - TAU)] {
            let start = angles(from, 0.2);
            let mut planner = OrbitPlanner::new(limits(), start).unwrap();
            let mut out = OrbitOutput::at_rest(start);
            let l = limits();
            let input = OrbitInput {
                target: angles(to, 0.2),
            };
            let expected = wrap_angle(to - from);
            loop {
                let prev = out;
                let s = planner.update(&input, 0.002, &mut out).unwrap();
                check_step(&l, &prev, &out, 0.002);
                // Never through 0: stays on the far side of the circle.
                assert!(out.position.azimuth.abs() >= from.abs().min(to.abs()) - 1e-9);
                let step = wrap_angle(out.position.azimuth - prev.position.azimuth);
                assert!(step * expected >= -1e-12, "moves backwards {from} -> {to}");
                if s.finished {
                    break;
                }
            }
            assert!(wrap_angle(out.position.azimuth - to).abs() < 1e-9);
            run_to_finish(&mut planner, angles(0.0, 0.0), &mut rng, &mut out, 10_000);
        }
    }

    #[test]
    fn many_turns_keep_the_reported_azimuth_wrapped_and_continuous() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut planner = OrbitPlanner::new(l, angles(0.0, 0.0)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let mut total = 0.0;
        for k in 1..=30 {
            // Steps of 2.5 rad, always forward: 75 rad in all (about 12 turns).
            let target = angles(wrap_angle(2.5 * f64::from(k)), 0.0);
            total += run_to_finish(&mut planner, target, &mut rng, &mut out, 100_000);
        }
        assert!((total - 75.0).abs() < 1e-6, "{total}");
    }

    #[test]
    fn non_finite_targets_are_rejected_without_changing_state() {
        let l = limits();
        let start = angles(0.5, 0.1);
        let mut planner = OrbitPlanner::new(l, start).unwrap();
        let mut twin = planner.clone();
        let mut out = OrbitOutput::at_rest(start);
        let mut twin_out = out;
        let input = OrbitInput {
            target: angles(2.0, 0.8),
        };
        for _ in 0..50 {
            planner.update(&input, 0.01, &mut out).unwrap();
            twin.update(&input, 0.01, &mut twin_out).unwrap();
        }
        assert!(out.velocity[0] > 0.1);
        let before = (
            planner.position(),
            planner.velocity(),
            planner.acceleration(),
        );
        for bad in [
            angles(f64::NAN, 0.1),
            angles(0.1, f64::NAN),
            angles(f64::INFINITY, 0.1),
            angles(0.1, f64::NEG_INFINITY),
        ] {
            let saved = out;
            let e = planner
                .update(&OrbitInput { target: bad }, 0.01, &mut out)
                .unwrap_err();
            assert!(matches!(e, MotionError::NonFiniteTarget { .. }), "{e}");
            assert_eq!(out, saved);
            let after = (
                planner.position(),
                planner.velocity(),
                planner.acceleration(),
            );
            assert_eq!(after, before);
        }
        // The rejected targets left no trace: the planner continues like its twin.
        for _ in 0..500 {
            planner.update(&input, 0.01, &mut out).unwrap();
            twin.update(&input, 0.01, &mut twin_out).unwrap();
            assert_eq!(out.position, twin_out.position);
            assert_eq!(out.velocity, twin_out.velocity);
        }
        assert!(out.finished);
        let e = planner.reset(angles(f64::NAN, 0.0)).unwrap_err();
        assert!(matches!(e, MotionError::NonFinitePosition { .. }));
        assert_eq!(planner.position(), out.position);
        assert!(OrbitPlanner::new(l, angles(0.0, f64::INFINITY)).is_err());
    }

    #[test]
    fn dt_is_clamped_to_zero_and_max_dt() {
        let l = limits();
        let start = angles(0.0, 0.0);
        let input = OrbitInput {
            target: angles(1.0, 0.5),
        };
        let mut a = OrbitPlanner::new(l, start).unwrap();
        let mut b = a.clone();
        let (mut oa, mut ob) = (OrbitOutput::at_rest(start), OrbitOutput::at_rest(start));
        let s = a.update(&input, 5.0, &mut oa).unwrap();
        assert!(s.dt_clamped);
        let s = b.update(&input, MAX_DT_S, &mut ob).unwrap();
        assert!(!s.dt_clamped);
        assert_eq!(oa.position, ob.position);
        let held = oa;
        for dt in [f64::NAN, -1.0, 0.0, f64::NEG_INFINITY] {
            let s = a.update(&input, dt, &mut oa).unwrap();
            assert_eq!(s.dt_clamped, dt != 0.0);
            assert_eq!(oa.position, held.position);
            assert_eq!(oa.velocity, held.velocity);
        }
    }

    #[test]
    fn elevation_targets_are_clamped_and_reported() {
        let l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut planner = OrbitPlanner::new(l, angles(0.0, 0.0)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        for (el, clamped_to) in [(2.0, l.elevation_max), (-1.0, l.elevation_min)] {
            let s = planner
                .update(
                    &OrbitInput {
                        target: angles(0.3, el),
                    },
                    0.01,
                    &mut out,
                )
                .unwrap();
            assert!(s.elevation_clamped);
            assert_eq!(out.target.elevation, clamped_to);
            run_to_finish(&mut planner, angles(0.3, el), &mut rng, &mut out, 10_000);
            assert!((out.position.elevation - clamped_to).abs() < 1e-9);
        }
        let s = planner
            .update(
                &OrbitInput {
                    target: angles(0.3, 0.5),
                },
                0.01,
                &mut out,
            )
            .unwrap();
        assert!(!s.elevation_clamped);
    }

    #[test]
    fn reset_outside_the_elevation_range_leads_back_into_it() {
        let mut l = limits();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let below = angles(-2.0, -1.0);
        let mut planner = OrbitPlanner::new(l, below).unwrap();
        assert_eq!(planner.velocity(), [0.0; 2]);
        let mut out = OrbitOutput::at_rest(below);
        let input = OrbitInput {
            target: angles(-1.0, 0.0),
        };
        // The trajectory may pass below the range on its way in: check only continuity.
        l.elevation_min = -1.0;
        loop {
            let prev = out;
            let s = planner.update(&input, 0.01, &mut out).unwrap();
            assert!(!s.elevation_bounds_relaxed);
            check_step(&l, &prev, &out, 0.01);
            assert!(out.position.elevation >= -1.0 - EPS);
            if s.finished {
                break;
            }
        }
        assert!(out.position.elevation.abs() < 1e-9);
        planner.reset(angles(4.0, 0.5)).unwrap();
        assert!((planner.position().azimuth - wrap_angle(4.0)).abs() < 1e-15);
        let mut out = OrbitOutput::at_rest(planner.position());
        run_to_finish(&mut planner, angles(4.5, 0.5), &mut rng, &mut out, 10_000);
    }

    #[test]
    fn set_limits_mid_flight_replans_and_still_arrives() {
        let l = limits();
        let mut planner = OrbitPlanner::new(l, angles(0.0, l.elevation_min)).unwrap();
        let mut out = OrbitOutput::at_rest(planner.position());
        let input = OrbitInput {
            target: angles(3.0, l.elevation_max),
        };
        for _ in 0..100 {
            planner.update(&input, 0.01, &mut out).unwrap();
        }
        // Slower and with a narrower range that the current motion cannot stay inside.
        let mut slow = l;
        slow.azimuth.max_acceleration = 0.5;
        slow.elevation.max_acceleration = 0.2;
        slow.elevation_max = out.position.elevation + 0.01;
        planner.set_limits(slow).unwrap();
        let mut relaxed = false;
        for step in 0..20_000 {
            let prev = out;
            let s = planner.update(&input, 0.01, &mut out).unwrap();
            assert_eq!(out.new_calculation, step == 0);
            relaxed |= s.elevation_bounds_relaxed;
            let dp = wrap_angle(out.position.azimuth - prev.position.azimuth);
            assert!(dp.abs() <= l.azimuth.max_velocity * 0.01 * (1.0 + EPS));
            if s.finished {
                break;
            }
        }
        assert!(relaxed);
        assert!(out.finished);
        assert!((out.position.azimuth - 3.0).abs() < 1e-7);
        assert!((out.position.elevation - slow.elevation_max).abs() < 1e-7);
        let mut bad = l;
        bad.elevation.max_jerk = 0.0;
        assert!(planner.set_limits(bad).is_err());
        assert_eq!(planner.limits(), &slow);
    }

    #[test]
    fn output_reports_duration_time_left_and_new_calculation() {
        let start = angles(0.0, 0.0);
        let mut planner = OrbitPlanner::new(limits(), start).unwrap();
        let mut out = OrbitOutput::at_rest(start);
        let input = OrbitInput {
            target: angles(1.0, 0.0),
        };
        planner.update(&input, 0.01, &mut out).unwrap();
        assert!(out.new_calculation && !out.finished);
        let duration = out.duration_s;
        assert!(duration > 0.5 && duration < 5.0, "{duration}");
        assert!((out.time_left_s - (duration - 0.01)).abs() < 1e-12);
        assert!(out.calculation_us >= 0.0);
        planner.update(&input, 0.01, &mut out).unwrap();
        assert!(!out.new_calculation);
        assert_eq!(out.duration_s, duration);
        assert!((out.time_left_s - (duration - 0.02)).abs() < 1e-12);
        // The same angle written differently is the same target.
        planner
            .update(
                &OrbitInput {
                    target: angles(1.0 - TAU, 0.0),
                },
                0.01,
                &mut out,
            )
            .unwrap();
        assert!(!out.new_calculation);
    }

    #[test]
    fn step_toward_commands_the_update_and_reports_its_status() {
        let start = angles(0.0, 0.0);
        let target = angles(1.0, 0.5);
        let mut planner = OrbitPlanner::new(limits(), start).unwrap();
        let mut twin = planner.clone();
        let mut out = OrbitOutput::at_rest(start);
        let input = OrbitInput { target };
        for _ in 0..10_000 {
            let (state, status) = planner.step_toward(target, 0.01);
            let s = twin.update(&input, 0.01, &mut out).unwrap();
            assert_eq!(
                (state.angles, state.rates, state.accelerations),
                (out.position, out.velocity, out.acceleration)
            );
            assert_eq!(status, StepStatus::of(&Ok(s)));
            if s.finished {
                assert_eq!(status, StepStatus::Finished);
                return;
            }
            assert_eq!(status, StepStatus::Working);
        }
        panic!("not finished toward {target:?}");
    }

    #[test]
    fn step_toward_holds_at_rest_where_it_is_when_the_planner_refuses() {
        let mut planner = OrbitPlanner::new(limits(), angles(0.5, 0.1)).unwrap();
        for _ in 0..50 {
            planner.step_toward(angles(2.0, 0.8), 0.01);
        }
        assert!(planner.velocity()[0] > 0.1);
        let state = |p: &OrbitPlanner| (p.position(), p.velocity(), p.acceleration());
        let before = state(&planner);
        let (held, status) = planner.step_toward(angles(f64::NAN, 0.1), 0.01);
        assert!(
            matches!(
                status,
                StepStatus::Error(MotionError::NonFiniteTarget { .. })
            ),
            "{status:?}"
        );
        assert!(status.is_error() && !StepStatus::Working.is_error());
        assert_eq!(held, MotionState::at_rest(before.0));
        assert_eq!(state(&planner), before);
    }
}
