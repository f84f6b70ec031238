#!/usr/bin/env python3
"""P²Net's network on this CPU against ONNX Runtime's fp32 and int8 paths of
the same network, in one sitting (a benchmark, not a test).

The run's weights (BatchNorm folded as p2net folds it) and its head become an
ONNX graph: MatMul/Add/Relu layers, the pool head (per-group log-scores
weighted by the network's outputs, plus the correction), and the softmax, as
p2net's network stage computes them. ONNX Runtime's int8 is its dynamic
quantisation (`quantize_dynamic`, int8 weights, activations quantised per
call). Both run on the feature matrices `p2net features` writes for the
first --frames frames of a sequence; p2net's own times are `p2net bench`'s
network stages on the same frames (fp32, and int8 with --skip off: every
row, as ONNX Runtime runs them). The ONNX fp32 labels are checked against
`p2net refine`'s fp32 labels first, so that the graphs are the same network.

Needs: numpy, onnx, onnxruntime, safetensors (pip). PyTorch is not
compared here: its CPU wheels index was not reachable from the machines this
was written on, and PyPI's wheel pulls several GB of CUDA libraries.

    python3 scripts/bench_onnxruntime.py --run RUN --dataset D --scores S \\
        --sequence 21 --frames 6 [--bin target/release/p2net] [--threads 2]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

BATCH_NORM_EPSILON = 1e-5
PRIOR_FLOOR = 1e-4


def folded_layers(run):
    """(weight [d_in, d_out], bias) per layer, BatchNorm folded into the
    Linear before it, as p2net_infer::fold_layers does (in float64)."""
    from safetensors.numpy import load_file

    t = load_file(os.path.join(run, "best.safetensors"))
    n = 1 + max(int(k.split(".")[1]) for k in t if k.startswith("layers."))
    out = []
    for i in range(n):
        w = t[f"layers.{i}.weight"].astype(np.float64)
        b = t[f"layers.{i}.bias"].astype(np.float64)
        if i < n - 1:
            g = t[f"norms.{i}.gamma"].astype(np.float64)
            beta = t[f"norms.{i}.beta"].astype(np.float64)
            mean = t[f"norms.{i}.running_mean"].astype(np.float64)
            var = t[f"norms.{i}.running_var"].astype(np.float64)
            s = g / np.sqrt(var + BATCH_NORM_EPSILON)
            w = w * s[None, :]
            b = (b - mean) * s + beta
        out.append((w.astype(np.float32), b.astype(np.float32)))
    return out


def score_columns(net):
    """The feature columns of every score group, sorted (FeatureLayout::
    score_columns), and the own group's position."""
    q, prev = net["q"], net["k"]
    neighbours, spatial = net.get("neighbours", 1), net.get("spatial", 0)
    block = q + 5
    own = prev * block + 1
    blocks = prev * neighbours + spatial
    cols = []
    for b in range(blocks):
        start = b * block if b < prev else own + q + (b - prev) * block
        cols.append(start + 5)
    cols.append(own)
    cols.sort()
    return cols, cols.index(own)


