"""Per-node times of the benchmark network in ONNX Runtime, to read beside
`anchordist bench infer --layers` (BENCHMARKS.md, "Per layer").

  .venv-bench/bin/python benches/ort_per_node.py --width 416 --height 128 --mult 1 --threads 2 --runs 30

Builds (or reuses) the peer kit's model (`../shared/bench/make_onnx.py`, cached in
`.bench-cache/`), runs it in a session set up as the kit's `ort_infer.py` does (intra-op
threads T, one inter-op thread, sequential, all graph optimisations) with ONNX Runtime's
profiler on, and prints, per node of the optimised graph, its median time over the timed runs,
its GFLOP/s and its share of the sum of the medians; last, the median time of a whole run.
"""
import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
import onnx
import onnxruntime as ort

KIT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "bench")
sys.path.insert(0, os.environ.get("ANCHORDIST_BENCH_KIT", KIT))
import make_onnx  # noqa: E402


def conv_gflop(model):
    """GFLOP (2 per multiply-add) of each Conv node of the unoptimised graph, by output name:
    the optimiser fuses a convolution and its activation but keeps the convolution's output."""
    shapes = {}
    inferred = onnx.shape_inference.infer_shapes(model)
    for v in list(inferred.graph.value_info) + list(inferred.graph.output) + list(inferred.graph.input):
        shapes[v.name] = [d.dim_value for d in v.type.tensor_type.shape.dim]
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    flops = {}
    for node in model.graph.node:
        if node.op_type != "Conv":
            continue
        out = shapes[node.output[0]]
        w = inits[node.input[1]]
        flops[node.output[0]] = 2.0 * out[1] * out[2] * out[3] * w[1] * w[2] * w[3] / 1e9
    return flops


def conv_of_node(name, gflop):
    """The GFLOP of the convolution an optimised node computes: the kit names a convolution's
    output `cI` and its activation's `tI`; the optimiser names the fused node after the last
    output it computes, with a layout suffix (`t3_nchwc`)."""
    base = name.split("_")[0]
    for candidate in (base, "c" + base[1:]):
        if candidate in gflop:
            return gflop[candidate]
    return None


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--width", type=int, default=416)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--mult", type=float, default=1.0)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    a = p.parse_args()

    path = make_onnx.ensure(a.width, a.height, a.mult, a.k)
    model = onnx.load(path)
    gflop = conv_gflop(model)
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.enable_profiling = True
    so.profile_file_prefix = os.path.join(os.environ.get("TMPDIR", "/tmp"), "ort-per-node")
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    feed = {sess.get_inputs()[0].name: np.random.default_rng(1).random((1, 3, a.height, a.width), dtype=np.float32)}
    for _ in range(a.warmup):
        sess.run(None, feed)
    whole = []
    for _ in range(a.runs):
        t = time.perf_counter()
        sess.run(None, feed)
        whole.append((time.perf_counter() - t) * 1e3)
    trace = sess.end_profiling()
    with open(trace) as f:
        events = json.load(f)
    os.remove(trace)

    # Each run's node events, in order; the first `warmup` runs are left out.
    runs = [e for e in events if e.get("cat") == "Session" and e["name"] == "model_run"]
    starts = sorted(e["ts"] for e in runs)[a.warmup:]
    per_node = {}
    order = []
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        if not starts or e["ts"] < starts[0]:
            continue
        name = e["name"][: -len("_kernel_time")]
        if name not in per_node:
            order.append(name)
            per_node[name] = (e["args"].get("op_name", "?"), e["args"].get("output_type_shape"), [])
        per_node[name][2].append(e["dur"] / 1e3)
    medians = {n: statistics.median(per_node[n][2]) for n in order}
    total = sum(medians.values())
    print(f"ONNX Runtime {ort.__version__}, {a.width}x{a.height}, mult {a.mult}, {a.threads} threads, "
          f"{a.runs} runs: per node, median over the runs")
    print("| node | op | output | median ms | GFLOP/s | share |")
    print("|---|---|---|---|---|---|")
    for n in order:
        op, shape, _ = per_node[n]
        out = "x".join(str(d) for d in (shape[0].get("float", []) if shape else []))
        g = conv_of_node(n, gflop)
        rate = f"{g / medians[n] * 1e3:.0f}" if g else "-"
        print(f"| {n} | {op} | {out} | {medians[n]:.3f} | {rate} | {100 * medians[n] / total:.1f}% |")
    print(f"sum of the node medians {total:.2f} ms; median of a whole run {statistics.median(whole):.2f} ms")


if __name__ == "__main__":
    main()
