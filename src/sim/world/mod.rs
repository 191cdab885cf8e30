//! The synthetic Panoptic world: the real HD rig, people with real bone lengths moving
//! plausibly, and a simulated monocular 3D pose estimator whose errors depend on what
//! the camera sees (see docs/world.md).
//!
//! Everything is deterministic from a seed. Scenes come in three kinds mirroring the
//! paper's splits and from three disjoint seed streams (train / val / test). A scene's
//! people can instead follow recorded Panoptic skeletons (`recording`).

pub mod body;
pub mod calibration;
pub mod detector;
pub mod estimator;
pub mod features;
pub mod image;
pub mod recording;
pub mod scene;
pub mod stats;

pub use estimator::{Estimator, EstimatorParams, ViewEstimate};
pub use recording::{Recording, RecordingError, RecordingSummary};
pub use scene::{Scene, SceneKind, Split};