def onnx_model(layers, net, cols_in):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    q, head = net["q"], net.get("head", "direct")
    nodes, inits = [], []
    x = "features"
    for i, (w, b) in enumerate(layers):
        inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes += [
            helper.make_node("MatMul", [x, f"w{i}"], [f"m{i}"]),
            helper.make_node("Add", [f"m{i}", f"b{i}"], [f"a{i}"]),
        ]
        x = f"a{i}"
        if i < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [x], [f"r{i}"]))
            x = f"r{i}"
    if head in ("pool", "pool-residual"):
        cols, own = score_columns(net)
        g = len(cols)
        idx = np.array([c + j for c in cols for j in range(q)], dtype=np.int64)
        own_hot = np.zeros((1, g, 1), dtype=np.float32)
        own_hot[0, own, 0] = 1.0
        inits += [
            numpy_helper.from_array(idx, "score_idx"),
            numpy_helper.from_array(np.array([-1, g, q], dtype=np.int64), "shape_gq"),
            numpy_helper.from_array(np.array([-1, g, 1], dtype=np.int64), "shape_g1"),
            numpy_helper.from_array(np.array(PRIOR_FLOOR, dtype=np.float32), "floor"),
            numpy_helper.from_array(own_hot, "own_hot"),
            numpy_helper.from_array(np.array([0], dtype=np.int64), "s0"),
            numpy_helper.from_array(np.array([g], dtype=np.int64), "sg"),
            numpy_helper.from_array(np.array([g + q], dtype=np.int64), "sgq"),
            numpy_helper.from_array(np.array([1], dtype=np.int64), "ax1"),
        ]
        nodes += [
            helper.make_node("Gather", ["features", "score_idx"], ["sc"], axis=1),
            helper.make_node("Reshape", ["sc", "shape_gq"], ["sc3"]),
            helper.make_node("Max", ["sc3", "floor"], ["scf"]),
            helper.make_node("Log", ["scf"], ["lg"]),
            helper.make_node("Slice", [x, "s0", "sg", "ax1"], ["wg"]),
            helper.make_node("Reshape", ["wg", "shape_g1"], ["wg3"]),
            helper.make_node("Add", ["wg3", "own_hot"], ["wg1"]),
            helper.make_node("Mul", ["lg", "wg1"], ["wl"]),
            helper.make_node("ReduceSum", ["wl", "ax1"], ["pooled"], keepdims=0),
        ]
        if head == "pool-residual":
            nodes += [
                helper.make_node("Slice", [x, "sg", "sgq", "ax1"], ["corr"]),
                helper.make_node("Add", ["pooled", "corr"], ["logits"]),
            ]
        else:
            nodes.append(helper.make_node("Identity", ["pooled"], ["logits"]))
    elif head == "residual":
        cols, own_at = score_columns(net)
        own = cols[own_at]
        inits += [
            numpy_helper.from_array(np.arange(own, own + q, dtype=np.int64), "own_idx"),
            numpy_helper.from_array(np.array(PRIOR_FLOOR, dtype=np.float32), "floor"),
        ]
        nodes += [
            helper.make_node("Gather", ["features", "own_idx"], ["oc"], axis=1),
            helper.make_node("Max", ["oc", "floor"], ["ocf"]),
            helper.make_node("Log", ["ocf"], ["ol"]),
            helper.make_node("Add", [x, "ol"], ["logits"]),
        ]
    else:
        nodes.append(helper.make_node("Identity", [x], ["logits"]))
    nodes.append(helper.make_node("Softmax", ["logits"], ["probs"], axis=1))
    graph = helper.make_graph(
        nodes,
        "p2net",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [None, cols_in])],
        [helper.make_tensor_value_info("probs", TensorProto.FLOAT, [None, q])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scores", required=True)
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--bin", default="target/release/p2net")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    a = ap.parse_args()

    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import QuantType, quantize_dynamic

    net = json.load(open(os.path.join(a.run, "config.json")))["net"]
    layers = folded_layers(a.run)
    tmp = tempfile.mkdtemp(prefix="p2net-ort-")
    feats = []
    for f in range(a.frames):
        path = os.path.join(tmp, f"features-{f}.npy")
        run([a.bin, "features", "--dataset", a.dataset, "--scores", a.scores,
             "--sequence", a.sequence, "--frame", str(f), "--out", path,
             "--prev", str(net["k"]), "--neighbours", str(net.get("neighbours", 1)),
             "--spatial", str(net.get("spatial", 0))])
        feats.append(np.load(path))
    cols = feats[0].shape[1]
    fp32_path = os.path.join(tmp, "p2net-fp32.onnx")
    int8_path = os.path.join(tmp, "p2net-int8.onnx")
    onnx.save(onnx_model(layers, net, cols), fp32_path)
    quantize_dynamic(fp32_path, int8_path, weight_type=QuantType.QInt8)

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = a.threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sessions = {
        name: ort.InferenceSession(p, opts, providers=["CPUExecutionProvider"])
        for name, p in [("onnxruntime fp32", fp32_path), ("onnxruntime int8 (dynamic)", int8_path)]
    }

    # The same network: ONNX fp32 labels against p2net refine's fp32 labels.
    refined = os.path.join(tmp, "refined")
    run([a.bin, "refine", "--dataset", a.dataset, "--scores", a.scores,
         "--sequences", a.sequence, "--model", a.run, "--out", refined, "--write-scores"])
    same = total = 0
    for f, x in enumerate(feats):
        ours = np.load(os.path.join(refined, "sequences", a.sequence, "scores", f"{f:06d}.npy"))
        theirs = sessions["onnxruntime fp32"].run(None, {"features": x})[0]
        # p2net's argmax leaves out the unscored class 0.
        same += int((ours[:, 1:].argmax(1) == theirs[:, 1:].argmax(1)).sum())
        total += x.shape[0]
    agreement = same / total
    if agreement < 0.999:
        sys.exit(f"ONNX fp32 labels equal p2net's on only {100 * agreement:.3f} % of points: "
                 "the graph is not the same network")

    # Each frame once, after a warm-up, the median over frames: as `p2net
    # bench` times its stages.
    times = {}
    for name, sess in sessions.items():
        sess.run(None, {"features": feats[0]})
        per_frame = []
        for x in feats:
            t0 = time.perf_counter()
            sess.run(None, {"features": x})
            per_frame.append(1000 * (time.perf_counter() - t0))
        times[name] = float(np.median(per_frame))
    bench = lambda precision: json.loads(run(
        [a.bin, "bench", "--dataset", a.dataset, "--scores", a.scores, "--sequence", a.sequence,
         "--model", a.run, "--frames", str(a.frames), "--precision", precision, "--skip", "off",
         "--json"]))
    b = bench("int8")
    times["p2net fp32"] = b["stages_ms"]["p2net"]
    times[f"p2net {b['fast']['precision']}"] = b["stages_ms"]["p2net_fast"]
    points = int(np.mean([x.shape[0] for x in feats]))
    print(f"network alone, {a.frames} frames of sequence {a.sequence} ({points} points, "
          f"{cols} feature columns), {a.threads} threads, {b['machine']['cpu']} "
          f"(tier {b['machine']['cpu_tier']}); ONNX fp32 labels = p2net fp32 labels on "
          f"{100 * agreement:.3f} % of points")
    fastest_other = min(v for k, v in times.items() if k.startswith("onnxruntime"))
    print("| network | ms per frame (median) | vs the fastest ONNX Runtime path |")
    print("|---|---:|---:|")
    for k, v in sorted(times.items(), key=lambda kv: kv[1]):
        print(f"| {k} | {v:.1f} | {fastest_other / v:.2f}x |")


if __name__ == "__main__":
    main()
