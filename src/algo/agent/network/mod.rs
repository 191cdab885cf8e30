//! The Pose-DRL policy network (docs/method.md, "Network"): a hand-written, allocation-free
//! forward pass for the control loop, plus safetensors I/O of its weights.
//!
//! Architecture, for a `C x H x W` feature map and a vector of `V` floats:
//! conv 3x3 (8 filters, no padding) + ReLU -> max-pool 2x2 stride 2 (ceil mode) -> conv
//! 3x3 (4 filters, no padding) + ReLU -> flatten (channel-first) -> concatenated with the
//! vector -> two separate heads: viewpoint (FC 1024 tanh, FC 512 tanh, FC 2 tanh) and
//! stop (FC 512 tanh, FC 512 tanh, FC 1 sigmoid). The training twin is
//! [`crate::train::net::TrainNet`]; both use the tensor names of [`TENSOR_NAMES`].
//!
//! The modules: the fixed `architecture` and the input `shape`; the weights' `precision`,
//! `init`ial values, `validation`, errors (`weights_error`) and safetensors I/O
//! (`weights`); the `policy_net` itself and its `forward` pass on one of the kernels
//! (`kernel`): `portable`, `avx2` and `avx512` (x86-64), sharing the tanh of `math`;
//! `conv1` alone, unfused, for the training twin.

mod architecture;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod conv1;
mod forward;
mod init;
mod kernel;
mod math;
mod policy_net;
mod portable;
mod precision;
mod shape;
mod validation;
mod weights;
mod weights_error;

pub use architecture::TENSOR_NAMES;
pub(crate) use conv1::Conv1;
pub use forward::{InputError, NetOutput};
pub use kernel::Kernel;
pub use policy_net::PolicyNet;
pub(crate) use portable::conv3x3_acc;
pub use precision::Precision;
pub use shape::NetShape;
pub use weights::write_safetensors;
pub use weights_error::WeightsError;

#[cfg(test)]
mod test_support;
