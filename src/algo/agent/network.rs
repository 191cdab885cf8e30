//! The Pose-DRL policy network (POSE_DRL.md, "Network"): a hand-written, allocation-free
//! forward pass for the control loop, plus safetensors I/O of its weights.
//!
//! Architecture, for a `C x H x W` feature map and a vector of `V` floats:
//! conv 3x3 (8 filters, no padding) + ReLU -> max-pool 2x2 stride 2 (ceil mode) -> conv
//! 3x3 (4 filters, no padding) + ReLU -> flatten (channel-first) -> concatenated with the
//! vector -> two separate heads: viewpoint (FC 1024 tanh, FC 512 tanh, FC 2 tanh) and
//! stop (FC 512 tanh, FC 512 tanh, FC 1 sigmoid). The training twin is
//! [`crate::train::net::TrainNet`]; both use the tensor names of [`TENSOR_NAMES`].

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Filters of the first convolution.
const CONV1_FILTERS: usize = 8;
/// Filters of the second convolution.
const CONV2_FILTERS: usize = 4;
/// Hidden widths of the viewpoint head.
const VIEW_HIDDEN: [usize; 2] = [1024, 512];
/// Hidden widths of the stop head.
const STOP_HIDDEN: [usize; 2] = [512, 512];
/// Smallest feature map height or width (leaves a 1 x 1 conv2 output).
const MIN_SIDE: usize = 7;

/// The network's tensors, in the order of the parameter list.
pub const TENSOR_NAMES: [&str; 16] = [
    "conv1.weight",
    "conv1.bias",
    "conv2.weight",
    "conv2.bias",
    "view.fc1.weight",
    "view.fc1.bias",
    "view.fc2.weight",
    "view.fc2.bias",
    "view.fc3.weight",
    "view.fc3.bias",
    "stop.fc1.weight",
    "stop.fc1.bias",
    "stop.fc2.weight",
    "stop.fc2.bias",
    "stop.fc3.weight",
    "stop.fc3.bias",
];

const CONV1_W: usize = 0;
const CONV1_B: usize = 1;
const CONV2_W: usize = 2;
const CONV2_B: usize = 3;
const VIEW_FC1_W: usize = 4;
const VIEW_FC1_B: usize = 5;
const VIEW_FC2_W: usize = 6;
const VIEW_FC2_B: usize = 7;
const VIEW_FC3_W: usize = 8;
const VIEW_FC3_B: usize = 9;
const STOP_FC1_W: usize = 10;
const STOP_FC1_B: usize = 11;
const STOP_FC2_W: usize = 12;
const STOP_FC2_B: usize = 13;
const STOP_FC3_W: usize = 14;
const STOP_FC3_B: usize = 15;

/// The dense layers as (weight, bias) tensors, in the order of `PolicyNet::dense16`:
/// the weights are the tensors that [`Precision::F16`] stores as f16.
const DENSE: [(usize, usize); 6] = [
    (VIEW_FC1_W, VIEW_FC1_B),
    (VIEW_FC2_W, VIEW_FC2_B),
    (VIEW_FC3_W, VIEW_FC3_B),
    (STOP_FC1_W, STOP_FC1_B),
    (STOP_FC2_W, STOP_FC2_B),
    (STOP_FC3_W, STOP_FC3_B),
];

/// How [`PolicyNet::forward`] stores the dense layers' weights. The convolutions, the
/// biases and all arithmetic stay f32 in both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// The weights as the file holds them (exact).
    #[default]
    F32,
    /// The dense layers' weight matrices rounded to IEEE half precision (round to
    /// nearest even) at load time and widened back to f32 inside the dense layers, with
    /// f32 accumulation: half the bytes a forward pass streams. Refused for weights
    /// beyond f16's range (|x| > 65504).
    F16,
}

impl Precision {
    /// Its name in reports and configs: "f32" or "f16".
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
        }
    }
}

/// Input sizes of the network: the `channels x height x width` feature map and the
/// length of the vector concatenated after the convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct NetShape {
    /// Feature map channels (C).
    pub channels: usize,
    /// Feature map height (H), at least 7.
    pub height: usize,
    /// Feature map width (W), at least 7.
    pub width: usize,
    /// Length of the vector input (V), may be 0.
    pub vector: usize,
}

impl NetShape {
    /// Floats in the feature map: `C * H * W`.
    pub fn feature_len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Floats out of the convolutional stack (4 x 9 x 14 = 504 for 23 x 34).
    pub fn conv_out_len(&self) -> usize {
        Dims::of(self).conv_out_len()
    }

    /// Inputs of the first FC layer of both heads: `conv_out_len() + vector`.
    pub fn input_len(&self) -> usize {
        self.conv_out_len() + self.vector
    }

    /// Bytes of all the network's weights and biases (f32), as a forward pass reads
    /// them: 8,520,892 for the S state (362 vector inputs), 6,862,012 for M (92).
    pub fn weight_bytes(&self) -> usize {
        self.weight_bytes_at(Precision::F32)
    }

    /// Bytes of weights and biases a forward pass reads at `precision`: the dense
    /// weight matrices take 2 bytes a value in f16, everything else 4. For the S state
    /// 4,284,604 in f16, for M (92) 3,455,164.
    pub fn weight_bytes_at(&self, precision: Precision) -> usize {
        let shapes = tensor_shapes(self);
        let dense_bytes = match precision {
            Precision::F32 => std::mem::size_of::<f32>(),
            Precision::F16 => std::mem::size_of::<half::f16>(),
        };
        shapes
            .iter()
            .enumerate()
            .map(|(k, dims)| {
                let bytes = if DENSE.iter().any(|&(w, _)| w == k) {
                    dense_bytes
                } else {
                    std::mem::size_of::<f32>()
                };
                dims.iter().product::<usize>() * bytes
            })
            .sum()
    }

    /// Floating-point operations of the two convolutions (a multiply-add counts 2):
    /// 12,458,880 for a 128 x 23 x 34 map. Biases, ReLU and pooling are not counted.
    pub fn conv_flops(&self) -> u64 {
        let d = Dims::of(self);
        let conv1 = CONV1_FILTERS * self.channels * 9 * d.h1 * d.w1;
        let conv2 = CONV2_FILTERS * CONV1_FILTERS * 9 * d.h2 * d.w2;
        2 * (conv1 + conv2) as u64
    }

    /// Floating-point operations of the dense layers of both heads (a multiply-add
    /// counts 2): twice their weight count.
    pub fn dense_flops(&self) -> u64 {
        let shapes = tensor_shapes(self);
        let macs: usize = [
            VIEW_FC1_W, VIEW_FC2_W, VIEW_FC3_W, STOP_FC1_W, STOP_FC2_W, STOP_FC3_W,
        ]
        .iter()
        .map(|&k| shapes[k].iter().product::<usize>())
        .sum();
        2 * macs as u64
    }

    /// Checks that the network can be built for this shape: at least one channel, a
    /// feature map of at least 7 x 7, and sizes that do not overflow.
    pub fn validate(&self) -> Result<(), WeightsError> {
        let invalid = |reason: String| {
            Err(WeightsError::InvalidNetShape {
                shape: *self,
                reason,
            })
        };
        if self.channels == 0 {
            return invalid("the feature map has no channels".into());
        }
        if self.height < MIN_SIDE || self.width < MIN_SIDE {
            return invalid(format!(
                "the feature map must be at least {MIN_SIDE} x {MIN_SIDE}"
            ));
        }
        let features = self
            .channels
            .checked_mul(self.height)
            .and_then(|n| n.checked_mul(self.width));
        let inputs = self.conv_out_len().checked_add(self.vector);
        let fc1 = inputs.and_then(|i| i.checked_mul(VIEW_HIDDEN[0]));
        if features.is_none() || fc1.is_none() {
            return invalid("sizes overflow".into());
        }
        Ok(())
    }
}

impl fmt::Display for NetShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} x {} x {} feature map + {} vector",
            self.channels, self.height, self.width, self.vector
        )
    }
}

/// Intermediate sizes of the convolutional stack.
#[derive(Clone, Copy, Debug)]
struct Dims {
    /// conv1 output height and width.
    h1: usize,
    w1: usize,
    /// Pooled height and width (ceil mode).
    ph: usize,
    pw: usize,
    /// conv2 output height and width.
    h2: usize,
    w2: usize,
}

impl Dims {
    fn of(s: &NetShape) -> Dims {
        let h1 = s.height.saturating_sub(2);
        let w1 = s.width.saturating_sub(2);
        let ph = h1.div_ceil(2);
        let pw = w1.div_ceil(2);
        Dims {
            h1,
            w1,
            ph,
            pw,
            h2: ph.saturating_sub(2),
            w2: pw.saturating_sub(2),
        }
    }

    fn conv_out_len(&self) -> usize {
        CONV2_FILTERS * self.h2 * self.w2
    }
}

/// Shapes of the tensors of [`TENSOR_NAMES`] for a network of shape `s`.
fn tensor_shapes(s: &NetShape) -> [Vec<usize>; 16] {
    let (c, i) = (s.channels, s.input_len());
    let [v1, v2] = VIEW_HIDDEN;
    let [s1, s2] = STOP_HIDDEN;
    [
        vec![CONV1_FILTERS, c, 3, 3],
        vec![CONV1_FILTERS],
        vec![CONV2_FILTERS, CONV1_FILTERS, 3, 3],
        vec![CONV2_FILTERS],
        vec![v1, i],
        vec![v1],
        vec![v2, v1],
        vec![v2],
        vec![2, v2],
        vec![2],
        vec![s1, i],
        vec![s1],
        vec![s2, s1],
        vec![s2],
        vec![1, s2],
        vec![1],
    ]
}

/// The dimension of tensor `index` that follows from the [`NetShape`] (rather than from
/// the architecture), with what it counts.
fn state_dim(index: usize) -> Option<(usize, &'static str)> {
    match index {
        CONV1_W => Some((1, "input channels")),
        VIEW_FC1_W | STOP_FC1_W => Some((1, "inputs")),
        _ => None,
    }
}

