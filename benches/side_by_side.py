#!/usr/bin/env python3
"""Side by side, in one run: the Pose-DRL policy network with the same safetensors
weights (S and M, each with the angle head and with the candidate-scoring head) and
the same input bytes in our hand-written Rust forward pass (`active-pose
policy-step`), PyTorch (eager, and torch.compile where it works), ONNX Runtime and
NumPy, all on one thread, batch 1; then the machine bound of the network (`active-pose
machine`: read bandwidth and FMA peak of one core) and a raw iceoryx2 ping-pong beside
our observation path.

The angle head outputs two tanh values and P(stop) per input; the candidate head one
score (a logit) per candidate camera, scored from the step's context and the
candidate's encoding (an extra input of shape (M, K) per step, M = 31 rig cameras),
and P(stop).

Run it through `benches/side_by_side`, which makes the venv and builds the binary.
Outputs are compared with ours (max abs difference, pass at 1e-5); step times are
per call on one thread (median, p10, min), pooled over rounds that alternate the
engines, so a slow spell of a shared machine hits all of them.

Each policy runs twice: with the file's f32 weights, and with its dense layers' weight
matrices rounded to f16 (ours: `policy-step --precision f16`; the other engines: the
same f16 values widened back to f32, which is how one deploys f16 weights on a CPU), so
every engine computes the same network with the same weights in both.
"""

import os

# One thread everywhere, set before numpy, torch or onnxruntime load their pools.
for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from numpy.lib.stride_tricks import sliding_window_view  # noqa: E402

TOLERANCE = 1e-5
C, H, W = 128, 23, 34
NAMES = [
    "conv1.weight", "conv1.bias", "conv2.weight", "conv2.bias",
    "view.fc1.weight", "view.fc1.bias", "view.fc2.weight", "view.fc2.bias",
    "view.fc3.weight", "view.fc3.bias",
    "stop.fc1.weight", "stop.fc1.bias", "stop.fc2.weight", "stop.fc2.bias",
    "stop.fc3.weight", "stop.fc3.bias",
]
# The tensors `--precision f16` stores as f16.
DENSE = [n for n in NAMES if ".fc" in n and n.endswith(".weight")]
F16_MAX = 65504.0


def rounded_to_f16(t, path):
    """The tensors with the dense weight matrices rounded to f16 (nearest even) and
    widened back to f32, as `active-pose policy-step --precision f16` holds them."""
    out = dict(t)
    for name in DENSE:
        if np.abs(t[name]).max() > F16_MAX:
            raise SystemExit(f"{path}: {name} has values beyond f16's range")
        out[name] = t[name].astype(np.float16).astype(np.float32)
    return out


