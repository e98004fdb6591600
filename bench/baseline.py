#!/usr/bin/env python3
"""Baseline for `ortrack bench`: ONNX Runtime (and PyTorch eager, if installed) on
the same ORTrack weights and inputs, on this machine, interleaved with the Rust
engine, printing the ratios.

Run by hand (not in CI), from the repository root, after `cargo build --release`:

    python3 -m venv /work/venv-bench
    /work/venv-bench/bin/pip install numpy onnx onnxruntime   # torch optional
    /work/venv-bench/bin/python bench/baseline.py [--rounds 3] [--iters 30]

The network is our own definition written from docs/spec.md: an ONNX graph built
with the `onnx` helper API (NCHW, exactly the reference's operator sequence:
Conv patch embedding, LayerNormalization, MatMul attention with Softmax, erf GELU
or, for the EVA-02 family (`--models eva12,eva6`), q/v attention biases, SwiGLU and
no final norm, Conv + BatchNormalization + ReLU head, clamped sigmoids), and, when `torch` is
importable, the same network as a small `torch.nn.Module`. The checkpoint's torch
zip pickle is read without torch by a restricted unpickler. Both are checked
against the fixture maps before any timing.

ONNX Runtime's own int8 is timed beside its fp32, on the same fp32 graph:
`quantize_dynamic` of the MatMuls (QInt8 weights, i.e. ORT's U8S8 kernels:
uint8 activations quantised per pass times int8 weights, the fast x86 AVX2 /
VNNI path; the head's Convs stay fp32, as ConvInteger was slower than the fp32
Conv), and static QDQ `quantize_static` of the MatMuls and Convs (QUInt8
activations, QInt8 weights, MinMax calibration on the fixture inputs). Each
prints its max abs difference of the output maps against ORT fp32. The
"ortrack int8" column runs `ortrack bench --precision int8`; `n/a` where the
binary has no such flag.
"""

import argparse
import collections
import json
import math
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.environ.get("ORTRACK_FIXTURES", os.path.join(REPO, "..", "shared", "fixtures"))
# Model tag -> (checkpoint, forward fixture), relative to the fixtures folder.
MODELS = {
    "deit12": ("checkpoints/ortrack_deit.pth.tar", "forward/forward.safetensors"),
    "deit6": ("checkpoints/ortrack_d_deit.pth.tar", "forward/forward.safetensors"),
    "eva12": ("eva/checkpoints/ortrack_eva.pth.tar", "eva/forward/forward.safetensors"),
    "eva6": ("eva/checkpoints/ortrack_d_eva.pth.tar", "eva/forward/forward.safetensors"),
}
BRANCHES = ["ctr", "offset", "size"]


# ---------------------------------------------------------------- checkpoint

def load_state_dict(path):
    """The `net` state dict of a torch zip checkpoint, as numpy arrays."""
    zf = zipfile.ZipFile(path)
    pkl = [n for n in zf.namelist() if n.endswith("data.pkl")][0]
    prefix = pkl[: -len("data.pkl")]
    dtypes = {"FloatStorage": np.float32, "LongStorage": np.int64}

    def rebuild(storage, offset, size, stride, *_):
        item = storage.itemsize
        view = np.lib.stride_tricks.as_strided(
            storage[offset:], shape=tuple(size), strides=tuple(s * item for s in stride))
        return np.array(view)

    class Unpickler(pickle.Unpickler):
        def find_class(self, module, name):
            if (module, name) == ("collections", "OrderedDict"):
                return collections.OrderedDict
            if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
                return rebuild
            if module == "torch" and name in dtypes:
                return name
            raise pickle.UnpicklingError(f"refused global {module}.{name}")

        def persistent_load(self, pid):
            _, typ, key, _, _ = pid
            return np.frombuffer(zf.read(f"{prefix}data/{key}"), dtypes[typ])

    obj = Unpickler(zf.open(pkl)).load()
    return obj["net"] if "net" in obj else obj


