"""An independent NumPy implementation of the wheelbase read-out (`roadsense fit`), from its
definition in src/estimators/wheelbase.rs's module documentation and CONVENTIONS.md: it reads a
read-out folder (model.json, weights.bin), a run CSV and roadsense's estimate of that run, computes
the estimate itself and exits 1 if the two differ by more than 1e-6 N or 1e-9 m.

usage: python3 scripts/check_wheelbase.py READOUT_DIR RUN.csv ESTIMATE.csv
  e.g. roadsense infer --estimator wheelbase --checkpoint checkpoints/paper-speed \\
           --input runs/c60.csv --out runs/est.csv
       python3 scripts/check_wheelbase.py checkpoints/paper-speed runs/c60.csv runs/est.csv

Features at sample i (inputs normalised by the model's mean and std): the inputs at the lags
{0} + taps from now; for n = 1 .. shifts, the inputs at the lags {0} + shifted_taps from the
fractional sample p_n where the distance travelled S_k = sum_{m<k} max(v_m, 0) dt was S_i - n l
(linear interpolation; zero before the run; none beyond max_history_s); block means of the
history from now. One read-out per start-up band and noise level (weights: readouts x 8 x
(features + 1), bias last); the noise level measured online from the inputs' fourth
differences (EXPORT.md, "noise-adaptive read-out": with `noise_criterion` the level of least
expected error, else the mean), the two nearest levels blended; then the
outputs denormalised and, with `load_transfer`, -/+ gain * a_x added to the front / rear forces
(a_x: the measured speed low-passed by a 2nd-order Butterworth settled at its first sample,
backward-differenced, 0 at the first sample).
"""
import csv
import json
import math
import sys

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from check_export import least_error_level  # noqa: E402  (EXPORT.md's level of least expected error)

WHEELS = ["lf", "lr", "rf", "rr"]


def span_lags(spans):
    lags, last = [], 0
    for s in spans:
        lag = last + s["every_samples"]
        while lag <= s["until_samples"]:
            lags.append(lag)
            lag += s["every_samples"]
        last = lags[-1] if lags else last
    return lags


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    names = rows[0]
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    return {n: data[:, j] for j, n in enumerate(names)}


def positions(distance, back):
    """p_i (fractional sample) where the distance was distance[i] - back, NaN before the run."""
    n = len(distance)
    target = distance - back
    # The latest sample at or before the target among samples 0..i.
    k = np.searchsorted(distance, target, side="right") - 1
    k = np.minimum(k, np.arange(n))
    p = np.full(n, np.nan)
    ok = target >= distance[0]
    idx = np.nonzero(ok)[0]
    for i in idx:
        ki = k[i]
        if ki >= i:
            p[i] = i
            continue
        step = distance[ki + 1] - distance[ki]
        p[i] = ki + ((target[i] - distance[ki]) / step if step > 0 else 0.0)
    return p


def features(meta, x, distance):
    c = meta["config"]
    rate = meta["sample_rate_hz"]
    samples, n = x.shape
    present = [0] + span_lags(c["taps"])
    shifted = [0] + span_lags(c.get("shifted_taps", []))
    blocks = c.get("blocks")
    block, count = (blocks["length_samples"], blocks["count"]) if blocks else (1, 0)
    max_history = round(c.get("max_history_s", 10.0) * rate)
    cols = []
    i = np.arange(samples)
    for lag in present:
        f = np.zeros((samples, n))
        f[lag:] = x[: samples - lag] if lag < samples else 0.0
        cols.append(f)
    for s in range(1, c["shifts"] + 1):
        p = positions(distance, s * c["wheelbase_m"])
        p[(i - p) > max_history] = np.nan
        for lag in shifted:
            f = np.zeros((samples, n))
            q = p - lag
            ok = ~np.isnan(q)
            k0 = np.floor(q[ok]).astype(int)
            fr = q[ok] - k0
            rows = np.nonzero(ok)[0]
            inside = k0 >= 0
            r, k, w = rows[inside], k0[inside], fr[inside]
            f[r] = x[k] * (1 - w)[:, None] + x[k + 1] * w[:, None]
            edge = k0 == -1
            f[rows[edge]] = x[0] * fr[edge][:, None]
            cols.append(f)
    sums = np.vstack([np.zeros((1, n)), np.cumsum(x, axis=0)])
    for j in range(count):
        hi = np.maximum(i + 1 - j * block, 0)
        lo = np.maximum(i + 1 - (j + 1) * block, 0)
        cols.append((sums[hi] - sums[lo]) / block)
    return np.hstack(cols)


