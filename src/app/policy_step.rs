//! `active-pose policy-step`: the hand-written forward pass of a weights file on inputs
//! read from `.npy` files, with its outputs and its step time, for either viewpoint
//! head (two angles, or a score per candidate camera). It is the Rust side of
//! `benches/side_by_side`, which runs the same weights and the same bytes through
//! PyTorch, ONNX Runtime and NumPy.

use crate::algo::agent::Mode;
use crate::algo::agent::config::Viewpoint;
use crate::algo::agent::network::{Kernel, PolicyNet, Precision};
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
    /// Candidate cameras' encodings, for weights whose viewpoint head scores candidates
    /// (and only for those): a little-endian f32 `.npy` of shape (N, M, K) or (M, K),
    /// M cameras of K floats each per input (K = 18 for the shipped policies).
    #[arg(long)]
    pub candidates: Option<PathBuf>,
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
    /// The viewpoint head: "angles" or "candidates".
    pub head: Viewpoint,
    /// Candidate head: the cameras scored per input (M) and the floats of each one's
    /// encoding (K); null for the angle head.
    pub candidates: Option<[usize; 2]>,
    /// Bytes of weights one forward pass reads (at `precision`).
    pub weight_bytes: usize,
    /// How the dense weights were stored: "f32" or "f16".
    pub precision: Precision,
    /// FLOPs of the convolutions.
    pub conv_flops: u64,
    /// FLOPs of the dense layers (a candidate head's per-candidate layers counted once).
    pub dense_flops: u64,
    /// The convolution kernel the forward pass ran (see [`PolicyNet::kernel`]).
    pub kernel: &'static str,
    /// Per input: the viewpoint head's outputs (its two tanh outputs, or the M
    /// candidates' scores, the logits of the choice), then P(stop).
    pub outputs: Vec<Vec<f32>>,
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