def depth_of(sd):
    return 1 + max(int(k.split(".")[2]) for k in sd if k.startswith("backbone.blocks."))


# ---------------------------------------------------------------- ONNX graph

def build_onnx(sd):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    counter = [0]

    def name(p):
        counter[0] += 1
        return f"{p}_{counter[0]}"

    def const(arr, p="c"):
        n = name(p)
        inits.append(numpy_helper.from_array(np.asarray(arr), n))
        return n

    def op(kind, inputs, **attrs):
        out = name(kind)
        nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    class Lazy(dict):  # initializers created on first use only
        def __missing__(self, k):
            self[k] = const(sd[k].astype(np.float32), k)
            return self[k]

    w = Lazy()
    d, _, patch, _ = sd["backbone.patch_embed.proj.weight"].shape
    heads, hd = d // 64, 64
    eva = "backbone.blocks.0.attn.q_bias" in sd
    nz, nx = sd["backbone.pos_embed_z"].shape[1], sd["backbone.pos_embed_x"].shape[1]
    fz, fx = int(round(math.sqrt(nz))), int(round(math.sqrt(nx)))

    def embed(img, pos):
        y = op("Conv", [img, w["backbone.patch_embed.proj.weight"], w["backbone.patch_embed.proj.bias"]],
               strides=[patch, patch], kernel_shape=[patch, patch])
        y = op("Reshape", [y, const(np.array([1, d, -1], np.int64))])
        y = op("Transpose", [y], perm=[0, 2, 1])
        return op("Add", [y, w[pos]])

    def linear(x, p, bias=None):
        b = w[p + ".bias"] if bias is None else const(bias.astype(np.float32))
        return op("Add", [op("MatMul", [x, const(sd[p + ".weight"].T.copy())]), b])

    def ln(x, p):
        return op("LayerNormalization", [x, w[p + ".weight"], w[p + ".bias"]], axis=-1, epsilon=1e-6)

    t = op("Concat", [embed("template", "backbone.pos_embed_z"), embed("search", "backbone.pos_embed_x")], axis=1)
    for i in range(depth_of(sd)):
        b = f"backbone.blocks.{i}"
        qkv_bias = None
        if eva:  # q and v biases, none for k
            qkv_bias = np.concatenate([sd[b + ".attn.q_bias"], np.zeros(d, np.float32), sd[b + ".attn.v_bias"]])
        qkv = linear(ln(t, b + ".norm1"), b + ".attn.qkv", qkv_bias)
        qkv = op("Reshape", [qkv, const(np.array([1, -1, 3, heads, hd], np.int64))])
        qkv = op("Transpose", [qkv], perm=[2, 0, 3, 1, 4])
        q, k, v = (op("Gather", [qkv, const(np.array(j, np.int64))], axis=0) for j in range(3))
        s = op("Mul", [op("MatMul", [q, op("Transpose", [k], perm=[0, 1, 3, 2])]), const(np.float32(hd ** -0.5))])
        o = op("MatMul", [op("Softmax", [s], axis=-1), v])
        o = op("Reshape", [op("Transpose", [o], perm=[0, 2, 1, 3]), const(np.array([1, -1, d], np.int64))])
        t = op("Add", [t, linear(o, b + ".attn.proj")])
        h = linear(ln(t, b + ".norm2"), b + ".mlp.fc1")
        if eva:  # SwiGLU: silu(first half) * second half
            half = sd[b + ".mlp.fc1.weight"].shape[0] // 2
            sl = lambda a, e: op("Slice", [h, const(np.array([a], np.int64)), const(np.array([e], np.int64)),
                                           const(np.array([2], np.int64))])
            g, v = sl(0, half), sl(half, 2 * half)
            h = op("Mul", [op("Mul", [g, op("Sigmoid", [g])]), v])
        else:
            erf = op("Erf", [op("Mul", [h, const(np.float32(1 / math.sqrt(2)))])])
            h = op("Mul", [op("Mul", [h, op("Add", [erf, const(np.float32(1))])]), const(np.float32(0.5))])
        t = op("Add", [t, linear(h, b + ".mlp.fc2")])
    feat = t if eva else ln(t, "backbone.norm")
    x = op("Slice", [feat, const(np.array([nz], np.int64)), const(np.array([nz + nx], np.int64)), const(np.array([1], np.int64))])
    x = op("Reshape", [op("Transpose", [x], perm=[0, 2, 1]), const(np.array([1, d, fx, fx], np.int64))])
    outs = []
    for br in BRANCHES:
        y = x
        for l in range(1, 5):
            p = f"box_head.conv{l}_{br}"
            y = op("Conv", [y, w[p + ".0.weight"], w[p + ".0.bias"]], pads=[1, 1, 1, 1], kernel_shape=[3, 3])
            y = op("BatchNormalization", [y, w[p + ".1.weight"], w[p + ".1.bias"], w[p + ".1.running_mean"],
                                          w[p + ".1.running_var"]], epsilon=1e-5)
            y = op("Relu", [y])
        y = op("Conv", [y, w[f"box_head.conv5_{br}.weight"], w[f"box_head.conv5_{br}.bias"]], kernel_shape=[1, 1])
        if br != "offset":
            y = op("Clip", [op("Sigmoid", [y]), const(np.float32(1e-4)), const(np.float32(1 - 1e-4))])
        outs.append(y)
    nodes.append(helper.make_node("Identity", [outs[0]], ["score_map"]))
    nodes.append(helper.make_node("Identity", [outs[2]], ["size_map"]))
    nodes.append(helper.make_node("Identity", [outs[1]], ["offset_map"]))
    graph = helper.make_graph(
        nodes, "ortrack",
        [helper.make_tensor_value_info("template", TensorProto.FLOAT, [1, 3, fz * patch, fz * patch]),
         helper.make_tensor_value_info("search", TensorProto.FLOAT, [1, 3, fx * patch, fx * patch])],
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, c, fx, fx])
         for n, c in [("score_map", 1), ("size_map", 2), ("offset_map", 2)]],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model.SerializeToString()


