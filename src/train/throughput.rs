//! Training throughput: policy decisions, active-sequences and floating-point work per
//! second of the updates, as `train --bench` reports them.

use super::reinforce::Progress;
use crate::algo::agent::network::NetShape;

/// Floating-point operations one training decision costs (a multiply-add counts 2):
/// its forward pass in the rollout, its forward pass in the update and the backward
/// pass (the kernel gradients of both convolutions, about one convolution forward, and
/// twice the dense layers). The input gradient of conv2, biases, activations and
/// pooling are not counted.
pub fn flops_per_decision(shape: &NetShape) -> u64 {
    3 * shape.conv_flops() + 4 * shape.dense_flops()
}

/// Sums of the updates' figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Throughput {
    /// Updates counted.
    pub updates: usize,
    /// Policy decisions.
    pub decisions: usize,
    /// Active-sequences.
    pub sequences: usize,
    /// Active-views.
    pub active_views: usize,
    /// Wall time of the rollouts, s.
    pub rollout_s: f64,
    /// Wall time of the gradients and Adam steps, s.
    pub gradient_s: f64,
}

impl Throughput {
    /// Counts one update that played `active_views` active-views per sequence.
    pub fn add(&mut self, p: &Progress, active_views: usize) {
        self.updates += 1;
        self.decisions += p.decisions;
        self.sequences += p.sequences;
        self.active_views += p.sequences * active_views;
        self.rollout_s += p.rollout_s;
        self.gradient_s += p.gradient_s;
    }

    /// Wall time of the updates, s.
    pub fn seconds(&self) -> f64 {
        self.rollout_s + self.gradient_s
    }

    /// Decisions per second.
    pub fn decisions_per_s(&self) -> f64 {
        self.decisions as f64 / self.seconds().max(1e-9)
    }

    /// Active-sequences per second.
    pub fn sequences_per_s(&self) -> f64 {
        self.sequences as f64 / self.seconds().max(1e-9)
    }

    /// GFLOP/s of the network's work ([`flops_per_decision`]).
    pub fn gflop_s(&self, shape: &NetShape) -> f64 {
        self.decisions_per_s() * flops_per_decision(shape) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_follow_the_counted_updates() {
        let shape = NetShape {
            channels: 128,
            height: 23,
            width: 34,
            vector: 362,
            candidate: 0,
        };
        assert_eq!(
            flops_per_decision(&shape),
            3 * 12_458_880 + 4 * shape.dense_flops()
        );
        let mut t = Throughput::default();
        let p = Progress {
            decisions: 30,
            sequences: 5,
            rollout_s: 0.02,
            gradient_s: 0.03,
            ..Progress::default()
        };
        t.add(&p, 10);
        t.add(&p, 10);
        assert_eq!((t.updates, t.decisions, t.active_views), (2, 60, 100));
        assert!((t.decisions_per_s() - 600.0).abs() < 1e-9);
        assert!((t.sequences_per_s() - 100.0).abs() < 1e-9);
        let g = 600.0 * flops_per_decision(&shape) as f64 * 1e-9;
        assert!((t.gflop_s(&shape) - g).abs() < 1e-9);
    }
}