def read_safetensors(path):
    """The f32 tensors of a safetensors file (8-byte header length, JSON header, data)."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    data = raw[8 + n:]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if info["dtype"] != "F32":
            raise SystemExit(f"{path}: {name} is {info['dtype']}, expected F32")
        a, b = info["data_offsets"]
        out[name] = np.frombuffer(data[a:b], dtype="<f4").reshape(info["shape"]).copy()
    missing = [k for k in NAMES if k not in out]
    if missing or len(out) != len(NAMES):
        raise SystemExit(f"{path}: tensors {sorted(out)} are not the policy network's")
    return out


def stats(samples_ns):
    """Median, p10, p90, min and mean of per-call times, in ns (nearest rank)."""
    s = np.sort(np.asarray(samples_ns, dtype=np.float64))
    n = len(s)
    rank = lambda p: s[min(max(int(np.ceil(p * n)), 1), n) - 1]  # noqa: E731
    return {
        "count": n,
        "median_ns": float(np.median(s)),
        "p10_ns": float(rank(0.1)),
        "p90_ns": float(rank(0.9)),
        "min_ns": float(s[0]),
        "mean_ns": float(s.mean()),
    }


def time_calls(fn, inputs, iterations, warmup):
    """Per-call times (ns) of `fn(k)` cycling over the inputs, after `warmup` calls."""
    for i in range(warmup):
        fn(i % inputs)
    out = []
    clock = time.perf_counter_ns
    for i in range(iterations):
        t0 = clock()
        fn(i % inputs)
        out.append(clock() - t0)
    return out


# --- NumPy ---------------------------------------------------------------------------


def np_conv3x3(x, w, b):
    """3x3 valid convolution by im2col and one matrix product."""
    c, h, wd = x.shape
    cols = sliding_window_view(x, (3, 3), axis=(1, 2))  # c, h-2, w-2, 3, 3
    cols = cols.transpose(0, 3, 4, 1, 2).reshape(c * 9, (h - 2) * (wd - 2))
    y = w.reshape(w.shape[0], c * 9) @ cols + b[:, None]
    return y.reshape(w.shape[0], h - 2, wd - 2)


def np_pool_ceil(x):
    """Max-pool 2x2 stride 2, ceil mode (pads odd sides with -inf)."""
    c, h, w = x.shape
    ph, pw = -(-h // 2), -(-w // 2)
    p = np.full((c, 2 * ph, 2 * pw), -np.inf, dtype=x.dtype)
    p[:, :h, :w] = x
    return p.reshape(c, ph, 2, pw, 2).max(axis=(2, 4))


def candidate_len(t):
    """K, the floats of a candidate's encoding, for a candidate-scoring viewpoint head
    (its view.fc3 has one output, view.fc2 takes the context and the encoding); 0 for
    the angle head."""
    if t["view.fc3.weight"].shape[0] != 1:
        return 0
    return t["view.fc2.weight"].shape[1] - t["view.fc1.weight"].shape[0]


def np_forward(t, f, v, c=None):
    """The network in NumPy, in the dtype of `t` and the inputs: the viewpoint head's
    outputs (two tanh values, or the scores of the candidates `c`, (M, K)), then
    P(stop)."""
    x = np.maximum(np_conv3x3(f, t["conv1.weight"], t["conv1.bias"]), 0)
    x = np_pool_ceil(x)
    x = np.maximum(np_conv3x3(x, t["conv2.weight"], t["conv2.bias"]), 0)
    x = np.concatenate([x.ravel(), v])
    a = np.tanh(t["view.fc1.weight"] @ x + t["view.fc1.bias"])
    if c is None:
        a = np.tanh(t["view.fc2.weight"] @ a + t["view.fc2.bias"])
        a = np.tanh(t["view.fc3.weight"] @ a + t["view.fc3.bias"])
    else:
        # view.fc2 on [context; candidate] for every candidate at once: (hidden, M).
        w2, n = t["view.fc2.weight"], a.shape[0]
        h = np.tanh((w2[:, :n] @ a + t["view.fc2.bias"])[:, None] + w2[:, n:] @ c.T)
        a = (t["view.fc3.weight"] @ h)[0] + t["view.fc3.bias"][0]
    s = np.tanh(t["stop.fc1.weight"] @ x + t["stop.fc1.bias"])
    s = np.tanh(t["stop.fc2.weight"] @ s + t["stop.fc2.bias"])
    s = t["stop.fc3.weight"] @ s + t["stop.fc3.bias"]
    p = 1.0 / (1.0 + np.exp(-s))
    return np.concatenate([a, p])


# --- PyTorch -------------------------------------------------------------------------


def torch_model(torch, t):
    nn = torch.nn
    scores = candidate_len(t) > 0

    def linear(name):
        out, inputs = t[f"{name}.weight"].shape
        return nn.Linear(inputs, out)

    class PoseDrlNet(nn.Module):
        """conv 3x3x8, ReLU, max-pool 2x2 (ceil), conv 3x3x4, ReLU, concat with the
        vector; viewpoint head 1024-512-2 tanh (angles), or 256 tanh (context) then per
        candidate 128 tanh on [context; candidate] and 1 (its score); stop head
        512-512-1 sigmoid. The layers' sizes are those of the tensors `t`."""

        def __init__(self):
            super().__init__()
            self.conv1 = nn.Conv2d(C, 8, 3)
            self.conv2 = nn.Conv2d(8, 4, 3)
            self.pool = nn.MaxPool2d(2, 2, ceil_mode=True)
            self.view = nn.ModuleDict({k: linear(f"view.{k}") for k in ("fc1", "fc2", "fc3")})
            self.stop = nn.ModuleDict({k: linear(f"stop.{k}") for k in ("fc1", "fc2", "fc3")})

        def forward(self, features, vector, candidates=None):
            x = torch.relu(self.conv1(features))
            x = self.pool(x)
            x = torch.relu(self.conv2(x))
            x = torch.cat([torch.flatten(x, 1), vector], 1)
            a = torch.tanh(self.view["fc1"](x))
            if scores:
                context = a.unsqueeze(1).expand(-1, candidates.shape[1], -1)
                a = torch.tanh(self.view["fc2"](torch.cat([context, candidates], 2)))
                a = self.view["fc3"](a).squeeze(2)
            else:
                a = torch.tanh(self.view["fc2"](a))
                a = torch.tanh(self.view["fc3"](a))
            s = torch.tanh(self.stop["fc1"](x))
            s = torch.tanh(self.stop["fc2"](s))
            s = torch.sigmoid(self.stop["fc3"](s))
            return torch.cat([a, s], 1)

    m = PoseDrlNet()
    state = {k: torch.from_numpy(v) for k, v in t.items()}
    m.load_state_dict(state, strict=True)
    return m.eval()


