//! `active-pose policy-step`: the hand-written forward pass of a weights file on inputs
//! read from `.npy` files, with its outputs and its step time. It is the Rust side of
//! `benches/side_by_side`, which runs the same weights and the same bytes through
//! PyTorch, ONNX Runtime and NumPy.

use crate::algo::agent::Mode;
use crate::algo::agent::network::{Kernel, NetOutput, PolicyNet, Precision};
use anyhow::{Context, bail};
use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use std::hint::black_box;
use std::path::{Path, PathBuf};

/// Arguments of `policy-step`.
#[derive(Debug, clap::Args)]
pub struct PolicyStepArgs {
    /// Pose-DRL weights (safetensors, as `train` writes them).
    #[arg(long)]
    pub weights: PathBuf,
    /// The mode the weights must have been trained for (checked against their
    /// metadata).
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// Feature maps: a little-endian f32 `.npy` of shape (N, C, H, W) or (C, H, W).
    #[arg(long)]
    pub features: PathBuf,
    /// Vector inputs: a little-endian f32 `.npy` of shape (N, V) or (V).
    #[arg(long)]
    pub vector: PathBuf,
    /// Timed forward passes (they cycle through the N inputs).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
    pub iterations: u64,
    /// Untimed forward passes before timing.
    #[arg(long, default_value_t = 50)]
    pub warmup: u64,
    /// The forward pass's kernel (the fastest this CPU runs by default).
    #[arg(long, value_enum)]
    pub kernel: Option<Kernel>,
    /// How the network stores its dense weights (f16: rounded at load time, widened in
    /// the dense layers).
    #[arg(long, value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
    /// Write the outputs and timings as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Step-time statistics of repeated calls, in ns.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct TimeStats {
    /// Timed calls.
    pub count: usize,
    /// Median.
    pub median_ns: f64,
    /// 10th percentile.
    pub p10_ns: f64,
    /// 90th percentile.
    pub p90_ns: f64,
    /// Fastest call.
    pub min_ns: f64,
    /// Mean.
    pub mean_ns: f64,
}

impl TimeStats {
    /// Statistics of `samples_ns` (nearest-rank percentiles); all zero when empty.
    pub fn of(samples_ns: &mut [u64]) -> TimeStats {
        samples_ns.sort_unstable();
        let n = samples_ns.len();
        if n == 0 {
            return TimeStats {
                count: 0,
                median_ns: 0.0,
                p10_ns: 0.0,
                p90_ns: 0.0,
                min_ns: 0.0,
                mean_ns: 0.0,
            };
        }
        let q = |p: f64| samples_ns[((p * n as f64).ceil() as usize).clamp(1, n) - 1] as f64;
        let median = if n % 2 == 1 {
            samples_ns[n / 2] as f64
        } else {
            (samples_ns[n / 2 - 1] + samples_ns[n / 2]) as f64 / 2.0
        };
        TimeStats {
            count: n,
            median_ns: median,
            p10_ns: q(0.1),
            p90_ns: q(0.9),
            min_ns: samples_ns[0] as f64,
            mean_ns: samples_ns.iter().sum::<u64>() as f64 / n as f64,
        }
    }
}

/// The `policy-step` report.
#[derive(Debug, serde::Serialize)]
pub struct PolicyStepReport {
    /// The weights file.
    pub weights: PathBuf,
    /// "s" or "m".
    pub mode: Mode,
    /// Feature map channels, height, width and vector length.
    pub shape: [usize; 4],
    /// Bytes of weights one forward pass reads (at `precision`).
    pub weight_bytes: usize,
    /// How the dense weights were stored: "f32" or "f16".
    pub precision: Precision,
    /// FLOPs of the convolutions.
    pub conv_flops: u64,
    /// FLOPs of the dense layers.
    pub dense_flops: u64,
    /// The convolution kernel the forward pass ran (see [`PolicyNet::kernel`]).
    pub kernel: &'static str,
    /// Per input: the viewpoint head's two tanh outputs and P(stop).
    pub outputs: Vec<[f32; 3]>,
    /// Step time of one forward pass (this thread, monotonic clock).
    pub time: TimeStats,
    /// Every timed step, ns, in the order they ran.
    pub samples_ns: Vec<u64>,
}

/// Reads an f32 `.npy` file into an n-dimensional array.
fn read_f32(path: &Path) -> anyhow::Result<ArrayD<f32>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    ArrayD::<f32>::read_npy(std::io::BufReader::new(file))
        .map_err(|e| anyhow::anyhow!("{}: not a little-endian f32 .npy: {e}", path.display()))
}

