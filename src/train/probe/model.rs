//! The probe's regressor: a small MLP (two ReLU hidden layers, linear output) from the
//! standardised input to the standardised gain, fitted with Adam on the mean squared
//! error (candle). The inputs are standardised with the training set's per-value mean
//! and standard deviation (a constant value maps to 0) and clipped to +-[`CLIP`], so a
//! value rare in training (a canvas cell seldom visited) cannot push the network far
//! outside what it was fitted on; the target is standardised likewise. With a
//! validation set, the weights of the epoch with the lowest validation loss are kept.
//! The initial weights (uniform, +-1/sqrt(fan-in), biases 0) and the batch order come
//! from the seed, so a fit is deterministic.

use super::data::Dataset;
use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::{AdamW, Linear, Module, Optimizer, ParamsAdamW};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;

/// Standardised inputs are clipped to +-this.
pub const CLIP: f32 = 5.0;

/// How the MLP is sized and fitted.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ModelConfig {
    /// Widths of the two hidden layers.
    pub hidden: [usize; 2],
    /// Passes over the training set.
    pub epochs: usize,
    /// Inputs per Adam step.
    pub batch: usize,
    /// Adam's learning rate at the start; it falls linearly to a tenth at the end.
    pub learning_rate: f64,
    /// Decoupled weight decay (AdamW), per step, relative to the learning rate.
    pub weight_decay: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: [128, 64],
            epochs: 8,
            batch: 256,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
        }
    }
}

/// Per-value standardisation: `(x - mean) * scale`.
#[derive(Clone, Debug, PartialEq)]
struct Standardiser {
    mean: Vec<f32>,
    scale: Vec<f32>,
}

impl Standardiser {
    /// From the inputs of `data` (one row per candidate).
    fn of(data: &Dataset) -> Self {
        let d = data.input_len();
        let (mut sum, mut sq) = (vec![0.0f64; d], vec![0.0f64; d]);
        let mut x = vec![0.0; d];
        for i in 0..data.len() {
            data.input(i, &mut x);
            for ((s, q), &v) in sum.iter_mut().zip(&mut sq).zip(&x) {
                *s += f64::from(v);
                *q += f64::from(v) * f64::from(v);
            }
        }
        let n = data.len().max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let scale = sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| {
                let sd = (q / n - m * m).max(0.0).sqrt();
                if sd > 1e-6 { (1.0 / sd) as f32 } else { 0.0 }
            })
            .collect();
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            scale,
        }
    }

    fn apply(&self, x: &mut [f32]) {
        for ((v, m), s) in x.iter_mut().zip(&self.mean).zip(&self.scale) {
            *v = ((*v - m) * s).clamp(-CLIP, CLIP);
        }
    }
}

/// A fitted gain model.
#[derive(Clone, Debug)]
pub struct GainModel {
    inputs: Standardiser,
    gain_mean: f64,
    gain_sd: f64,
    layers: [Linear; 3],
}

/// How a fit went.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct FitLog {
    /// Mean training loss (mean squared error of the standardised gain) per epoch.
    pub train_loss: Vec<f64>,
    /// Validation loss per epoch (empty without a validation set).
    pub validation_loss: Vec<f64>,
    /// The epoch whose weights were kept (1-based).
    pub kept_epoch: usize,
}

/// A uniform(+-1/sqrt(fan_in)) weight matrix and a zero bias, from `rng`.
fn layer(rng: &mut ChaCha8Rng, fan_in: usize, fan_out: usize) -> Result<(Var, Var)> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let w: Vec<f32> = (0..fan_in * fan_out)
        .map(|_| rng.random_range(-bound..bound))
        .collect();
    Ok((
        Var::from_slice(&w, (fan_out, fan_in), &Device::Cpu)?,
        Var::zeros(fan_out, DType::F32, &Device::Cpu)?,
    ))
}

