//! The policy network in candle, for training with autodiff: the same architecture,
//! tensor names and initial weights as [`PolicyNet`], batched.
//!
//! Both convolutions are custom candle ops (`Conv3x3`) built on the hand-written kernel
//! of [`PolicyNet`]: with candle 0.11's CPU `conv2d` (and the `conv_transpose2d` of its
//! backward pass) a forward + backward of 256 S-shaped states took about 6 s on two
//! cores, against about 0.6 s with these ops. The feature map gets no gradient (it is
//! data, never trained). The ops split the batch over the current rayon pool (the
//! trainer's, of `--threads` threads) in fixed blocks of samples, so results do not
//! depend on the thread count. CPU only.
//!
//! conv1's bias, ReLU and ceil-mode max-pooling are one custom op (`BiasReluPool`) with
//! the gradient candle's own operations would give. candle's `max_pool2d` is not used:
//! its backward pass scales the gradient of a window's unique maximum by 1/4.

mod conv;
mod pool;

use crate::algo::agent::network::{NetShape, PolicyNet, TENSOR_NAMES};
use candle_core::{Device, Error, Result, Tensor, Var, bail};
use candle_nn::{Linear, Module, VarMap};
use conv::Conv3x3;
use pool::BiasReluPool;

/// The trainable policy network; its variables live in the [`VarMap`] given to
/// [`TrainNet::new`] under the names of [`TENSOR_NAMES`].
pub struct TrainNet {
    shape: NetShape,
    /// The variables, in [`TENSOR_NAMES`] order.
    vars: Vec<Var>,
    conv1: ConvLayer,
    conv2: ConvLayer,
    /// Viewpoint head: FC1, FC2, FC3 (angles; or context, per-candidate layer, score).
    view: [Linear; 3],
    /// Stop head: FC1, FC2, FC3.
    stop: [Linear; 3],
}

impl TrainNet {
    /// Creates the 16 variables in `varmap`, initialised exactly like
    /// [`PolicyNet::xavier`] with the same `seed` (deterministic, not candle's RNG).
    /// Fails if `shape` is invalid or `varmap` already holds one of the names.
    pub fn new(varmap: &VarMap, shape: NetShape, seed: u64, device: &Device) -> Result<TrainNet> {
        shape.validate().map_err(Error::wrap)?;
        let init = PolicyNet::xavier(shape, seed);
        let mut map = varmap
            .data()
            .lock()
            .map_err(|_| Error::msg("the VarMap lock is poisoned"))?;
        if let Some(name) = TENSOR_NAMES.iter().find(|n| map.contains_key(**n)) {
            bail!("the VarMap already holds a variable named {name}");
        }
        let mut vars = Vec::with_capacity(TENSOR_NAMES.len());
        for (name, dims, values) in init.tensors() {
            let var = Var::from_slice(values, dims, device)?;
            map.insert(name.to_string(), var.clone());
            vars.push(var);
        }
        let t = |k: usize| vars[k].as_tensor().clone();
        let conv = |k: usize, input_grad| ConvLayer {
            weight: t(k),
            bias: t(k + 1),
            op: Conv3x3 { input_grad },
        };
        let linear = |k: usize| Linear::new(t(k), Some(t(k + 1)));
        Ok(TrainNet {
            shape,
            conv1: conv(0, false),
            conv2: conv(2, true),
            view: [linear(4), linear(6), linear(8)],
            stop: [linear(10), linear(12), linear(14)],
            vars,
        })
    }

    /// The input sizes of the network.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// Batched forward pass: `features` is `[N, C, H, W]`, `vector` is `[N, V]` (f32, on
    /// the CPU). Returns the viewpoint tanh outputs `[N, 2]` and the stop probabilities
    /// `[N, 1]`. For a network with the angle head.
    pub fn forward(&self, features: &Tensor, vector: &Tensor) -> Result<(Tensor, Tensor)> {
        if self.shape.candidate > 0 {
            bail!("this network scores candidate cameras: use forward_candidates");
        }
        let x = self.trunk(features, vector)?;
        let [v1, v2, v3] = &self.view;
        let view = v3
            .forward(&v2.forward(&v1.forward(&x)?.tanh()?)?.tanh()?)?
            .tanh()?;
        Ok((view, self.stop_head(&x)?))
    }

