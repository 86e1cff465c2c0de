"""What start-up gains buy the FIR read-out under Eq. 34 — a linear study on a roadsense dataset.

Eq. 34's RMSE(k) runs from the first sample, so the first second, when the read-out's history
is still empty (zeros before the start), weighs on every later RMSE(k). One read-out fitted on
all ages serves the empty and the full history alike; a Kalman filter's gain instead changes
as its covariance converges. This fits the read-out's features (dense taps 1 ms to 60 ms,
2 ms to 0.5 s, 5 ms to 1 s, 150 block means of 20 ms) once over all ages, and once per age
band (the sample's index since the run's start), on the training runs; it scores both on the
test runs by Eq. 34 (mean over runs of the mean RMSE(k) for t >= 1 s) and by the plain RMSE
after 1 s.

usage: python3 scripts/startup_study.py DATASET_DIR [EDGES_MS]   (needs numpy; ~10 min)
       EDGES_MS: comma-separated band edges in ms, default 125,250,375,500,750,1000,1500,2000,3000
"""
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from memory_study import SETTLE, load  # noqa: E402

LAGS = list(range(0, 60)) + list(range(60, 500, 2)) + list(range(500, 1000, 5))
BLOCK, COUNT = 20, 150
FIRST = 119  # the first training window's last sample (window 120)


def features(x):
    """Features of every sample of the runs x [runs, samples, inputs] (zeros before the start)."""
    r, s, n = x.shape
    cols = []
    for lag in LAGS:
        d = np.zeros((r, s, n))
        d[:, lag:] = x[:, : s - lag]
        cols.append(d)
    sums = np.cumsum(np.concatenate([np.zeros((r, 1, n)), x], axis=1), axis=1)
    idx = np.arange(s)
    for j in range(COUNT):
        hi = np.maximum(idx + 1 - j * BLOCK, 0)
        lo = np.maximum(idx + 1 - (j + 1) * BLOCK, 0)
        cols.append((sums[:, hi] - sums[:, lo]) / BLOCK)
    cols.append(np.ones((r, s, 1)))
    return np.concatenate(cols, axis=2)


def eq34(err):
    """Eq. 34 averaged over t >= 1 s, per run and output: err [runs, samples, outputs]."""
    k = np.arange(1, err.shape[1] + 1)[None, :, None]
    rmse_k = np.sqrt(np.cumsum(err**2, axis=1) / k)
    return rmse_k[:, SETTLE:].mean(axis=1)


def main():
    ds = sys.argv[1]
    edges = [int(e) for e in (sys.argv[2] if len(sys.argv) > 2 else "125,250,375,500,750,1000,1500,2000,3000").split(",")]
    m, x, y, split = load(ds)
    std = np.array(m["normalization"]["output_std"])
    train = [i for i, s in enumerate(split) if s == "train"]
    test = [i for i, s in enumerate(split) if s == "test"]
    bands = list(zip([FIRST] + edges, edges + [x.shape[1]]))
    nf = len(LAGS) * x.shape[2] + COUNT * x.shape[2] + 1
    print(f"{ds}: {len(train)} training runs, {len(test)} test runs, {nf} features, bands (samples) {bands}")
    ata = np.zeros((len(bands), nf, nf))
    atb = np.zeros((len(bands), nf, y.shape[2]))
    rows = np.zeros(len(bands))
    for c in range(0, len(train), 16):
        runs = train[c : c + 16]
        f = features(x[runs])
        for b, (lo, hi) in enumerate(bands):
            step = 2 if hi - lo <= 1000 else 8
            a = f[:, lo:hi:step].reshape(-1, nf)
            t = y[runs][:, lo:hi:step].reshape(-1, y.shape[2])
            ata[b] += a.T @ a
            atb[b] += a.T @ t
            rows[b] += len(a)
        print(f"  fit: {c + len(runs)}/{len(train)} runs", file=sys.stderr, flush=True)
    # One read-out over all ages: the bands' rows weighted as the single fit weighs them
    # (every sample counts once per `step`; rescale each band to one row per sample).
    scale = np.array([2.0 if hi - lo <= 1000 else 8.0 for lo, hi in bands])
    ridge = lambda n: 1e-7 * n * np.eye(nf)  # noqa: E731
    all_ata = (ata * scale[:, None, None]).sum(axis=0)
    all_atb = (atb * scale[:, None, None]).sum(axis=0)
    w_all = np.linalg.solve(all_ata + ridge((rows * scale).sum()), all_atb)
    w_band = [np.linalg.solve(ata[b] + ridge(rows[b]) + 1e-3 * np.eye(nf), atb[b]) for b in range(len(bands))]
    scores = {"one read-out": [], "per age band": []}
    plain = {"one read-out": [], "per age band": []}
    for c in range(0, len(test), 16):
        runs = test[c : c + 16]
        f = features(x[runs])
        truth = y[runs] * std
        pred_all = (f @ w_all) * std
        pred_band = np.empty_like(pred_all)
        pred_band[:, :FIRST] = (f[:, :FIRST] @ w_band[0]) * std
        for b, (lo, hi) in enumerate(bands):
            pred_band[:, lo:hi] = (f[:, lo:hi] @ w_band[b]) * std
        for name, p in (("one read-out", pred_all), ("per age band", pred_band)):
            scores[name].append(eq34(p - truth))
            plain[name].append(((p - truth)[:, SETTLE:] ** 2).mean(axis=1))
    print("\n| read-out | Eq. 34 force N (LF, LR, RF, RR) | Eq. 34 road raw mm | plain RMSE after 1 s, force N |")
    print("|---|---|---|---|")
    for name in scores:
        s = np.concatenate(scores[name]).mean(axis=0)
        p = np.sqrt(np.concatenate(plain[name]).mean(axis=0))
        fmt = lambda v, k: ", ".join(f"{u * k:.{0 if k == 1 else 2}f}" for u in v)  # noqa: E731
        print(f"| {name} | {fmt(s[:4], 1)} | {fmt(s[4:], 1000)} | {fmt(p[:4], 1)} |")


if __name__ == "__main__":
    main()
