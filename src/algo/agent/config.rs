//! The agent's settings: the state it sees, its action parameterisation and its rewards
//! (docs/method.md). Where the paper and the released code differ, the paper's choice is
//! the default and the code's is an option. Stored in the weights file's metadata, so a
//! policy always runs with the settings it was trained with.

use serde::{Deserialize, Serialize};

/// Single-target (one person per active-sequence) or multi-target (everyone).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Single-target (Pose-DRL-S).
    #[serde(rename = "s")]
    Single,
    /// Multi-target (Pose-DRL-M).
    #[serde(rename = "m")]
    Multi,
}

impl Mode {
    /// "S" or "M", as in the paper's tables.
    pub fn letter(self) -> &'static str {
        match self {
            Mode::Single => "S",
            Mode::Multi => "M",
        }
    }
}

/// Which auxiliary inputs the state has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AuxInputs {
    /// Paper: actions taken (over the most views) and people detected (over
    /// `MAX_PEOPLE`).
    Paper,
    /// Released code: steps taken over the most views, new-frame flag,
    /// first-frame-of-sequence flag, running mean of detections.
    Code,
}

impl AuxInputs {
    /// Number of values.
    pub fn count(self) -> usize {
        match self {
            AuxInputs::Paper => 2,
            AuxInputs::Code => 4,
        }
    }
}

/// What the elevation action is relative to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ElevationMode {
    /// Paper: an offset from the current camera's elevation, like the azimuth.
    Relative,
    /// Released code: an offset from the rig's mean elevation.
    Absolute,
}

/// The reward of the continue action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// Paper: on a non-stop step `1 - min_{j>t} err_j / err_t - tau`.
    Paper,
    /// Released code: a constant step penalty per non-stop step.
    Code,
}

/// The viewpoint action's reward.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ViewReward {
    /// Paper: 0 on each step (or the revisit penalty), the end reward
    /// `1 - err_k / err_1` at the end; every viewpoint of an active-view shares it.
    #[default]
    End,
    /// Each viewpoint earns the fused error's drop it brings, `(err_t - err_{t+1}) /
    /// err_1`, and its return sums the later drops discounted by `view_discount` (at 1
    /// the same total as the end reward, credited to the step that earned it).
    Gain,
    /// The candidate-scoring head's exact expected drop over its draw: in training the
    /// truth gives every unvisited camera's drop (as it gives the chosen one's to the
    /// other rewards), and the viewpoint's gradient is that of their mean under the
    /// softmax, with the mean as the baseline. Myopic: later views do not count.
    Expected,
}

/// How the multi-target reward combines people.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MultiReward {
    /// Paper: the mean error over people.
    Mean,
    /// Released code: the person with the highest final error.
    Worst,
}

/// How returns are normalised before the policy gradient.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReturnNorm {
    /// Paper: zero mean, unit variance over the whole batch.
    Batch,
    /// Released code: per step index within the active-view.
    PerStep,
}

/// The frame the single-target pose features are expressed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseFrame {
    /// Rotated about the vertical so the current camera's azimuth is 0, like the
    /// ego-centric canvas (default; the paper does not say which frame it uses). The
    /// state has no absolute azimuth, so only this frame lets the network relate the
    /// person's facing to its relative actions.
    Ego,
    /// The world's axes (the weights shipped before this option existed).
    World,
}

impl PoseFrame {
    /// The frame of weights whose metadata predates the option.
    fn before_option() -> Self {
        Self::World
    }
}

/// What a greedy agent (evaluation, fixed or auto) does when its chosen viewpoint maps
/// to a camera it already visited in the active-view (the released code's
/// `agent_eval_same_cam_strategy`). Training always keeps the revisit (and its penalty).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SameCamera {
    /// Keep the revisit: it adds no estimate but costs a view (the code's default `''`).
    #[default]
    Keep,
    /// Go to a random unvisited camera instead (the code's `'random'`), as Max-Azim does.
    Random,
}

/// What the viewpoint action chooses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Viewpoint {
    /// Paper: two angles (von Mises draws around the network's outputs), relative to
    /// the current camera, mapped to the nearest camera.
    #[default]
    Angles,
    /// A score per unvisited rig camera from the step's context and the camera's own
    /// encoding ([`super::candidates`]: its direction, how it would see the people
    /// estimated so far and what it would add to their views); the camera is drawn
    /// from the softmax of the scores (the best one when greedy). Never revisits.
    Candidates,
}

/// The agent's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Single- or multi-target.
    pub mode: Mode,
    /// Most views per active-view (8 in S, 10 in M by default).
    pub max_views: usize,
    /// Auxiliary inputs.
    pub aux: AuxInputs,
    /// Whether the single-target state includes the pose features (paper: yes; the
    /// released code: no). Ignored in multi-target mode.
    pub pose_features: bool,
    /// The frame of the pose features.
    #[serde(default = "PoseFrame::before_option")]
    pub pose_frame: PoseFrame,
    /// Elevation action origin.
    pub elevation: ElevationMode,
    /// Continue-action reward.
    pub reward: RewardKind,
    /// Penalty for choosing an already visited camera.
    pub revisit_penalty: f64,
    /// The paper's tau.
    pub tau: f64,
    /// The code's per-step penalty.
    pub step_penalty: f64,
    /// Multi-target reward.
    pub multi_reward: MultiReward,
    /// Return normalisation.
    pub return_norm: ReturnNorm,
    /// Greedy handling of a revisit (absent in older weights: keep).
    #[serde(default)]
    pub same_camera: SameCamera,
    /// Whether the state carries the view canvases: how each rig camera would see the
    /// people estimated so far ([`super::view_canvases`]). Not in the paper's state;
    /// absent in older weights: off.
    #[serde(default)]
    pub view_canvases: bool,
    /// What the viewpoint action chooses (absent in older weights: angles).
    #[serde(default)]
    pub viewpoint: Viewpoint,
    /// The reward's cost of flying: per second of the vehicle's travel to the next
    /// view, taken from the viewpoint and the continue action of that step (absent in
    /// older weights: 0, flight is free).
    #[serde(default)]
    pub travel_penalty: f64,
    /// What the expected-gain reward charges each candidate per second of its move, in
    /// the units of `travel_penalty`, when it differs from `travel_penalty` (which then
    /// prices only the steps' actual moves): a viewpoint priced apart from the stop.
    /// Absent in older weights: `travel_penalty`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidate_travel_penalty: Option<f64>,
    /// The viewpoint action's reward (absent in older weights: the end reward).
    #[serde(default)]
    pub view_reward: ViewReward,
    /// The discount of later gains in a [`ViewReward::Gain`] return, 0..=1 (absent in
    /// older weights: 1).
    #[serde(default = "undiscounted")]
    pub view_discount: f64,
}