    /// Batched forward pass of a network with the candidate-scoring head: `features`
    /// and `vector` as for [`Self::forward`], `candidates` `[N, M, K]` (M candidates of
    /// K floats per state). Returns the scores `[N, M]` and the stop probabilities
    /// `[N, 1]`.
    pub fn forward_candidates(
        &self,
        features: &Tensor,
        vector: &Tensor,
        candidates: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let k = self.shape.candidate;
        if k == 0 {
            bail!("this network outputs angles: use forward");
        }
        let x = self.trunk(features, vector)?;
        let (n, m, kc) = candidates.dims3()?;
        if n != x.dim(0)? || kc != k {
            bail!(
                "candidates have shape {:?}, the network expects [{}, M, {k}]",
                candidates.dims(),
                x.dim(0)?
            );
        }
        let [c1, c2, c3] = &self.view;
        let context = c1.forward(&x)?.tanh()?;
        let width = context.dim(1)?;
        // view.fc2 on [context; candidate], as its context columns on the context (once
        // per state, with the bias) plus its candidate columns on each candidate.
        let w = c2.weight();
        let on_context = context.matmul(&w.narrow(1, 0, width)?.t()?)?;
        let on_context = match c2.bias() {
            Some(b) => on_context.broadcast_add(b)?,
            None => on_context,
        };
        let on_candidate = candidates
            .reshape((n * m, k))?
            .matmul(&w.narrow(1, width, k)?.t()?)?
            .reshape((n, m, ()))?;
        let hidden = on_candidate
            .broadcast_add(&on_context.unsqueeze(1)?)?
            .tanh()?;
        let scores = c3.forward(&hidden.reshape((n * m, ()))?)?.reshape((n, m))?;
        Ok((scores, self.stop_head(&x)?))
    }

    /// The stop head on the FC input `x`: P(stop), `[N, 1]`.
    fn stop_head(&self, x: &Tensor) -> Result<Tensor> {
        let [s1, s2, s3] = &self.stop;
        let logit = s3.forward(&s2.forward(&s1.forward(x)?.tanh()?)?.tanh()?)?;
        candle_nn::ops::sigmoid(&logit)
    }

    /// The convolutions and the vector: the FC input `[N, conv_out + V]`.
    fn trunk(&self, features: &Tensor, vector: &Tensor) -> Result<Tensor> {
        let s = self.shape;
        let (n, c, h, w) = features.dims4()?;
        if (c, h, w) != (s.channels, s.height, s.width) {
            bail!(
                "features have shape {:?}, the network expects [N, {}, {}, {}]",
                features.dims(),
                s.channels,
                s.height,
                s.width
            );
        }
        if vector.dims() != [n, s.vector] {
            bail!(
                "vector has shape {:?}, the network expects [{n}, {}]",
                vector.dims(),
                s.vector
            );
        }
        let x = features
            .contiguous()?
            .apply_op2(&self.conv1.weight, self.conv1.op)?
            .apply_op2(&self.conv1.bias, BiasReluPool)?;
        let x = self.conv2.forward(&x)?.relu()?.flatten_from(1)?;
        if s.vector == 0 {
            Ok(x)
        } else {
            Tensor::cat(&[&x, vector], 1)
        }
    }

    /// The current weights as an inference network. Fails (naming the tensor and the
    /// index) if a weight is NaN or infinite.
    pub fn to_policy(&self) -> Result<PolicyNet> {
        let data = self
            .vars
            .iter()
            .map(|v| Ok((v.dims().to_vec(), v.flatten_all()?.to_vec1::<f32>()?)))
            .collect::<Result<Vec<_>>>()?;
        let tensors: Vec<(&str, Vec<usize>, &[f32])> = TENSOR_NAMES
            .iter()
            .zip(&data)
            .map(|(name, (dims, values))| (*name, dims.clone(), values.as_slice()))
            .collect();
        PolicyNet::from_tensors(&self.shape, &tensors).map_err(Error::wrap)
    }

    /// Sets the variables to the weights of `net` (e.g. loaded with
    /// [`PolicyNet::load`] to resume training), which must have the same shape.
    pub fn load_from(&self, net: &PolicyNet) -> Result<()> {
        if net.shape() != self.shape {
            bail!(
                "cannot load weights for a network of shape ({}) into one of shape ({})",
                net.shape(),
                self.shape
            );
        }
        for (var, (_, dims, values)) in self.vars.iter().zip(net.tensors()) {
            var.set(&Tensor::from_slice(values, dims, var.device())?)?;
        }
        Ok(())
    }
}

