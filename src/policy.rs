//! Viewpoint policies behind one interface: given the active-view so far, pick the next
//! viewpoint or stop. The baselines of POSE_DRL.md live here (Random, Max-Azim); the
//! learned Pose-DRL agent implements the same trait.
//!
//! Policies run inside the control cycle: `decide` must not allocate or block.

use crate::rig::{Rig, ViewAngles};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;

/// What a policy sees when it decides.
#[derive(Clone, Copy, Debug)]
pub struct ViewState<'a> {
    /// The rig (camera positions, sphere, elevation range).
    pub rig: &'a Rig,
    /// Rig camera the current view was taken from.
    pub current: usize,
    /// Rig cameras visited in this active-view so far, in order (current last).
    pub visited: &'a [usize],
}

/// A policy's choice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    /// Fly to this viewpoint and take another view.
    Next(ViewAngles),
    /// The active-view is complete.
    Stop,
}

/// A viewpoint policy.
pub trait Policy: Send {
    /// Short name for reports.
    fn name(&self) -> &'static str;
    /// Called when a new active-view starts (from `first`, already visited).
    fn start_active_view(&mut self, _rig: &Rig, _first: usize) {}
    /// The next viewpoint, or stop. Allocation-free.
    fn decide(&mut self, state: &ViewState) -> Decision;
}

impl Policy for Box<dyn Policy> {
    fn name(&self) -> &'static str {
        self.as_ref().name()
    }

    fn start_active_view(&mut self, rig: &Rig, first: usize) {
        self.as_mut().start_active_view(rig, first);
    }

    fn decide(&mut self, state: &ViewState) -> Decision {
        self.as_mut().decide(state)
    }
}

/// Baseline: k distinct random cameras per active-view.
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    views: usize,
}

impl RandomPolicy {
    /// Takes `views` views per active-view (at least 1), seeded.
    pub fn new(views: usize, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: views.max(1),
        }
    }
}

/// A random camera not in `visited` (any camera if all were visited).
fn random_unvisited(rng: &mut ChaCha8Rng, rig: &Rig, visited: &[usize]) -> usize {
    let free = (0..rig.len()).filter(|c| !visited.contains(c)).count();
    if free == 0 {
        return rng.random_range(0..rig.len().max(1));
    }
    let pick = rng.random_range(0..free);
    (0..rig.len())
        .filter(|c| !visited.contains(c))
        .nth(pick)
        .unwrap_or(0)
}

impl Policy for RandomPolicy {
    fn name(&self) -> &'static str {
        "random"
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        if s.visited.len() >= self.views {
            return Decision::Stop;
        }
        let c = random_unvisited(&mut self.rng, s.rig, s.visited);
        Decision::Next(s.rig.angles(c))
    }
}

/// Baseline: k views equally spaced in azimuth (2 pi / k) from the first view, random
/// elevation, nearest camera (a random unvisited one if that was seen already).
#[derive(Clone, Debug)]
pub struct MaxAzimPolicy {
    rng: ChaCha8Rng,
    views: usize,
    first_azimuth: f64,
}

impl MaxAzimPolicy {
    /// Takes `views` views per active-view (at least 1), seeded.
    pub fn new(views: usize, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: views.max(1),
            first_azimuth: 0.0,
        }
    }
}

impl Policy for MaxAzimPolicy {
    fn name(&self) -> &'static str {
        "max-azim"
    }

    fn start_active_view(&mut self, rig: &Rig, first: usize) {
        self.first_azimuth = rig.angles(first).azimuth;
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        let n = s.visited.len();
        if n >= self.views {
            return Decision::Stop;
        }
        let (lo, hi) = s.rig.elevation_range();
        let a = ViewAngles {
            azimuth: self.first_azimuth + std::f64::consts::TAU * n as f64 / self.views as f64,
            elevation: self.rng.random_range(lo..=hi),
        };
        let mut c = s.rig.nearest_camera(a);
        if s.visited.contains(&c) {
            c = random_unvisited(&mut self.rng, s.rig, s.visited);
        }
        Decision::Next(s.rig.angles(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(policy: &mut dyn Policy, rig: &Rig, first: usize) -> Vec<usize> {
        let mut visited = vec![first];
        policy.start_active_view(rig, first);
        loop {
            let s = ViewState {
                rig,
                current: *visited.last().unwrap(),
                visited: &visited,
            };
            match policy.decide(&s) {
                Decision::Stop => return visited,
                Decision::Next(a) => visited.push(rig.nearest_camera(a)),
            }
        }
    }

    #[test]
    fn random_visits_k_distinct_cameras() {
        let rig = Rig::panoptic_hd();
        let mut p = RandomPolicy::new(5, 1);
        for first in 0..rig.len() {
            let v = run(&mut p, &rig, first);
            assert_eq!(v.len(), 5);
            let mut u = v.clone();
            u.sort();
            u.dedup();
            assert_eq!(u.len(), 5, "{v:?}");
        }
    }

    #[test]
    fn max_azim_spreads_views_around_the_subject() {
        let rig = Rig::panoptic_hd();
        let mut p = MaxAzimPolicy::new(4, 2);
        for first in 0..rig.len() {
            let v = run(&mut p, &rig, first);
            assert_eq!(v.len(), 4);
            let mut u = v.clone();
            u.sort();
            u.dedup();
            assert_eq!(u.len(), 4);
            // Consecutive views are far apart in azimuth (rings are ~72 deg apart).
            let a0 = rig.angles(v[0]).azimuth;
            let a2 = rig.angles(v[2]).azimuth;
            let d = (a2 - a0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(
                d.abs() > 1.5,
                "first and third views only {d:.2} rad apart: {v:?}"
            );
        }
    }
}
