//! The learnability probe: how much of each camera's marginal gain can be read from the
//! policy's own inputs (docs/world.md, "The learnability probe").
//!
//! A small MLP is fitted on train-split time-freezes of the three scene kinds, from the
//! input the policy sees at a step plus a candidate camera's encoding ([`inputs`]) to
//! the candidate's true gain: the fused error before minus after adding its view
//! ([`data`]). On the test split it reports the R^2 of the predicted gain and, for
//! k = 2..`max_k`, the mean fused error of a greedy selector that adds the candidate
//! with the best predicted gain until k views, beside Random, Max-Azim and the Oracle
//! (greedy on the true gain), all played by the evaluation's environment on the same
//! sequences and first cameras. A selector near Random means the inputs say little
//! about which view helps; near the Oracle, that a policy could learn the choice.

pub mod data;
pub mod inputs;
pub mod model;
pub mod report;

use crate::algo::agent::config::{Mode, MultiReward};
use crate::algo::policy::{
    Decision, EvidenceNeed, MaxAzimPolicy, OraclePolicy, Policy, RandomPolicy, ViewState,
};
use crate::algo::rig::Rig;
use crate::sim::world::Split;
use crate::sim::world::scene::mix64;
use crate::train::env::{ActiveSequence, EnvSettings, PlaySettings};
use crate::train::eval::{EvalConfig, play_every, row, sequences};
use data::collect;
use inputs::{CANDIDATE_LEN, InputEncoder};
use model::{GainModel, ModelConfig, r_squared};
pub use report::{DataSummary, GroupR2, ProbeReport, SelectorPoint};
use report::{groups, ranking};
use std::sync::Arc;

/// Every this many train-split sequences, one is held out for validation.
pub const VALIDATION_EVERY: usize = 5;

/// What the probe fits on and reports on.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProbeConfig {
    /// Single- or multi-target: the state layout, the feature map and the error scored.
    pub mode: Mode,
    /// Train-split scenes per kind for fitting (one active-sequence each); every
    /// [`VALIDATION_EVERY`]-th sequence is held out to pick the epoch.
    pub train_scenes: u32,
    /// Test-split scenes per kind for reporting (one active-sequence each).
    pub test_scenes: u32,
    /// The environment (active-views per sequence, the estimator).
    pub env: EnvSettings,
    /// Steps per active-view in the data sets: visited counts 1..=this.
    pub max_visited: usize,
    /// The largest k of the selector comparison (from k = 2).
    pub max_k: usize,
    /// Whether each candidate's input also carries how it would see the targets among
    /// the people the policy estimated ([`crate::algo::front::view_geometry`]).
    pub geometry: bool,
    /// Whether the state part is that of an agent with the view canvases
    /// ([`crate::algo::agent::view_canvases`]) instead of the paper's state.
    pub view_canvases: bool,
    /// The regressor.
    pub model: ModelConfig,
    /// Seeds the camera growth, the model and the Random and Max-Azim baselines.
    pub seed: u64,
    /// Threads.
    pub threads: usize,
}

impl ProbeConfig {
    /// The encoder of the probe's inputs.
    pub fn encoder(&self, rig: &Rig) -> InputEncoder {
        let mut state = crate::algo::agent::AgentConfig::paper(self.mode);
        state.view_canvases = self.view_canvases;
        InputEncoder::of_state(state, rig, self.env.channels, self.geometry)
    }

    /// The default sizes (a few minutes on two cores) for `mode`.
    pub fn new(mode: Mode) -> Self {
        Self {
            mode,
            train_scenes: 120,
            test_scenes: 15,
            env: EnvSettings::default(),
            max_visited: 5,
            max_k: 6,
            geometry: false,
            view_canvases: false,
            model: ModelConfig::default(),
            seed: 0,
            threads: 1,
        }
    }

    /// The k values of the selector comparison.
    pub fn ks(&self) -> std::ops::RangeInclusive<usize> {
        2..=self.max_k.max(2)
    }

