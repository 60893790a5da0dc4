#!/usr/bin/env python3
"""onnxruntime on the affordance network, for issue 23's comparison.

Builds the same architecture `vrb_model::net` defines (ResNet18 trunk,
transposed-conv contact head with soft-argmax, pre-LN transformer trajectory
head) as an ONNX graph with random weights, batch norm folded into the
convolutions as the int8 blob does, and times it on one thread: f32, and
with `--int8` static QDQ int8 (per-channel weights) as onnxruntime's own
quantizer makes it. Prints one JSON object with `--json`.

    pip install onnxruntime onnx
    python3 scripts/ort_bench.py --config paper --json
"""

import argparse
import json
import statistics
import sys
import tempfile
import time

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CONFIGS = {
    "paper": dict(crop=150, widths=[64, 128, 256, 512], decoder=[256, 128, 64],
                  head_mid=10, contacts=5, d_model=256, layers=6, heads=8,
                  mlp=1024, traj_hidden=192, waypoints=5),
    "tiny": dict(crop=96, widths=[16, 32, 64, 128], decoder=[64, 32, 16],
                 head_mid=10, contacts=5, d_model=64, layers=2, heads=4,
                 mlp=256, traj_hidden=48, waypoints=5),
}


class Graph:
    """Collects nodes and initializers; counts multiply-accumulates."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.nodes, self.inits, self.n, self.macs = [], [], 0, 0

    def name(self, p):
        self.n += 1
        return f"{p}{self.n}"

    def const(self, a, p="c"):
        n = self.name(p)
        self.inits.append(numpy_helper.from_array(np.asarray(a), n))
        return n

    def op(self, kind, ins, **attrs):
        out = self.name(kind.lower())
        self.nodes.append(helper.make_node(kind, ins, [out], **attrs))
        return out

    def weight(self, shape, fan_in):
        return (self.rng.standard_normal(shape) * (2.0 / fan_in) ** 0.5).astype(np.float32)

    def conv(self, x, cin, cout, k, stride, pad, hw, relu):
        w = self.const(self.weight((cout, cin, k, k), cin * k * k), "w")
        b = self.const(self.rng.standard_normal(cout).astype(np.float32) * 0.1, "b")
        y = self.op("Conv", [x, w, b], kernel_shape=[k, k], strides=[stride] * 2,
                    pads=[pad] * 4)
        oh = (hw + 2 * pad - k) // stride + 1
        self.macs += oh * oh * cout * cin * k * k
        return (self.op("Relu", [y]) if relu else y), oh

    def up(self, x, cin, cout, hw):
        w = self.const(self.weight((cin, cout, 4, 4), cin * 4), "w")
        b = self.const(np.zeros(cout, np.float32), "b")
        y = self.op("ConvTranspose", [x, w, b], kernel_shape=[4, 4], strides=[2, 2],
                    pads=[1, 1, 1, 1])
        self.macs += hw * hw * cin * cout * 16
        return self.op("Relu", [y]), 2 * hw

    def linear(self, x, din, dout, rows):
        w = self.const(self.weight((din, dout), din), "w")
        b = self.const(np.zeros(dout, np.float32), "b")
        self.macs += rows * din * dout
        return self.op("Add", [self.op("MatMul", [x, w]), b])

    def layer_norm(self, x, d):
        g = self.const(np.ones(d, np.float32), "g")
        b = self.const(np.zeros(d, np.float32), "b")
        return self.op("LayerNormalization", [x, g, b], axis=-1, epsilon=1e-5)

    def shape(self, dims):
        return self.const(np.array(dims, np.int64), "s")


def encoder(g, c, x):
    w = c["widths"]
    h, hw = g.conv(x, 3, w[0], 7, 2, 3, c["crop"], True)
    h = g.op("MaxPool", [h], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1])
    hw = (hw + 2 - 3) // 2 + 1
    cin = w[0]
    for i, cw in enumerate(w):
        for j in range(2):
            s = 2 if (i > 0 and j == 0) else 1
            a, ohw = g.conv(h, cin, cw, 3, s, 1, hw, True)
            a, _ = g.conv(a, cw, cw, 3, 1, 1, ohw, False)
            sc = g.conv(h, cin, cw, 1, s, 0, hw, False)[0] if (s != 1 or cin != cw) else h
            h, hw, cin = g.op("Relu", [g.op("Add", [a, sc])]), ohw, cw
    return h, hw


def contact_head(g, c, h, hw):
    cin = c["widths"][3]
    for d in c["decoder"]:
        h, hw = g.up(h, cin, d, hw)
        cin = d
    h, _ = g.conv(h, cin, c["head_mid"], 3, 1, 1, hw, True)
    heat, _ = g.conv(h, c["head_mid"], c["contacts"], 3, 1, 1, hw, False)
    p = g.op("Softmax", [g.op("Reshape", [heat, g.shape([1, c["contacts"], hw * hw])])], axis=2)
    i = np.arange(hw * hw)
    grid = np.stack([(i % hw + 0.5) / hw, (i // hw + 0.5) / hw], 1).astype(np.float32)
    return g.op("MatMul", [p, g.const(grid, "grid")])


def attention(g, qkv, t, d, heads):
    dh = d // heads
    q, k, v = [g.name("split") for _ in range(3)]
    g.nodes.append(helper.make_node("Split", [qkv, g.const(np.array([d] * 3, np.int64))],
                                    [q, k, v], axis=2))
    heads_of = lambda x: g.op("Transpose", [g.op("Reshape", [x, g.shape([1, t, heads, dh])])],
                              perm=[0, 2, 1, 3])
    q, k, v = heads_of(q), heads_of(k), heads_of(v)
    s = g.op("Mul", [g.op("MatMul", [q, g.op("Transpose", [k], perm=[0, 1, 3, 2])]),
                     g.const(np.float32(1 / np.sqrt(dh)))])
    o = g.op("MatMul", [g.op("Softmax", [s], axis=3), v])
    g.macs += 2 * heads * t * t * dh
    return g.op("Reshape", [g.op("Transpose", [o], perm=[0, 2, 1, 3]), g.shape([1, t, d])])


def trajectory_head(g, c, h, hw):
    cin, d, t = c["widths"][3], c["d_model"], hw * hw
    tok = g.op("Transpose", [g.op("Reshape", [h, g.shape([1, cin, t])])], perm=[0, 2, 1])
    x = g.op("Add", [g.linear(tok, cin, d, t),
                     g.const(g.rng.standard_normal((t, d)).astype(np.float32) * 0.02)])
    for _ in range(c["layers"]):
        a = attention(g, g.linear(g.layer_norm(x, d), d, 3 * d, t), t, d, c["heads"])
        x = g.op("Add", [x, g.linear(a, d, d, t)])
        m = g.op("Gelu", [g.linear(g.layer_norm(x, d), d, c["mlp"], t)])
        x = g.op("Add", [x, g.linear(m, c["mlp"], d, t)])
    pooled = g.op("ReduceMean", [g.layer_norm(x, d), g.const(np.array([1], np.int64))],
                  keepdims=0)
    a = g.op("Relu", [g.linear(pooled, d, c["traj_hidden"], 1)])
    return g.linear(a, c["traj_hidden"], 2 * c["waypoints"], 1)


def build(c, seed):
    g = Graph(seed)
    h, hw = encoder(g, c, "image")
    contacts, waypoints = contact_head(g, c, h, hw), trajectory_head(g, c, h, hw)
    g.nodes += [helper.make_node("Identity", [contacts], ["contacts"]),
                helper.make_node("Identity", [waypoints], ["waypoints"])]
    graph = helper.make_graph(
        g.nodes, "vrb_affordance",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, c["crop"], c["crop"]])],
        [helper.make_tensor_value_info("contacts", TensorProto.FLOAT, [1, c["contacts"], 2]),
         helper.make_tensor_value_info("waypoints", TensorProto.FLOAT, [1, 2 * c["waypoints"]])],
        g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 20)])
    model.ir_version = 9
    onnx.checker.check_model(model)
    return model, g.macs


def session(path):
    import onnxruntime as ort
    o = ort.SessionOptions()
    o.intra_op_num_threads = 1
    o.inter_op_num_threads = 1
    o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(path, o, providers=["CPUExecutionProvider"])


def quantize(src, dst, crop, seed):
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_static)

    class Reader(CalibrationDataReader):
        def __init__(self):
            r = np.random.default_rng(seed)
            self.it = iter([{"image": r.standard_normal((1, 3, crop, crop)).astype(np.float32)}
                            for _ in range(8)])

        def get_next(self):
            return next(self.it, None)

    quantize_static(src, dst, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QInt8, weight_type=QuantType.QInt8)


def time_ms(sess, crop, runs):
    x = {"image": np.random.default_rng(0).standard_normal((1, 3, crop, crop)).astype(np.float32)}
    for _ in range(3):
        sess.run(None, x)
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, x)
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts), min(ts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", choices=sorted(CONFIGS), default="paper")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--int8", action="store_true", help="also time static QDQ int8")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    c = CONFIGS[a.config]
    import onnxruntime as ort
    model, macs = build(c, a.seed)
    r = dict(config=a.config, onnxruntime=ort.__version__, threads=1, runs=a.runs, macs=macs)
    with tempfile.TemporaryDirectory() as d:
        f32 = f"{d}/f32.onnx"
        onnx.save(model, f32)
        r["f32_ms"], r["f32_min_ms"] = time_ms(session(f32), c["crop"], a.runs)
        if a.int8:
            q = f"{d}/int8.onnx"
            quantize(f32, q, c["crop"], a.seed)
            r["int8_ms"], r["int8_min_ms"] = time_ms(session(q), c["crop"], a.runs)
    if a.json:
        print(json.dumps(r))
    else:
        for k, v in r.items():
            print(f"{k:12} {v}")


if __name__ == "__main__":
    sys.exit(main())
