//! REINFORCE training of the Pose-DRL agent (docs/method.md, "Training") with candle.
//!
//! Each update plays `batch_sequences` active-sequences of the train split with the
//! sampling agent (the hand-written network, on every core), computes the returns,
//! normalises them over the batch and takes one Adam step on
//! `-mean(R_v (m_a cos(a - mu_a) + m_e cos(e - mu_e)) + R_c log p(c))`, with the
//! gradient from candle's autodiff of the same network. The precisions rise linearly
//! from `precision_start` to `precision_end`; the learning rate halves at 1/3 and 2/3 of
//! the updates (the paper halves twice). Every `val_every` updates the greedy agent is
//! scored on a fixed set of val sequences and the best weights are written out.
//!
//! Adam is written here (a few tensor ops) rather than taken from candle-nn because its
//! moments must go into the checkpoint for `--resume`.
//!
//! Deterministic for a seed: every sequence and every action draw derives from
//! (seed, update, sequence index), whatever thread plays it.

use super::env::{ActiveSequence, EnvSettings, PlaySettings, Player, SequenceSpec, play};
use super::net::TrainNet;
use super::rewards::{expected_gain_weights, normalise, returns};
use crate::algo::agent::config::{AgentConfig, Mode, ViewReward};
use crate::algo::agent::network::{NetShape, PolicyNet};
use crate::algo::agent::pose_drl::{Acting, PoseDrlAgent, StepSample};
use crate::algo::motion::CameraTravel;
use crate::algo::rig::Rig;
use crate::sim::world::scene::mix64;
use crate::sim::world::{SceneKind, Split};
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

mod checkpoint;
mod validation;

pub use validation::Validation;

/// Training settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrainConfig {
    /// The agent being trained.
    pub agent: AgentConfig,
    /// The environment.
    pub env: EnvSettings,
    /// Active-sequences in total (an update takes `batch_sequences`).
    pub episodes: usize,
    /// Active-sequences per update (paper: 5).
    pub batch_sequences: usize,
    /// Adam learning rate at the start.
    pub learning_rate: f64,
    /// Von Mises precisions (azimuth, elevation) at the start (paper: 1, 10).
    pub precision_start: [f64; 2],
    /// ... and at the end (paper: 25, 50).
    pub precision_end: [f64; 2],
    /// Updates between validations.
    pub val_every: usize,
    /// Val active-sequences per validation.
    pub val_sequences: usize,
    /// Train scenes per kind the sequences are drawn from.
    pub train_scenes: u32,
    /// Val scenes per kind.
    pub val_scenes: u32,
    /// Seed of everything.
    pub seed: u64,
    /// Threads playing episodes and computing the gradient.
    pub threads: usize,
    /// Keep only weights whose greedy val views are at most this (a budget of views
    /// per active-view); none: any.
    pub keep_views_at_most: Option<f64>,
    /// Keep only weights whose greedy val travel per active-view is at most the
    /// best baseline's at the same views (with a flight).
    pub keep_travel_within_baseline: bool,
    /// The travel times the candidate-scoring agent sees when the environment has no
    /// [`Flight`](super::flight::Flight) (with one: the flight's).
    #[serde(skip)]
    pub travel: Option<Arc<CameraTravel>>,
}

impl TrainConfig {
    /// Defaults for a mode (the learning rate and episode count are ours, tuned on val).
    pub fn new(mode: Mode) -> Self {
        Self {
            agent: AgentConfig::paper(mode),
            env: EnvSettings::default(),
            episodes: 2000,
            batch_sequences: 5,
            learning_rate: 1e-4,
            precision_start: [1.0, 10.0],
            precision_end: [25.0, 50.0],
            val_every: 20,
            val_sequences: 30,
            train_scenes: 200,
            val_scenes: 10,
            seed: 0,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            keep_views_at_most: None,
            keep_travel_within_baseline: false,
            travel: None,
        }
    }