    /// How many times [`probe`] calls its progress callback.
    pub fn stages(&self) -> usize {
        2 + self.model.epochs + self.ks().count()
    }

    fn eval_config(&self, split: Split, scenes: u32) -> EvalConfig {
        EvalConfig {
            split,
            seeds: 1,
            scenes,
            sequences: 1,
            env: self.env.clone(),
            threads: self.threads.max(1),
        }
    }
}

/// Predicts the gains of a step's candidates.
pub trait GainPredictor: Send + Sync {
    /// Writes the predicted gain (mm/joint) of each of `candidates` into `out`.
    /// `inputs` holds their probe inputs, one after the other. A learned predictor reads
    /// only `inputs`; `state` is there for reference predictors built on the oracle.
    fn gains(
        &self,
        state: &ViewState,
        candidates: &[usize],
        inputs: &mut [f32],
        out: &mut Vec<f64>,
    );
}

impl GainPredictor for GainModel {
    fn gains(&self, _: &ViewState, candidates: &[usize], inputs: &mut [f32], out: &mut Vec<f64>) {
        out.clear();
        match self.predict_rows(inputs, candidates.len()) {
            Ok(g) => out.extend(g),
            Err(e) => {
                tracing::warn!("probe prediction failed: {e}");
                out.resize(candidates.len(), 0.0);
            }
        }
    }
}

/// The greedy selector: from the first camera, adds the unvisited camera with the best
/// predicted gain (the lowest index on ties) until `views` views. Offline only: the
/// learned predictor's forward pass (candle) allocates.
pub struct GreedyPolicy {
    views: usize,
    mode: Mode,
    encoder: InputEncoder,
    predictor: Arc<dyn GainPredictor>,
    /// The step part of the current decision.
    step: Vec<f32>,
    /// The candidates' inputs, one after the other.
    inputs: Vec<f32>,
    candidates: Vec<usize>,
    gains: Vec<f64>,
}

impl GreedyPolicy {
    /// Takes `views` views per active-view (at least 1) with the inputs of `encoder`.
    pub fn new(
        views: usize,
        rig: &Rig,
        encoder: InputEncoder,
        predictor: Arc<dyn GainPredictor>,
    ) -> Self {
        Self {
            views: views.max(1),
            mode: encoder.config().mode,
            step: vec![0.0; encoder.step_len()],
            inputs: Vec::with_capacity(rig.len() * encoder.input_len()),
            candidates: Vec::with_capacity(rig.len()),
            gains: Vec::with_capacity(rig.len()),
            encoder,
            predictor,
        }
    }
}

impl Policy for GreedyPolicy {
    fn name(&self) -> &'static str {
        "probe-greedy"
    }

    fn needs(&self) -> EvidenceNeed {
        match self.mode {
            Mode::Single => EvidenceNeed::SingleTarget,
            Mode::Multi => EvidenceNeed::MultiTarget,
        }
    }

    fn decide(&mut self, s: &ViewState) -> Decision {
        self.encoder.encode_step(s, &mut self.step);
        if s.visited.len() >= self.views {
            return Decision::Stop;
        }
        self.candidates.clear();
        self.candidates
            .extend((0..s.rig.len()).filter(|c| !s.visited.contains(c)));
        self.inputs.clear();
        for &c in &self.candidates {
            let mut enc = [0.0; CANDIDATE_LEN];
            self.encoder.encode_candidate(s.rig, s.current, c, &mut enc);
            self.inputs.extend_from_slice(&self.step);
            self.inputs.extend_from_slice(&enc);
        }
        self.predictor
            .gains(s, &self.candidates, &mut self.inputs, &mut self.gains);
        let mut best: Option<(usize, f64)> = None;
        for (&c, &g) in self.candidates.iter().zip(&self.gains) {
            if best.is_none_or(|(_, b)| g > b) {
                best = Some((c, g));
            }
        }
        match best {
            Some((c, _)) => Decision::Next(s.rig.angles(c)),
            None => Decision::Stop,
        }
    }
}