/// The discount of weights that predate it.
fn undiscounted() -> f64 {
    1.0
}

impl AgentConfig {
    /// The paper's settings for a mode.
    pub fn paper(mode: Mode) -> Self {
        Self {
            mode,
            max_views: match mode {
                Mode::Single => 8,
                Mode::Multi => 10,
            },
            aux: AuxInputs::Paper,
            pose_features: mode == Mode::Single,
            pose_frame: PoseFrame::Ego,
            elevation: ElevationMode::Relative,
            reward: RewardKind::Paper,
            revisit_penalty: 2.5,
            tau: 0.07,
            step_penalty: 0.0625,
            multi_reward: MultiReward::Mean,
            return_norm: ReturnNorm::Batch,
            same_camera: SameCamera::Keep,
            view_canvases: false,
            viewpoint: Viewpoint::Angles,
            travel_penalty: 0.0,
            candidate_travel_penalty: None,
            view_reward: ViewReward::End,
            view_discount: 1.0,
        }
    }

    /// What the expected-gain reward charges a candidate per second of its move, in
    /// units of the first view's error.
    pub fn candidate_travel_cost(&self) -> f64 {
        self.candidate_travel_penalty.unwrap_or(self.travel_penalty)
    }

    /// Whether the state carries pose features.
    pub fn uses_pose_features(&self) -> bool {
        self.pose_features && self.mode == Mode::Single
    }

    /// Checks the values; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=crate::msg::MAX_VIEWS).contains(&self.max_views) {
            return Err(format!(
                "max_views = {}: expected 1..={}",
                self.max_views,
                crate::msg::MAX_VIEWS
            ));
        }
        for (name, v) in [
            ("revisit_penalty", self.revisit_penalty),
            ("tau", self.tau),
            ("step_penalty", self.step_penalty),
            ("travel_penalty", self.travel_penalty),
            (
                "candidate_travel_penalty",
                self.candidate_travel_penalty.unwrap_or(0.0),
            ),
        ] {
            if !v.is_finite() || v.abs() > 100.0 {
                return Err(format!(
                    "{name} = {v}: expected a finite value within +-100"
                ));
            }
        }
        if self.view_reward == ViewReward::Expected && self.viewpoint != Viewpoint::Candidates {
            return Err(
                "view_reward = expected: needs the candidate-scoring head (viewpoint = candidates)"
                    .into(),
            );
        }
        if self.candidate_travel_penalty.is_some() && self.view_reward != ViewReward::Expected {
            return Err(
                "candidate_travel_penalty: prices the candidates of view_reward = expected only"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&self.view_discount) {
            return Err(format!(
                "view_discount = {}: expected 0..=1",
                self.view_discount
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_follow_pose_drl() {
        let s = AgentConfig::paper(Mode::Single);
        assert_eq!((s.max_views, s.uses_pose_features()), (8, true));
        let m = AgentConfig::paper(Mode::Multi);
        assert_eq!((m.max_views, m.uses_pose_features()), (10, false));
        assert!(s.validate().is_ok() && m.validate().is_ok());
    }

    #[test]
    fn bad_values_are_named() {
        let mut c = AgentConfig::paper(Mode::Single);
        c.max_views = 0;
        assert!(c.validate().unwrap_err().contains("max_views"));
        c.max_views = 8;
        c.tau = f64::NAN;
        assert!(c.validate().unwrap_err().contains("tau"));
        c.tau = 0.07;
        c.travel_penalty = f64::INFINITY;
        assert!(c.validate().unwrap_err().contains("travel_penalty"));
        c.travel_penalty = 0.0;
        // A candidate price needs candidates priced by the expected-gain reward.
        c.candidate_travel_penalty = Some(0.05);
        assert!(
            c.validate()
                .unwrap_err()
                .contains("candidate_travel_penalty")
        );
        c.viewpoint = Viewpoint::Candidates;
        c.view_reward = ViewReward::Expected;
        assert!(c.validate().is_ok());
        assert_eq!(c.candidate_travel_cost(), 0.05);
        c.candidate_travel_penalty = Some(f64::NAN);
        assert!(
            c.validate()
                .unwrap_err()
                .contains("candidate_travel_penalty")
        );
    }

    #[test]
    fn round_trips_through_json() {
        let c = AgentConfig::paper(Mode::Multi);
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.contains("\"mode\":\"m\""), "{s}");
        assert_eq!(serde_json::from_str::<AgentConfig>(&s).unwrap(), c);
    }
}