/// A 3x3 convolution layer (stride 1, no padding) with bias.
struct ConvLayer {
    /// `[F, C, 3, 3]`.
    weight: Tensor,
    /// `[F]`.
    bias: Tensor,
    op: Conv3x3,
}

impl ConvLayer {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?
            .apply_op2(&self.weight, self.op)?
            .broadcast_add(&self.bias.reshape((1, (), 1, 1))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const S_SHAPE: NetShape = NetShape {
        channels: 128,
        height: 23,
        width: 34,
        vector: 362,
        candidate: 0,
    };

    /// All values of a tensor, flattened.
    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// A network with Xavier weights and random (non-zero) biases.
    fn random_policy(shape: NetShape, seed: u64) -> PolicyNet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xb1a5);
        let base = PolicyNet::xavier(shape, seed);
        let owned: Vec<(&str, Vec<usize>, Vec<f32>)> = base
            .tensors()
            .into_iter()
            .map(|(n, s, d)| {
                let d = if s.len() == 1 {
                    d.iter().map(|_| rng.random_range(-0.3f32..0.3)).collect()
                } else {
                    d.to_vec()
                };
                (n, s, d)
            })
            .collect();
        let views: Vec<_> = owned
            .iter()
            .map(|(n, s, d)| (*n, s.clone(), d.as_slice()))
            .collect();
        PolicyNet::from_tensors(&shape, &views).unwrap()
    }

    /// A batch of `n` states: features in [0, 1] with about 25 % zeros, vector in
    /// [-1, 1].
    fn batch(shape: &NetShape, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let f = (0..n * shape.feature_len())
            .map(|_| rng.random_range(-0.33f32..1.0).max(0.0))
            .collect();
        let v = (0..n * shape.vector)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        (f, v)
    }

    /// Largest absolute difference between candle (batched) and the hand-written
    /// forward (one by one).
    fn max_diff(train: &TrainNet, net: &mut PolicyNet, seed: u64) -> f32 {
        let shape = net.shape();
        let n = 3;
        let (f, v) = batch(&shape, n, seed);
        let dev = Device::Cpu;
        let ft = Tensor::from_slice(&f, (n, shape.channels, shape.height, shape.width), &dev);
        let vt = Tensor::from_slice(&v, (n, shape.vector), &dev).unwrap();
        let (view, stop) = train.forward(&ft.unwrap(), &vt).unwrap();
        let view = view.to_vec2::<f32>().unwrap();
        let stop = stop.to_vec2::<f32>().unwrap();
        let mut worst = 0.0f32;
        for i in 0..n {
            let fi = &f[i * shape.feature_len()..(i + 1) * shape.feature_len()];
            let vi = &v[i * shape.vector..(i + 1) * shape.vector];
            let out = net.forward(fi, vi).unwrap();
            worst = worst
                .max((out.view[0] - view[i][0]).abs())
                .max((out.view[1] - view[i][1]).abs())
                .max((out.p_stop - stop[i][0]).abs());
        }
        worst
    }

    #[test]
    fn same_init_as_policy_net() {
        let shape = NetShape {
            channels: 3,
            height: 9,
            width: 10,
            vector: 5,
            candidate: 0,
        };
        let varmap = VarMap::new();
        let train = TrainNet::new(&varmap, shape, 11, &Device::Cpu).unwrap();
        let a = train.to_policy().unwrap();
        let b = PolicyNet::xavier(shape, 11);
        assert_eq!(a.tensors(), b.tensors());
        let names = varmap.data().lock().unwrap().len();
        assert_eq!(names, TENSOR_NAMES.len());
        assert!(TrainNet::new(&varmap, shape, 11, &Device::Cpu).is_err());
    }

    #[test]
    fn candle_matches_hand_written_forward() {
        let shapes = [
            S_SHAPE,
            NetShape {
                channels: 5,
                height: 10,
                width: 11,
                vector: 7,
                candidate: 0,
            },
            NetShape {
                channels: 2,
                height: 8,
                width: 9,
                vector: 0,
                candidate: 0,
            },
        ];
        for (k, shape) in shapes.into_iter().enumerate() {
            for seed in [1, 2] {
                let seed = seed + 10 * k as u64;
                let mut net = random_policy(shape, seed);
                let train = TrainNet::new(&VarMap::new(), shape, 0, &Device::Cpu).unwrap();
                train.load_from(&net).unwrap();
                let d = max_diff(&train, &mut net, seed + 100);
                assert!(d < 1e-5, "{shape}, seed {seed}: {d}");
            }
        }
    }

    #[test]
    fn candle_matches_after_safetensors_round_trip() {
        let train = TrainNet::new(&VarMap::new(), S_SHAPE, 4, &Device::Cpu).unwrap();
        train.load_from(&random_policy(S_SHAPE, 4)).unwrap();
        let path = std::env::temp_dir().join(format!(
            "active-pose-{}-train-roundtrip.safetensors",
            std::process::id()
        ));
        train
            .to_policy()
            .unwrap()
            .save(&path, &Default::default())
            .unwrap();
        let (mut net, _) = PolicyNet::load(&path, &S_SHAPE).unwrap();
        std::fs::remove_file(&path).unwrap();
        let d = max_diff(&train, &mut net, 5);
        assert!(d < 1e-5, "{d}");
        let fresh = TrainNet::new(&VarMap::new(), S_SHAPE, 9, &Device::Cpu).unwrap();
        fresh.load_from(&net).unwrap();
        assert_eq!(fresh.to_policy().unwrap().tensors(), net.tensors());
        let wrong = PolicyNet::xavier(
            NetShape {
                vector: 3,
                ..S_SHAPE
            },
            1,
        );
        assert!(fresh.load_from(&wrong).is_err());
    }

    #[test]
    fn gradient_reaches_every_variable() {
        let varmap = VarMap::new();
        let train = TrainNet::new(&varmap, S_SHAPE, 3, &Device::Cpu).unwrap();
        train.load_from(&random_policy(S_SHAPE, 3)).unwrap();
        let n = 2;
        let (f, v) = batch(&S_SHAPE, n, 8);
        let dev = Device::Cpu;
        let ft = Tensor::from_slice(&f, (n, 128, 23, 34), &dev).unwrap();
        let vt = Tensor::from_slice(&v, (n, 362), &dev).unwrap();
        let (view, stop) = train.forward(&ft, &vt).unwrap();
        let loss = (view.sum_all().unwrap() + stop.sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in TENSOR_NAMES.iter().zip(&train.vars) {
            let g = values(grads.get(var).expect("every variable has a gradient"));
            assert!(g.iter().all(|x| x.is_finite()), "{name}");
            assert!(g.iter().any(|&x| x != 0.0), "{name}: zero gradient");
        }
        assert!(train.forward(&vt, &vt).is_err());
    }

    #[test]
    fn candle_candidate_head_matches_the_hand_written_one_and_trains_every_variable() {
        let shape = NetShape {
            candidate: 7,
            ..S_SHAPE
        };
        let mut net = random_policy(shape, 6);
        let train = TrainNet::new(&VarMap::new(), shape, 0, &Device::Cpu).unwrap();
        train.load_from(&net).unwrap();
        let (n, m) = (2, 5);
        let (f, v) = batch(&shape, n, 12);
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let c: Vec<f32> = (0..n * m * 7)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let dev = Device::Cpu;
        let ft = Tensor::from_slice(&f, (n, 128, 23, 34), &dev).unwrap();
        let vt = Tensor::from_slice(&v, (n, 362), &dev).unwrap();
        let ct = Tensor::from_slice(&c, (n, m, 7), &dev).unwrap();
        let (scores, stop) = train.forward_candidates(&ft, &vt, &ct).unwrap();
        let scores_v = scores.to_vec2::<f32>().unwrap();
        let stop_v = stop.to_vec2::<f32>().unwrap();
        for i in 0..n {
            let mut out = vec![0.0f32; m];
            let p = net
                .forward_candidates(
                    &f[i * shape.feature_len()..(i + 1) * shape.feature_len()],
                    &v[i * 362..(i + 1) * 362],
                    &c[i * m * 7..(i + 1) * m * 7],
                    &mut out,
                )
                .unwrap();
            for (a, b) in out.iter().zip(&scores_v[i]) {
                assert!((a - b).abs() < 1e-5, "{out:?} vs {:?}", scores_v[i]);
            }
            assert!((p - stop_v[i][0]).abs() < 1e-5);
        }
        assert!(train.forward(&ft, &vt).is_err());
        let loss = (scores.sum_all().unwrap() + stop.sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in TENSOR_NAMES.iter().zip(&train.vars) {
            let g = values(grads.get(var).expect("every variable has a gradient"));
            assert!(g.iter().any(|&x| x != 0.0), "{name}: zero gradient");
        }
    }
}