# --- the Rust side -------------------------------------------------------------------


def run_ours(binary, weights, key, precision, paths, iterations, workdir, tag, kernel=None):
    """`policy-step` of policy `key` (its mode is the first letter) on the `.npy` inputs
    `paths` (features, vector and, for a candidate head, candidates): its report."""
    out = Path(workdir) / f"ours-{key}-{precision}-{tag}.json"
    cmd = [
        str(binary), "policy-step", "--weights", str(weights), "--mode", key[0],
        "--precision", precision, "--iterations", str(iterations), "--json", str(out),
    ]
    for flag, path in zip(("--features", "--vector", "--candidates"), paths):
        cmd += [flag, str(path)]
    if kernel:
        cmd += ["--kernel", kernel]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def llc_bytes():
    """The last-level cache size `lscpu` reports (bytes), and its line."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None, "lscpu not available"
    for line in text.splitlines():
        m = re.match(r"\s*L3 cache:\s*([\d.]+)\s*(KiB|MiB|GiB)", line)
        if m:
            unit = {"KiB": 1 << 10, "MiB": 1 << 20, "GiB": 1 << 30}[m.group(2)]
            return int(float(m.group(1)) * unit), line.strip()
    return None, "no L3 line in lscpu"


def fmt_us(ns):
    return f"{ns / 1e3:9.1f}"


def run_variant(args, report, torch, ort, key, precision, wpath, t, arrays, paths, workdir):
    """Every engine on one policy's inputs `arrays` (features, vectors and, for a
    candidate head, candidates; saved at `paths`) with the tensors `t` (ours at
    `precision`): outputs, their differences, and the pooled step times."""
    vector_len = arrays[1].shape[1]
    tag = f"{key}, {precision}"
    model = torch_model(torch, t)
    # Per input: the arrays of one step (batch 1), for NumPy and for torch.
    steps = [[a[k] for a in arrays] for k in range(args.inputs)]
    batch1 = [[a[k:k + 1] for a in arrays] for k in range(args.inputs)]
    targs = [[torch.from_numpy(a) for a in b] for b in batch1]
    engines = {}
    # f64 reference, for each engine's own error.
    t64 = {k: v.astype(np.float64) for k, v in t.items()}
    ref64 = np.stack([np_forward(t64, *(a.astype(np.float64) for a in step)) for step in steps])

    def eager(k):
        with torch.inference_mode():
            return model(*targs[k])

    engines["PyTorch eager"] = {"fn": eager, "out": lambda k: eager(k).numpy()[0]}

    if not args.no_compile:
        try:
            compiled = torch.compile(model)
            t0 = time.perf_counter()
            with torch.inference_mode():
                compiled(*targs[0])
            report["notes"].append(f"torch.compile ({tag}): first call (compilation) {time.perf_counter() - t0:.1f} s")

            def comp(k, compiled=compiled):
                with torch.inference_mode():
                    return compiled(*targs[k])

            engines["torch.compile"] = {"fn": comp, "out": lambda k, comp=comp: comp(k).numpy()[0]}
        except Exception as e:  # noqa: BLE001 - report whatever stopped it
            report["notes"].append(f"torch.compile ({tag}) failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}")

    if ort is not None:
        onnx_path = workdir / f"pose-drl-{key}-{precision}.onnx"
        input_names = ["features", "vector", "candidates"][:len(arrays)]
        exported = None
        for dynamo in (True, False):
            try:
                torch.onnx.export(
                    model, tuple(targs[0]), str(onnx_path), input_names=input_names,
                    output_names=["out"], dynamo=dynamo,
                )
                exported = "dynamo" if dynamo else "torchscript"
                break
            except Exception as e:  # noqa: BLE001
                report["notes"].append(f"torch.onnx.export(dynamo={dynamo}) ({tag}) failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}")
        if exported:
            so = ort.SessionOptions()
            so.intra_op_num_threads = 1
            so.inter_op_num_threads = 1
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
            names = [i.name for i in sess.get_inputs()]
            feeds = [dict(zip(names, b)) for b in batch1]
            report["notes"].append(f"ONNX export ({tag}): {exported} exporter, inputs {names}")

            def ort_run(k, sess=sess, feeds=feeds):
                return sess.run(None, feeds[k])

            engines["ONNX Runtime"] = {"fn": ort_run, "out": lambda k, r=ort_run: r(k)[0][0]}

    engines["NumPy"] = {"fn": lambda k: np_forward(t, *steps[k]), "out": lambda k: np_forward(t, *steps[k])}

    samples = {name: [] for name in ["ours", *engines]}
    ours_out = None
    for r in range(args.rounds):
        rep = run_ours(args.bin, wpath, key, precision, paths, args.iterations, workdir, f"round{r}", args.kernel)
        ours_out = np.asarray(rep["outputs"], dtype=np.float64)
        samples["ours"].extend(rep["samples_ns"])
        ours_meta = {
            k: rep[k]
            for k in ("weight_bytes", "conv_flops", "dense_flops", "kernel", "precision", "shape", "head", "candidates")
        }
        for name, e in engines.items():
            samples[name].extend(time_calls(e["fn"], args.inputs, args.iterations, 20))
    results = {}
    for name in ["ours", *engines]:
        st = stats(samples[name])
        if name == "ours":
            out = ours_out
        else:
            out = np.stack([np.asarray(engines[name]["out"](k), dtype=np.float64).ravel() for k in range(args.inputs)])
        results[name] = {
            "time": st,
            "outputs": out.tolist(),
            "max_abs_diff_vs_ours": float(np.abs(out - ours_out).max()),
            "max_abs_diff_vs_f64": float(np.abs(out - ref64).max()),
        }
    for name, r in results.items():
        r["equal_within_1e-5"] = r["max_abs_diff_vs_ours"] <= TOLERANCE
        r["ratio_to_ours"] = r["time"]["median_ns"] / results["ours"]["time"]["median_ns"]
    return {"weights": str(wpath), "vector": int(vector_len), "net": ours_meta, "engines": results}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    root = Path(__file__).resolve().parent.parent
    ap.add_argument("--bin", default=str(root / "target/release/active-pose"), help="the active-pose binary")
    ap.add_argument("--weights-s", default=str(root / "models/pose-drl-s.safetensors"))
    ap.add_argument("--weights-m", default=str(root / "models/pose-drl-m.safetensors"))
    ap.add_argument("--weights-s-candidates", default=str(root / "models/pose-drl-s-candidates.safetensors"))
    ap.add_argument("--weights-m-candidates", default=str(root / "models/pose-drl-m-travel.safetensors"))
    ap.add_argument("--policies", default="s,m,s-candidates,m-candidates",
                    help="which of the four weights to run, comma-separated")
    ap.add_argument("--candidates", type=int, default=31, help="candidate cameras a candidate head scores per input")
    ap.add_argument("--iterations", type=int, default=600, help="timed calls per engine and round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds alternating the engines")
    ap.add_argument("--inputs", type=int, default=8, help="random inputs per mode")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    ap.add_argument("--transport-iterations", type=int, default=2000)
    ap.add_argument("--kernel", choices=["portable", "avx2", "avx512"],
                    help="our forward pass's kernel (default: the fastest this CPU runs); the bound then uses that kernel's FMA peak")
    ap.add_argument("--json", help="write every figure to this file")
    ap.add_argument("--workdir", help="where the .npy inputs, ONNX files and reports go (a temp dir by default)")
    args = ap.parse_args()

    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="side-by-side-"))
    workdir.mkdir(parents=True, exist_ok=True)
    report = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpu": platform.processor()},
        "versions": {"numpy": np.__version__},
        "settings": {k: v for k, v in vars(args).items() if k != "json"},
        "engines": {},
        "notes": [],
    }

    import torch  # noqa: E402

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    report["versions"]["torch"] = torch.__version__
    try:
        import onnxruntime as ort  # noqa: E402

        report["versions"]["onnxruntime"] = ort.__version__
    except ImportError as e:
        ort = None
        report["notes"].append(f"onnxruntime not importable: {e}")
    try:
        from threadpoolctl import threadpool_info  # noqa: E402

        report["numpy_blas"] = threadpool_info()
    except ImportError:
        report["numpy_blas"] = None

    rng = np.random.default_rng(args.seed)
    weights = {
        "s": args.weights_s,
        "m": args.weights_m,
        "s-candidates": args.weights_s_candidates,
        "m-candidates": args.weights_m_candidates,
    }
    chosen = args.policies.split(",")
    unknown = [p for p in chosen if p not in weights]
    if unknown:
        raise SystemExit(f"--policies: {unknown} are not among {list(weights)}")
    per_mode = {}
    for policy in chosen:
        wpath = weights[policy]
        t32 = read_safetensors(wpath)
        k = candidate_len(t32)
        if (k > 0) != policy.endswith("-candidates"):
            head = "candidate-scoring" if k else "angle"
            raise SystemExit(f"{wpath} (--policies {policy}): its viewpoint head is the {head} head")
        vector_len = t32["view.fc1.weight"].shape[1] - 4 * 9 * 14
        # ReLU'd features (about a quarter zeros), vector and candidates in [-1, 1).
        feats = np.maximum(rng.uniform(-0.3, 1.0, (args.inputs, C, H, W)), 0).astype("<f4")
        vecs = rng.uniform(-1.0, 1.0, (args.inputs, vector_len)).astype("<f4")
        arrays = [feats, vecs]
        if k:
            arrays.append(rng.uniform(-1.0, 1.0, (args.inputs, args.candidates, k)).astype("<f4"))
        paths = [workdir / f"{name}-{policy}.npy" for name in ("features", "vector", "candidates")[:len(arrays)]]
        for path, a in zip(paths, arrays):
            np.save(path, a)
        for precision in ("f32", "f16"):
            t = t32 if precision == "f32" else rounded_to_f16(t32, wpath)
            key = policy if precision == "f32" else f"{policy}-f16"
            per_mode[key] = run_variant(args, report, torch, ort, policy, precision, wpath, t, arrays, paths, workdir)
            per_mode[key]["precision"] = precision
            if precision == "f16":
                per_mode[key]["max_abs_diff_vs_f32"] = {
                    name: float(np.abs(
                        np.asarray(r["outputs"]) - np.asarray(per_mode[policy]["engines"][name]["outputs"])
                    ).max())
                    for name, r in per_mode[key]["engines"].items()
                    if name in per_mode[policy]["engines"]
                }
    report["engines"] = per_mode


    # --- the machine bound and the transport --------------------------------------
    # Buffers the size of the largest weights run (S's angle head by default) in f16 and
    # in f32, beside L2 and DRAM sizes.
    largest = max(chosen, key=lambda p: per_mode[p]["net"]["weight_bytes"])
    weights_mib = [round(per_mode[k]["net"]["weight_bytes"] / 1048576, 2) for k in (f"{largest}-f16", largest)]
    mpath = workdir / "machine.json"
    sizes = [1.0, *weights_mib, 64.0, 2048.0]
    subprocess.run(
        [str(args.bin), "machine", "--read-mib", ",".join(str(x) for x in sizes),
         "--iterations", str(args.transport_iterations), "--json", str(mpath)],
        check=True, stdout=subprocess.DEVNULL,
    )
    machine = json.loads(mpath.read_text())
    report["machine"]["measured"] = machine
    llc, llc_line = llc_bytes()
    bw = {b["bytes"]: b for b in machine["read_bandwidth"]}
    by_size = sorted(bw)
    dram = bw[by_size[-1]]
    # The machine's peak: the widest FMA it has (AVX-512 where present), or that of the
    # kernel asked for (the AVX2 kernel's conv1 cannot go past the AVX2/FMA peak).
    peak = max(machine["fma_peak"], key=lambda p: p["best_gflop_s"])
    if args.kernel in ("avx2", "portable"):
        peak = next((p for p in machine["fma_peak"] if p["isa"] == "avx2+fma"), peak)
    bound = {
        "llc": llc_line,
        "fma_isa": peak["isa"],
        "fma_peak_gflop_s": peak["best_gflop_s"],
        "dram_read_gb_s": dram["best_gb_s"],
        "dram_buffer_bytes": dram["bytes"],
        "per_mode": {},
    }
    for mode, m in per_mode.items():
        net = m["net"]
        # The bandwidth over the measured buffer nearest the size of these weights.
        at_weights = bw[min(by_size[1:-2], key=lambda b: abs(b - net["weight_bytes"]))]
        conv_s = net["conv_flops"] / (peak["best_gflop_s"] * 1e9)
        dram_b = net["weight_bytes"] / (dram["best_gb_s"] * 1e9) + conv_s
        cache_b = net["weight_bytes"] / (at_weights["best_gb_s"] * 1e9) + conv_s
        ours = m["engines"]["ours"]["time"]["median_ns"] * 1e-9
        bound["per_mode"][mode] = {
            "weight_bytes": net["weight_bytes"],
            "weights_sized_read_gb_s": at_weights["best_gb_s"],
            "weights_sized_buffer_bytes": at_weights["bytes"],
            "weights_fit_llc": None if llc is None else net["weight_bytes"] + C * H * W * 4 <= llc,
            "conv_flops": net["conv_flops"],
            "conv_time_at_peak_s": conv_s,
            "bound_dram_s": dram_b,
            "bound_cache_s": cache_b,
            "ours_s": ours,
            "ours_over_bound_dram": ours / dram_b,
            "ours_over_bound_cache": ours / cache_b,
        }
    report["bound"] = bound
    tr = {t["name"]: t for t in machine["transport"]}
    ours_obs = next(t for n, t in tr.items() if n.startswith("ours: observation publish"))
    raw_w = next(t for n, t in tr.items() if n.startswith("raw send + receive") and "written" in n)
    raw_u = next(t for n, t in tr.items() if n.startswith("raw send + receive") and "untouched" in n)
    report["transport"] = {
        "rows": machine["transport"],
        "ours_over_raw_written": ours_obs["time"]["median_ns"] / raw_w["time"]["median_ns"],
        "ours_over_raw_untouched": ours_obs["time"]["median_ns"] / raw_u["time"]["median_ns"],
    }

    # --- the table -------------------------------------------------------------------
    print(f"side by side: {args.rounds} rounds x {args.iterations} calls per engine, {args.inputs} inputs, one thread, batch 1")
    print("outputs: angle head: two tanh values and P(stop); candidate head: a score per candidate and P(stop)")
    print(f"versions: {', '.join(f'{k} {v}' for k, v in report['versions'].items())}")
    for mode, m in per_mode.items():
        scored = m["net"]["candidates"]
        head = "angle head" if scored is None else f"{scored[0]} candidates x {scored[1]}"
        print(f"\n{mode.upper()} ({m['weights']}, {head}, kernel {m['net']['kernel']}, {m['precision']} weights):")
        print(f"{'engine':<16} {'median us':>9} {'p10 us':>9} {'min us':>9} {'x ours':>7} {'max|d| ours':>12} {'max|d| f64':>11}  equal")
        for name, r in m["engines"].items():
            t = r["time"]
            print(
                f"{name:<16} {fmt_us(t['median_ns'])} {fmt_us(t['p10_ns'])} {fmt_us(t['min_ns'])} "
                f"{r['ratio_to_ours']:7.2f} {r['max_abs_diff_vs_ours']:12.2e} {r['max_abs_diff_vs_f64']:11.2e}  "
                f"{'yes' if r['equal_within_1e-5'] else 'NO'}"
            )
    for mode, m in per_mode.items():
        if "max_abs_diff_vs_f32" in m:
            diffs = ", ".join(f"{n} {d:.1e}" for n, d in m["max_abs_diff_vs_f32"].items())
            print(f"{mode.upper()}: max |f16 output - f32 output| per engine: {diffs}")
    print(f"\nmachine bound ({bound['llc']}):")
    for b in machine["read_bandwidth"]:
        print(f"  read bandwidth, {b['bytes'] / 1048576:8.2f} MiB buffer: {b['best_gb_s']:6.1f} GB/s best, {b['median_gb_s']:6.1f} median")
    for p in machine["fma_peak"]:
        print(f"  FMA peak {p['isa']:<9}: {p['best_gflop_s']:6.1f} GFLOP/s best, {p['median_gflop_s']:6.1f} median")
    for mode, b in bound["per_mode"].items():
        print(
            f"  {mode.upper()}: {b['weight_bytes'] / 1e6:.2f} MB weights (fit the LLC: {b['weights_fit_llc']}), "
            f"{b['conv_flops'] / 1e6:.2f} MFLOP conv ({b['conv_time_at_peak_s'] * 1e6:.0f} us at the {bound['fma_isa']} peak); "
            f"read at {b['weights_sized_read_gb_s']:.1f} GB/s ({b['weights_sized_buffer_bytes'] / 1048576:.2f} MiB buffer); "
            f"bound DRAM {b['bound_dram_s'] * 1e6:.0f} us, cache {b['bound_cache_s'] * 1e6:.0f} us; "
            f"ours {b['ours_s'] * 1e6:.0f} us = {b['ours_over_bound_dram']:.2f} x DRAM bound, {b['ours_over_bound_cache']:.2f} x cache bound"
        )
    print("\ntransport (iceoryx2):")
    for t in machine["transport"]:
        print(f"  {t['name']:<66} {t['payload_bytes']:>8} B: median {t['time']['median_ns'] / 1e3:8.2f} us, min {t['time']['min_ns'] / 1e3:8.2f} us")
    print(
        f"  ours / raw (same thread, Observation-sized, written): {report['transport']['ours_over_raw_written']:.2f}; "
        f"ours / raw untouched: {report['transport']['ours_over_raw_untouched']:.2f}"
    )
    for n in report["notes"]:
        print(f"note: {n}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    bad = [(mode, n) for mode, m in per_mode.items() for n, r in m["engines"].items() if not r["equal_within_1e-5"]]
    if bad:
        print(f"outputs differ by more than {TOLERANCE}: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except subprocess.CalledProcessError as e:
        traceback.print_exc()
        sys.exit(e.returncode or 1)
