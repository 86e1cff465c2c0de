#!/usr/bin/env python3
"""The reference side of roadsense's LSTM benchmarks: the same model in PyTorch.

Same sizes as `roadsense bench` (5 inputs, 2 LSTM layers of 64 or 128, dropout 0.2 between
layers and before the linear head to 8 outputs, window 120, mini-batch 100, MSE loss, Adam
with lr 1e-3 and PyTorch's default epsilon, f32), the same thread count, medians over
repeats after warm-up. Writes a JSON whose keys match roadsense's (`--pytorch FILE`).

    python3 scripts/bench_pytorch.py --out /tmp/pytorch.json [--threads 2] [--quick]
"""

import argparse
import json
import os
import platform
import statistics
import time

import torch
from torch import nn


class Estimator(nn.Module):
    def __init__(self, hidden):
        super().__init__()
        self.lstm = nn.LSTM(5, hidden, num_layers=2, dropout=0.2, batch_first=True)
        self.dropout = nn.Dropout(0.2)
        self.head = nn.Linear(hidden, 8)

    def forward(self, x, state=None):
        out, state = self.lstm(x, state)
        return self.head(self.dropout(out[:, -1, :])), state


def timed(fn, warmup, repeats):
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    samples.sort()
    return {"median_s": samples[len(samples) // 2], "min_s": samples[0],
            "max_s": samples[-1], "repeats": repeats}


def per(entry, n):
    return {k: (v / n if k.endswith("_s") else v) for k, v in entry.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    warmup, repeats = (1, 2) if args.quick else (3, 15)
    timings = []

    for hidden in (64, 128):
        model = Estimator(hidden)
        model.train()
        optim = torch.optim.Adam(model.parameters(), lr=1e-3)
        x = torch.randn(100, 120, 5)
        y = torch.randn(100, 8)

        def step():
            optim.zero_grad(set_to_none=True)
            pred, _ = model(x)
            loss = ((pred - y) ** 2).mean()
            loss.backward()
            optim.step()

        t = per(timed(step, warmup, repeats), 100)
        timings.append({"key": f"lstm_train_h{hidden}", **t,
                        "name": f"training 2x{hidden}, per window ({1 / t['median_s']:.0f} windows/s)"})

    with torch.inference_mode():
        batch = torch.randn(1000, 120, 5)
        for hidden, key in ((128, "lstm_infer_h128_b1000"), (64, "lstm_infer_b1000")):
            model = Estimator(hidden).eval()
            t = per(timed(lambda: model(batch), 1, 2 if args.quick else 7), 1000)
            timings.append({"key": key, **t,
                            "name": f"batched inference 2x{hidden}, b=1000, per window"})
        one = torch.randn(1, 120, 5)
        t = timed(lambda: model(one), 5, 3 if args.quick else 51)
        timings.append({"key": "lstm_window_b1", **t, "name": "one window, batch 1"})
        sample = torch.randn(1, 1, 5)
        _, state = model(sample)
        steps = 1000

        def stream():
            s = state
            for _ in range(steps):
                _, s = model(sample, s)

        t = per(timed(stream, 1, 3 if args.quick else 11), steps)
        timings.append({"key": "lstm_stream_step", **t, "name": "one streaming step, state carried"})

        # A 9 s run at 1 kHz (9001 samples) end to end, as roadsense's LstmRunner does it.
        run = torch.randn(9001, 5)

        def window_mode():
            outs = []
            for k in range(119):  # the first samples see shorter windows
                outs.append(model(run[None, : k + 1])[0])
            windows = run.unfold(0, 120, 1).permute(0, 2, 1)  # [8882, 120, 5]
            for b in range(0, windows.shape[0], 512):
                outs.append(model(windows[b:b + 512].contiguous())[0])
            return torch.cat(outs)

        def streaming_mode():
            s = None
            outs = []
            for k in range(run.shape[0]):
                y, s = model(run[None, k:k + 1], s)
                outs.append(y)
            return torch.cat(outs)

        def whole_run():
            out, _ = model.lstm(run[None])
            return model.head(out[0])

        timings.append({"key": "lstm_run9s_whole_2x64", **timed(whole_run, 1, 3 if args.quick else 11),
                        "name": "9 s run at once (nn.LSTM over the sequence)"})
        r = 1 if args.quick else 3
        timings.append({"key": "lstm_run9s_window", **timed(window_mode, 1, r),
                        "name": "9 s run, window mode"})
        timings.append({"key": "lstm_run9s_stream", **timed(streaming_mode, 1, r),
                        "name": "9 s run, streaming mode"})

    report = {"torch_version": torch.__version__, "threads": args.threads,
              "machine": platform.processor() or platform.machine(),
              "python": platform.python_version(), "timings": timings}
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    os.replace(tmp, args.out)
    for t in timings:
        print(f"{t['name']:<50} median {t['median_s'] * 1e3:10.4f} ms")


if __name__ == "__main__":
    main()
