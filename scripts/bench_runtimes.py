#!/usr/bin/env python3
"""P²Net's network on this CPU against numpy, PyTorch and ONNX Runtime
running the same network, in one sitting (a benchmark, not a test).

The run's weights (BatchNorm folded as p2net folds it) and its head become
the same computation in each: the layers (matmul, bias, ReLU), the pool head
(per-group log-scores weighted by the network's outputs, plus the
correction) and the softmax, as p2net's network stage computes them.

- numpy fp32: the float32 matrix products of numpy's BLAS.
- PyTorch fp32 (eager), `torch.compile` (with --compile: it needs a C++
  compiler and minutes) and int8 dynamic quantisation
  (`torch.ao.quantization.quantize_dynamic` of the Linear layers: int8
  weights, activations quantised per call).
- ONNX Runtime fp32 and int8 (`quantize_dynamic`, int8 weights).

All run on the feature matrices `p2net features` writes for the first
--frames frames of a sequence, each frame once after a warm-up, the median
over frames. p2net's own times are `p2net bench`'s network stages on the
same frames (fp32, and int8 with --skip off: every row, as the others run
them). Every other path's fp32 labels are checked against `p2net refine`'s
fp32 labels first (at least 99.9 % equal), so that they are the same
network. With --fast-run RUN2 the script also runs `p2net bench --precision
auto --skip auto` of RUN2 on the same frames and prints its end-to-end refine
time against numpy's fp32 network time of --run (the real-time criterion:
the default fast configuration at most 1/10 of the paper-width network in
numpy).

Needs: numpy, safetensors, onnx, onnxruntime, torch (pip; a path whose
package is missing is left out with a note).

    python3 scripts/bench_runtimes.py --run RUN --dataset D --scores S \\
        --sequence 21 --frames 6 [--fast-run RUN2] [--compile] \\
        [--bin target/release/p2net] [--threads 2]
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


def head_spec(net):
    """What the head needs: (head, q, score group columns, own group's index
    among them)."""
    head = net.get("head", "direct")
    cols, own = score_columns(net)
    return head, net["q"], cols, own


def numpy_forward(layers, net):
    """The network in numpy float32: features (n, cols) -> probabilities."""
    head, q, cols, own = head_spec(net)
    idx = np.array([c + j for c in cols for j in range(q)])
    g = len(cols)

    def forward(x):
        h = x
        for i, (w, b) in enumerate(layers):
            h = h @ w + b
            if i < len(layers) - 1:
                np.maximum(h, 0, out=h)
        if head in ("pool", "pool-residual"):
            lg = np.log(np.maximum(x[:, idx], np.float32(PRIOR_FLOOR))).reshape(-1, g, q)
            wg = h[:, :g].copy()
            wg[:, own] += 1.0
            logits = np.einsum("ngq,ng->nq", lg, wg)
            if head == "pool-residual":
                logits += h[:, g:g + q]
        elif head == "residual":
            o = cols[own]
            logits = h + np.log(np.maximum(x[:, o:o + q], np.float32(PRIOR_FLOOR)))
        else:
            logits = h
        e = np.exp(logits - logits.max(1, keepdims=True))
        return e / e.sum(1, keepdims=True)

    return forward


def torch_module(layers, net):
    """The network as a torch.nn.Module of Linear layers and the head."""
    import torch

    head, q, cols, own = head_spec(net)
    g = len(cols)

    class P2net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.layers = torch.nn.ModuleList()
            for w, b in layers:
                lin = torch.nn.Linear(w.shape[0], w.shape[1])
                with torch.no_grad():
                    lin.weight.copy_(torch.from_numpy(w.T.copy()))
                    lin.bias.copy_(torch.from_numpy(b))
                self.layers.append(lin)
            self.register_buffer(
                "idx", torch.tensor([c + j for c in cols for j in range(q)]))
            hot = torch.zeros(1, g)
            hot[0, own] = 1.0
            self.register_buffer("own_hot", hot)

        def forward(self, x):
            h = x
            for i, lin in enumerate(self.layers):
                h = lin(h)
                if i < len(self.layers) - 1:
                    h = torch.relu(h)
            if head in ("pool", "pool-residual"):
                lg = torch.log(torch.clamp(x[:, self.idx], min=PRIOR_FLOOR)).reshape(-1, g, q)
                wg = h[:, :g] + self.own_hot
                logits = (lg * wg.unsqueeze(2)).sum(1)
                if head == "pool-residual":
                    logits = logits + h[:, g:g + q]
            elif head == "residual":
                o = cols[own]
                logits = h + torch.log(torch.clamp(x[:, o:o + q], min=PRIOR_FLOOR))
            else:
                logits = h
            return torch.softmax(logits, 1)

    return P2net().eval()


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scores", required=True)
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--fast-run", help="a run whose end-to-end fast refine time to compare")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--bin", default="target/release/p2net")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    a = ap.parse_args()

    net = json.load(open(os.path.join(a.run, "config.json")))["net"]
    layers = folded_layers(a.run)
    tmp = tempfile.mkdtemp(prefix="p2net-runtimes-")
    feats = []
    for f in range(a.frames):
        path = os.path.join(tmp, f"features-{f}.npy")
        run([a.bin, "features", "--dataset", a.dataset, "--scores", a.scores,
             "--sequence", a.sequence, "--frame", str(f), "--out", path,
             "--prev", str(net["k"]), "--neighbours", str(net.get("neighbours", 1)),
             "--spatial", str(net.get("spatial", 0))])
        feats.append(np.load(path))
    cols = feats[0].shape[1]

    # name -> (forward: features -> probabilities, fp32?)
    paths = {"numpy fp32": (numpy_forward(layers, net), True)}
    notes = []
    try:
        import torch

        torch.set_num_threads(a.threads)
        module = torch_module(layers, net)

        def torch_path(m):
            def forward(x):
                with torch.inference_mode():
                    return m(torch.from_numpy(x)).numpy()
            return forward

        paths["PyTorch fp32"] = (torch_path(module), True)
        q8 = torch.ao.quantization.quantize_dynamic(module, {torch.nn.Linear}, dtype=torch.qint8)
        paths["PyTorch int8 (dynamic)"] = (torch_path(q8), False)
        if a.compile:
            paths["PyTorch fp32 torch.compile"] = (torch_path(torch.compile(module)), True)
        notes.append(f"torch {torch.__version__} (CPU capability "
                     f"{torch.backends.cpu.get_cpu_capability()})")
    except ImportError as e:
        notes.append(f"PyTorch left out: {e}")
    try:
        import onnx
        import onnxruntime as ort
        from onnxruntime.quantization import QuantType, quantize_dynamic

        fp32_path = os.path.join(tmp, "p2net-fp32.onnx")
        int8_path = os.path.join(tmp, "p2net-int8.onnx")
        onnx.save(onnx_model(layers, net, cols), fp32_path)
        quantize_dynamic(fp32_path, int8_path, weight_type=QuantType.QInt8)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = a.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        for name, p, fp32 in [("ONNX Runtime fp32", fp32_path, True),
                              ("ONNX Runtime int8 (dynamic)", int8_path, False)]:
            sess = ort.InferenceSession(p, opts, providers=["CPUExecutionProvider"])
            paths[name] = ((lambda s: lambda x: s.run(None, {"features": x})[0])(sess), fp32)
        notes.append(f"onnxruntime {ort.__version__}")
    except ImportError as e:
        notes.append(f"ONNX Runtime left out: {e}")

    # The same network: every fp32 path's labels against p2net refine's.
    refined = os.path.join(tmp, "refined")
    run([a.bin, "refine", "--dataset", a.dataset, "--scores", a.scores,
         "--sequences", a.sequence, "--model", a.run, "--out", refined, "--write-scores"])
    ours = [np.load(os.path.join(refined, "sequences", a.sequence, "scores", f"{f:06d}.npy"))
            for f in range(a.frames)]
    agreement = {}
    for name, (forward, fp32) in paths.items():
        same = total = 0
        for x, o in zip(feats, ours):
            theirs = forward(x)
            # p2net's argmax leaves out the unscored class 0.
            same += int((o[:, 1:].argmax(1) == theirs[:, 1:].argmax(1)).sum())
            total += x.shape[0]
        agreement[name] = same / total
        if fp32 and agreement[name] < 0.999:
            sys.exit(f"{name} labels equal p2net's fp32 on only {100 * agreement[name]:.3f} % "
                     "of points: not the same network")

    times = {}
    for name, (forward, _) in paths.items():
        forward(feats[0])
        per_frame = []
        for x in feats:
            t0 = time.perf_counter()
            forward(x)
            per_frame.append(1000 * (time.perf_counter() - t0))
        times[name] = float(np.median(per_frame))

    def bench(run_dir, precision, skip):
        return json.loads(run(
            [a.bin, "bench", "--dataset", a.dataset, "--scores", a.scores, "--sequence",
             a.sequence, "--model", run_dir, "--frames", str(a.frames), "--precision",
             precision, "--skip", skip, "--json"]))

    b = bench(a.run, "int8", "off")
    times["p2net fp32"] = b["stages_ms"]["p2net"]
    fast_name = f"p2net {b['fast']['precision']}"
    times[fast_name] = b["stages_ms"]["p2net_fast"]
    agreement["p2net fp32"] = 1.0
    agreement[fast_name] = b["fast"]["agreement"]
    points = int(np.mean([x.shape[0] for x in feats]))
    print(f"network alone, {a.frames} frames of sequence {a.sequence} ({points} points, "
          f"{cols} feature columns), {a.threads} threads, {b['machine']['cpu']} "
          f"(tier {b['machine']['cpu_tier']}); {'; '.join(notes)}")
    others = [v for k, v in times.items() if not k.startswith("p2net")]
    fastest_other = min(others) if others else float("nan")
    print("| network | ms per frame (median) | vs the fastest other path | labels = p2net fp32 |")
    print("|---|---:|---:|---:|")
    for k, v in sorted(times.items(), key=lambda kv: kv[1]):
        print(f"| {k} | {v:.1f} | {fastest_other / v:.2f}x | {100 * agreement[k]:.3f} % |")
    if a.fast_run:
        f = bench(a.fast_run, "auto", "auto")
        total = f["stages_ms"]["refine_total"]
        print(f"end to end, {a.fast_run} at --precision auto --skip auto ({f['fast']['precision']}): "
              f"refine total {total:.1f} ms per frame = 1/{times['numpy fp32'] / total:.1f} of "
              f"numpy's fp32 network of {a.run} ({times['numpy fp32']:.1f} ms)")


if __name__ == "__main__":
    main()
