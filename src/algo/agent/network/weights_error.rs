//! What can be wrong with network weights: [`WeightsError`].

use super::NetShape;
use std::path::PathBuf;

/// A problem with network weights (loading, checking or saving).
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// Reading a weights file failed.
    #[error("cannot read weights file {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Writing a weights file failed.
    #[error("cannot write weights file {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O (or serialisation) error.
        source: std::io::Error,
    },
    /// A problem inside a weights file.
    #[error("weights file {}: {source}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with its content.
        source: Box<WeightsError>,
    },
    /// The bytes are not a valid safetensors file (truncated, bad header, bad offsets),
    /// or a tensor's data does not fit its declared shape.
    #[error("malformed safetensors data: {0}")]
    Malformed(String),
    /// A tensor of the network is absent.
    #[error("tensor {tensor} is missing")]
    Missing {
        /// Its name.
        tensor: String,
    },
    /// A tensor that is not part of the network.
    #[error("unexpected tensor {tensor} (not part of the policy network)")]
    Unexpected {
        /// Its name.
        tensor: String,
    },
    /// The same tensor given twice.
    #[error("tensor {tensor} is given twice")]
    Duplicate {
        /// Its name.
        tensor: String,
    },
    /// A tensor is not stored as f32.
    #[error("tensor {tensor} has dtype {found}, expected F32")]
    Dtype {
        /// Its name.
        tensor: String,
        /// The dtype found.
        found: String,
    },
    /// A tensor has the wrong shape for the architecture.
    #[error("tensor {tensor} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Its name.
        tensor: String,
        /// The shape the network needs.
        expected: Vec<usize>,
        /// The shape found.
        found: Vec<usize>,
    },
    /// A tensor fits the architecture but was made for a different [`NetShape`].
    #[error("{tensor} has {found} {what}, the state has {expected}{detail}")]
    StateMismatch {
        /// Its name.
        tensor: String,
        /// What the mismatching dimension counts.
        what: &'static str,
        /// The size in the tensor.
        found: usize,
        /// The size the state (expected [`NetShape`]) implies.
        expected: usize,
        /// How the expected size is made up (may be empty).
        detail: String,
    },
    /// A dense weight is beyond f16's range, so
    /// [`Precision::F16`](super::Precision::F16) cannot hold it.
    #[error(
        "tensor {tensor} has the value {value} at flat index {index}, beyond f16's range (|x| <= 65504): use precision f32"
    )]
    F16Overflow {
        /// Its name.
        tensor: String,
        /// Row-major index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A weight is NaN or infinite.
    #[error("tensor {tensor} has the non-finite value {value} at flat index {index}")]
    NonFinite {
        /// Its name.
        tensor: String,
        /// Row-major index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The expected [`NetShape`] itself cannot be built.
    #[error("invalid network shape ({shape}): {reason}")]
    InvalidNetShape {
        /// The shape.
        shape: NetShape,
        /// Why it is invalid.
        reason: String,
    },
}