    /// The travel times the agent sees: the flight's, else [`Self::travel`].
    pub fn agent_travel(&self) -> Option<Arc<CameraTravel>> {
        self.env
            .flight
            .as_ref()
            .map(|f| f.travel.clone())
            .or_else(|| self.travel.clone())
    }

    /// Number of updates.
    pub fn updates(&self) -> usize {
        self.episodes.div_ceil(self.batch_sequences.max(1))
    }

    fn validate(&self) -> Result<()> {
        self.agent.validate().map_err(anyhow::Error::msg)?;
        if self.episodes == 0 || self.batch_sequences == 0 || self.val_every == 0 {
            bail!("episodes, batch_sequences and val_every must be at least 1");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate < 1.0) {
            bail!("learning rate {}: expected 0 < lr < 1", self.learning_rate);
        }
        if self.train_scenes == 0 || self.val_scenes == 0 || self.val_sequences == 0 {
            bail!("train_scenes, val_scenes and val_sequences must be at least 1");
        }
        if let Some(v) = self.keep_views_at_most
            && !(v >= 1.0 && v <= self.agent.max_views as f64)
        {
            bail!(
                "keep views at most {v}: expected 1..={} (the most views)",
                self.agent.max_views
            );
        }
        Ok(())
    }
}

/// What one update or validation measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Progress {
    /// Updates done.
    pub update: usize,
    /// Mean end reward 1 - err_k / err_1 over the batch's active-views.
    pub reward: f64,
    /// Mean error of the batch's active-views, mm.
    pub error_mm: f64,
    /// Mean views per active-view.
    pub views: f64,
    /// The latest validation error (greedy), mm.
    pub val_error_mm: f64,
    /// The latest validation views.
    pub val_views: f64,
    /// The best validation score so far (error over the best baseline's).
    pub best_val_score: f64,
    /// Policy decisions of the batch (each one forward in the rollout, then one
    /// forward and backward in the update).
    pub decisions: usize,
    /// Active-sequences of the batch.
    pub sequences: usize,
    /// Wall time of the rollouts (sequence generation and play), s.
    pub rollout_s: f64,
    /// Wall time of the gradient and the Adam step, s.
    pub gradient_s: f64,
}

/// The trainer's state.
pub struct Trainer {
    cfg: TrainConfig,
    rig: Rig,
    shape: NetShape,
    device: Device,
    net: TrainNet,
    vars: Vec<(String, Var)>,
    adam_m: Vec<Tensor>,
    adam_v: Vec<Tensor>,
    update: usize,
    best_val: f64,
    val_specs: Vec<SequenceSpec>,
    val_baseline: Vec<(f64, f64)>,
    /// The threads rollouts and gradients run on (`threads` of them), kept across
    /// updates.
    pool: Arc<rayon::ThreadPool>,
}

/// A played decision with its normalised returns.
struct Scored {
    sample: StepSample,
    view: Option<f64>,
    stop: f64,
    /// The expected-gain reward's weights on each rig camera's log-probability (with
    /// `view` 1); empty: the chosen camera's, weighted by `view`.
    view_weights: Vec<f32>,
}