/// Xavier/Glorot uniform weights (bound `sqrt(6 / (fan_in + fan_out))`, fans counting
/// the kernel taps for convolutions) and zero biases, drawn in [`TENSOR_NAMES`] order
/// from a ChaCha8 generator seeded with `seed`. The single source of the initial
/// weights of both [`PolicyNet`] and the candle training net.
fn xavier_params(shape: &NetShape, seed: u64) -> [Vec<f32>; 16] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shapes = tensor_shapes(shape);
    std::array::from_fn(|k| {
        let dims = &shapes[k];
        let n: usize = dims.iter().product();
        if dims.len() == 1 {
            return vec![0.0; n];
        }
        let taps: usize = dims[2..].iter().product();
        let (fan_out, fan_in) = (dims[0] * taps, dims[1] * taps);
        let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
        (0..n).map(|_| rng.random_range(-bound..bound)).collect()
    })
}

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
    /// A dense weight is beyond f16's range, so [`Precision::F16`] cannot hold it.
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

/// Checks the shape of tensor `k` of [`TENSOR_NAMES`] against the network of shape
/// `net`.
fn check_shape(net: &NetShape, k: usize, found: &[usize]) -> Result<(), WeightsError> {
    let expected = &tensor_shapes(net)[k];
    if found == expected.as_slice() {
        return Ok(());
    }
    let tensor = TENSOR_NAMES[k].to_string();
    if let Some((d, what)) = state_dim(k) {
        let others_match = found.len() == expected.len()
            && found
                .iter()
                .zip(expected)
                .enumerate()
                .all(|(j, (f, e))| j == d || f == e);
        if others_match {
            let detail = if k == CONV1_W {
                String::new()
            } else {
                format!(
                    " ({} from the {} x {} feature map + {} vector)",
                    net.conv_out_len(),
                    net.height,
                    net.width,
                    net.vector
                )
            };
            return Err(WeightsError::StateMismatch {
                tensor,
                what,
                found: found[d],
                expected: expected[d],
                detail,
            });
        }
    }
    Err(WeightsError::Shape {
        tensor,
        expected: expected.clone(),
        found: found.to_vec(),
    })
}

/// Checks that every value of tensor `k` of [`TENSOR_NAMES`] is finite.
fn check_finite(k: usize, data: &[f32]) -> Result<(), WeightsError> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(WeightsError::NonFinite {
            tensor: TENSOR_NAMES[k].to_string(),
            index,
            value: data[index],
        }),
    }
}

/// Writes named f32 tensors (name, shape, row-major data) to a safetensors file, with
/// `metadata` in its header. The file is written to a sibling temporary file first and
/// then renamed, so an existing file is never left half-written.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    metadata: &HashMap<String, String>,
) -> Result<(), WeightsError> {
    let write_err = |source| WeightsError::Write {
        path: path.to_path_buf(),
        source,
    };
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, data)| data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| {
            TensorView::new(Dtype::F32, shape.clone(), b)
                .map(|v| (*name, v))
                .map_err(|e| write_err(std::io::Error::other(format!("tensor {name}: {e}"))))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let info = (!metadata.is_empty()).then(|| metadata.clone());
    safetensors::serialize_to_file(views, info, path).map_err(|e| match e {
        safetensors::SafeTensorError::IoError(io) => write_err(io),
        other => write_err(std::io::Error::other(other.to_string())),
    })
}

/// The two outputs of the network.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NetOutput {
    /// tanh outputs of the viewpoint head (azimuth, elevation), in [-1, 1]; the caller
    /// scales them by pi and kappa.
    pub view: [f32; 2],
    /// Sigmoid output of the stop head, in [0, 1].
    pub p_stop: f32,
}

/// Wrong input lengths given to [`PolicyNet::forward`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// The feature map has the wrong number of floats.
    #[error("feature map has {found} floats, the network expects {expected}")]
    Features {
        /// `C * H * W`.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The vector input has the wrong length.
    #[error("vector input has {found} floats, the network expects {expected}")]
    Vector {
        /// `V`.
        expected: usize,
        /// The length given.
        found: usize,
    },
}

/// The policy network for inference: weights plus preallocated work buffers, so that
/// [`PolicyNet::forward`] never allocates.
#[derive(Clone)]
pub struct PolicyNet {
    shape: NetShape,
    dims: Dims,
    /// Weights in [`TENSOR_NAMES`] order, row-major.
    params: [Vec<f32>; 16],
    /// conv1 output, `8 x h1 x w1`.
    conv1: Vec<f32>,
    /// Pooled conv1 output, `8 x ph x pw`.
    pool: Vec<f32>,
    /// FC input: conv2 output (flattened) followed by the vector.
    input: Vec<f32>,
    /// First hidden layer of the current head.
    hidden1: Vec<f32>,
    /// Second hidden layer of the current head.
    hidden2: Vec<f32>,
    /// conv1's weights as `[c][ky][kx][filter]` (the AVX2 kernel's layout).
    conv1_t: Vec<f32>,
    /// conv2's weights as `[filter][ky][kx][input channel]`.
    conv2_t: Vec<f32>,
    /// With [`Precision::F16`], the f16 copies of the weights of [`DENSE`] (in that
    /// order) that `forward` reads instead of their f32 originals; empty with f32.
    dense16: [Vec<half::f16>; 6],
    /// How the dense weights are stored.
    precision: Precision,
    /// The kernel `forward` runs.
    kernel: Kernel,
}

/// The kernels of [`PolicyNet::forward`]; both compute the same network (equal within
/// float rounding: 1e-6 on the shipped policies).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// Portable Rust, auto-vectorised for the build target (SSE2 on a default x86-64
    /// build): channel-first convolutions, then pooling, then dot products.
    Portable,
    /// x86-64 AVX2 + FMA intrinsics, chosen at run time where the CPU has both and F16C
    /// (every AVX2 CPU so far): conv1 vectorised over its 8 filters with ReLU and
    /// pooling fused per pair of rows, an HWC conv2, and dense layers that stream 4
    /// weight rows at once (f16 weights widened with F16C).
    #[serde(rename = "avx2+fma")]
    Avx2Fma,
    /// [`Kernel::Avx2Fma`] with conv1 in AVX-512F, chosen at run time where the CPU has
    /// AVX-512F as well: 16 output pixels of a filter per register, 8 filters x 32
    /// pixels in 16 accumulators, each input row segment loaded once per tap and each
    /// weight broadcast once for both pixel registers.
    #[serde(rename = "avx512f")]
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> Kernel {
        [Kernel::Avx512, Kernel::Avx2Fma]
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Kernel::Portable)
    }

    /// Whether this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                    && std::arch::is_x86_feature_detected!("f16c")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                Kernel::Avx2Fma.available() && std::arch::is_x86_feature_detected!("avx512f")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => false,
        }
    }

    /// Its name in reports: "portable", "avx2+fma" or "avx512f".
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2Fma => "avx2+fma",
            Kernel::Avx512 => "avx512f",
        }
    }
}

impl fmt::Debug for PolicyNet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyNet")
            .field("shape", &self.shape)
            .finish_non_exhaustive()
    }
}

impl PolicyNet {
    /// Builds a network from checked parameters.
    fn build(shape: NetShape, params: [Vec<f32>; 16]) -> PolicyNet {
        let dims = Dims::of(&shape);
        PolicyNet {
            shape,
            dims,
            conv1: vec![0.0; CONV1_FILTERS * dims.h1 * dims.w1],
            pool: vec![0.0; CONV1_FILTERS * dims.ph * dims.pw],
            input: vec![0.0; shape.input_len()],
            hidden1: vec![0.0; VIEW_HIDDEN[0].max(STOP_HIDDEN[0])],
            hidden2: vec![0.0; VIEW_HIDDEN[1].max(STOP_HIDDEN[1])],
            conv1_t: filters_last(&params[CONV1_W], CONV1_FILTERS, shape.channels),
            conv2_t: channels_last(&params[CONV2_W], CONV2_FILTERS, CONV1_FILTERS),
            params,
            dense16: Default::default(),
            precision: Precision::F32,
            kernel: Kernel::best(),
        }
    }

    /// A freshly initialised network: Xavier/Glorot uniform weights and zero biases
    /// from a ChaCha8 generator seeded with `seed` (the same values as
    /// [`crate::train::net::TrainNet::new`] for the same seed).
    ///
    /// # Panics
    /// If `shape` is invalid (see [`NetShape::validate`]).
    pub fn xavier(shape: NetShape, seed: u64) -> PolicyNet {
        if let Err(e) = shape.validate() {
            panic!("PolicyNet::xavier: {e}");
        }
        PolicyNet::build(shape, xavier_params(&shape, seed))
    }

    /// Parses safetensors bytes holding exactly the tensors of [`TENSOR_NAMES`] (f32,
    /// finite, shaped for `expected`). Returns the network and the header metadata.
    pub fn from_safetensors(
        bytes: &[u8],
        expected: &NetShape,
    ) -> Result<(PolicyNet, HashMap<String, String>), WeightsError> {
        expected.validate()?;
        let malformed = |e: safetensors::SafeTensorError| WeightsError::Malformed(e.to_string());
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(malformed)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let file = SafeTensors::deserialize(bytes).map_err(malformed)?;
        let mut params: [Vec<f32>; 16] = Default::default();
        for (k, name) in TENSOR_NAMES.iter().enumerate() {
            let view = file.tensor(name).map_err(|_| WeightsError::Missing {
                tensor: name.to_string(),
            })?;
            if view.dtype() != Dtype::F32 {
                return Err(WeightsError::Dtype {
                    tensor: name.to_string(),
                    found: view.dtype().to_string(),
                });
            }
            check_shape(expected, k, view.shape())?;
            let (chunks, rest) = view.data().as_chunks::<4>();
            if !rest.is_empty() || chunks.len() != view.shape().iter().product::<usize>() {
                return Err(WeightsError::Malformed(format!(
                    "tensor {name}: {} data bytes do not fit its shape {:?}",
                    view.data().len(),
                    view.shape()
                )));
            }
            params[k] = chunks.iter().map(|b| f32::from_le_bytes(*b)).collect();
            check_finite(k, &params[k])?;
        }
        let mut extra: Vec<&str> = file
            .names()
            .into_iter()
            .filter(|n| !TENSOR_NAMES.contains(n))
            .collect();
        extra.sort_unstable();
        if let Some(name) = extra.first() {
            return Err(WeightsError::Unexpected {
                tensor: name.to_string(),
            });
        }
        Ok((PolicyNet::build(*expected, params), metadata))
    }

