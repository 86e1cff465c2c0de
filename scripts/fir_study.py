"""What a linear multi-rate filter of the five body inputs can estimate — the measurement
behind the FIR read-out (`model.fir`, src/model/fir.rs): ridge regression of the targets on
dense taps of the (normalised) inputs, block means of their longer history, and the memory
front-end's Laguerre channels, fitted on the training runs of a roadsense dataset and
scored on its test runs.

usage: python3 scripts/fir_study.py DATASET_DIR [VARIANT ...]   (needs numpy; minutes and
       up to ~10 GB per variant on datasets/paper)

Scores: plain RMSE after 1 s (not Eq. 34's MRMSE), force in N per wheel (LF, LR, RF, RR),
raw road in mm, and the error of the force warp (lf − lr − rf + rr)/4 beside the warp
reference (the RMS of the true warp: what an estimator exact but for warp scores).
"""
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from memory_study import SETTLE, laguerre, load  # noqa: E402

TAP = lambda *spans: [lag for a, b, e in spans for lag in range(a, b, e)]  # noqa: E731
VARIANTS = {
    "2 ms taps to 0.3 s": (TAP((0, 300, 2)), None),
    "2 ms taps to 0.5 s": (TAP((0, 500, 2)), None),
    "2 ms taps to 0.5 s + 3 s of 20 ms block means": (TAP((0, 500, 2)), (20, 150)),
    "1 ms to 60 ms, 2 ms to 0.5 s + 3 s of blocks": (TAP((0, 60, 1), (60, 500, 2)), (20, 150)),
    "1 ms to 60 ms, 2 ms to 0.5 s, 5 ms to 1 s + 3 s of blocks (shipped)": (
        TAP((0, 60, 1), (60, 500, 2), (500, 1000, 5)),
        (20, 150),
    ),
    "1 ms to 60 ms, 2 ms to 0.5 s, 5 ms to 2 s + 3 s of blocks": (
        TAP((0, 60, 1), (60, 500, 2), (500, 2000, 5)),
        (20, 150),
    ),
}


def features(x, lag_bank, runs, lags, blocks, step):
    idx = np.arange(SETTLE, x.shape[1], step)
    cols = [x[runs][:, idx - lag] for lag in lags]
    if blocks is not None:
        length, count = blocks
        zeros = np.zeros((len(runs), 1, x.shape[2]))
        sums = np.cumsum(np.concatenate([zeros, x[runs]], axis=1), axis=1)
        for j in range(count):
            hi = np.maximum(idx + 1 - j * length, 0)
            lo = np.maximum(idx + 1 - (j + 1) * length, 0)
            cols.append((sums[:, hi] - sums[:, lo]) / length)
    cols.append(lag_bank[runs][:, idx])
    cols.append(np.ones((len(runs), len(idx), 1)))
    return np.concatenate(cols, axis=2), idx


def warp(v):
    return (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / 4


def main():
    ds = sys.argv[1]
    names = sys.argv[2:] or list(VARIANTS)
    m, x, y, split = load(ds)
    rate = m["sample_rate_hz"]
    std = np.array(m["normalization"]["output_std"])
    train = [i for i, s in enumerate(split) if s == "train"]
    test = [i for i, s in enumerate(split) if s == "test"]
    lag_bank = np.concatenate([laguerre(x, 0.3, 6, rate), laguerre(x, 1.0, 4, rate)], axis=2)
    print(f"{ds}: {len(train)} training runs, {len(test)} test runs; test RMSE after {SETTLE / rate:.0f} s\n")
    print("| features | columns | force N (LF, LR, RF, RR) | road raw mm | warp error N (reference) |")
    print("|---|---|---|---|---|")
    for name in names:
        lags, blocks = VARIANTS[name]
        a, _ = features(x, lag_bank, train, lags, blocks, 7)
        a = a.reshape(-1, a.shape[2])
        b = y[train][:, SETTLE::7].reshape(-1, y.shape[2])
        w = np.linalg.solve(a.T @ a + 1e-7 * len(a) * np.eye(a.shape[1]), a.T @ b)
        del a
        f, idx = features(x, lag_bank, test, lags, blocks, 3)
        pred, truth = (f @ w) * std, y[test][:, idx] * std
        rmse = np.sqrt(((pred - truth) ** 2).mean(axis=(0, 1)))
        we = np.sqrt(((warp(pred) - warp(truth)) ** 2).mean())
        wr = np.sqrt((warp(truth) ** 2).mean())
        force = ", ".join(f"{v:.0f}" for v in rmse[:4])
        road = ", ".join(f"{v * 1000:.2f}" for v in rmse[4:])
        print(f"| {name} | {w.shape[0] - 1} | {force} | {road} | {we:.0f} ({wr:.0f}) |", flush=True)


if __name__ == "__main__":
    main()
