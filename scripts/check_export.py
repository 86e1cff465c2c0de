"""An independent NumPy implementation of roadsense's exported LSTM (PyTorch nn.LSTM layout,
gate order i, f, g, o; PyTorch's equations), used by tests/lstm.rs to check `roadsense export`.

usage: python3 scripts/check_export.py MODEL.safetensors CASE.json [--write OUT.json]
(--write also stores this implementation's outputs in OUT.json: the golden files of tests/data/export)
CASE.json: {"inputs": [[[...]]] (batch, time, features; normalised), "outputs": [[...]] (roadsense's)}
With a memory front-end in the export (metadata field "memory"), "inputs" are the normalised
raw inputs of whole sequences from zero history and this script computes the front-end's
channels itself, from the equations in the metadata's documentation (src/train/export.rs);
likewise the FIR read-out's features (metadata field "fir") and, with start-up gains, the
read-out of the last sample's age band.
Exits 0 when every output agrees to 1e-5 (absolute or relative), 1 otherwise.
"""
import json
import struct
import sys

import numpy as np


def read_safetensors(path):
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    tensors = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", info
        start, end = info["data_offsets"]
        tensors[name] = np.frombuffer(data[start:end], dtype="<f4").reshape(info["shape"]).astype(np.float64)
    return tensors, json.loads(header["__metadata__"]["roadsense"])


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def fir_features(meta, raw, chans):
    """The FIR read-out's features at the last step (field fir): the LSTM channels there, the
    inputs at each tap lag, and the block means of the inputs; samples before the start are 0."""
    fir = meta["fir"]
    batch, steps, n = raw.shape
    i = steps - 1
    feats = [chans[:, -1, :]]
    lags, last = [], 0
    for span in fir["taps"]:
        lag = last + span["every_samples"]
        while lag <= span["until_samples"]:
            lags.append(lag)
            lag += span["every_samples"]
        last = lags[-1] if lags else last
    for lag in lags:
        feats.append(raw[:, i - lag, :] if i >= lag else np.zeros((batch, n)))
    blocks = fir.get("blocks")
    if blocks:
        b = blocks["length_samples"]
        for j in range(blocks["count"]):
            lo, hi = max(i - (j + 1) * b + 1, 0), i - j * b + 1
            feats.append(raw[:, lo:hi, :].sum(axis=1) / b if hi > 0 else np.zeros((batch, n)))
    return np.concatenate(feats, axis=1)


def forward(t, meta, x):
    h_seq = x
    for k in range(meta["layers"]):
        w_ih, w_hh = t[f"weight_ih_l{k}"], t[f"weight_hh_l{k}"]
        b = t[f"bias_ih_l{k}"] + t[f"bias_hh_l{k}"]
        batch, steps, _ = h_seq.shape
        hidden = w_hh.shape[1]
        h = np.zeros((batch, hidden))
        c = np.zeros((batch, hidden))
        outs = []
        for s in range(steps):
            z = h_seq[:, s, :] @ w_ih.T + h @ w_hh.T + b
            i, f, g, o = np.split(z, 4, axis=1)
            c = sigmoid(f) * c + sigmoid(i) * np.tanh(g)
            h = sigmoid(o) * np.tanh(c)
            outs.append(h)
        h_seq = np.stack(outs, axis=1)
    y = h_seq[:, -1, :] @ t["head.weight"].T + t["head.bias"]
    if "skip.weight" in t:  # the linear skip path from the last step's input channels
        y = y + x[:, -1, :] @ t["skip.weight"].T + t["skip.bias"]
    return y


def front_end(meta, x):
    """Delayed copies and Laguerre banks of every input, standardised (roadsense's memory front-end)."""
    mem = meta["memory"]
    rate = meta["sample_rate_hz"]
    batch, steps, n = x.shape
    names = meta["input_names"]
    warm = np.array([name in mem.get("warm_start", []) for name in names])
    chans = [x]
    for d in mem.get("delays_s", []):
        lag = max(1, int(round(d * rate)))
        delayed = np.zeros_like(x)
        delayed[:, lag:, :] = x[:, : steps - lag, :]
        # warm-started inputs: as if the first sample had been their value forever
        delayed[:, :lag, warm] = x[:, :1, warm]
        chans.append(delayed)
    for bank in mem.get("laguerre", []):
        a = np.exp(-1.0 / (rate * bank["time_constant_s"]))
        g = np.sqrt(1.0 - a * a)
        order = bank["order"]
        y = np.zeros((batch, steps, n, order))
        prev = np.zeros((batch, n, order))
        # steady state of a constant input: every function at L0's DC gain g/(1 − a)
        prev[:, warm, :] = (g / (1.0 - a) * x[:, 0, warm])[:, :, None]
        for k in range(steps):
            cur = np.zeros((batch, n, order))
            cur[..., 0] = a * prev[..., 0] + g * x[:, k, :]
            for j in range(1, order):
                cur[..., j] = a * prev[..., j] + prev[..., j - 1] - a * cur[..., j - 1]
            y[:, k] = cur
            prev = cur
        chans.append(y.reshape(batch, steps, n * order))
    extra = np.concatenate(chans[1:], axis=2)
    extra = (extra - np.array(meta["memory_mean"])) / np.array(meta["memory_std"])
    return np.concatenate([x, extra], axis=2)