    /// Reads a safetensors weights file (see [`PolicyNet::from_safetensors`]); every
    /// error names the file.
    pub fn load(
        path: &Path,
        expected: &NetShape,
    ) -> Result<(PolicyNet, HashMap<String, String>), WeightsError> {
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        PolicyNet::from_safetensors(&bytes, expected).map_err(|e| WeightsError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        })
    }

    /// Writes the weights to a safetensors file with `metadata` in its header.
    pub fn save(
        &self,
        path: &Path,
        metadata: &HashMap<String, String>,
    ) -> Result<(), WeightsError> {
        write_safetensors(path, &self.tensors(), metadata)
    }

    /// The weights as (name, shape, row-major data), in [`TENSOR_NAMES`] order: the
    /// f32 values loaded, whatever the [`Precision`].
    pub fn tensors(&self) -> Vec<(&'static str, Vec<usize>, &[f32])> {
        TENSOR_NAMES
            .into_iter()
            .zip(tensor_shapes(&self.shape))
            .zip(&self.params)
            .map(|((name, shape), data)| (name, shape, data.as_slice()))
            .collect()
    }

    /// Builds a network from named tensors (name, shape, row-major data), e.g. trained
    /// weights handed over by the candle side. The tensors may come in any order; all
    /// of [`TENSOR_NAMES`] and nothing else must be present, shaped for `expected` and
    /// finite.
    pub fn from_tensors(
        expected: &NetShape,
        tensors: &[(&str, Vec<usize>, &[f32])],
    ) -> Result<PolicyNet, WeightsError> {
        expected.validate()?;
        let mut params: [Option<Vec<f32>>; 16] = Default::default();
        for (name, shape, data) in tensors {
            let Some(k) = TENSOR_NAMES.iter().position(|n| n == name) else {
                return Err(WeightsError::Unexpected {
                    tensor: name.to_string(),
                });
            };
            if params[k].is_some() {
                return Err(WeightsError::Duplicate {
                    tensor: name.to_string(),
                });
            }
            check_shape(expected, k, shape)?;
            if data.len() != shape.iter().product::<usize>() {
                return Err(WeightsError::Malformed(format!(
                    "tensor {name}: {} values do not fit its shape {shape:?}",
                    data.len()
                )));
            }
            check_finite(k, data)?;
            params[k] = Some(data.to_vec());
        }
        let mut out: [Vec<f32>; 16] = Default::default();
        for (k, p) in params.into_iter().enumerate() {
            out[k] = p.ok_or_else(|| WeightsError::Missing {
                tensor: TENSOR_NAMES[k].to_string(),
            })?;
        }
        Ok(PolicyNet::build(*expected, out))
    }

    /// The input sizes this network was built for.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// The kernel [`PolicyNet::forward`] runs ([`Kernel::best`] unless changed).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// How the dense weights are stored ([`Precision::F32`] unless changed).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Stores the dense layers' weights at `precision` for [`PolicyNet::forward`]: f16
    /// copies are made here (allocating; never in `forward`), and dropped again by
    /// [`Precision::F32`], which restores the exact weights. Fails, leaving the network
    /// unchanged, on a dense weight beyond f16's range, naming its tensor.
    pub fn set_precision(&mut self, precision: Precision) -> Result<(), WeightsError> {
        match precision {
            Precision::F32 => self.dense16 = Default::default(),
            Precision::F16 => {
                for &(k, _) in &DENSE {
                    let max = f32::from(half::f16::MAX);
                    if let Some(index) = self.params[k].iter().position(|v| v.abs() > max) {
                        return Err(WeightsError::F16Overflow {
                            tensor: TENSOR_NAMES[k].to_string(),
                            index,
                            value: self.params[k][index],
                        });
                    }
                }
                for (d, &(k, _)) in self.dense16.iter_mut().zip(&DENSE) {
                    *d = self.params[k]
                        .iter()
                        .map(|&v| half::f16::from_f32(v))
                        .collect();
                }
            }
        }
        self.precision = precision;
        Ok(())
    }

    /// Makes [`PolicyNet::forward`] run `kernel`, if this CPU can; returns whether it
    /// did (otherwise the kernel is unchanged).
    pub fn set_kernel(&mut self, kernel: Kernel) -> bool {
        if kernel.available() {
            self.kernel = kernel;
        }
        self.kernel == kernel
    }

    /// Runs the network on one state: `features` is the `C x H x W` map, row-major and
    /// channel-first; `vector` has `V` floats. Never allocates. Non-finite inputs give
    /// non-finite outputs (they are not checked).
    pub fn forward(&mut self, features: &[f32], vector: &[f32]) -> Result<NetOutput, InputError> {
        let s = self.shape;
        if features.len() != s.feature_len() {
            return Err(InputError::Features {
                expected: s.feature_len(),
                found: features.len(),
            });
        }
        if vector.len() != s.vector {
            return Err(InputError::Vector {
                expected: s.vector,
                found: vector.len(),
            });
        }
        let d = self.dims;
        let p = &self.params;
        let kernel = self.kernel;
        let (conv_out, vec_in) = self.input.split_at_mut(d.conv_out_len());
        match kernel {
            Kernel::Portable => {
                conv3x3_relu(
                    features,
                    s.height,
                    s.width,
                    &p[CONV1_W],
                    &p[CONV1_B],
                    &mut self.conv1,
                );
                max_pool2_ceil(&self.conv1, d.h1, d.w1, &mut self.pool);
                conv3x3_relu(&self.pool, d.ph, d.pw, &p[CONV2_W], &p[CONV2_B], conv_out);
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                // SAFETY: `kernel` is Avx2Fma only where the CPU has AVX2, FMA and
                // F16C (`set_kernel` and `Kernel::best` check); the slices have the sizes
                // the kernels require (`build`, and the length checks above).
                unsafe {
                    avx2::conv1_relu_pool(
                        features,
                        s.channels,
                        s.height,
                        s.width,
                        &self.conv1_t,
                        &p[CONV1_B],
                        &mut self.conv1,
                        &mut self.pool,
                    );
                    avx2::conv2_relu(&self.pool, d.ph, d.pw, &self.conv2_t, &p[CONV2_B], conv_out);
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                // SAFETY: `kernel` is Avx512 only where the CPU has AVX-512F besides
                // what Avx2Fma needs; the slice sizes are as for Avx2Fma (`conv1`
                // holds 8 x h1 x w1 >= 2 rows).
                unsafe {
                    avx512::conv1_relu_pool(
                        features,
                        (s.channels, s.height, s.width),
                        &self.conv1_t,
                        &p[CONV1_B],
                        &mut self.conv1,
                        &mut self.pool,
                    );
                    avx2::conv2_relu(&self.pool, d.ph, d.pw, &self.conv2_t, &p[CONV2_B], conv_out);
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => {
                unreachable!("the x86-64 kernels are never available here")
            }
        }
        vec_in.copy_from_slice(vector);
        let precision = self.precision;
        let dense16 = &self.dense16;
        // Dense layer `layer` of DENSE.
        let fc = |layer: usize, x: &[f32], out: &mut [f32]| {
            let (w, b) = DENSE[layer];
            match (kernel, precision) {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above, the CPU has AVX2, FMA and F16C.
                (Kernel::Avx2Fma | Kernel::Avx512, Precision::F32) => unsafe {
                    avx2::dense(&p[w], &p[b], x, out)
                },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above.
                (Kernel::Avx2Fma | Kernel::Avx512, Precision::F16) => unsafe {
                    avx2::dense_f16(&dense16[layer], &p[b], x, out)
                },
                (_, Precision::F32) => dense(&p[w], &p[b], x, out),
                (_, Precision::F16) => dense_f16(&dense16[layer], &p[b], x, out),
            }
        };

        let tanh = |v: &mut [f32]| match kernel {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, the CPU has AVX2 and FMA.
            Kernel::Avx2Fma | Kernel::Avx512 => unsafe { avx2::tanh_in_place(v) },
            _ => tanh_in_place(v),
        };

        let [v1, v2] = VIEW_HIDDEN;
        let (h1, h2) = (&mut self.hidden1[..v1], &mut self.hidden2[..v2]);
        fc(0, &self.input, h1);
        tanh(h1);
        fc(1, h1, h2);
        tanh(h2);
        let mut view = [0.0f32; 2];
        fc(2, h2, &mut view);
        tanh(&mut view);

        let [s1, s2] = STOP_HIDDEN;
        let (h1, h2) = (&mut self.hidden1[..s1], &mut self.hidden2[..s2]);
        fc(3, &self.input, h1);
        tanh(h1);
        fc(4, h1, h2);
        tanh(h2);
        let mut logit = [0.0f32; 1];
        fc(5, h2, &mut logit);
        let p_stop = 1.0 / (1.0 + (-logit[0]).exp());

        Ok(NetOutput { view, p_stop })
    }
}

/// `weight` `[filters, channels, 3, 3]` rearranged as `[channels][3][3][filters]`.
fn filters_last(weight: &[f32], filters: usize, channels: usize) -> Vec<f32> {
    let mut out = vec![0.0; weight.len()];
    for f in 0..filters {
        for c in 0..channels {
            for t in 0..9 {
                out[(c * 9 + t) * filters + f] = weight[(f * channels + c) * 9 + t];
            }
        }
    }
    out
}

/// `weight` `[filters, channels, 3, 3]` rearranged as `[filters][3][3][channels]`.
fn channels_last(weight: &[f32], filters: usize, channels: usize) -> Vec<f32> {
    let mut out = vec![0.0; weight.len()];
    for f in 0..filters {
        for c in 0..channels {
            for t in 0..9 {
                out[(f * 9 + t) * channels + c] = weight[(f * channels + c) * 9 + t];
            }
        }
    }
    out
}

/// Filters computed together by [`conv3x3_acc`] (both convolutions have a multiple).
const FILTER_BLOCK: usize = 4;
/// Output columns computed together by [`conv3x3_acc`].
const COLUMN_BLOCK: usize = 8;
const _: () = assert!(
    CONV1_FILTERS.is_multiple_of(FILTER_BLOCK) && CONV2_FILTERS.is_multiple_of(FILTER_BLOCK)
);

/// 3x3 convolution, stride 1, no padding, ADDED to `out`: `input` is `c_in x h x w`,
/// `weight` is `[c_out, c_in, 3, 3]`, `out` is `c_out x (h - 2) x (w - 2)`, all
/// row-major, `c_out` a multiple of 4.
///
/// Register-blocked for auto-vectorisation: 4 filters x 8 output columns of one row
/// are accumulated in locals over all input channels and taps; each tap loads one
/// contiguous input row segment, shared by the 4 filters.
pub(crate) fn conv3x3_acc(input: &[f32], h: usize, w: usize, weight: &[f32], out: &mut [f32]) {
    const XB: usize = COLUMN_BLOCK;
    let (oh, ow) = (h - 2, w - 2);
    let (plane_in, plane_out) = (h * w, oh * ow);
    let c_in = input.len() / plane_in;
    let c_out = out.len() / plane_out;
    let k_len = c_in * 9;
    for f0 in (0..c_out).step_by(FILTER_BLOCK) {
        let wb = &weight[f0 * k_len..(f0 + FILTER_BLOCK) * k_len];
        for oy in 0..oh {
            let mut x0 = 0;
            while x0 + XB <= ow {
                let mut acc = [[0.0f32; XB]; FILTER_BLOCK];
                for (c, chan) in input.chunks_exact(plane_in).enumerate() {
                    for ky in 0..3 {
                        let start = (oy + ky) * w + x0;
                        let row = &chan[start..start + XB + 2];
                        for kx in 0..3 {
                            let src = &row[kx..kx + XB];
                            for (j, a) in acc.iter_mut().enumerate() {
                                let wv = wb[j * k_len + c * 9 + ky * 3 + kx];
                                for i in 0..XB {
                                    a[i] += wv * src[i];
                                }
                            }
                        }
                    }
                }
                for (j, a) in acc.iter().enumerate() {
                    let o = (f0 + j) * plane_out + oy * ow + x0;
                    for (d, v) in out[o..o + XB].iter_mut().zip(a) {
                        *d += v;
                    }
                }
                x0 += XB;
            }
            for x in x0..ow {
                for j in 0..FILTER_BLOCK {
                    let wf = &wb[j * k_len..(j + 1) * k_len];
                    let mut acc = 0.0f32;
                    for (chan, wc) in input.chunks_exact(plane_in).zip(wf.chunks_exact(9)) {
                        for ky in 0..3 {
                            let row = &chan[(oy + ky) * w + x..(oy + ky) * w + x + 3];
                            acc += wc[ky * 3] * row[0]
                                + wc[ky * 3 + 1] * row[1]
                                + wc[ky * 3 + 2] * row[2];
                        }
                    }
                    out[(f0 + j) * plane_out + oy * ow + x] += acc;
                }
            }
        }
    }
}

/// [`conv3x3_acc`] into `out` initialised with the per-filter `bias`, then ReLU.
fn conv3x3_relu(input: &[f32], h: usize, w: usize, weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let plane = (h - 2) * (w - 2);
    for (o, b) in out.chunks_exact_mut(plane).zip(bias) {
        o.fill(*b);
    }
    conv3x3_acc(input, h, w, weight, out);
    for v in out.iter_mut() {
        *v = v.max(0.0);
    }
}

/// Max-pool 2x2 stride 2 in ceil mode: `input` is `channels x h x w`, `out` is
/// `channels x ceil(h/2) x ceil(w/2)`; the last window of an odd side covers only the
/// existing row or column.
fn max_pool2_ceil(input: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let (ph, pw) = (h.div_ceil(2), w.div_ceil(2));
    for (chan, o) in input.chunks_exact(h * w).zip(out.chunks_exact_mut(ph * pw)) {
        for py in 0..ph {
            let rows = &chan[2 * py * w..((2 * py + 2).min(h)) * w];
            for px in 0..pw {
                let (x0, x1) = (2 * px, (2 * px + 2).min(w));
                let mut m = f32::NEG_INFINITY;
                for row in rows.chunks_exact(w) {
                    for &v in &row[x0..x1] {
                        m = m.max(v);
                    }
                }
                o[py * pw + px] = m;
            }
        }
    }
}

/// Fully connected layer: `out[j] = bias[j] + dot(weight row j, x)`, `weight` being
/// `[out.len(), x.len()]` row-major.
fn dense(weight: &[f32], bias: &[f32], x: &[f32], out: &mut [f32]) {
    for ((o, row), b) in out.iter_mut().zip(weight.chunks_exact(x.len())).zip(bias) {
        *o = b + dot(row, x);
    }
}

/// [`dense`] with f16 weights, each widened to f32 (exactly) before its product.
fn dense_f16(weight: &[half::f16], bias: &[f32], x: &[f32], out: &mut [f32]) {
    use half::slice::HalfFloatSliceExt;
    const LANES: usize = 16;
    let (cx, rx) = x.as_chunks::<LANES>();
    let mut wide = [0.0f32; LANES];
    for ((o, row), b) in out.iter_mut().zip(weight.chunks_exact(x.len())).zip(bias) {
        let (cw, rw) = row.as_chunks::<LANES>();
        let mut acc = [0.0f32; LANES];
        for (w, xs) in cw.iter().zip(cx) {
            w.convert_to_f32_slice(&mut wide);
            for i in 0..LANES {
                acc[i] += wide[i] * xs[i];
            }
        }
        let mut tail = 0.0f32;
        for (w, xs) in rw.iter().zip(rx) {
            tail += w.to_f32() * xs;
        }
        *o = b + sum_lanes(acc) + tail;
    }
}

/// Sum of 16 partial sums, pairwise (the order [`dot`] uses).
fn sum_lanes(mut acc: [f32; 16]) -> f32 {
    let mut width = acc.len();
    while width > 1 {
        width /= 2;
        for i in 0..width {
            acc[i] += acc[i + width];
        }
    }
    acc[0]
}

/// Dot product with 16 independent accumulators (vectorised by LLVM).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let (ca, ra) = a.as_chunks::<LANES>();
    let (cb, rb) = b.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for (x, y) in ca.iter().zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    sum_lanes(acc) + tail
}

/// Where [`tanh_f32`] switches from its odd polynomial to `1 - 2 / (exp(2|x|) + 1)`.
const TANH_SMALL: f32 = 0.625;
/// |x| beyond which tanh(x) is +-1 in f32 (the exp argument is clamped here).
const TANH_CLAMP: f32 = 10.0;
/// Odd polynomial of tanh below [`TANH_SMALL`], highest degree first (Cephes `tanhf`).
const TANH_POLY: [f32; 5] = [
    -5.704_988_7e-3,
    2.063_909e-2,
    -5.373_971_6e-2,
    1.333_144_2e-1,
    -3.333_328e-1,
];
/// Polynomial of exp(r) - 1 - r over r^2 on |r| <= ln(2)/2, highest degree first
/// (Cephes `expf`).
const EXP_POLY: [f32; 6] = [
    1.987_569_1e-4,
    1.398_199_9e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];
/// ln(2) split in a part exact in f32 and the rest, for the range reduction of exp:
/// the exact part.
const LN2_HI: f32 = 0.693_359_4;
/// The rest of ln(2) after [`LN2_HI`].
const LN2_LO: f32 = -2.121_944_4e-4;

/// tanh in f32 within 1e-7 of the exact value (the unit test's bound over [-20, 20]),
/// the formula the AVX2 kernel vectorises: an odd polynomial for |x| < 0.625, else
/// `1 - 2 / (exp(2|x|) + 1)` with the sign of x. NaN stays NaN.
fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    if a >= TANH_SMALL {
        // exp(t) = 2^n * exp(r), t = n ln 2 + r.
        let t = 2.0 * a.min(TANH_CLAMP);
        let n = (t * std::f32::consts::LOG2_E + 0.5).floor();
        let r = t - n * LN2_HI - n * LN2_LO;
        let y = EXP_POLY.iter().fold(0.0, |p, &c| p * r + c) * (r * r) + r + 1.0;
        let s = y * f32::from_bits(((n as i32 + 127) as u32) << 23);
        (1.0 - 2.0 / (s + 1.0)).copysign(x)
    } else {
        let z = x * x;
        TANH_POLY.iter().fold(0.0, |p, &c| p * z + c) * z * x + x
    }
}