/// Splits the array of `--field` into contiguous rows, one per input: shape `item` (one
/// input) or `(N, item...)`.
fn rows_of(
    a: &ArrayD<f32>,
    item: &[usize],
    field: &str,
    path: &Path,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let shape = a.shape();
    let batched = shape.len() == item.len() + 1 && &shape[1..] == item;
    if !(batched || shape == item) {
        bail!(
            "{} (--{field}): shape {shape:?}, expected {item:?} or (N, {})",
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
        bail!("{} (--{field}): no inputs", path.display());
    }
    Ok(if len == 0 {
        vec![Vec::new(); if batched { shape[0] } else { 1 }]
    } else {
        flat.chunks_exact(len).map(<[f32]>::to_vec).collect()
    })
}

/// The candidates' encodings of `--candidates`, `k` floats each: (N, M, K) or (M, K),
/// M >= 1. Returns M and one row of `M * k` floats per input.
fn candidate_rows(
    a: &ArrayD<f32>,
    k: usize,
    path: &Path,
) -> anyhow::Result<(usize, Vec<Vec<f32>>)> {
    let shape = a.shape();
    let m = match shape {
        [_, m, kk] | [m, kk] if *kk == k && *m > 0 => *m,
        _ => bail!(
            "{} (--candidates): shape {shape:?}, expected (N, M, {k}) or (M, {k}) with M >= 1: \
             the weights' candidate encoding has {k} floats (the candidate columns of \
             view.fc2.weight)",
            path.display()
        ),
    };
    Ok((m, rows_of(a, &[m, k], "candidates", path)?))
}

/// The inputs read, one row per input in each.
struct Inputs {
    features: Vec<Vec<f32>>,
    vectors: Vec<Vec<f32>>,
    /// Candidate head: the M candidates' encodings of each input.
    candidates: Option<Vec<Vec<f32>>>,
}

/// One forward pass on input `k`, its outputs into `out` (see
/// [`PolicyStepReport::outputs`]).
fn step(net: &mut PolicyNet, inputs: &Inputs, k: usize, out: &mut [f32]) {
    let (f, v) = (&inputs.features[k], &inputs.vectors[k]);
    match &inputs.candidates {
        None => {
            let o = net.forward(f, v).expect("input lengths were checked");
            out.copy_from_slice(&[o.view[0], o.view[1], o.p_stop]);
        }
        Some(c) => {
            let (scores, stop) = out.split_at_mut(out.len() - 1);
            stop[0] = net
                .forward_candidates(f, v, &c[k], scores)
                .expect("input lengths were checked");
        }
    }
}

/// Reads the inputs of `args` for a network of shape `s` and checks they fit it and
/// hold as many inputs each. Returns them and, for a candidate head, M.
fn read_inputs(
    args: &PolicyStepArgs,
    s: &crate::algo::agent::network::NetShape,
) -> anyhow::Result<(Inputs, Option<usize>)> {
    let features = rows_of(
        &read_f32(&args.features)?,
        &[s.channels, s.height, s.width],
        "features",
        &args.features,
    )?;
    let vectors = rows_of(
        &read_f32(&args.vector)?,
        &[s.vector],
        "vector",
        &args.vector,
    )?;
    let mut counts = vec![
        (&args.features, features.len()),
        (&args.vector, vectors.len()),
    ];
    let (m, candidates) = match (&args.candidates, s.candidate) {
        (None, 0) => (None, None),
        (Some(path), 0) => bail!(
            "{} (--candidates): {} has the angle head (agent_config viewpoint = angles), \
             which takes no candidate encodings",
            path.display(),
            args.weights.display()
        ),
        (None, k) => bail!(
            "{} scores candidate cameras (agent_config viewpoint = candidates): give their \
             encodings with --candidates FILE, a .npy of shape (N, M, {k}) or (M, {k})",
            args.weights.display()
        ),
        (Some(path), k) => {
            let (m, rows) = candidate_rows(&read_f32(path)?, k, path)?;
            counts.push((path, rows.len()));
            (Some(m), Some(rows))
        }
    };
    if let Some((path, n)) = counts.iter().find(|(_, n)| *n != features.len()) {
        bail!(
            "{} holds {} inputs, {} holds {n}",
            args.features.display(),
            features.len(),
            path.display()
        );
    }
    let inputs = Inputs {
        features,
        vectors,
        candidates,
    };
    Ok((inputs, m))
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
    let (inputs, m) = read_inputs(args, &s)?;
    let n = inputs.features.len();
    let width = m.map_or(3, |m| m + 1);
    let outputs: Vec<Vec<f32>> = (0..n)
        .map(|k| {
            let mut out = vec![0.0; width];
            step(&mut net, &inputs, k, &mut out);
            out
        })
        .collect();
    let mut out = vec![0.0; width];
    for i in 0..args.warmup {
        step(&mut net, &inputs, i as usize % n, &mut out);
        black_box(&mut out);
    }
    let mut samples = Vec::with_capacity(args.iterations as usize);
    for i in 0..args.iterations {
        let k = i as usize % n;
        let t0 = crate::platform::clock::monotonic_ns();
        step(&mut net, &inputs, black_box(k), &mut out);
        black_box(&mut out);
        samples.push(crate::platform::clock::monotonic_ns().saturating_sub(t0));
    }
    let report = PolicyStepReport {
        weights: args.weights.clone(),
        mode: args.mode,
        shape: [s.channels, s.height, s.width, s.vector],
        head: cfg.viewpoint,
        candidates: m.map(|m| [m, s.candidate]),
        weight_bytes: s.weight_bytes_at(args.precision),
        precision: args.precision,
        conv_flops: s.conv_flops(),
        dense_flops: s.dense_flops(),
        kernel: net.kernel().name(),
        outputs,
        time: TimeStats::of(&mut samples.clone()),
        samples_ns: samples,
    };
    print_report(&report, n);
    if let Some(path) = &args.json {
        crate::app::outputs::write_json(path, &report)?;
    }
    Ok(())
}

/// Prints the report's summary line and the outputs of the first four inputs (a
/// candidate head's first six scores and its best one).
fn print_report(r: &PolicyStepReport, n: usize) {
    let t = &r.time;
    let [c, h, w, v] = r.shape;
    let candidates = r
        .candidates
        .map_or(String::new(), |[m, k]| format!(", {m} candidates x {k}"));
    println!(
        "{} ({}-mode, {c} x {h} x {w} + {v}{candidates}), kernel {}, {} weights: {n} inputs, {} steps: median {:.1} us, p10 {:.1} us, min {:.1} us",
        r.weights.display(),
        r.mode.letter(),
        r.kernel,
        r.precision.name(),
        t.count,
        t.median_ns / 1e3,
        t.p10_ns / 1e3,
        t.min_ns / 1e3
    );
    for (k, o) in r.outputs.iter().enumerate().take(4) {
        let (head, p_stop) = o.split_at(o.len() - 1);
        let mut values = head
            .iter()
            .take(6)
            .map(|x| format!("{x:+.7}"))
            .collect::<Vec<_>>()
            .join(", ");
        let name = match head.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            Some((best, score)) if r.candidates.is_some() => {
                if head.len() > 6 {
                    values.push_str(", ...");
                }
                format!("best {best} ({score:+.7}), scores")
            }
            _ => "view".to_string(),
        };
        println!("input {k}: {name} [{values}], p_stop {:.7}", p_stop[0]);
    }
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
        let rows = rows_of(&a, &[3], "vector", p).unwrap();
        assert_eq!(rows, vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
        let one = ArrayD::from_shape_vec(IxDyn(&[3]), vec![1.0, 2.0, 3.0]).unwrap();
        assert_eq!(rows_of(&one, &[3], "vector", p).unwrap().len(), 1);
        let e = rows_of(&a, &[2], "vector", p).unwrap_err().to_string();
        assert!(
            e.contains("x.npy") && e.contains("--vector") && e.contains("[2, 3]"),
            "{e}"
        );
    }

    #[test]
    fn candidate_rows_take_any_count_of_candidates_of_the_weights_length() {
        let p = Path::new("c.npy");
        let values: Vec<f32> = (0..12).map(|v| v as f32).collect();
        let batched = ArrayD::from_shape_vec(IxDyn(&[2, 2, 3]), values.clone()).unwrap();
        let (m, rows) = candidate_rows(&batched, 3, p).unwrap();
        assert_eq!((m, rows.len()), (2, 2));
        assert_eq!(rows[1], values[6..].to_vec());
        let one = ArrayD::from_shape_vec(IxDyn(&[4, 3]), values).unwrap();
        let (m, rows) = candidate_rows(&one, 3, p).unwrap();
        assert_eq!((m, rows.len(), rows[0].len()), (4, 1, 12));
        for (a, k) in [(&batched, 4), (&one, 4)] {
            let e = candidate_rows(a, k, p).unwrap_err().to_string();
            assert!(
                e.contains("c.npy") && e.contains("--candidates") && e.contains("(M, 4)"),
                "{e}"
            );
        }
        let empty = ArrayD::from_shape_vec(IxDyn(&[2, 0, 3]), vec![]).unwrap();
        assert!(candidate_rows(&empty, 3, p).is_err());
    }
}