def noise_level(fir, x):
    """The measured noise level after the last sample of one run x (steps, inputs), EXPORT.md
    "noise-adaptive read-out"; 0 without noise levels."""
    if len(fir.get("noise_levels", [])) < 2:
        return 0.0
    n = x.shape[0]
    updates = [u for u in range(8, n + 1) if (u <= 256 and (u & (u - 1)) == 0) or (u > 256 and u % 256 == 0)]
    if not updates:
        return fir["noise_levels"][-1]
    u = updates[-1]
    d4 = x[4:u] - 4 * x[3 : u - 1] + 6 * x[2 : u - 2] - 4 * x[1 : u - 3] + x[0 : u - 4]
    q = (d4 * d4).sum(axis=0) / (70.0 * (u - 4))
    r = q / np.array(fir["noise_reference"])
    if "noise_criterion" in fir:
        return least_error_level(fir["noise_levels"], fir["noise_criterion"], r)
    return float(np.mean(r))


def least_error_level(levels, stored, r):
    """The level of least expected error (EXPORT.md): the signal floor taken off each input's
    reading, then over every pair of adjacent levels and t in [0, 1] (the ends and the
    parabola's vertex) the least e0 + e1 t + e2 t^2."""
    n = len(r)
    floor, table = np.array(stored[:n]), np.array(stored[n:]).reshape(len(levels) - 1, 3 + 3 * n)
    r = np.maximum(r - floor, 0.0)
    best_err, best_level = np.inf, levels[0]
    for j, seg in enumerate(table):
        e = seg[:3] + (r[:, None] * seg[3:].reshape(n, 3)).sum(axis=0)
        ts = [0.0, 1.0]
        if e[2] > 0 and 0 < -e[1] / (2 * e[2]) < 1:
            ts.append(-e[1] / (2 * e[2]))
        for t in ts:
            err = e[0] + e[1] * t + e[2] * t * t
            if err < best_err:
                best_err, best_level = err, levels[j] + t * (levels[j + 1] - levels[j])
    return float(best_level)


def blend(levels, level):
    """[(level index, weight)] of the two nearest noise levels (EXPORT.md)."""
    if len(levels) == 1 or level <= levels[0]:
        return [(0, 1.0)]
    if level >= levels[-1]:
        return [(len(levels) - 1, 1.0)]
    j = max(i for i, l in enumerate(levels) if l <= level)
    t = (level - levels[j]) / (levels[j + 1] - levels[j])
    return [(j, 1.0 - t), (j + 1, t)]


def main():
    tensors, meta = read_safetensors(sys.argv[1])
    if meta.get("format_version") != 1:
        print(f"export format_version {meta.get('format_version')!r}: this script reads version 1")
        sys.exit(1)
    case = json.load(open(sys.argv[2]))
    x = np.array(case["inputs"], dtype=np.float64)
    raw = x
    if "memory" in meta:
        x = front_end(meta, x)
    ours = forward(tensors, meta, x)
    if "fir" in meta:
        # With start-up gains (field fir.startup) the read-outs sit side by side, 8 rows per
        # read-out; the last sample's age (steps − 1, from the start) picks the band, and a
        # noise-adaptive read-out blends the levels nearest the measured noise level.
        fir = meta["fir"]
        steps = raw.shape[1]
        band = sum(1 for e in fir["startup_edges_samples"] if e <= steps - 1)
        levels = fir.get("noise_levels", [0.0])
        feats = fir_features(meta, raw, x)
        for i in range(raw.shape[0]):
            parts = blend(levels, noise_level(fir, raw[i]))
            for level, weight in parts:
                r = band * len(levels) + level
                w = tensors["fir.weight"][8 * r : 8 * (r + 1)]
                b = tensors["fir.bias"][8 * r : 8 * (r + 1)]
                ours[i] = ours[i] + weight * (feats[i] @ w.T + b)
    if "--write" in sys.argv[3:]:
        # The golden file for machines without NumPy (tests/data/export, see
        # scripts/make_export_golden.sh): this implementation's own outputs.
        path = sys.argv[sys.argv.index("--write") + 1]
        with open(path, "w") as f:
            json.dump({"made_by": "scripts/check_export.py (NumPy, float64)", "outputs": ours.tolist()}, f)
    theirs = np.array(case["outputs"], dtype=np.float64)
    err = np.abs(ours - theirs) / np.maximum(1.0, np.abs(theirs))
    print(f"max error {err.max():.3e} over {err.size} outputs")
    sys.exit(0 if err.max() < 1e-5 else 1)


if __name__ == "__main__":
    main()