fn tanh_in_place(v: &mut [f32]) {
    for x in v {
        *x = tanh_f32(*x);
    }
}

/// The AVX2 + FMA (+ F16C) kernels of [`Kernel::Avx2Fma`]. Every function requires a
/// CPU with AVX2 and FMA, and `dense_f16` F16C too.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::CONV1_FILTERS;
    use std::arch::x86_64::*;

    /// Sum of the 8 lanes.
    #[target_feature(enable = "avx2,fma")]
    fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps::<1>(s, s)))
    }

    /// `P` consecutive conv1 output pixels of one row, from pixel `x0`, for all 8
    /// filters: `out[(x0 + i) * 8 + f]`, bias added. `P` accumulators of 8 filters each,
    /// the 3 weight vectors of a kernel row and one broadcast input pixel fill the 16
    /// AVX2 registers at `P` = 12; each input pixel is broadcast once per (channel,
    /// kernel row) and feeds the `P` output pixels it touches.
    ///
    /// # Safety
    /// AVX2 and FMA; `row0` points at pixel `x0` of row `oy` of channel 0 of a
    /// `c_in x h x w` map with `x0 + P + 2 <= w` and `oy + 3 <= h`; `wt` holds
    /// `c_in * 72` floats; `out` has room for pixel `x0 + P - 1`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn conv1_pixels<const P: usize>(
        row0: *const f32,
        (c_in, plane, w): (usize, usize, usize),
        wt: *const f32,
        bias: __m256,
        out: *mut f32,
    ) {
        let mut acc = [_mm256_setzero_ps(); P];
        for c in 0..c_in {
            for ky in 0..3 {
                // SAFETY: within the map and weights, as the caller guarantees.
                unsafe {
                    let row = row0.add(c * plane + ky * w);
                    let wk = wt.add((c * 3 + ky) * 24);
                    let w0 = _mm256_loadu_ps(wk);
                    let w1 = _mm256_loadu_ps(wk.add(8));
                    let w2 = _mm256_loadu_ps(wk.add(16));
                    for i in 0..P + 2 {
                        let v = _mm256_broadcast_ss(&*row.add(i));
                        if i < P {
                            acc[i] = _mm256_fmadd_ps(w0, v, acc[i]);
                        }
                        if (1..=P).contains(&i) {
                            acc[i - 1] = _mm256_fmadd_ps(w1, v, acc[i - 1]);
                        }
                        if i >= 2 {
                            acc[i - 2] = _mm256_fmadd_ps(w2, v, acc[i - 2]);
                        }
                    }
                }
            }
        }
        for (i, a) in acc.iter().enumerate() {
            // SAFETY: the caller guarantees room for P pixels.
            unsafe { _mm256_storeu_ps(out.add(i * 8), _mm256_add_ps(bias, *a)) };
        }
    }

    /// conv1 output row `oy` (8 filters, bias added, no ReLU) in HWC order:
    /// `out[x * 8 + f]`. `input` is `c x h x w`, `wt` is `[c][3][3][8]`: blocks of 12
    /// pixels, then of 4, then single pixels.
    #[target_feature(enable = "avx2,fma")]
    fn conv1_row(
        input: &[f32],
        (c_in, h, w): (usize, usize, usize),
        oy: usize,
        wt: &[f32],
        bias: __m256,
        out: &mut [f32],
    ) {
        let ow = w - 2;
        let plane = h * w;
        assert!(input.len() >= c_in * plane && wt.len() >= c_in * 72);
        assert!(out.len() >= ow * 8 && oy + 3 <= h);
        let dims = (c_in, plane, w);
        let at = |x: usize| input[oy * w + x..].as_ptr();
        let (wp, op) = (wt.as_ptr(), out.as_mut_ptr());
        let mut x0 = 0;
        // SAFETY (all three): x0 + P + 2 <= w and oy + 3 <= h, with the sizes
        // asserted above.
        while x0 + 12 <= ow {
            unsafe { conv1_pixels::<12>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
            x0 += 12;
        }
        while x0 + 4 <= ow {
            unsafe { conv1_pixels::<4>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
            x0 += 4;
        }
        while x0 < ow {
            unsafe { conv1_pixels::<1>(at(x0), dims, wp, bias, op.add(x0 * 8)) };
            x0 += 1;
        }
    }

    /// conv1 + bias -> ReLU -> max-pool 2x2 stride 2 (ceil mode), fused per pair of
    /// conv1 rows: `rows` holds two conv1 rows (`2 * (w - 2) * 8` floats), `pooled`
    /// receives `ceil((h-2)/2) x ceil((w-2)/2) x 8` in HWC order.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; `input` is `c_in x h x w` (h, w >= 3), `wt` is
    /// `[c_in][3][3][8]`, `bias` has 8 values, and `rows` and `pooled` are at least as
    /// long as stated.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn conv1_relu_pool(
        input: &[f32],
        c_in: usize,
        h: usize,
        w: usize,
        wt: &[f32],
        bias: &[f32],
        rows: &mut [f32],
        pooled: &mut [f32],
    ) {
        let (oh, ow) = (h - 2, w - 2);
        let (ph, pw) = (oh.div_ceil(2), ow.div_ceil(2));
        assert!(bias.len() == CONV1_FILTERS && rows.len() >= 2 * ow * 8);
        assert!(pooled.len() >= ph * pw * 8 && input.len() >= c_in * h * w);
        assert!(wt.len() >= c_in * 72);
        // SAFETY: `bias` holds 8 floats (asserted).
        let b = unsafe { _mm256_loadu_ps(bias.as_ptr()) };
        let zero = _mm256_setzero_ps();
        let (r0, r1) = rows.split_at_mut(ow * 8);
        for py in 0..ph {
            conv1_row(input, (c_in, h, w), 2 * py, wt, b, r0);
            let second = 2 * py + 1 < oh;
            if second {
                conv1_row(input, (c_in, h, w), 2 * py + 1, wt, b, r1);
            }
            for px in 0..pw {
                let (x0, x1) = (2 * px, 2 * px + 1);
                // SAFETY: x0 < ow and x1 < ow where read; px < pw, py < ph.
                unsafe {
                    let mut m = _mm256_loadu_ps(r0.as_ptr().add(x0 * 8));
                    if x1 < ow {
                        m = _mm256_max_ps(m, _mm256_loadu_ps(r0.as_ptr().add(x1 * 8)));
                    }
                    if second {
                        m = _mm256_max_ps(m, _mm256_loadu_ps(r1.as_ptr().add(x0 * 8)));
                        if x1 < ow {
                            m = _mm256_max_ps(m, _mm256_loadu_ps(r1.as_ptr().add(x1 * 8)));
                        }
                    }
                    let o = pooled.as_mut_ptr().add((py * pw + px) * 8);
                    _mm256_storeu_ps(o, _mm256_max_ps(m, zero));
                }
            }
        }
    }

    /// conv2 + bias + ReLU on the HWC pooled map (`ph x pw x 8`), channel-first into
    /// `out` (`filters x (ph-2) x (pw-2)`); `wt` is `[filters][3][3][8]`.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; the slices must have the stated sizes, with
    /// `bias.len()` filters.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn conv2_relu(
        pooled: &[f32],
        ph: usize,
        pw: usize,
        wt: &[f32],
        bias: &[f32],
        out: &mut [f32],
    ) {
        let (oh, ow) = (ph - 2, pw - 2);
        let filters = bias.len();
        assert!(pooled.len() >= ph * pw * 8 && wt.len() >= filters * 72);
        assert!(out.len() >= filters * oh * ow);
        for y in 0..oh {
            for x in 0..ow {
                for (g, b) in bias.iter().enumerate() {
                    let mut acc = _mm256_setzero_ps();
                    for ky in 0..3 {
                        for kx in 0..3 {
                            // SAFETY: (y + ky, x + kx) is inside the pooled map and
                            // (g, ky, kx) inside the weights (asserted sizes).
                            unsafe {
                                let p = _mm256_loadu_ps(
                                    pooled.as_ptr().add(((y + ky) * pw + x + kx) * 8),
                                );
                                let k = _mm256_loadu_ps(wt.as_ptr().add((g * 9 + ky * 3 + kx) * 8));
                                acc = _mm256_fmadd_ps(k, p, acc);
                            }
                        }
                    }
                    out[(g * oh + y) * ow + x] = (b + hsum(acc)).max(0.0);
                }
            }
        }
    }

    /// Fully connected layer `out[j] = bias[j] + dot(weight row j, x)`, streaming 4
    /// weight rows at once with 2 accumulators each.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; `weight` is `[out.len(), x.len()]`, `bias` has
    /// `out.len()` values.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense(weight: &[f32], bias: &[f32], x: &[f32], out: &mut [f32]) {
        let (n, rows) = (x.len(), out.len());
        assert!(weight.len() == n * rows && bias.len() == rows);
        let n16 = n / 16 * 16;
        let (wp, xp) = (weight.as_ptr(), x.as_ptr());
        let mut r = 0;
        while r + 4 <= rows {
            let mut acc = [_mm256_setzero_ps(); 8];
            let mut i = 0;
            while i < n16 {
                // SAFETY: i + 16 <= n, rows r..r + 4 < rows.
                unsafe {
                    let xa = _mm256_loadu_ps(xp.add(i));
                    let xb = _mm256_loadu_ps(xp.add(i + 8));
                    for j in 0..4 {
                        let row = wp.add((r + j) * n + i);
                        acc[2 * j] = _mm256_fmadd_ps(_mm256_loadu_ps(row), xa, acc[2 * j]);
                        acc[2 * j + 1] =
                            _mm256_fmadd_ps(_mm256_loadu_ps(row.add(8)), xb, acc[2 * j + 1]);
                    }
                }
                i += 16;
            }
            for j in 0..4 {
                let row = &weight[(r + j) * n..(r + j + 1) * n];
                let mut s = hsum(_mm256_add_ps(acc[2 * j], acc[2 * j + 1]));
                for k in n16..n {
                    s += row[k] * x[k];
                }
                out[r + j] = bias[r + j] + s;
            }
            r += 4;
        }
        for j in r..rows {
            let row = &weight[j * n..(j + 1) * n];
            let (mut a, mut b) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let mut i = 0;
            while i < n16 {
                // SAFETY: i + 16 <= n.
                unsafe {
                    a = _mm256_fmadd_ps(
                        _mm256_loadu_ps(row.as_ptr().add(i)),
                        _mm256_loadu_ps(xp.add(i)),
                        a,
                    );
                    b = _mm256_fmadd_ps(
                        _mm256_loadu_ps(row.as_ptr().add(i + 8)),
                        _mm256_loadu_ps(xp.add(i + 8)),
                        b,
                    );
                }
                i += 16;
            }
            let mut s = hsum(_mm256_add_ps(a, b));
            for k in n16..n {
                s += row[k] * x[k];
            }
            out[j] = bias[j] + s;
        }
    }

    /// [`super::tanh_f32`] on 8 lanes: both branches, blended.
    #[target_feature(enable = "avx2,fma")]
    fn tanh8(x: __m256) -> __m256 {
        use super::{EXP_POLY, LN2_HI, LN2_LO, TANH_CLAMP, TANH_POLY, TANH_SMALL};
        let sign = _mm256_set1_ps(-0.0);
        let a = _mm256_andnot_ps(sign, x);
        let t = _mm256_mul_ps(
            _mm256_set1_ps(2.0),
            _mm256_min_ps(a, _mm256_set1_ps(TANH_CLAMP)),
        );
        let n = _mm256_floor_ps(_mm256_fmadd_ps(
            t,
            _mm256_set1_ps(std::f32::consts::LOG2_E),
            _mm256_set1_ps(0.5),
        ));
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), t);
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
        let mut p = _mm256_setzero_ps();
        for c in EXP_POLY {
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
        }
        let one = _mm256_set1_ps(1.0);
        let y = _mm256_add_ps(_mm256_fmadd_ps(p, _mm256_mul_ps(r, r), r), one);
        let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvtps_epi32(n),
            _mm256_set1_epi32(127),
        )));
        let s = _mm256_mul_ps(y, pow2);
        let big = _mm256_sub_ps(
            one,
            _mm256_div_ps(_mm256_set1_ps(2.0), _mm256_add_ps(s, one)),
        );
        let big = _mm256_or_ps(big, _mm256_and_ps(x, sign));
        let z = _mm256_mul_ps(x, x);
        let mut q = _mm256_setzero_ps();
        for c in TANH_POLY {
            q = _mm256_fmadd_ps(q, z, _mm256_set1_ps(c));
        }
        let small = _mm256_fmadd_ps(_mm256_mul_ps(q, z), x, x);
        let use_big = _mm256_cmp_ps::<_CMP_GE_OQ>(a, _mm256_set1_ps(TANH_SMALL));
        _mm256_blendv_ps(small, big, use_big)
    }

    /// tanh of every value, 8 at a time ([`super::tanh_f32`] for the tail).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tanh_in_place(v: &mut [f32]) {
        let (chunks, tail) = v.as_chunks_mut::<8>();
        for c in chunks {
            // SAFETY: 8 floats, unaligned load and store.
            unsafe { _mm256_storeu_ps(c.as_mut_ptr(), tanh8(_mm256_loadu_ps(c.as_ptr()))) };
        }
        for x in tail {
            *x = super::tanh_f32(*x);
        }
    }

    /// Eight f16 values at `p`, widened to f32.
    ///
    /// # Safety
    /// F16C; `p` points at 8 readable values.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn load_f16(p: *const half::f16) -> __m256 {
        // SAFETY: 16 readable bytes, as the caller guarantees (unaligned load).
        unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) }
    }

    /// [`dense`] with f16 weights, widened 8 at a time with F16C as they stream in.
    ///
    /// # Safety
    /// The CPU must have AVX2, FMA and F16C; `weight` is `[out.len(), x.len()]`, `bias`
    /// has `out.len()` values.
    #[target_feature(enable = "avx2,fma,f16c")]
    pub(super) unsafe fn dense_f16(weight: &[half::f16], bias: &[f32], x: &[f32], out: &mut [f32]) {
        let (n, rows) = (x.len(), out.len());
        assert!(weight.len() == n * rows && bias.len() == rows);
        let n16 = n / 16 * 16;
        let (wp, xp) = (weight.as_ptr(), x.as_ptr());
        let tail = |row: &[half::f16], mut s: f32| {
            for k in n16..n {
                s += row[k].to_f32() * x[k];
            }
            s
        };
        let mut r = 0;
        while r + 4 <= rows {
            let mut acc = [_mm256_setzero_ps(); 8];
            let mut i = 0;
            while i < n16 {
                // SAFETY: i + 16 <= n, rows r..r + 4 < rows.
                unsafe {
                    let xa = _mm256_loadu_ps(xp.add(i));
                    let xb = _mm256_loadu_ps(xp.add(i + 8));
                    for j in 0..4 {
                        let row = wp.add((r + j) * n + i);
                        acc[2 * j] = _mm256_fmadd_ps(load_f16(row), xa, acc[2 * j]);
                        acc[2 * j + 1] = _mm256_fmadd_ps(load_f16(row.add(8)), xb, acc[2 * j + 1]);
                    }
                }
                i += 16;
            }
            for j in 0..4 {
                let row = &weight[(r + j) * n..(r + j + 1) * n];
                let s = hsum(_mm256_add_ps(acc[2 * j], acc[2 * j + 1]));
                out[r + j] = bias[r + j] + tail(row, s);
            }
            r += 4;
        }
        for j in r..rows {
            let row = &weight[j * n..(j + 1) * n];
            let (mut a, mut b) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let mut i = 0;
            while i < n16 {
                // SAFETY: i + 16 <= n.
                unsafe {
                    a = _mm256_fmadd_ps(
                        load_f16(row.as_ptr().add(i)),
                        _mm256_loadu_ps(xp.add(i)),
                        a,
                    );
                    b = _mm256_fmadd_ps(
                        load_f16(row.as_ptr().add(i + 8)),
                        _mm256_loadu_ps(xp.add(i + 8)),
                        b,
                    );
                }
                i += 16;
            }
            out[j] = bias[j] + tail(row, hsum(_mm256_add_ps(a, b)));
        }
    }
}