/// Runs the probe. `progress` is told the name of each stage as it ends (see
/// [`ProbeConfig::stages`]).
pub fn probe(
    cfg: &ProbeConfig,
    rig: &Rig,
    progress: &mut dyn FnMut(&str),
) -> candle_core::Result<ProbeReport> {
    let encoder = cfg.encoder(rig);
    let data_of = |seqs: &[(u64, ActiveSequence)]| {
        collect(
            seqs,
            rig,
            &cfg.env,
            &encoder,
            cfg.max_visited,
            cfg.seed,
            cfg.threads,
        )
    };
    let (validation_seqs, train_seqs): (Vec<_>, Vec<_>) =
        sequences(&cfg.eval_config(Split::Train, cfg.train_scenes), rig)
            .into_iter()
            .enumerate()
            .partition(|(i, _)| i % VALIDATION_EVERY == VALIDATION_EVERY - 1);
    let strip = |v: Vec<(usize, (u64, ActiveSequence))>| -> Vec<(u64, ActiveSequence)> {
        v.into_iter().map(|(_, s)| s).collect()
    };
    let (train_seqs, validation_seqs) = (strip(train_seqs), strip(validation_seqs));
    let train = data_of(&train_seqs);
    let validation = data_of(&validation_seqs);
    tracing::info!(
        sequences = train_seqs.len(),
        candidates = train.len(),
        validation_sequences = validation_seqs.len(),
        "probe training set"
    );
    progress("train data");
    let test_cfg = cfg.eval_config(Split::Test, cfg.test_scenes);
    let test_seqs = sequences(&test_cfg, rig);
    let test = data_of(&test_seqs);
    progress("test data");
    let (model, fit) = GainModel::fit(
        &train,
        Some(&validation),
        &cfg.model,
        mix64(cfg.seed ^ 0x9E0E),
        &mut |e| progress(&format!("epoch {}", e + 1)),
    )?;
    tracing::info!(
        train_loss = ?fit.train_loss,
        validation_loss = ?fit.validation_loss,
        kept_epoch = fit.kept_epoch,
        "probe model"
    );
    let train_r2 = r_squared(&train.gains(), &model.predict(&train)?);
    let predicted = model.predict(&test)?;
    let test_r2 = r_squared(&test.gains(), &predicted);
    let (test_r2_within_step, test_top1, test_regret_mm) = ranking(&test, &predicted);
    tracing::info!(train_r2, test_r2, test_r2_within_step, "probe fitted");
    let model: Arc<dyn GainPredictor> = Arc::new(model);
    let selectors = cfg
        .ks()
        .map(|k| {
            let point = compare(cfg, rig, &test_cfg, &test_seqs, k, model.clone());
            progress(&format!("k = {k}"));
            point
        })
        .collect();
    Ok(ProbeReport {
        mode: cfg.mode,
        input_len: encoder.input_len(),
        vector_len: encoder.vector_len(),
        geometry: cfg.geometry,
        view_canvases: cfg.view_canvases,
        train: DataSummary::of(train_seqs.len(), &train),
        validation: DataSummary::of(validation_seqs.len(), &validation),
        test: DataSummary::of(test_seqs.len(), &test),
        fit,
        train_r2,
        test_r2,
        test_r2_within_step,
        test_top1,
        test_regret_mm,
        test_r2_groups: groups(&test, &predicted, cfg.max_visited),
        selectors,
        config: cfg.clone(),
    })
}