def noise_levels(meta, x):
    """The level in force at every sample (the meter on the inputs rounded to f32)."""
    ref = np.array(meta["noise_reference"])
    prior = meta["config"].get("noise_levels", [0.0])[-1]
    v = x.astype(np.float32).astype(np.float64)
    samples = len(v)
    d4 = np.zeros_like(v)
    d4[4:] = v[4:] - 4 * v[3:-1] + 6 * v[2:-2] - 4 * v[1:-3] + v[:-4]
    sums = np.cumsum(d4**2, axis=0)
    out = np.empty(samples)
    level = prior
    for k in range(samples):
        taken = k + 1
        if taken >= 8 and ((taken <= 256 and taken & (taken - 1) == 0) or taken % 256 == 0):
            terms = max(taken - 4, 0)
            r = sums[k] / (terms * 70.0) / ref
            if meta.get("noise_criterion"):
                level = least_error_level(meta["config"]["noise_levels"], meta["noise_criterion"], r)
            else:
                level = float(np.mean(r))
        out[k] = level
    return out


def blend(levels, level):
    last = len(levels) - 1
    if last == 0 or level <= levels[0]:
        return 0, 0.0
    if level >= levels[last]:
        return last - 1, 1.0
    j = max(i for i, l in enumerate(levels) if l <= level)
    return j, (level - levels[j]) / (levels[j + 1] - levels[j])


def acceleration(speed, dt, fc):
    k = math.tan(math.pi * fc * dt)
    norm = 1 / (1 + math.sqrt(2) * k + k * k)
    b = [k * k * norm, 2 * k * k * norm, k * k * norm]
    a = [2 * (k * k - 1) * norm, (1 - math.sqrt(2) * k + k * k) * norm]
    x1 = x2 = y1 = y2 = speed[0]
    smooth = np.empty(len(speed))
    for i, x0 in enumerate(speed):
        y0 = b[0] * x0 + b[1] * x1 + b[2] * x2 - a[0] * y1 - a[1] * y2
        x2, x1, y2, y1 = x1, x0, y1, y0
        smooth[i] = y0
    ax = np.zeros(len(speed))
    ax[1:] = np.diff(smooth) / dt
    return ax


def estimate(folder, run):
    meta = json.load(open(f"{folder}/model.json"))
    c = meta["config"]
    nf, readouts = meta["features"], meta["readouts"]
    w = np.fromfile(f"{folder}/weights.bin", dtype="<f8").reshape(readouts, 8, nf + 1)
    t = run["t_s"]
    dt = t[1] - t[0]
    x = np.column_stack(
        [(run[name] - m) / s for name, m, s in zip(meta["input_names"], meta["input_mean"], meta["input_std"])]
    )
    speed = run["meas_speed_mps"]
    distance = np.concatenate([[0.0], np.cumsum(np.maximum(speed, 0.0) * dt)[:-1]])
    f = features(meta, x, distance)
    assert f.shape[1] == nf, (f.shape, nf)
    levels = c.get("noise_levels", [0.0])
    edges = c.get("startup_edges_samples", [])
    meter = noise_levels(meta, x)
    y = np.zeros((len(t), 8))
    for k in range(len(t)):
        band = sum(1 for e in edges if e <= k)
        j, tw = blend(levels, meter[k])
        nxt = min(j + 1, len(levels) - 1)
        for r, weight in ((band * len(levels) + j, 1 - tw), (band * len(levels) + nxt, tw)):
            if weight != 0.0:
                y[k] += weight * (w[r, :, :nf] @ f[k] + w[r, :, nf])
    y = y * np.array(meta["output_std"]) + np.array(meta["output_mean"])
    lt = meta.get("load_transfer")
    if lt:
        ax = acceleration(speed, dt, lt["lowpass_hz"])
        for o, wheel in enumerate(WHEELS):
            sign = -1.0 if wheel.endswith("f") else 1.0
            y[:, o] += sign * lt["gain_n_per_mps2"] * ax
    return y


def main():
    folder, run_csv, est_csv = sys.argv[1:4]
    run, est = read_csv(run_csv), read_csv(est_csv)
    y = estimate(folder, run)
    force = max(np.max(np.abs(y[:, o] - est[f"est_fz_{wh}_n"])) for o, wh in enumerate(WHEELS))
    road = max(np.max(np.abs(y[:, 4 + o] - est[f"est_road_{wh}_m"])) for o, wh in enumerate(WHEELS))
    print(f"check_wheelbase: largest difference {force:.3e} N, {road:.3e} m over {len(y)} samples")
    if not (force <= 1e-6 and road <= 1e-9):
        print("check_wheelbase: NumPy and roadsense disagree", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