fn lerp(a: [f64; 2], b: [f64; 2], f: f64) -> [f64; 2] {
    [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
}

/// The spec of sequence `i` of a stream (train: update-dependent; val: fixed).
fn spec_for(seed: u64, split: Split, scenes: u32, i: u64) -> SequenceSpec {
    let s = mix64(seed ^ mix64(i ^ ((split as u64) << 56)));
    SequenceSpec {
        kind: SceneKind::ALL[(s % 3) as usize],
        split,
        scene: ((s >> 8) % u64::from(scenes)) as u32,
        seed: mix64(s),
    }
}

/// Plays `specs` on the current rayon pool (the trainer's) with copies of `agent`;
/// results in spec order. Each sequence's play depends only on its spec, so which
/// thread plays it does not matter.
pub fn play_all<T: Send>(
    specs: &[SequenceSpec],
    agent: &PoseDrlAgent,
    rig: &Rig,
    env: &EnvSettings,
    work: impl Fn(&mut PoseDrlAgent, &ActiveSequence, &mut Player, usize) -> T + Sync,
) -> Vec<T> {
    use rayon::prelude::*;
    specs
        .par_iter()
        .enumerate()
        .map_init(
            || (agent.clone(), Player::new(env)),
            |(a, player), (i, spec)| {
                let seq = ActiveSequence::new(*spec, rig, env);
                work(a, &seq, player, i)
            },
        )
        .collect()
}

impl Trainer {
    /// A fresh trainer (Xavier init from the seed), or one resumed from a checkpoint.
    pub fn new(cfg: TrainConfig, rig: Rig, resume: Option<&Path>) -> Result<Self> {
        cfg.validate()?;
        let device = Device::Cpu;
        let shape = PoseDrlAgent::net_shape(&cfg.agent, cfg.env.channels);
        let varmap = VarMap::new();
        let net = TrainNet::new(&varmap, shape, cfg.seed, &device)?;
        let mut vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("variable map poisoned"))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let adam_m = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        let adam_v = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        let val_specs = (0..cfg.val_sequences as u64)
            .map(|i| spec_for(cfg.seed, Split::Val, cfg.val_scenes, i))
            .collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads.max(1))
            .thread_name(|i| format!("train-{i}"))
            .build()
            .context("starting the training threads")?;
        let mut t = Self {
            pool: Arc::new(pool),
            cfg,
            rig,
            shape,
            device,
            net,
            vars,
            adam_m,
            adam_v,
            update: 0,
            best_val: f64::INFINITY,
            val_specs,
            val_baseline: Vec::new(),
        };
        if let Some(path) = resume {
            t.resume_from(path)?;
        }
        Ok(t)
    }

    /// Updates done so far.
    pub fn update(&self) -> usize {
        self.update
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The network's input shape.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    fn policy(&self) -> Result<PolicyNet> {
        Ok(self.net.to_policy()?)
    }

    fn agent(&self, acting: Acting) -> Result<PoseDrlAgent> {
        let mut agent =
            PoseDrlAgent::new(self.cfg.agent.clone(), self.policy()?, &self.rig, acting, 0)?;
        if let Some(t) = self.cfg.agent_travel() {
            agent.set_travel(t);
        }
        Ok(agent)
    }

    fn play_settings(&self) -> PlaySettings {
        PlaySettings {
            mode: self.cfg.agent.mode,
            max_views: self.cfg.agent.max_views,
            multi_reward: self.cfg.agent.multi_reward,
        }
    }

    /// One REINFORCE update; returns the batch's figures.
    pub fn step(&mut self) -> Result<Progress> {
        let pool = Arc::clone(&self.pool);
        pool.install(|| self.step_in_pool())
    }

    fn step_in_pool(&mut self) -> Result<Progress> {
        let updates = self.cfg.updates();
        let frac = self.update as f64 / (updates.max(2) - 1) as f64;
        let [ma, me] = lerp(
            self.cfg.precision_start,
            self.cfg.precision_end,
            frac.min(1.0),
        );
        let agent = self.agent(Acting::Sample {
            azimuth_precision: ma,
            elevation_precision: me,
        })?;
        let b = self.cfg.batch_sequences;
        let specs: Vec<SequenceSpec> = (0..b)
            .map(|i| {
                spec_for(
                    self.cfg.seed,
                    Split::Train,
                    self.cfg.train_scenes,
                    (self.update * b + i) as u64,
                )
            })
            .collect();
        let ps = self.play_settings();
        let agent_cfg = self.cfg.agent.clone();
        let started = std::time::Instant::now();
        let played = play_all(
            &specs,
            &agent,
            &self.rig,
            &self.cfg.env,
            |a, seq, player, i| {
                a.reseed(mix64(specs[i].seed ^ 0xAC7));
                a.record(true);
                let rec = play(seq, &self.rig, a, &ps, player);
                (rec, a.take_samples())
            },
        );
        let rollout_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        // Returns, aligned with the recorded decisions.
        let mut scored = Vec::new();
        // The expected-gain reward's flight cost, mm per second of travel: the travel
        // penalty is per second in units of the first view's error. A teleporting camera
        // flies nothing.
        let flying = self.cfg.env.flight.is_some();
        let (mut reward, mut error, mut views, mut n_av) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (records, samples) in played {
            let mut samples = samples.into_iter();
            for r in &records {
                let e = &r.reward_errors;
                reward += 1.0 - e[e.len() - 1] / e[0].max(1e-6);
                error += r.error_mm;
                views += r.views() as f64;
                n_av += 1.0;
                for d in returns(r, &agent_cfg) {
                    let Some(sample) = samples.next() else {
                        bail!("internal: fewer recorded decisions than the play made");
                    };
                    let rate = match flying {
                        true => agent_cfg.candidate_travel_cost() * e[0],
                        false => 0.0,
                    };
                    scored.push((d.step, sample, d.view, d.stop, rate));
                }
            }
        }
        let mut view_returns: Vec<(usize, f64)> = scored
            .iter()
            .filter_map(|s| s.2.map(|v| (s.0, v)))
            .collect();
        let mut stop_returns: Vec<(usize, f64)> = scored.iter().map(|s| (s.0, s.3)).collect();
        normalise(&mut view_returns, agent_cfg.return_norm);
        normalise(&mut stop_returns, agent_cfg.return_norm);
        let mut vi = view_returns.into_iter();
        let expected = agent_cfg.view_reward == ViewReward::Expected;
        let mut weights = if expected {
            let draws: Vec<(&[_], f64)> = scored.iter().map(|s| (&s.1.draws[..], s.4)).collect();
            expected_gain_weights(&draws)
        } else {
            Vec::new()
        }
        .into_iter();
        let batch: Vec<Scored> = scored
            .into_iter()
            .zip(stop_returns)
            .map(|((_, sample, view, _, _), (_, stop))| {
                let view = view.and_then(|_| vi.next().map(|v| v.1));
                let view_weights = weights.next().unwrap_or_default();
                Scored {
                    view: match expected {
                        true => (!view_weights.is_empty()).then_some(1.0),
                        false => view,
                    },
                    stop,
                    sample,
                    view_weights,
                }
            })
            .collect();
        self.apply_gradient(&batch)?;
        self.update += 1;
        Ok(Progress {
            decisions: batch.len(),
            sequences: b,
            rollout_s,
            gradient_s: started.elapsed().as_secs_f64(),
            update: self.update,
            reward: reward / n_av.max(1.0),
            error_mm: error / n_av.max(1.0),
            views: views / n_av.max(1.0),
            val_error_mm: f64::NAN,
            val_views: f64::NAN,
            best_val_score: self.best_val,
        })
    }

    /// Learning rate at the current update.
    fn learning_rate(&self) -> f64 {
        let third = self.cfg.updates().div_ceil(3).max(1);
        self.cfg.learning_rate * 0.5f64.powi((self.update / third).min(2) as i32)
    }

    fn apply_gradient(&mut self, batch: &[Scored]) -> Result<()> {
        if batch.is_empty() {
            return Ok(());
        }
        // Decisions per forward and backward pass: a whole update (5 sequences give
        // about 220) in one, since candle's backward allocates and sums a gradient of
        // every weight (6.9 MB) per pass.
        const CHUNK: usize = 512;
        let n_total = batch.len() as f64;
        let kappa = self.rig.kappa();
        let mut grads: Vec<Option<Tensor>> = vec![None; self.vars.len()];
        let s = self.shape;
        for chunk in batch.chunks(CHUNK) {
            let n = chunk.len();
            let mut feats = Vec::with_capacity(n * s.feature_len());
            let mut vecs = Vec::with_capacity(n * s.vector);
            let mut cols = [const { Vec::new() }; 7];
            for x in chunk {
                feats.extend_from_slice(&x.sample.features);
                vecs.extend_from_slice(&x.sample.vector);
                let vals = [
                    x.sample.azimuth,
                    x.sample.elevation,
                    x.sample.precision[0],
                    x.sample.precision[1],
                    x.view.unwrap_or(0.0) as f32,
                    x.stop as f32,
                    f32::from(u8::from(x.sample.stop)),
                ];
                for (c, v) in cols.iter_mut().zip(vals) {
                    c.push(v);
                }
            }
            let dev = &self.device;
            let col = |i: usize| Tensor::from_slice(&cols[i], (n, 1), dev);
            let f = Tensor::from_vec(feats, (n, s.channels, s.height, s.width), dev)?;
            let v = Tensor::from_vec(vecs, (n, s.vector), dev)?;
            let (log_like_view, p) = if s.candidate > 0 {
                // log softmax(scores) over the cameras that could be chosen, at the chosen
                // one (or, with the expected-gain reward, weighted per camera).
                let m = self.rig.len();
                let mut cands = Vec::with_capacity(n * m * s.candidate);
                let mut mask = Vec::with_capacity(n * m);
                let mut chosen = Vec::with_capacity(n * m);
                for x in chunk {
                    let sample = &x.sample;
                    if sample.candidates.len() != m * s.candidate || sample.allowed.len() != m {
                        bail!("internal: a decision recorded without its candidates");
                    }
                    cands.extend_from_slice(&sample.candidates);
                    mask.extend(
                        sample
                            .allowed
                            .iter()
                            .map(|&a| if a { 0.0f32 } else { -1e9 }),
                    );
                    if x.view_weights.len() == m {
                        chosen.extend_from_slice(&x.view_weights);
                    } else {
                        chosen.extend((0..m).map(|c| f32::from(u8::from(c == sample.chosen))));
                    }
                }
                let cands = Tensor::from_vec(cands, (n, m, s.candidate), dev)?;
                let (scores, p) = self.net.forward_candidates(&f, &v, &cands)?;
                let masked = scores.add(&Tensor::from_vec(mask, (n, m), dev)?)?;
                let log_p = candle_nn::ops::log_softmax(&masked, 1)?;
                let picked = log_p
                    .mul(&Tensor::from_vec(chosen, (n, m), dev)?)?
                    .sum_keepdim(1)?;
                (picked, p)
            } else {
                // The von Mises log-likelihoods, up to constants.
                let (view, p) = self.net.forward(&f, &v)?;
                let mu_a = view.narrow(1, 0, 1)?.affine(std::f64::consts::PI, 0.0)?;
                let mu_e = view.narrow(1, 1, 1)?.affine(kappa, 0.0)?;
                let va = (col(0)? - mu_a)?.cos()?.mul(&col(2)?)?;
                let ve = (col(1)? - mu_e)?.cos()?.mul(&col(3)?)?;
                ((va + ve)?, p)
            };
            let view_term = log_like_view.mul(&col(4)?)?;
            let p = p.clamp(1e-6, 1.0 - 1e-6)?;
            let c = col(6)?;
            let log_like =
                (c.mul(&p.log()?)? + c.affine(-1.0, 1.0)?.mul(&p.affine(-1.0, 1.0)?.log()?)?)?;
            let stop_term = log_like.mul(&col(5)?)?;
            let loss = ((view_term + stop_term)?
                .sum_all()?
                .affine(-1.0 / n_total, 0.0))?;
            let g = loss.backward()?;
            for ((_, var), acc) in self.vars.iter().zip(grads.iter_mut()) {
                // Detached: a gradient must not keep the chunk's graph alive.
                if let Some(gi) = g.get(var.as_tensor()).map(Tensor::detach) {
                    *acc = Some(match acc.take() {
                        Some(a) => (a + gi)?.detach(),
                        None => gi,
                    });
                }
            }
        }
        // Adam (beta 0.9 / 0.999, eps 1e-8).
        let t = (self.update + 1) as i32;
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        let lr = self.learning_rate();
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads[i].take() else { continue };
            let m = ((self.adam_m[i].affine(b1, 0.0))? + g.affine(1.0 - b1, 0.0)?)?;
            let v = ((self.adam_v[i].affine(b2, 0.0))? + g.sqr()?.affine(1.0 - b2, 0.0)?)?;
            let m_hat = m.affine(1.0 / (1.0 - b1.powi(t)), 0.0)?;
            let v_hat = v.affine(1.0 / (1.0 - b2.powi(t)), 0.0)?;
            let delta = m_hat.div(&(v_hat.sqrt()? + eps)?)?.affine(lr, 0.0)?;
            var.set(&(var.as_tensor() - delta)?.detach())?;
            self.adam_m[i] = m.detach();
            self.adam_v[i] = v.detach();
        }
        Ok(())
    }

    /// Writes the current weights with `meta` (plus the agent configuration).
    pub fn save_weights(&self, path: &Path, meta: &HashMap<String, String>) -> Result<()> {
        let mut m = meta.clone();
        m.insert(
            "agent_config".into(),
            serde_json::to_string(&self.cfg.agent)?,
        );
        m.insert("channels".into(), self.shape.channels.to_string());
        self.policy()?
            .save(path, &m)
            .with_context(|| format!("writing {}", path.display()))
    }
}

