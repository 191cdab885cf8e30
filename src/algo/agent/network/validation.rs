//! The checks a network's shape and its tensors must pass before a
//! [`PolicyNet`](super::PolicyNet) is built from them.

use super::architecture::{
    CANDIDATE_HIDDEN, CONV1_W, MIN_SIDE, STOP_FC1_W, TENSOR_NAMES, VIEW_FC1_W, VIEW_FC2_W,
    VIEW_HIDDEN,
};
use super::shape::tensor_shapes;
use super::{NetShape, WeightsError};

impl NetShape {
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
        let inputs = self
            .conv_out_len()
            .checked_add(self.vector)
            .filter(|_| self.candidate.checked_add(VIEW_HIDDEN[0]).is_some());
        let fc1 = inputs.and_then(|i| i.checked_mul(VIEW_HIDDEN[0]));
        if features.is_none() || fc1.is_none() {
            return invalid("sizes overflow".into());
        }
        Ok(())
    }
}

/// The dimension of tensor `index` that follows from the [`NetShape`] (rather than from
/// the architecture), with what it counts.
fn state_dim(net: &NetShape, index: usize) -> Option<(usize, &'static str)> {
    match index {
        CONV1_W => Some((1, "input channels")),
        VIEW_FC1_W | STOP_FC1_W => Some((1, "inputs")),
        VIEW_FC2_W if net.candidate > 0 => Some((1, "context and candidate inputs")),
        _ => None,
    }
}

/// Checks the shape of tensor `k` of [`TENSOR_NAMES`] against the network of shape
/// `net`.
pub(super) fn check_shape(net: &NetShape, k: usize, found: &[usize]) -> Result<(), WeightsError> {
    let expected = &tensor_shapes(net)[k];
    if found == expected.as_slice() {
        return Ok(());
    }
    let tensor = TENSOR_NAMES[k].to_string();
    if let Some((d, what)) = state_dim(net, k) {
        let others_match = found.len() == expected.len()
            && found
                .iter()
                .zip(expected)
                .enumerate()
                .all(|(j, (f, e))| j == d || f == e);
        if others_match {
            let detail = if k == CONV1_W {
                String::new()
            } else if k == VIEW_FC2_W {
                format!(
                    " ({} context + {} candidate encoding)",
                    CANDIDATE_HIDDEN[0], net.candidate
                )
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
pub(super) fn check_finite(k: usize, data: &[f32]) -> Result<(), WeightsError> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(WeightsError::NonFinite {
            tensor: TENSOR_NAMES[k].to_string(),
            index,
            value: data[index],
        }),
    }
}
