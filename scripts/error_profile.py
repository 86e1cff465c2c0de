"""How a force estimate's error develops over a run: RMSE per quarter second, split into the
force warp (lf − lr − rf + rr)/4 and the rest, beside Eq. 34's MRMSE and the plain RMSE after
1 s — to see how much of the MRMSE comes from the start, where the history is still empty.

usage: python3 scripts/error_profile.py RUN.csv EST.csv [RUN.csv EST.csv ...]   (needs numpy)
RUN.csv from `roadsense simulate`, EST.csv from `roadsense infer` on it; the figures are
means over the pairs given.
"""
import sys

import numpy as np

WHEELS = ["lf", "lr", "rf", "rr"]
SETTLE, SLICE, SLICES = 1000, 250, 12


def main():
    args = sys.argv[1:]
    if len(args) < 2 or len(args) % 2:
        sys.exit(__doc__)
    warp_rows, rest_rows, mrmse, after = [], [], [], []
    for run_path, est_path in zip(args[::2], args[1::2]):
        run = np.genfromtxt(run_path, delimiter=",", names=True)
        est = np.genfromtxt(est_path, delimiter=",", names=True)
        d = np.stack([est[f"est_fz_{w}_n"] - run[f"fz_{w}_n"] for w in WHEELS])
        warp = (d[0] - d[1] - d[2] + d[3]) / 4
        rest = d[0] - warp
        per = lambda e: [np.sqrt(np.mean(e[i * SLICE : (i + 1) * SLICE] ** 2)) for i in range(SLICES)]  # noqa: E731
        warp_rows.append(per(warp))
        rest_rows.append(per(rest))
        cum = np.sqrt(np.cumsum(d**2, axis=1) / np.arange(1, d.shape[1] + 1))
        mrmse.append(cum[:, SETTLE:].mean(axis=1))
        after.append(np.sqrt(np.mean(d[:, SETTLE:] ** 2, axis=1)))
    fmt = lambda v: " ".join(f"{x:4.0f}" for x in v)  # noqa: E731
    print(f"{len(mrmse)} runs; RMSE per {SLICE / 1000:.2f} s from the start, N:")
    print(f"  warp error          {fmt(np.mean(warp_rows, axis=0))}")
    print(f"  LF minus warp error {fmt(np.mean(rest_rows, axis=0))}")
    print(f"MRMSE (Eq. 34) LF LR RF RR: {fmt(np.mean(mrmse, axis=0))}")
    print(f"RMSE after 1 s LF LR RF RR: {fmt(np.mean(after, axis=0))}")


if __name__ == "__main__":
    main()