def ort_session(model_bytes, threads):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.log_severity_level = 3
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(model_bytes, so, providers=["CPUExecutionProvider"])


def quantized_models(model_bytes, calib_inputs):
    """ONNX Runtime int8 versions of the fp32 graph: {"dyn": bytes, "qdq": bytes}."""
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_dynamic, quantize_static)
    import logging
    logging.getLogger().setLevel(logging.ERROR)  # the "consider pre-processing" warnings

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(calib_inputs)

        def get_next(self):
            return next(self.it, None)

    out = {}
    with tempfile.TemporaryDirectory() as d:
        fp32 = os.path.join(d, "fp32.onnx")
        with open(fp32, "wb") as f:
            f.write(model_bytes)
        q = os.path.join(d, "dyn.onnx")
        quantize_dynamic(fp32, q, op_types_to_quantize=["MatMul"], weight_type=QuantType.QInt8)
        with open(q, "rb") as f:
            out["dyn"] = f.read()
        q = os.path.join(d, "qdq.onnx")
        quantize_static(fp32, q, Reader(), quant_format=QuantFormat.QDQ, op_types_to_quantize=["MatMul", "Conv"],
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
        with open(q, "rb") as f:
            out["qdq"] = f.read()
    return out


# ---------------------------------------------------------------- PyTorch (optional)

def torch_model(sd):
    import torch
    import torch.nn.functional as F

    class ORTrack(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.p = {k: torch.from_numpy(v) for k, v in sd.items() if v.dtype == np.float32}
            self.depth = depth_of(sd)

        def forward(self, z, x):
            p = self.p
            def emb(img, pos):
                y = F.conv2d(img, p["backbone.patch_embed.proj.weight"], p["backbone.patch_embed.proj.bias"], stride=16)
                return y.flatten(2).transpose(1, 2) + p[pos]
            t = torch.cat([emb(z, "backbone.pos_embed_z"), emb(x, "backbone.pos_embed_x")], 1)
            d = t.shape[-1]
            for i in range(self.depth):
                b = f"backbone.blocks.{i}."
                h = F.layer_norm(t, (d,), p[b + "norm1.weight"], p[b + "norm1.bias"], 1e-6)
                qkv = F.linear(h, p[b + "attn.qkv.weight"], p[b + "attn.qkv.bias"]).reshape(1, -1, 3, 3, d // 3).permute(2, 0, 3, 1, 4)
                a = ((qkv[0] @ qkv[1].transpose(-2, -1)) * (d // 3) ** -0.5).softmax(-1) @ qkv[2]
                t = t + F.linear(a.transpose(1, 2).reshape(1, -1, d), p[b + "attn.proj.weight"], p[b + "attn.proj.bias"])
                h = F.layer_norm(t, (d,), p[b + "norm2.weight"], p[b + "norm2.bias"], 1e-6)
                h = F.gelu(F.linear(h, p[b + "mlp.fc1.weight"], p[b + "mlp.fc1.bias"]))
                t = t + F.linear(h, p[b + "mlp.fc2.weight"], p[b + "mlp.fc2.bias"])
            t = F.layer_norm(t, (d,), p["backbone.norm.weight"], p["backbone.norm.bias"], 1e-6)
            f = t[:, -256:].transpose(1, 2).reshape(1, d, 16, 16)
            outs = {}
            for br in BRANCHES:
                y = f
                for l in range(1, 5):
                    q = f"box_head.conv{l}_{br}."
                    y = F.conv2d(y, p[q + "0.weight"], p[q + "0.bias"], padding=1)
                    y = F.relu(F.batch_norm(y, p[q + "1.running_mean"], p[q + "1.running_var"], p[q + "1.weight"], p[q + "1.bias"], False, 0.0, 1e-5))
                y = F.conv2d(y, p[f"box_head.conv5_{br}.weight"], p[f"box_head.conv5_{br}.bias"])
                outs[br] = y if br == "offset" else y.sigmoid().clamp(1e-4, 1 - 1e-4)
            return outs["ctr"], outs["size"], outs["offset"]

    return ORTrack().eval()


# ---------------------------------------------------------------- timing

def read_safetensors(path):
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
        base = 8 + n
        f.seek(0)
        raw = f.read()
    dt = {"F32": np.float32, "F64": np.float64, "U8": np.uint8}
    out = {}
    for k, v in header.items():
        if k == "__metadata__":
            continue
        a, b = v["data_offsets"]
        out[k] = np.frombuffer(raw[base + a: base + b], dt[v["dtype"]]).reshape(v["shape"])
    return out


def median_ms(fn, iters, warmup=5):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def ortrack_bench(ckpt, threads, iters, precision=None):
    """Median forward ms of `ortrack bench`; with `precision`, None where the binary
    refuses `--precision`."""
    exe = os.path.join(REPO, "target", "release", "ortrack")
    extra = [] if precision is None else ["--precision", precision]
    r = subprocess.run([exe, "bench", "--checkpoint", ckpt, "--threads", str(threads), "--iters", str(iters),
                        "--track-frames", "0", "--json"] + extra, capture_output=True, text=True)
    if r.returncode != 0 and precision is not None:
        return None
    r.check_returncode()
    return json.loads(r.stdout.strip().splitlines()[-1])["forward_ms"]["median"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median of medians)")
    ap.add_argument("--iters", type=int, default=30, help="timed passes per measurement")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--models", default="deit12,deit6")
    args = ap.parse_args()
    try:
        import torch
        have_torch = True
    except ImportError:
        have_torch = False
        print("torch is not installed: PyTorch eager is not timed", file=sys.stderr)
    import onnxruntime
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
    print(f"machine: {cpu}, {os.cpu_count()} logical CPUs; onnxruntime {onnxruntime.__version__}"
          + (f", torch {torch.__version__}" if have_torch else ""))
    rows = []
    int8_diffs = {}
    for m in args.models.split(","):
        ckpt_rel, fx_rel = MODELS[m]
        ckpt = os.path.join(FIXTURES, ckpt_rel)
        fx = read_safetensors(os.path.join(FIXTURES, fx_rel))
        z, x = fx["input.template"][:1].copy(), fx["input.search"][:1].copy()
        sd = load_state_dict(ckpt)
        model = build_onnx(sd)
        qmodels = quantized_models(model, [{"template": z, "search": x}])
        # The eager-PyTorch definition covers the DeiT family only.
        tmodel = torch_model(sd) if have_torch and not m.startswith("eva") else None
        for threads in [int(t) for t in args.threads.split(",")]:
            sess = ort_session(model, threads)
            got = sess.run(None, {"template": z, "search": x})
            for name, g in zip(["score_map", "size_map", "offset_map"], got):
                err = float(np.abs(g - fx[f"{m}.b1.{name}"]).max())
                assert err < 1e-4, f"ONNX graph does not match the fixture: {m} {name} {err}"
            run_ort = lambda: sess.run(None, {"template": z, "search": x})
            qsess = {k: ort_session(b, threads) for k, b in qmodels.items()}
            if threads == int(args.threads.split(",")[0]):
                for k, qs in qsess.items():
                    diffs = {name: float(np.abs(q - g).max()) for name, q, g in
                             zip(["score_map", "size_map", "offset_map"], qs.run(None, {"template": z, "search": x}), got)}
                    int8_diffs.setdefault(m, {})[k] = diffs
            meas = {"ort": [], "ours": [], "torch": [], "ort_dyn": [], "ort_qdq": [], "ours_int8": []}
            for _ in range(args.rounds):
                meas["ort"].append(median_ms(run_ort, args.iters))
                for k, qs in qsess.items():
                    meas["ort_" + k].append(median_ms(lambda: qs.run(None, {"template": z, "search": x}), args.iters))
                meas["ours"].append(ortrack_bench(ckpt, threads, args.iters))
                i8 = ortrack_bench(ckpt, threads, args.iters, "int8")
                if i8 is not None:
                    meas["ours_int8"].append(i8)
                if tmodel is not None:
                    torch.set_num_threads(threads)
                    tz, tx = torch.from_numpy(z), torch.from_numpy(x)
                    with torch.inference_mode():
                        meas["torch"].append(median_ms(lambda: tmodel(tz, tx), args.iters))
            row = {k: statistics.median(v) if v else None for k, v in meas.items()}
            row.update(model=m, threads=threads)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    print("\n| model | threads | PyTorch eager ms | ONNX Runtime ms | ortrack fast ms | ortrack / ORT "
          "| ORT int8 dynamic ms | ORT int8 QDQ ms | ortrack int8 ms |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    fmt = lambda v: "n/a" if v is None else f"{v:.1f}"
    for r in rows:
        tt = f"{r['torch']:.1f}" if r["torch"] else "not timed"
        print(f"| {r['model']} | {r['threads']} | {tt} | {r['ort']:.1f} | {r['ours']:.1f} | {r['ours'] / r['ort']:.2f} "
              f"| {fmt(r['ort_dyn'])} | {fmt(r['ort_qdq'])} | {fmt(r['ours_int8'])} |")
    print("\nORT int8 vs ORT fp32, max abs difference of the output maps:")
    for m, per in int8_diffs.items():
        print(f"  {m}: " + "; ".join(f"{k} " + ", ".join(f"{n} {d:.4f}" for n, d in diffs.items())
                                     for k, diffs in per.items()))


if __name__ == "__main__":
    main()
