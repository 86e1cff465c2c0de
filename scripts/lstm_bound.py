#!/usr/bin/env python3
"""What bounds an LSTM training step on this machine: the time of its matrix products alone.

The benchmark model of `roadsense bench` and `scripts/bench_pytorch.py` (5 inputs, 2 LSTM
layers of H, window T = 120, mini-batch B = 100, linear head to 8) spends one training step
in these products (the same for any implementation that back-propagates through time):

  per layer l (inputs I_l = 5, then H):
    forward   input projection   [B·T × I_l] · [I_l × 4H]          once
              recurrent          [B × H] · [H × 4H]                T times, one after another
    backward  recurrent          [B × 4H] · [4H × H]               T times, one after another
              weight gradient    [(H + I_l) × B·T] · [B·T × 4H]    once
              input gradient     [B·T × 4H] · [4H × I_l]           once (layer 2 only)

Each product is timed here with PyTorch's own `torch.mm` (its BLAS: MKL/oneDNN on x86) on the
same thread count as the benchmarks, and summed: a lower bound on the step for an
implementation whose every product runs at PyTorch's BLAS speed and whose element-wise work
(gates, activations, Adam, dropout) costs nothing. The recurrent products cannot be batched
over time (step t needs h_{t-1}), so their shape, not the machine's peak, sets their speed.

    python3 scripts/lstm_bound.py [--threads 2] [--pytorch BENCHMARKS.pytorch.json]

With --pytorch (a JSON of `scripts/bench_pytorch.py`) it prints PyTorch's measured step beside
the bound and the step a roadsense 1.5× PyTorch would need.
"""

import argparse
import json
import os
import time

import torch


def mm_time(m, k, n, repeats):
    """Median seconds of one [m × k]·[k × n] product, f32."""
    a = torch.randn(m, k)
    b = torch.randn(k, n)
    c = torch.empty(m, n)
    for _ in range(3):
        torch.mm(a, b, out=c)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(a, b, out=c)
        samples.append(time.perf_counter() - start)
    samples.sort()
    return samples[len(samples) // 2]


def bound(hidden, batch=100, steps=120, inputs=5, repeats=51):
    g4 = 4 * hidden
    rows = batch * steps
    parts = {}
    rec_f = mm_time(batch, hidden, g4, repeats)
    rec_b = mm_time(batch, g4, hidden, repeats)
    for layer, i in enumerate([inputs, hidden], start=1):
        parts[f"layer {layer} input projection"] = mm_time(rows, i, g4, 7)
        parts[f"layer {layer} recurrent forward ({steps} steps)"] = steps * rec_f
        parts[f"layer {layer} recurrent backward ({steps} steps)"] = steps * rec_b
        parts[f"layer {layer} weight gradient"] = mm_time(hidden + i, rows, g4, 7)
        if layer == 2:
            parts[f"layer {layer} input gradient"] = mm_time(rows, g4, i, 7)
    flops = 0
    for i in [inputs, hidden]:
        flops += 2 * rows * i * g4 + 2 * steps * batch * hidden * g4  # forward
        flops += 2 * steps * batch * g4 * hidden + 2 * (hidden + i) * rows * g4  # backward
    flops += 2 * rows * g4 * hidden  # layer 2's input gradient
    return parts, flops, (rec_f, rec_b)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--pytorch", help="a JSON written by scripts/bench_pytorch.py")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    measured = {}
    if args.pytorch:
        with open(args.pytorch) as f:
            report = json.load(f)
        measured = {t["key"]: t["median_s"] for t in report["timings"]}
    big = mm_time(2048, 2048, 2048, 5)
    print(f"PyTorch {torch.__version__}, {args.threads} threads; "
          f"torch.mm 2048³: {2 * 2048 ** 3 / big / 1e9:.0f} GFLOP/s\n")
    for hidden in (64, 128):
        parts, flops, (rec_f, rec_b) = bound(hidden)
        total = sum(parts.values())
        print(f"2 × {hidden}, batch 100 × 120: {flops / 1e9:.2f} GFLOP of products per step")
        print(f"  recurrent products: forward {rec_f * 1e6:.1f} µs "
              f"({2 * 100 * hidden * 4 * hidden / rec_f / 1e9:.0f} GFLOP/s), "
              f"backward {rec_b * 1e6:.1f} µs each")
        for name, t in parts.items():
            print(f"  {name:42} {t * 1e3:8.2f} ms")
        print(f"  products alone (the bound)                 {total * 1e3:8.2f} ms "
              f"= {total * 1e6 / 100:.0f} µs per window")
        key = f"lstm_train_h{hidden}"
        if key in measured:
            step = measured[key] * 100
            print(f"  PyTorch's measured step                    {step * 1e3:8.2f} ms "
                  f"(the bound is {total / step:.0%} of it)")
            print(f"  1.5 × PyTorch needs a step of              {step / 1.5 * 1e3:8.2f} ms "
                  f"= {step / 1.5 / total:.2f} × the bound")
        print()


if __name__ == "__main__":
    main()
