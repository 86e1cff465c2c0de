"""Golden values for roadsense's zero-phase high-pass (src/eval/metrics.rs):
scipy.signal.filtfilt with a 2nd-order Butterworth high-pass at 0.5 Hz, fs = 1 kHz,
padlen = min(3·fs/fc, n − 1) (roadsense's odd-reflection padding).
Writes tests/data/filtfilt_scipy.csv (columns x, y). Run: python3 scripts/golden_filtfilt.py
"""
import numpy as np
from scipy.signal import butter, filtfilt

rng = np.random.default_rng(7)
n = 3000
t = np.arange(n) / 1000.0
x = np.cumsum(rng.standard_normal(n)) * 1e-3 + 0.01 * np.sin(2 * np.pi * 3.0 * t) + 0.02
b, a = butter(2, 0.5 / 500.0, "high")
y = filtfilt(b, a, x, padtype="odd", padlen=min(6000, n - 1))
with open("tests/data/filtfilt_scipy.csv", "w") as f:
    f.write("x,y\n")
    for xi, yi in zip(x, y):
        f.write(f"{float(xi)!r},{float(yi)!r}\n")
