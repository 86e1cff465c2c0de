"""What the LSTM's memory front-end can buy, measured with a linear estimator (ridge
regression) on a roadsense dataset — an independent check of the physics argument in
src/model/memory.rs, with no training noise in the way.

usage: python3 scripts/memory_study.py DATASET_DIR        (needs numpy; ~1 min per dataset)

Features per input channel (inputs normalised with the dataset's statistics):
  window      the paper's 0.12 s window, as 10 taps 2 ms apart + 10 taps 10 ms apart
  delayed     the same window 0.1 s earlier (covers the wheelbase delay (a1 + a2)/v)
  laguerre    Laguerre banks tau 0.3 s x 6 and 1.0 s x 4 (the history of seconds)
and, last, what the LSTM's linear skip path sees: the front-end's channels (input, its copy
0.1 s older, the Laguerre banks) at the current sample only — the fit `"skip_init":
"least_squares"` starts the skip path at.
The regression is fitted on the training runs (every 5th sample after 1 s) and scored on
the test runs: plain RMSE after 1 s (not the MRMSE of Eq. 34), force in N, road raw and
band-limited (zero-phase 2nd-order Butterworth high-pass at 0.5 Hz on both, CONVENTIONS.md).
"""
import json
import sys

import numpy as np

SETTLE = 1000


def load(ds):
    m = json.load(open(f"{ds}/manifest.json"))
    xs, ys = [], []
    for e in m["runs"]:
        b = open(f"{ds}/{e['file']}", "rb").read()
        s, ni, no = np.frombuffer(b[8:20], "<u4")
        f = np.frombuffer(b[20:], "<f4")
        xs.append(f[: s * ni].reshape(s, ni))
        ys.append(f[s * ni :].reshape(s, no))
    n = m["normalization"]
    x = (np.stack(xs).astype(np.float64) - n["input_mean"]) / n["input_std"]
    y = (np.stack(ys).astype(np.float64) - n["output_mean"]) / n["output_std"]
    return m, x, y, [e["split"] for e in m["runs"]]


def taps(x, lags):
    s = x.shape[1]
    cols = []
    for lag in lags:
        d = np.zeros_like(x)
        d[:, lag:] = x[:, : s - lag]
        cols.append(d)
    return np.concatenate(cols, axis=2)


def laguerre(x, tau, order, rate):
    """Laguerre functions of pole a = exp(-1/(rate tau)), as src/model/memory.rs computes them."""
    a = np.exp(-1.0 / (rate * tau))
    g = np.sqrt(1 - a * a)
    state = np.zeros((x.shape[0], x.shape[2], order))
    out = np.zeros(x.shape + (order,))
    for k in range(x.shape[1]):
        new = np.empty_like(state)
        new[..., 0] = a * state[..., 0] + g * x[:, k, :]
        for j in range(1, order):
            new[..., j] = a * state[..., j] + state[..., j - 1] - a * new[..., j - 1]
        state = new
        out[:, k] = new
    return out.reshape(x.shape[0], x.shape[1], -1)


def lfilter2(b, a, x):
    y = np.zeros_like(x)
    for k in range(x.shape[1]):
        acc = b[0] * x[:, k]
        if k >= 1:
            acc += b[1] * x[:, k - 1] - a[1] * y[:, k - 1]
        if k >= 2:
            acc += b[2] * x[:, k - 2] - a[2] * y[:, k - 2]
        y[:, k] = acc
    return y


def highpass(x, cutoff_hz, rate):
    """Zero-phase (forward-backward) second-order Butterworth high-pass, bilinear transform."""
    w = np.tan(np.pi * cutoff_hz / rate)
    k = 1 + np.sqrt(2) * w + w * w
    b = np.array([1, -2, 1]) / k
    a = np.array([1, 2 * (w * w - 1) / k, (1 - np.sqrt(2) * w + w * w) / k])
    return lfilter2(b, a, lfilter2(b, a, x)[:, ::-1])[:, ::-1]


def main():
    ds = sys.argv[1]
    m, x, y, split = load(ds)
    rate = m["sample_rate_hz"]
    std = np.array(m["normalization"]["output_std"])
    train = [i for i, s in enumerate(split) if s == "train"]
    test = [i for i, s in enumerate(split) if s == "test"]
    window = taps(x, list(range(0, 20, 2)) + list(range(20, 120, 10)))
    delayed = taps(x, list(range(100, 120, 2)) + list(range(120, 220, 10)))
    lag = np.concatenate([laguerre(x, 0.3, 6, rate), laguerre(x, 1.0, 4, rate)], axis=2)
    variants = [
        ("window 0.12 s (the paper's)", [window]),
        ("window + delayed window", [window, delayed]),
        ("window + Laguerre banks", [window, lag]),
        ("window + delayed + Laguerre (roadsense's front-end)", [window, delayed, lag]),
        ("front-end channels, current sample only (the skip path's inputs)", [taps(x, [0, 100]), lag]),
    ]
    print(f"{ds}: {len(train)} training runs, {len(test)} test runs; test RMSE after {SETTLE / rate:.0f} s\n")
    print("| features | channels | force N (LF, LR, RF, RR) | road raw mm | road band-limited mm |")
    print("|---|---|---|---|---|")
    for name, parts in variants:
        f = np.concatenate(parts + [np.ones(x.shape[:2] + (1,))], axis=2)
        a = f[train][:, SETTLE::5].reshape(-1, f.shape[2])
        b = y[train][:, SETTLE::5].reshape(-1, y.shape[2])
        w = np.linalg.solve(a.T @ a + 1e-2 * np.eye(a.shape[1]), a.T @ b)
        pred = (f[test] @ w) * std
        truth = y[test] * std
        err = (pred - truth)[:, SETTLE:]
        rmse = np.sqrt((err**2).mean(axis=(0, 1)))
        road_band = []
        for i in range(4, 8):
            e = highpass(pred[:, :, i], 0.5, rate) - highpass(truth[:, :, i], 0.5, rate)
            road_band.append(np.sqrt((e[:, SETTLE:] ** 2).mean()))
        fmt = lambda v, s: ", ".join(f"{u * s:.{0 if s == 1 else 2}f}" for u in v)
        print(f"| {name} | {f.shape[2] - 1} | {fmt(rmse[:4], 1)} | {fmt(rmse[4:], 1000)} | {fmt(road_band, 1000)} |", flush=True)


if __name__ == "__main__":
    main()