/// Loads the configuration stored in a weights file's metadata.
pub fn agent_config_of(meta: &HashMap<String, String>, path: &Path) -> Result<AgentConfig> {
    let s = meta.get("agent_config").with_context(|| {
        format!(
            "{}: no `agent_config` in the safetensors metadata",
            path.display()
        )
    })?;
    let cfg: AgentConfig = serde_json::from_str(s)
        .with_context(|| format!("{}: metadata `agent_config` is not valid", path.display()))?;
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("{}: agent_config: {e}", path.display()))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(mode: Mode) -> TrainConfig {
        let mut c = TrainConfig::new(mode);
        c.env.active_views = 2;
        c.batch_sequences = 2;
        c.episodes = 4;
        c.val_sequences = 2;
        c.threads = 2;
        c
    }

    /// Every weight of the trainer's network, in tensor order.
    fn flat(t: &Trainer) -> Vec<f32> {
        t.policy()
            .unwrap()
            .tensors()
            .iter()
            .flat_map(|t| t.2.iter().copied())
            .collect()
    }

    #[test]
    fn training_is_deterministic_for_a_seed_and_changes_the_weights() {
        let run = || {
            let mut t = Trainer::new(tiny(Mode::Single), Rig::panoptic_hd(), None).unwrap();
            let before = t.policy().unwrap();
            t.step().unwrap();
            (before, t.policy().unwrap())
        };
        let (a0, a1) = run();
        let (_, b1) = run();
        let flat = |p: &PolicyNet| -> Vec<f32> {
            p.tensors()
                .iter()
                .flat_map(|t| t.2.iter().copied())
                .collect()
        };
        assert_eq!(flat(&a1), flat(&b1), "same seed, different weights");
        assert_ne!(flat(&a0), flat(&a1), "the update changed nothing");
    }

    #[test]
    fn the_weights_do_not_depend_on_the_thread_count() {
        let run = |threads| {
            let mut c = tiny(Mode::Single);
            c.threads = threads;
            let mut t = Trainer::new(c, Rig::panoptic_hd(), None).unwrap();
            t.step().unwrap();
            flat(&t)
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn a_checkpoint_resumes_where_it_left_off() {
        let dir = std::env::temp_dir().join(format!("ap-train-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ck = dir.join("m.ckpt.safetensors");
        let mut a = Trainer::new(tiny(Mode::Multi), Rig::panoptic_hd(), None).unwrap();
        a.step().unwrap();
        a.save_checkpoint(&ck).unwrap();
        a.step().unwrap();
        let mut b = Trainer::new(tiny(Mode::Multi), Rig::panoptic_hd(), Some(&ck)).unwrap();
        assert_eq!(b.update(), 1);
        b.step().unwrap();
        assert_eq!(flat(&a), flat(&b));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_run_started_from_weights_starts_at_them_and_refuses_another_mode() {
        let dir = std::env::temp_dir().join(format!("ap-init-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.safetensors");
        let mut a = Trainer::new(tiny(Mode::Multi), Rig::panoptic_hd(), None).unwrap();
        a.step().unwrap();
        a.save_weights(&path, &HashMap::new()).unwrap();
        // Another seed's random start, replaced by the file's weights.
        let mut c = tiny(Mode::Multi);
        c.seed = 7;
        let mut b = Trainer::new(c, Rig::panoptic_hd(), None).unwrap();
        assert_ne!(flat(&a), flat(&b));
        b.init_from(&path).unwrap();
        assert_eq!((flat(&a), b.update()), (flat(&b), 0));
        let mut s = Trainer::new(tiny(Mode::Single), Rig::panoptic_hd(), None).unwrap();
        assert!(s.init_from(&path).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_expected_gain_reward_trains_other_scores_and_needs_the_candidate_head() {
        let run = |reward: ViewReward| {
            let mut c = tiny(Mode::Multi);
            c.agent.viewpoint = crate::algo::agent::config::Viewpoint::Candidates;
            c.agent.view_reward = reward;
            let mut t = Trainer::new(c, Rig::panoptic_hd(), None).unwrap();
            t.step().unwrap();
            t.step().unwrap();
            t.policy().unwrap()
        };
        let expected = run(ViewReward::Expected);
        assert_eq!(expected.tensors(), run(ViewReward::Expected).tensors());
        // view.fc2 gets another gradient than from the chosen cameras' end reward.
        assert_ne!(expected.tensors()[6], run(ViewReward::End).tensors()[6]);
        let mut angles = tiny(Mode::Multi);
        angles.agent.view_reward = ViewReward::Expected;
        let err = Trainer::new(angles, Rig::panoptic_hd(), None)
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("candidate"), "{err:#}");
    }

    #[test]
    fn a_candidate_scoring_agent_trains_its_scores_deterministically() {
        let run = || {
            let mut c = tiny(Mode::Multi);
            c.agent.viewpoint = crate::algo::agent::config::Viewpoint::Candidates;
            let mut t = Trainer::new(c, Rig::panoptic_hd(), None).unwrap();
            let before = t.policy().unwrap();
            // Both updates: one batch of four active-views may stop at every first view.
            t.step().unwrap();
            t.step().unwrap();
            (before, t.policy().unwrap())
        };
        let (a0, a1) = run();
        let (_, b1) = run();
        assert_eq!(
            a1.shape().candidate,
            crate::algo::agent::candidates::CANDIDATE_LEN
        );
        assert_eq!(a1.tensors(), b1.tensors(), "same seed, different weights");
        // The per-candidate layer (view.fc2) learns, not only the stop head.
        assert_ne!(a0.tensors()[6], a1.tensors()[6]);
    }

    #[test]
    fn a_views_budget_keeps_only_weights_within_it() {
        let dir = std::env::temp_dir().join(format!("ap-train-budget-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut c = tiny(Mode::Single);
        c.keep_views_at_most = Some(0.5);
        assert!(Trainer::new(c.clone(), Rig::panoptic_hd(), None).is_err());
        // An untrained greedy agent takes at least one view: a budget of 1 view keeps
        // it only if it stops at once, 8 always.
        for (most, kept) in [(8.0, true), (1.0, false)] {
            c.keep_views_at_most = Some(most);
            let mut t = Trainer::new(c.clone(), Rig::panoptic_hd(), None).unwrap();
            let out = dir.join(format!("s-{most}.safetensors"));
            let val = t.validate_and_keep(&out, &HashMap::new()).unwrap();
            let views = val.views;
            assert_eq!(
                val.kept,
                kept && views <= most,
                "budget {most}, views {views}"
            );
            assert_eq!(out.exists(), val.kept);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