/// The four selectors at `k` on `seqs`, each played by the evaluation's environment.
fn compare(
    cfg: &ProbeConfig,
    rig: &Rig,
    eval_cfg: &EvalConfig,
    seqs: &[(u64, ActiveSequence)],
    k: usize,
    predictor: Arc<dyn GainPredictor>,
) -> SelectorPoint {
    let ps = PlaySettings {
        mode: cfg.mode,
        max_views: k,
        multi_reward: MultiReward::Mean,
    };
    let seed_of = |i: usize| seqs[i].1.spec().seed ^ cfg.seed.rotate_left(32);
    let run = |name: &str, make: &(dyn Fn(usize) -> Box<dyn Policy> + Sync)| {
        row(
            name.to_string(),
            seqs,
            &play_every(seqs, rig, eval_cfg, &ps, make),
            1,
        )
    };
    SelectorPoint {
        k,
        probe: run("Probe", &|_| -> Box<dyn Policy> {
            Box::new(GreedyPolicy::new(
                k,
                rig,
                cfg.encoder(rig),
                predictor.clone(),
            ))
        }),
        random: run("Random", &|i| -> Box<dyn Policy> {
            Box::new(RandomPolicy::new(k, mix64(seed_of(i) ^ 1)))
        }),
        max_azim: run("Max-Azim", &|i| -> Box<dyn Policy> {
            Box::new(MaxAzimPolicy::new(k, mix64(seed_of(i) ^ 2)))
        }),
        oracle: run("Oracle", &|_| -> Box<dyn Policy> {
            Box::new(OraclePolicy::new(k))
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The true gains, from the oracle: a perfect predictor.
    struct ExactGain;

    impl GainPredictor for ExactGain {
        fn gains(&self, s: &ViewState, candidates: &[usize], _: &mut [f32], out: &mut Vec<f64>) {
            let oracle = s.oracle.expect("the environment gives the oracle");
            let before = oracle.error_with(s.current);
            out.clear();
            out.extend(candidates.iter().map(|&c| before - oracle.error_with(c)));
        }
    }

    fn tiny(mode: Mode) -> ProbeConfig {
        ProbeConfig {
            train_scenes: 2,
            test_scenes: 1,
            env: EnvSettings {
                active_views: 2,
                ..EnvSettings::default()
            },
            max_visited: 3,
            max_k: 3,
            model: ModelConfig {
                epochs: 2,
                hidden: [32, 16],
                ..ModelConfig::default()
            },
            threads: 2,
            ..ProbeConfig::new(mode)
        }
    }

    #[test]
    fn greedy_on_exact_gains_is_the_oracle() {
        let rig = Rig::panoptic_hd();
        for mode in [Mode::Single, Mode::Multi] {
            let mut cfg = tiny(mode);
            cfg.env.active_views = 3;
            cfg.test_scenes = 2;
            let eval_cfg = cfg.eval_config(Split::Test, 2);
            let seqs = sequences(&eval_cfg, &rig);
            let p = compare(&cfg, &rig, &eval_cfg, &seqs, 4, Arc::new(ExactGain));
            assert_eq!(p.probe.cells, p.oracle.cells, "{mode:?}");
            assert!(p.oracle.all().error_mm < p.random.all().error_mm);
        }
    }

    #[test]
    fn a_tiny_probe_reports_every_k_and_is_deterministic_for_a_seed() {
        let rig = Rig::panoptic_hd();
        let cfg = tiny(Mode::Single);
        let mut stages = Vec::new();
        let a = probe(&cfg, &rig, &mut |s| stages.push(s.to_string())).unwrap();
        assert_eq!(stages.len(), cfg.stages());
        assert_eq!(
            a.input_len,
            362 + 456 + crate::algo::agent::candidates::CANDIDATE_LEN
        );
        assert_eq!(a.selectors.iter().map(|p| p.k).collect::<Vec<_>>(), [2, 3]);
        for p in &a.selectors {
            for r in [&p.probe, &p.random, &p.max_azim, &p.oracle] {
                assert_eq!(r.all().active_views, 3 * 2, "{}", r.model);
                assert_eq!(r.all().views, p.k as f64, "{}", r.model);
            }
        }
        assert!(a.test_r2.is_finite() && a.train_r2.is_finite());
        assert_eq!(a.test_r2_groups.len(), 3 + 3);
        let b = probe(&cfg, &rig, &mut |_| {}).unwrap();
        assert_eq!(a, b);
        let c = probe(&ProbeConfig { seed: 1, ..cfg }, &rig, &mut |_| {}).unwrap();
        assert_ne!(a.test_r2, c.test_r2);
        assert!(a.table().contains("Max-Azim"));
    }
}