/// The AVX-512F conv1 of [`Kernel::Avx512`]. Every function requires a CPU with
/// AVX-512F.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::CONV1_FILTERS;
    use std::arch::x86_64::*;

    /// Channels ahead of the one being convolved whose rows are prefetched.
    const PREFETCH: usize = 2;

    /// The first `n` (at most 16) lanes.
    fn lanes(n: usize) -> __mmask16 {
        ((1u32 << n.min(16)) - 1) as __mmask16
    }

    /// Up to `16 * G` consecutive conv1 output pixels of one row, from pixel `x0`, for
    /// all 8 filters, bias added: `out[f * ow + x0 + i]`. `masks` select the valid
    /// pixels of each of the `G` registers of 16.
    ///
    /// # Safety
    /// AVX-512F; `row0` points at pixel `x0` of row `oy` of channel 0 of a
    /// `c_in x h x w` map with `oy + 3 <= h`, and every pixel a mask selects, plus 2,
    /// is inside its row; `wt` holds `c_in * 72` floats; `out` holds `8 * ow` floats and
    /// `x0 + 16 * G` stays within `ow` for the selected lanes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn conv1_pixels<const G: usize>(
        row0: *const f32,
        (c_in, plane, w, ow): (usize, usize, usize, usize),
        wt: *const f32,
        bias: &[f32],
        masks: [__mmask16; G],
        out: *mut f32,
    ) {
        let mut acc = [[_mm512_setzero_ps(); G]; CONV1_FILTERS];
        for c in 0..c_in {
            // The three rows of a channel PREFETCH channels ahead, into L1.
            let ahead = row0.wrapping_add((c + PREFETCH) * plane);
            for line in (0..3 * w).step_by(16) {
                _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(line).cast());
            }
            for ky in 0..3 {
                // SAFETY: within the map and the weights, as the caller guarantees;
                // masked-off lanes are not read.
                unsafe {
                    let row = row0.add(c * plane + ky * w);
                    let wk = wt.add((c * 3 + ky) * 24);
                    for kx in 0..3 {
                        let mut x = [_mm512_setzero_ps(); G];
                        for (g, v) in x.iter_mut().enumerate() {
                            *v = _mm512_maskz_loadu_ps(masks[g], row.add(kx + 16 * g));
                        }
                        for (f, a) in acc.iter_mut().enumerate() {
                            let wv = _mm512_set1_ps(*wk.add(kx * 8 + f));
                            for g in 0..G {
                                a[g] = _mm512_fmadd_ps(wv, x[g], a[g]);
                            }
                        }
                    }
                }
            }
        }
        for (f, a) in acc.iter().enumerate() {
            let b = _mm512_set1_ps(bias[f]);
            for g in 0..G {
                // SAFETY: the selected lanes are inside filter f's row of `out`.
                unsafe {
                    _mm512_mask_storeu_ps(
                        out.add(f * ow + 16 * g),
                        masks[g],
                        _mm512_add_ps(b, a[g]),
                    )
                };
            }
        }
    }

    /// conv1 output row `oy` (8 filters, bias added, no ReLU), filter-major:
    /// `out[f * (w - 2) + x]`. `input` is `c x h x w`, `wt` is `[c][3][3][8]`: blocks
    /// of 32 pixels, the last one masked.
    #[target_feature(enable = "avx512f")]
    fn conv1_row(
        input: &[f32],
        (c_in, h, w): (usize, usize, usize),
        oy: usize,
        wt: &[f32],
        bias: &[f32],
        out: &mut [f32],
    ) {
        let ow = w - 2;
        assert!(input.len() >= c_in * h * w && wt.len() >= c_in * 72);
        assert!(out.len() >= ow * 8 && oy + 3 <= h && bias.len() == CONV1_FILTERS);
        let dims = (c_in, h * w, w, ow);
        let (wp, op) = (wt.as_ptr(), out.as_mut_ptr());
        let mut x0 = 0;
        while x0 < ow {
            let n = ow - x0;
            let at = input[oy * w + x0..].as_ptr();
            // SAFETY: the masks select pixels x0..x0 + n (n <= 32) < ow, whose taps end
            // at x0 + n + 1 < w, in row oy + 2 < h; the sizes are asserted above.
            unsafe {
                if n > 16 {
                    let masks = [lanes(16), lanes(n - 16)];
                    conv1_pixels::<2>(at, dims, wp, bias, masks, op.add(x0));
                } else {
                    conv1_pixels::<1>(at, dims, wp, bias, [lanes(n)], op.add(x0));
                }
            }
            x0 += 32;
        }
    }

    /// conv1 + bias -> ReLU -> max-pool 2x2 stride 2 (ceil mode), fused per pair of
    /// conv1 rows: `rows` holds two filter-major conv1 rows (`2 * 8 * (w - 2)` floats),
    /// `pooled` receives `ceil((h-2)/2) x ceil((w-2)/2) x 8` in HWC order (as the AVX2
    /// conv2 reads it).
    ///
    /// # Safety
    /// The CPU must have AVX-512F; `input` is `c_in x h x w` (h, w >= 3), `wt` is
    /// `[c_in][3][3][8]`, `bias` has 8 values, and `rows` and `pooled` are at least as
    /// long as stated.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn conv1_relu_pool(
        input: &[f32],
        (c_in, h, w): (usize, usize, usize),
        wt: &[f32],
        bias: &[f32],
        rows: &mut [f32],
        pooled: &mut [f32],
    ) {
        let (oh, ow) = (h - 2, w - 2);
        let (ph, pw) = (oh.div_ceil(2), ow.div_ceil(2));
        assert!(rows.len() >= 2 * ow * 8 && pooled.len() >= ph * pw * 8);
        let (r0, r1) = rows.split_at_mut(ow * 8);
        for py in 0..ph {
            conv1_row(input, (c_in, h, w), 2 * py, wt, bias, r0);
            // A half window at the bottom pools the one row with itself.
            let second = if 2 * py + 1 < oh {
                conv1_row(input, (c_in, h, w), 2 * py + 1, wt, bias, r1);
                &*r1
            } else {
                &*r0
            };
            let out = &mut pooled[py * pw * 8..(py + 1) * pw * 8];
            for f in 0..CONV1_FILTERS {
                let (a, b) = (&r0[f * ow..(f + 1) * ow], &second[f * ow..(f + 1) * ow]);
                for px in 0..pw {
                    let x1 = (2 * px + 1).min(ow - 1);
                    let m = a[2 * px].max(a[x1]).max(b[2 * px]).max(b[x1]);
                    out[px * 8 + f] = m.max(0.0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: NetShape = NetShape {
        channels: 3,
        height: 9,
        width: 10,
        vector: 5,
    };

    /// Owned (name, shape, data) of a network, for editing.
    fn owned(net: &PolicyNet) -> Vec<(&'static str, Vec<usize>, Vec<f32>)> {
        net.tensors()
            .into_iter()
            .map(|(n, s, d)| (n, s, d.to_vec()))
            .collect()
    }

    /// Safetensors bytes of f32 tensors.
    fn to_bytes(tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
        let bytes: Vec<Vec<u8>> = tensors
            .iter()
            .map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let views = tensors.iter().zip(&bytes).map(|((n, s, _), b)| {
            (
                n.to_string(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        });
        safetensors::serialize(views, None).unwrap()
    }

    fn load_err(tensors: &[(&str, Vec<usize>, Vec<f32>)], shape: &NetShape) -> WeightsError {
        PolicyNet::from_safetensors(&to_bytes(tensors), shape).unwrap_err()
    }

    fn temp_path(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("active-pose-{}-{name}", std::process::id()))
    }

    fn inputs(shape: &NetShape, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let f = (0..shape.feature_len())
            .map(|_| (rng.random_range(-0.3f32..1.0)).max(0.0))
            .collect();
        let v = (0..shape.vector)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        (f, v)
    }

    #[test]
    fn sizes_of_the_paper_state() {
        let s = NetShape {
            channels: 128,
            height: 23,
            width: 34,
            vector: 94,
        };
        assert_eq!(s.feature_len(), 128 * 23 * 34);
        assert_eq!(s.conv_out_len(), 504);
        assert_eq!(s.input_len(), 598);
        let s_state = NetShape { vector: 362, ..s };
        assert_eq!(s_state.weight_bytes(), 8_520_892);
        assert_eq!(NetShape { vector: 92, ..s }.weight_bytes(), 6_862_012);
        assert_eq!(s_state.weight_bytes_at(Precision::F16), 4_284_604);
        assert_eq!(
            NetShape { vector: 92, ..s }.weight_bytes_at(Precision::F16),
            3_455_164
        );
        assert_eq!(s_state.conv_flops(), 12_458_880);
        assert_eq!(
            s_state.dense_flops(),
            2 * (2_130_223 - 9_516 - 2_563) as u64
        );
        assert!(NetShape { height: 6, ..SMALL }.validate().is_err());
        assert!(
            NetShape {
                channels: 0,
                ..SMALL
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn xavier_is_deterministic_and_bounded() {
        let a = PolicyNet::xavier(SMALL, 7);
        let b = PolicyNet::xavier(SMALL, 7);
        let c = PolicyNet::xavier(SMALL, 8);
        assert_eq!(a.params, b.params);
        assert_ne!(a.params[CONV1_W], c.params[CONV1_W]);
        let bound = (6.0f32 / (1024 + SMALL.input_len()) as f32).sqrt();
        let w = &a.params[VIEW_FC1_W];
        assert!(w.iter().all(|v| v.abs() <= bound));
        assert!(w.iter().any(|v| v.abs() > 0.9 * bound));
        assert!(a.params[VIEW_FC1_B].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn ceil_pool_keeps_the_half_windows() {
        // 3 x 3 map: floor mode would give only the top-left window (max 5).
        let input = [1.0, 0.0, 2.0, 5.0, 3.0, 0.0, 0.5, 4.0, 9.0];
        let mut out = [0.0; 4];
        max_pool2_ceil(&input, 3, 3, &mut out);
        assert_eq!(out, [5.0, 2.0, 4.0, 9.0]);
    }

    #[test]
    fn last_conv1_row_reaches_the_output() {
        // Only the last input row differs, so only the last conv1 output row (a half
        // pooling window) differs: floor-mode pooling would drop it.
        let shape = NetShape {
            channels: 2,
            height: 23,
            width: 34,
            vector: 3,
        };
        let mut net = PolicyNet::xavier(shape, 3);
        let (mut f, v) = inputs(&shape, 1);
        let a = net.forward(&f, &v).unwrap();
        let row = (shape.height - 1) * shape.width;
        for c in 0..shape.channels {
            let plane = c * shape.height * shape.width;
            f[plane + row..plane + row + shape.width].fill(3.0);
        }
        let b = net.forward(&f, &v).unwrap();
        assert_ne!(a, b);
    }

    /// Largest absolute difference between two outputs.
    fn max_diff(a: &NetOutput, b: &NetOutput) -> f32 {
        (a.view[0] - b.view[0])
            .abs()
            .max((a.view[1] - b.view[1]).abs())
            .max((a.p_stop - b.p_stop).abs())
    }

    /// The S state's shape.
    const S_SHAPE: NetShape = NetShape {
        channels: 128,
        height: 23,
        width: 34,
        vector: 362,
    };

    #[test]
    fn f16_forward_is_f32_forward_on_rounded_weights() {
        for shape in [SMALL, S_SHAPE] {
            let exact = PolicyNet::xavier(shape, 21);
            let mut rounded = owned(&exact);
            for &(k, _) in &DENSE {
                for v in rounded[k].2.iter_mut() {
                    *v = half::f16::from_f32(*v).to_f32();
                }
            }
            let views: Vec<_> = rounded
                .iter()
                .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
                .collect();
            let mut reference = PolicyNet::from_tensors(&shape, &views).unwrap();
            let mut exact = exact;
            let mut half_net = exact.clone();
            half_net.set_precision(Precision::F16).unwrap();
            assert_eq!(half_net.precision(), Precision::F16);
            // The loaded f32 values are kept, whatever the precision.
            assert_eq!(half_net.params, exact.params);
            for kernel in [Kernel::Portable, Kernel::best()] {
                assert!(half_net.set_kernel(kernel) && reference.set_kernel(kernel));
                assert!(exact.set_kernel(kernel));
                let mut moved = 0.0f32;
                for seed in 0..3 {
                    let (f, v) = inputs(&shape, seed);
                    let a = half_net.forward(&f, &v).unwrap();
                    let b = reference.forward(&f, &v).unwrap();
                    assert!(
                        max_diff(&a, &b) <= 1e-6,
                        "{shape} {kernel:?}: {a:?} vs {b:?}"
                    );
                    moved = moved.max(max_diff(&a, &exact.forward(&f, &v).unwrap()));
                }
                // The f16 path really reads rounded weights: it moves off the exact one.
                assert!(moved > 0.0 && moved < 1e-2, "{shape} {kernel:?}: {moved}");
            }
            half_net.set_precision(Precision::F32).unwrap();
            let (f, v) = inputs(&shape, 5);
            assert_eq!(half_net.forward(&f, &v), exact.forward(&f, &v));
        }
    }

    #[test]
    fn f16_refuses_weights_beyond_its_range() {
        let mut t = owned(&PolicyNet::xavier(SMALL, 1));
        t[STOP_FC2_W].2[3] = 65504.0;
        t[VIEW_FC2_W].2[7] = -70000.0;
        let views: Vec<_> = t
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let mut net = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        let e = net.set_precision(Precision::F16).unwrap_err();
        assert!(
            matches!(&e, WeightsError::F16Overflow { tensor, index: 7, value }
                if tensor == "view.fc2.weight" && *value == -70000.0),
            "{e}"
        );
        assert!(e.to_string().contains("view.fc2.weight"), "{e}");
        assert_eq!(net.precision(), Precision::F32);
        assert!(net.dense16.iter().all(Vec::is_empty));
        // f16's largest finite value itself is accepted.
        t[VIEW_FC2_W].2[7] = -65504.0;
        let views: Vec<_> = t
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let mut net = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        net.set_precision(Precision::F16).unwrap();
        assert_eq!(net.dense16[1][7], half::f16::MIN);
    }

    #[test]
    fn tanh_is_within_1e7_of_the_exact_value() {
        let xs: Vec<f32> = (-200_000..=200_000)
            .map(|i| i as f32 * 1e-4)
            .chain([
                0.625,
                -0.625,
                0.624_999_9,
                8.999,
                9.0,
                30.0,
                f32::MAX,
                f32::INFINITY,
            ])
            .chain([f32::NEG_INFINITY, f32::MIN_POSITIVE, -1e-30])
            .collect();
        let mut fast = xs.clone();
        tanh_in_place(&mut fast);
        let mut kernels = vec![("portable", fast)];
        #[cfg(target_arch = "x86_64")]
        if Kernel::Avx2Fma.available() {
            let mut v = xs.clone();
            // SAFETY: the CPU has AVX2 and FMA (checked).
            unsafe { avx2::tanh_in_place(&mut v) };
            kernels.push(("avx2", v));
        }
        for (name, ys) in &kernels {
            let worst = xs
                .iter()
                .zip(ys)
                .map(|(&x, &y)| (f64::from(y) - f64::from(x).tanh()).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-7, "{name}: {worst:e}");
            assert_eq!(ys[ys.len() - 4], 1.0, "{name}: tanh(inf)");
            assert_eq!(ys[ys.len() - 3], -1.0, "{name}: tanh(-inf)");
        }
        let mut nan = [f32::NAN; 9];
        tanh_in_place(&mut nan);
        assert!(nan.iter().all(|v| v.is_nan()));
        #[cfg(target_arch = "x86_64")]
        if Kernel::Avx2Fma.available() {
            let mut nan = [f32::NAN; 9];
            // SAFETY: as above.
            unsafe { avx2::tanh_in_place(&mut nan) };
            assert!(nan.iter().all(|v| v.is_nan()));
        }
    }

    #[test]
    fn kernels_agree() {
        assert!(Kernel::Portable.available());
        assert!(Kernel::best().available());
        if !Kernel::Avx2Fma.available() {
            eprintln!("skipped: no AVX2/FMA on this CPU, only the portable kernel runs");
            return;
        }
        if !Kernel::Avx512.available() {
            eprintln!("skipped in part: no AVX-512F on this CPU, its kernel is not compared");
        }
        // Odd and even sides, widths with and without a partial 8-pixel block.
        let shapes = [
            SMALL,
            NetShape {
                channels: 128,
                height: 23,
                width: 34,
                vector: 362,
            },
            NetShape {
                channels: 5,
                height: 8,
                width: 19,
                vector: 0,
            },
            NetShape {
                channels: 2,
                height: 12,
                width: 7,
                vector: 4,
            },
        ];
        for (k, shape) in shapes.into_iter().enumerate() {
            let mut net = PolicyNet::xavier(shape, 40 + k as u64);
            for precision in [Precision::F32, Precision::F16] {
                net.set_precision(precision).unwrap();
                for seed in 0..3 {
                    let (f, v) = inputs(&shape, seed);
                    assert!(net.set_kernel(Kernel::Portable));
                    let a = net.forward(&f, &v).unwrap();
                    for kernel in [Kernel::Avx2Fma, Kernel::Avx512] {
                        if !net.set_kernel(kernel) {
                            continue;
                        }
                        let b = net.forward(&f, &v).unwrap();
                        let d = max_diff(&a, &b);
                        assert!(
                            d < 1e-6,
                            "{shape} {precision:?} {kernel:?}, seed {seed}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn forward_rejects_wrong_lengths() {
        let mut net = PolicyNet::xavier(SMALL, 1);
        let (f, v) = inputs(&SMALL, 2);
        assert_eq!(
            net.forward(&f[1..], &v),
            Err(InputError::Features {
                expected: SMALL.feature_len(),
                found: SMALL.feature_len() - 1
            })
        );
        assert_eq!(
            net.forward(&f, &[0.0; 6]),
            Err(InputError::Vector {
                expected: 5,
                found: 6
            })
        );
        let out = net.forward(&f, &v).unwrap();
        assert!(out.view.iter().all(|x| x.abs() <= 1.0));
        assert!((0.0..=1.0).contains(&out.p_stop));
    }

    #[test]
    fn save_load_round_trip() {
        let mut net = PolicyNet::xavier(SMALL, 5);
        let path = temp_path("roundtrip.safetensors");
        let meta = HashMap::from([("episode".to_string(), "42".to_string())]);
        net.save(&path, &meta).unwrap();
        let (mut back, meta_back) = PolicyNet::load(&path, &SMALL).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(meta_back, meta);
        assert_eq!(back.params, net.params);
        let (f, v) = inputs(&SMALL, 9);
        assert_eq!(net.forward(&f, &v), back.forward(&f, &v));

        let mut shuffled = owned(&net);
        shuffled.reverse();
        let views: Vec<_> = shuffled
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        let again = PolicyNet::from_tensors(&SMALL, &views).unwrap();
        assert_eq!(again.params, net.params);
    }

    #[test]
    fn missing_and_unexpected_tensors() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t.retain(|(n, _, _)| *n != "stop.fc2.bias");
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Missing { tensor } if tensor == "stop.fc2.bias"));
        assert!(e.to_string().contains("stop.fc2.bias"), "{e}");

        let mut t = good.clone();
        t.push(("extra.weight", vec![2], vec![0.0, 1.0]));
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Unexpected { tensor } if tensor == "extra.weight"));
        assert!(e.to_string().contains("extra.weight"), "{e}");

        let mut t: Vec<_> = good
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        t.push(t[3].clone());
        let e = PolicyNet::from_tensors(&SMALL, &t).unwrap_err();
        assert!(matches!(&e, WeightsError::Duplicate { tensor } if tensor == "conv2.bias"));
    }

    #[test]
    fn wrong_shapes_and_state_mismatch() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t[VIEW_FC2_W] = ("view.fc2.weight", vec![512, 1000], vec![0.0; 512_000]);
        let e = load_err(&t, &SMALL);
        assert!(matches!(&e, WeightsError::Shape { tensor, expected, found }
            if tensor == "view.fc2.weight" && expected == &[512, 1024] && found == &[512, 1000]));
        let msg = e.to_string();
        assert!(
            msg.contains("view.fc2.weight") && msg.contains("[512, 1024]"),
            "{msg}"
        );

        // Weights made for 4 channels, state has 3.
        let other = NetShape {
            channels: 4,
            ..SMALL
        };
        let e = load_err(&owned(&PolicyNet::xavier(other, 1)), &SMALL);
        assert!(
            matches!(&e, WeightsError::StateMismatch { tensor, found: 4, expected: 3, .. }
            if tensor == "conv1.weight")
        );
        assert_eq!(
            e.to_string(),
            "conv1.weight has 4 input channels, the state has 3"
        );

        // Weights made for a longer vector.
        let other = NetShape { vector: 9, ..SMALL };
        let e = load_err(&owned(&PolicyNet::xavier(other, 1)), &SMALL);
        assert!(matches!(&e, WeightsError::StateMismatch { tensor, .. }
            if tensor == "view.fc1.weight"));
        assert_eq!(
            e.to_string(),
            "view.fc1.weight has 25 inputs, the state has 21 \
             (16 from the 9 x 10 feature map + 5 vector)"
        );
    }

    #[test]
    fn non_finite_and_dtype() {
        let good = owned(&PolicyNet::xavier(SMALL, 1));
        let mut t = good.clone();
        t[STOP_FC1_W].2[17] = f32::NAN;
        let e = load_err(&t, &SMALL);
        assert!(
            matches!(&e, WeightsError::NonFinite { tensor, index: 17, .. }
            if tensor == "stop.fc1.weight")
        );
        assert!(e.to_string().contains("stop.fc1.weight"), "{e}");
        let mut t = good.clone();
        t[CONV2_B].2[0] = f32::INFINITY;
        assert!(matches!(
            load_err(&t, &SMALL),
            WeightsError::NonFinite { index: 0, .. }
        ));

        // conv1.bias stored as f64.
        let bytes: Vec<Vec<u8>> = good
            .iter()
            .map(|(n, _, d)| {
                if *n == "conv1.bias" {
                    d.iter().flat_map(|v| f64::from(*v).to_le_bytes()).collect()
                } else {
                    d.iter().flat_map(|v| v.to_le_bytes()).collect()
                }
            })
            .collect();
        let views = good.iter().zip(&bytes).map(|((n, s, _), b)| {
            let dtype = if *n == "conv1.bias" {
                Dtype::F64
            } else {
                Dtype::F32
            };
            (n.to_string(), TensorView::new(dtype, s.clone(), b).unwrap())
        });
        let bytes = safetensors::serialize(views, None).unwrap();
        let e = PolicyNet::from_safetensors(&bytes, &SMALL).unwrap_err();
        assert!(
            matches!(&e, WeightsError::Dtype { tensor, found } if tensor == "conv1.bias" && found == "F64")
        );
        assert!(e.to_string().contains("conv1.bias"), "{e}");
    }

    #[test]
    fn malformed_bytes_never_panic() {
        let bytes = to_bytes(&owned(&PolicyNet::xavier(SMALL, 1)));
        for len in (0..bytes.len())
            .step_by(997)
            .chain([1, 7, 8, 9, bytes.len() - 1])
        {
            let e = PolicyNet::from_safetensors(&bytes[..len], &SMALL).unwrap_err();
            assert!(matches!(e, WeightsError::Malformed(_)), "{len}: {e}");
        }
        // Corrupt header bytes one at a time: an error or (if the JSON survives) a net.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..400 {
            let mut b = bytes.clone();
            let at = if i < 200 {
                i % 300
            } else {
                rng.random_range(0..b.len())
            };
            b[at] = rng.random();
            let _ = PolicyNet::from_safetensors(&b, &SMALL);
        }
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(PolicyNet::from_safetensors(&huge, &SMALL).is_err());
    }

    #[test]
    fn load_errors_name_the_file() {
        let path = temp_path("truncated.safetensors");
        let bytes = to_bytes(&owned(&PolicyNet::xavier(SMALL, 1)));
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = PolicyNet::load(&path, &SMALL).unwrap_err();
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(&e, WeightsError::InFile { source, .. }
            if matches!(**source, WeightsError::Malformed(_))));
        assert!(e.to_string().contains("truncated.safetensors"), "{e}");
        let e = PolicyNet::load(&temp_path("absent.safetensors"), &SMALL).unwrap_err();
        assert!(matches!(e, WeightsError::Read { .. }));
        assert!(e.to_string().contains("absent.safetensors"), "{e}");
    }
}
