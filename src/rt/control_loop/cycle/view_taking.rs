//! Taking a view: fusing the newest observation into the active-view, asking the
//! policy, and acting on its decision.

use super::ControlLoop;
use crate::algo::policy::{Decision, EvidenceNeed, PoseEvidence, ViewEvidence, ViewState};
use crate::algo::skeleton::{MAX_PEOPLE, Pose};
use crate::platform::clock::{LoopNs, monotonic_ns};
use crate::rt::control_loop::io::{ObservationIo, OutputIo, VehicleIo};
use crate::rt::control_loop::trajectory::Trajectory;
use crate::rt::control_loop::view::{
    Phase, ViewUndo, detection_poses, evidence_map, view_confidence,
};
use crate::rt::decisions::{Decisions, LentView};
use nalgebra::Vector3;

impl<V: VehicleIo, O: ObservationIo, S: OutputIo, P: Decisions, T: Trajectory>
    ControlLoop<V, O, S, P, T>
{
    /// Fuses the newest observation into the active-view and asks the policy (or ends
    /// the active-view at its most views).
    pub(super) fn take_view(&mut self, now: LoopNs) {
        let Some(obs) = self.observations.current() else {
            return;
        };
        let rig = &self.rig;
        // Match this view's detections to the tracked people.
        let matching = self.view.match_detections(obs, now);
        let need = self.needs;
        // Neither validation nor the loop reads the 3.6 MB of maps: the decision reads
        // the one its policy needs and checks it first; if it is not finite, this view
        // is put back as it was (`untake_view`).
        *self.view_undo = Some(ViewUndo {
            view: self.view.clone(),
            views: self.counters.views,
            free_camera_views: self.counters.free_camera_views,
        });
        let cam = if obs.camera_index >= 0 {
            obs.camera_index as usize
        } else {
            self.counters.free_camera_views += 1;
            let p = obs.camera_position_mm;
            rig.nearest_camera_to_point(&Vector3::new(p[0], p[1], p[2]))
        };
        let (starts, full) = self.view.add_view(obs, &matching, cam, now);
        self.counters.views += 1;
        // Only the single-target agent reads the target's poses.
        let single = need == EvidenceNeed::SingleTarget;
        let [current, partial] = self.view.target_poses(single, obs, &matching);
        let mut features = evidence_map(need, matching.target(), obs, &self.zero_map);
        if !O::LENDS && need != EvidenceNeed::Nothing {
            // The source reuses its buffer: the decision reads a copy.
            self.view_map.copy_from_slice(features);
            features = &self.view_map;
        }
        let mut poses = [Pose::missing(); MAX_PEOPLE];
        let evidence = ViewEvidence {
            features,
            people_detected: matching.detections(),
            people: detection_poses(obs, &mut poses),
            first_of_sequence: self.counters.active_views == 0,
            pose: single.then_some(PoseEvidence {
                current: &current,
                partial: &partial,
                history: &self.history,
            }),
            confidence: view_confidence(single, matching.target(), obs),
        };
        if full || self.view.visited.len() >= self.cfg.max_views {
            self.finish(now);
            return;
        }
        let state = ViewState {
            rig,
            current: cam,
            visited: &self.view.visited,
            evidence: (need != EvidenceNeed::Nothing).then_some(&evidence),
            oracle: None,
        };
        // SAFETY: the map is the lent observation's (kept in place until the decision
        // is polled: `lend_current` below, `release_lent` on the decision), `view_map`
        // or `zero_map` (not written while a decision is pending); all of them outlive
        // the worker (see the field order of `ControlLoop`).
        let view = unsafe { LentView::new(&state) };
        if self.decisions.request(starts, view) {
            if O::LENDS {
                self.observations.lend_current();
            }
            self.view.phase = Phase::Deciding {
                requested_ns: monotonic_ns(),
            };
        } else {
            self.counters.decisions_refused += 1;
            self.finish(now);
        }
    }

    /// Puts back what taking the pending view changed: its feature map was not finite.
    pub(super) fn untake_view(&mut self) {
        self.counters.invalid_feature_maps += 1;
        if let Some(u) = self.view_undo.take() {
            self.view = u.view;
            self.counters.views = u.views;
            self.counters.free_camera_views = u.free_camera_views;
        }
    }

    /// Acts on the policy's decision: fly to the next view or end the active-view.
    pub(super) fn apply(&mut self, decision: Decision, now: LoopNs) {
        match decision {
            Decision::Next(a) => {
                self.target = if self.cfg.snap_to_cameras {
                    self.rig.angles(self.rig.nearest_camera(a))
                } else {
                    a
                };
                self.view.phase = Phase::Moving { settled_ns: None };
            }
            Decision::Stop => self.finish(now),
        }
    }

    /// Closes the active-view: fuses every track and publishes the estimate.
    pub(super) fn finish(&mut self, now: LoopNs) {
        let active_view = self.counters.active_views;
        self.view
            .close(&self.rig, active_view, now, &mut self.fused);
        self.history.rotate_right(1);
        self.history[0] = self.view.tracks[0].fused();
        self.outputs.fused(&self.fused);
        self.counters.active_views += 1;
        self.view.phase = Phase::AwaitFirst {
            after_frame: Some(self.view.frame),
        };
        // The next active-view starts at this camera with the next scene frame.
        self.decisions.prepare();
    }
}