impl GainModel {
    /// Fits a model to `data`, keeping the epoch with the lowest loss on `validation`
    /// (if given and not empty; else the last). `epoch_done` is told each epoch's
    /// number (from 0) as it ends.
    pub fn fit(
        data: &Dataset,
        validation: Option<&Dataset>,
        cfg: &ModelConfig,
        seed: u64,
        epoch_done: &mut dyn FnMut(usize),
    ) -> Result<(Self, FitLog)> {
        if data.is_empty() {
            candle_core::bail!("the probe's training set is empty");
        }
        let d = data.input_len();
        let inputs = Standardiser::of(data);
        let gains = data.gains();
        let n = gains.len() as f64;
        let gain_mean = gains.iter().sum::<f64>() / n;
        let var = gains.iter().map(|g| (g - gain_mean).powi(2)).sum::<f64>() / n;
        let gain_sd = var.sqrt().max(1e-9);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let [h1, h2] = cfg.hidden;
        let (w1, b1) = layer(&mut rng, d, h1)?;
        let (w2, b2) = layer(&mut rng, h1, h2)?;
        let (w3, b3) = layer(&mut rng, h2, 1)?;
        let linear =
            |w: &Var, b: &Var| Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        let vars = [&w1, &b1, &w2, &b2, &w3, &b3].map(|v| v.clone());
        let model = Self {
            layers: [linear(&w1, &b1), linear(&w2, &b2), linear(&w3, &b3)],
            inputs,
            gain_mean,
            gain_sd,
        };
        let params = ParamsAdamW {
            lr: cfg.learning_rate,
            weight_decay: cfg.weight_decay,
            ..ParamsAdamW::default()
        };
        let mut opt = AdamW::new(vec![w1, b1, w2, b2, w3, b3], params)?;
        let batch = cfg.batch.max(1);
        let mut order: Vec<usize> = (0..data.len()).collect();
        let mut x = vec![0.0f32; batch * d];
        let mut y = vec![0.0f32; batch];
        let steps = (cfg.epochs * data.len().div_ceil(batch)).max(1);
        let mut step = 0;
        let validation = validation.filter(|v| !v.is_empty());
        let mut log = FitLog::default();
        let mut best: Option<(f64, Vec<Tensor>)> = None;
        for epoch in 0..cfg.epochs {
            order.shuffle(&mut rng);
            let (mut loss_sum, mut batches) = (0.0, 0);
            for chunk in order.chunks(batch) {
                let b = chunk.len();
                for (r, &i) in chunk.iter().enumerate() {
                    let row = &mut x[r * d..(r + 1) * d];
                    data.input(i, row);
                    model.inputs.apply(row);
                    y[r] = ((gains[i] - gain_mean) / gain_sd) as f32;
                }
                let xt = Tensor::from_slice(&x[..b * d], (b, d), &Device::Cpu)?;
                let yt = Tensor::from_slice(&y[..b], (b, 1), &Device::Cpu)?;
                let loss = candle_nn::loss::mse(&model.forward(&xt)?, &yt)?;
                opt.set_learning_rate(cfg.learning_rate * (1.0 - 0.9 * step as f64 / steps as f64));
                opt.backward_step(&loss)?;
                loss_sum += f64::from(loss.to_scalar::<f32>()?);
                batches += 1;
                step += 1;
            }
            log.train_loss.push(loss_sum / f64::from(batches.max(1)));
            if let Some(v) = validation {
                let loss = model.loss(v)?;
                log.validation_loss.push(loss);
                if best.as_ref().is_none_or(|(b, _)| loss < *b) {
                    let weights = vars
                        .iter()
                        .map(|v| v.as_tensor().copy())
                        .collect::<Result<_>>()?;
                    best = Some((loss, weights));
                    log.kept_epoch = epoch + 1;
                }
            } else {
                log.kept_epoch = epoch + 1;
            }
            epoch_done(epoch);
        }
        if let Some((_, weights)) = best {
            for (var, w) in vars.iter().zip(&weights) {
                var.set(w)?;
            }
        }
        Ok((model, log))
    }

    /// Mean squared error of the standardised gain on `data`.
    fn loss(&self, data: &Dataset) -> Result<f64> {
        let predicted = self.predict(data)?;
        let sum: f64 = data
            .gains()
            .iter()
            .zip(&predicted)
            .map(|(g, p)| ((g - p) / self.gain_sd).powi(2))
            .sum();
        Ok(sum / data.len().max(1) as f64)
    }

    /// The network on standardised inputs `[N, D]`: standardised gains `[N, 1]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let [l1, l2, l3] = &self.layers;
        l3.forward(&l2.forward(&l1.forward(x)?.relu()?)?.relu()?)
    }

    /// Length of the inputs it takes.
    pub fn input_len(&self) -> usize {
        self.inputs.mean.len()
    }

    /// Predicted gains (mm/joint) of `rows` raw inputs laid out one after the other in
    /// `x` (which is standardised in place).
    pub fn predict_rows(&self, x: &mut [f32], rows: usize) -> Result<Vec<f64>> {
        let d = self.input_len();
        if x.len() != rows * d {
            candle_core::bail!("{} values for {rows} inputs of {d}", x.len());
        }
        if rows == 0 {
            return Ok(Vec::new());
        }
        for row in x.chunks_exact_mut(d) {
            self.inputs.apply(row);
        }
        let out = self
            .forward(&Tensor::from_slice(x, (rows, d), &Device::Cpu)?)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Ok(out
            .iter()
            .map(|&v| self.gain_mean + self.gain_sd * f64::from(v))
            .collect())
    }

    /// Predicted gains of every input of `data`, in order.
    pub fn predict(&self, data: &Dataset) -> Result<Vec<f64>> {
        const BLOCK: usize = 2048;
        let d = data.input_len();
        let mut out = Vec::with_capacity(data.len());
        let mut x = vec![0.0f32; BLOCK * d];
        for start in (0..data.len()).step_by(BLOCK) {
            let rows = BLOCK.min(data.len() - start);
            for r in 0..rows {
                data.input(start + r, &mut x[r * d..(r + 1) * d]);
            }
            out.extend(self.predict_rows(&mut x[..rows * d], rows)?);
        }
        Ok(out)
    }
}

