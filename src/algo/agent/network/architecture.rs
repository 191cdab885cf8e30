//! The network's fixed architecture: the layers' widths and its list of tensors (the
//! parameter list, shared with the training twin).

/// Filters of the first convolution.
pub(super) const CONV1_FILTERS: usize = 8;
/// Filters of the second convolution.
pub(super) const CONV2_FILTERS: usize = 4;
/// Hidden widths of the viewpoint head.
pub(super) const VIEW_HIDDEN: [usize; 2] = [1024, 512];
/// Hidden widths of the candidate-scoring viewpoint head: the step's context (from the
/// FC input, once per decision) and the per-candidate layer (the context and the
/// candidate's encoding).
pub(super) const CANDIDATE_HIDDEN: [usize; 2] = [256, 128];
/// Hidden widths of the stop head.
pub(super) const STOP_HIDDEN: [usize; 2] = [512, 512];
/// Smallest feature map height or width (leaves a 1 x 1 conv2 output).
pub(super) const MIN_SIDE: usize = 7;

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

// Positions of the tensors in TENSOR_NAMES.
pub(super) const CONV1_W: usize = 0;
pub(super) const CONV1_B: usize = 1;
pub(super) const CONV2_W: usize = 2;
pub(super) const CONV2_B: usize = 3;
pub(super) const VIEW_FC1_W: usize = 4;
pub(super) const VIEW_FC1_B: usize = 5;
pub(super) const VIEW_FC2_W: usize = 6;
pub(super) const VIEW_FC2_B: usize = 7;
pub(super) const VIEW_FC3_W: usize = 8;
pub(super) const VIEW_FC3_B: usize = 9;
pub(super) const STOP_FC1_W: usize = 10;
pub(super) const STOP_FC1_B: usize = 11;
pub(super) const STOP_FC2_W: usize = 12;
pub(super) const STOP_FC2_B: usize = 13;
pub(super) const STOP_FC3_W: usize = 14;
pub(super) const STOP_FC3_B: usize = 15;

/// The dense layers as (weight, bias) tensors, in the order of `PolicyNet::dense16`:
/// the weights are the tensors that [`Precision::F16`](super::Precision::F16) stores as f16.
pub(super) const DENSE: [(usize, usize); 6] = [
    (VIEW_FC1_W, VIEW_FC1_B),
    (VIEW_FC2_W, VIEW_FC2_B),
    (VIEW_FC3_W, VIEW_FC3_B),
    (STOP_FC1_W, STOP_FC1_B),
    (STOP_FC2_W, STOP_FC2_B),
    (STOP_FC3_W, STOP_FC3_B),
];