/// Splits an array into `rows` contiguous rows of `len` floats each: shape `item` (one
/// row) or `(N, item...)`.
fn rows_of(a: &ArrayD<f32>, item: &[usize], path: &Path) -> anyhow::Result<Vec<Vec<f32>>> {
    let shape = a.shape();
    let batched = shape.len() == item.len() + 1 && &shape[1..] == item;
    if !(batched || shape == item) {
        bail!(
            "{}: shape {shape:?}, expected {item:?} or (N, {})",
            path.display(),
            item.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let len: usize = item.iter().product();
    let flat: Vec<f32> = a.iter().copied().collect();
    if flat.is_empty() && len > 0 {
        bail!("{}: no inputs", path.display());
    }
    Ok(if len == 0 {
        vec![Vec::new(); if batched { shape[0] } else { 1 }]
    } else {
        flat.chunks_exact(len).map(<[f32]>::to_vec).collect()
    })
}

/// Runs `policy-step`.
pub fn run(args: &PolicyStepArgs) -> anyhow::Result<()> {
    let (mut net, cfg) = super::policy_file::load_net(&args.weights, args.precision)?;
    if cfg.mode != args.mode {
        bail!(
            "{} is a {}-mode policy, --mode asks for {}",
            args.weights.display(),
            cfg.mode.letter(),
            args.mode.letter()
        );
    }
    if let Some(k) = args.kernel
        && !net.set_kernel(k)
    {
        bail!("this CPU cannot run the {} kernel", k.name());
    }
    let s = net.shape();
    if s.candidate > 0 {
        bail!(
            "{} scores candidate cameras (agent_config viewpoint = candidates): policy-step \
             runs policies with the angle head only, whose inputs are the feature map and \
             the vector",
            args.weights.display()
        );
    }
    let features = rows_of(
        &read_f32(&args.features)?,
        &[s.channels, s.height, s.width],
        &args.features,
    )?;
    let vectors = rows_of(&read_f32(&args.vector)?, &[s.vector], &args.vector)?;
    if features.len() != vectors.len() {
        bail!(
            "{} holds {} inputs, {} holds {}",
            args.features.display(),
            features.len(),
            args.vector.display(),
            vectors.len()
        );
    }
    let step = |net: &mut PolicyNet, k: usize| -> NetOutput {
        net.forward(&features[k], &vectors[k])
            .expect("input lengths were checked")
    };
    let outputs: Vec<[f32; 3]> = (0..features.len())
        .map(|k| {
            let o = step(&mut net, k);
            [o.view[0], o.view[1], o.p_stop]
        })
        .collect();
    let n = features.len();
    for i in 0..args.warmup {
        black_box(step(&mut net, i as usize % n));
    }
    let mut samples = Vec::with_capacity(args.iterations as usize);
    for i in 0..args.iterations {
        let k = i as usize % n;
        let t0 = crate::platform::clock::monotonic_ns();
        black_box(step(&mut net, black_box(k)));
        samples.push(crate::platform::clock::monotonic_ns().saturating_sub(t0));
    }
    let report = PolicyStepReport {
        weights: args.weights.clone(),
        mode: args.mode,
        shape: [s.channels, s.height, s.width, s.vector],
        weight_bytes: s.weight_bytes_at(args.precision),
        precision: args.precision,
        conv_flops: s.conv_flops(),
        dense_flops: s.dense_flops(),
        kernel: net.kernel().name(),
        outputs,
        time: TimeStats::of(&mut samples.clone()),
        samples_ns: samples,
    };
    let t = &report.time;
    println!(
        "{} ({}-mode, {} x {} x {} + {}), kernel {}, {} weights: {} inputs, {} steps: median {:.1} us, p10 {:.1} us, min {:.1} us",
        args.weights.display(),
        args.mode.letter(),
        s.channels,
        s.height,
        s.width,
        s.vector,
        report.kernel,
        args.precision.name(),
        n,
        t.count,
        t.median_ns / 1e3,
        t.p10_ns / 1e3,
        t.min_ns / 1e3
    );
    for (k, o) in report.outputs.iter().enumerate().take(4) {
        println!(
            "input {k}: view [{:+.7}, {:+.7}], p_stop {:.7}",
            o[0], o[1], o[2]
        );
    }
    if let Some(path) = &args.json {
        crate::app::outputs::write_json(path, &report)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::IxDyn;

    #[test]
    fn time_stats_percentiles() {
        let mut v: Vec<u64> = (1..=10).rev().collect();
        let t = TimeStats::of(&mut v);
        assert_eq!(t.count, 10);
        assert_eq!(t.min_ns, 1.0);
        assert_eq!(t.p10_ns, 1.0);
        assert_eq!(t.median_ns, 5.5);
        assert_eq!(t.p90_ns, 9.0);
        assert_eq!(t.mean_ns, 5.5);
        assert_eq!(TimeStats::of(&mut []).count, 0);
    }

    #[test]
    fn rows_of_batched_and_single() {
        let p = Path::new("x.npy");
        let a = ArrayD::from_shape_vec(IxDyn(&[2, 3]), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let rows = rows_of(&a, &[3], p).unwrap();
        assert_eq!(rows, vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
        let one = ArrayD::from_shape_vec(IxDyn(&[3]), vec![1.0, 2.0, 3.0]).unwrap();
        assert_eq!(rows_of(&one, &[3], p).unwrap().len(), 1);
        let e = rows_of(&a, &[2], p).unwrap_err().to_string();
        assert!(e.contains("x.npy") && e.contains("[2, 3]"), "{e}");
    }
}
