#!/usr/bin/env python3
"""Summarise the rounds of `scripts/bench.sh`: PyTorch and roadsense measured alternately
(P1, R1, P2, R2, ...) on one machine, so slow drifts of a shared machine's speed hit both
sides alike. For every LSTM figure both sides measured: the ratio PyTorch time / roadsense
time of each round (medians within the round) and the median ratio over rounds.

    python3 scripts/bench_rounds.py OUT.md P1.json R1.json [P2.json R2.json ...]

Writes a table between the markers below in OUT.md (appended at the end if they are
missing), atomically.
"""
import json
import os
import statistics
import sys

BEGIN = "<!-- scripts/bench.sh rounds: begin (generated, do not edit) -->"
END = "<!-- scripts/bench.sh rounds: end -->"


def figures(path):
    with open(path) as f:
        d = json.load(f)
    return d, {t["key"]: t for t in d["timings"] if t.get("key")}


def main():
    if len(sys.argv) < 4 or len(sys.argv) % 2 != 0:
        sys.exit("usage: bench_rounds.py OUT.md P1.json R1.json [P2.json R2.json ...]")
    out = sys.argv[1]
    pairs = [(figures(p), figures(r)) for p, r in zip(sys.argv[2::2], sys.argv[3::2])]
    keys = [k for k in pairs[-1][1][1] if all(k in p[1] and k in r[1] for p, r in pairs)]
    (_, _), (last_meta, last) = pairs[-1]
    torch = pairs[-1][0][0].get("torch_version", "?")
    lines = [
        BEGIN,
        "",
        f"**Side by side in {len(pairs)} alternating rounds** (PyTorch {torch}, then roadsense, "
        f"{len(pairs)} times; roadsense {last_meta.get('git_revision', '?')}, "
        f"{last_meta.get('date', '?')}, {machine(last_meta)}). Ratio = PyTorch time / "
        "roadsense time of the same round (above 1 roadsense is faster); the verdict uses the "
        "median over rounds.",
        "",
        "| figure | " + " | ".join(f"round {i + 1}" for i in range(len(pairs)))
        + " | median ratio | roadsense median | PyTorch median |",
        "|---|" + "---|" * len(pairs) + "---|---|---|",
    ]
    for k in keys:
        ratios = [p[1][k]["median_s"] / r[1][k]["median_s"] for p, r in pairs]
        rs = statistics.median(r[1][k]["median_s"] for _, r in pairs)
        ps = statistics.median(p[1][k]["median_s"] for p, _ in pairs)
        name = last[k]["name"].split(" → ")[0]
        lines.append(
            f"| {name} | " + " | ".join(f"{x:.2f}×" for x in ratios)
            + f" | **{statistics.median(ratios):.2f}×** | {fmt(rs)} | {fmt(ps)} |"
        )
    lines += ["", END]
    block = "\n".join(lines)
    text = open(out).read() if os.path.exists(out) else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, out)
    print(block)


def machine(meta):
    m = meta.get("machine", {})
    if isinstance(m, dict):
        return f"{m.get('cpu_model', '?')}, {m.get('cores', '?')} cores"
    return str(m)


def fmt(s):
    if s >= 1.0:
        return f"{s:.3f} s"
    return f"{s * 1e3:.3f} ms" if s >= 1e-3 else f"{s * 1e6:.2f} µs"


if __name__ == "__main__":
    main()