/// The coefficient of determination of `predicted` against `truth`: 1 - SS_res / SS_tot
/// about truth's own mean (NaN for fewer than 2 values or a constant truth).
pub fn r_squared(truth: &[f64], predicted: &[f64]) -> f64 {
    let n = truth.len();
    if n < 2 || predicted.len() != n {
        return f64::NAN;
    }
    let mean = truth.iter().sum::<f64>() / n as f64;
    let tot: f64 = truth.iter().map(|t| (t - mean).powi(2)).sum();
    let res: f64 = truth
        .iter()
        .zip(predicted)
        .map(|(t, p)| (t - p).powi(2))
        .sum();
    if tot > 0.0 { 1.0 - res / tot } else { f64::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::SceneKind;
    use crate::train::probe::data::{Candidate, Step};
    use crate::train::probe::inputs::CANDIDATE_LEN;

    /// Random steps and candidates with a gain linear in the input.
    fn synthetic(n_steps: usize, seed: u64) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let step_len = 12;
        let mut d = Dataset {
            step_len,
            ..Dataset::default()
        };
        let w: Vec<f32> = (0..step_len + CANDIDATE_LEN)
            .map(|k| (k as f32 * 0.7).sin() * 10.0)
            .collect();
        for s in 0..n_steps {
            let step: Vec<f32> = (0..step_len).map(|_| rng.random_range(-1.0..1.0)).collect();
            d.step_inputs.extend_from_slice(&step);
            d.steps.push(Step {
                kind: SceneKind::Pose,
                visited: 1,
                error_mm: 100.0,
            });
            for camera in 0..8 {
                let encoding = [(); CANDIDATE_LEN].map(|_| rng.random_range(-1.0f32..1.0));
                let x = step.iter().chain(&encoding);
                let gain = 5.0 + x.zip(&w).map(|(a, b)| a * b).sum::<f32>();
                d.candidates.push(Candidate {
                    step: s,
                    camera,
                    encoding,
                    gain_mm: gain,
                });
            }
        }
        d
    }

    #[test]
    fn the_model_fits_a_synthetic_linear_target() {
        let train = synthetic(400, 1);
        let test = synthetic(100, 2);
        let cfg = ModelConfig {
            epochs: 20,
            batch: 64,
            ..ModelConfig::default()
        };
        let (m, log) = GainModel::fit(&train, None, &cfg, 7, &mut |_| {}).unwrap();
        let losses = &log.train_loss;
        assert_eq!((losses.len(), log.kept_epoch), (20, 20));
        assert!(losses[19] < 0.5 * losses[0], "{losses:?}");
        let r2 = r_squared(&test.gains(), &m.predict(&test).unwrap());
        assert!(r2 > 0.95, "R^2 {r2}");
    }

    #[test]
    fn a_fit_is_deterministic_for_a_seed() {
        let train = synthetic(50, 3);
        let cfg = ModelConfig {
            epochs: 2,
            batch: 32,
            ..ModelConfig::default()
        };
        let fit = |seed| {
            let (m, _) = GainModel::fit(&train, None, &cfg, seed, &mut |_| {}).unwrap();
            m.predict(&train).unwrap()
        };
        assert_eq!(fit(4), fit(4));
        assert_ne!(fit(4), fit(5));
    }

    #[test]
    fn the_epoch_with_the_lowest_validation_loss_is_kept() {
        let train = synthetic(100, 4);
        let validation = synthetic(30, 5);
        let cfg = ModelConfig {
            epochs: 5,
            batch: 32,
            ..ModelConfig::default()
        };
        let mut epochs = 0;
        let (m, log) =
            GainModel::fit(&train, Some(&validation), &cfg, 1, &mut |_| epochs += 1).unwrap();
        assert_eq!((epochs, log.validation_loss.len()), (5, 5));
        let (best, kept) =
            log.validation_loss
                .iter()
                .enumerate()
                .fold(
                    (f64::INFINITY, 0),
                    |b, (e, &l)| if l < b.0 { (l, e + 1) } else { b },
                );
        assert_eq!(log.kept_epoch, kept);
        let now = m.loss(&validation).unwrap();
        assert!((now - best).abs() < 1e-6 * best.max(1.0), "{now} {best}");
    }

    #[test]
    fn standardised_inputs_are_clipped() {
        let d = synthetic(10, 6);
        let s = Standardiser::of(&d);
        let mut x = vec![1e6f32; d.input_len()];
        s.apply(&mut x);
        assert!(x.iter().all(|&v| v == CLIP), "{x:?}");
    }

    #[test]
    fn r_squared_is_one_for_a_perfect_fit_and_zero_for_the_mean() {
        let t = [1.0, 2.0, 3.0, 6.0];
        assert_eq!(r_squared(&t, &t), 1.0);
        assert!(r_squared(&t, &[3.0; 4]).abs() < 1e-12);
        assert!(r_squared(&[2.0; 3], &[1.0, 2.0, 3.0]).is_nan());
    }
}
