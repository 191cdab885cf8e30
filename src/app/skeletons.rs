//! `--skeletons DIR` of `world stats`, `eval`, `store export` and `demo`: the world's
//! people follow recorded Panoptic skeletons instead of the synthetic motion.

use crate::sim::world::{Recording, RecordingSummary, Scene};
use anyhow::Context;
use std::path::PathBuf;
use std::sync::Arc;

/// Who the world's people are.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct SkeletonArgs {
    /// A Panoptic `hdPose3d_stage1_coco19` directory (`body3DScene_<frame>.json`
    /// files): the world's people follow these recorded skeletons frame by frame,
    /// played forward then backward in a loop, with the simulated estimator on top
    /// (default: synthetic people). The scene's seed still sets the estimator's noise.
    #[arg(long, value_name = "DIR")]
    pub skeletons: Option<PathBuf>,
}

impl SkeletonArgs {
    /// The recording of `--skeletons`, read and checked, if given.
    pub fn recording(&self) -> anyhow::Result<Option<Arc<Recording>>> {
        let Some(dir) = &self.skeletons else {
            return Ok(None);
        };
        let rec = Recording::load(dir).with_context(|| format!("--skeletons {}", dir.display()))?;
        let s = rec.summary();
        tracing::info!(
            dir = %dir.display(),
            frames = s.frames,
            people = s.people.len(),
            duration_s = s.duration_s,
            loop_period_s = s.loop_period_s,
            filled_joints = s.filled_joints,
            neutral_joints = s.neutral_joints,
            "people follow the recorded skeletons (forward, then backward, in a loop)"
        );
        Ok(Some(Arc::new(rec)))
    }

    /// `scene` with its people following `--skeletons`, if given.
    pub fn apply(&self, scene: Scene) -> anyhow::Result<Scene> {
        Ok(match self.recording()? {
            Some(rec) => scene.with_recording(rec),
            None => scene,
        })
    }
}

/// One line saying what the people follow, for the commands' printed output.
pub fn describe(r: &RecordingSummary) -> String {
    format!(
        "people follow {}: ids {:?}, frames {}..{} ({} frames, {:.2} s, played forward and backward: repeats every {:.2} s); {} joints interpolated, {} from a neutral pose",
        r.dir,
        r.people,
        r.frame_range.0,
        r.frame_range.1,
        r.frames,
        r.duration_s,
        r.loop_period_s,
        r.filled_joints,
        r.neutral_joints
    )
}
