"""What body sensors can know of a payload at constant speed (BENCHMARKS.md, "The paper sensor
set under payload: a bound"). NumPy only.

A quarter car of the Table 2 car (m_s/4, m_u, k, c, k_t; configs/vehicle/paper_sedan.json)
driven at 60 km/h over an ISO 8608 road: its body acceleration is a Gaussian stationary process
with spectrum S(f) = |(2πf)² H(f; m_s)|² S_road(f) + noise. Its Whittle Fisher information on
(m_s, road amplitude, road slope w) over T seconds is F_ij = T ∫ ∂_i ln S ∂_j ln S df; the road's
amplitude and slope are nuisance parameters (no estimator knows the road's class in advance).
The Cramér–Rao bound (F⁻¹)_mm is the least variance of an unbiased mass estimate from T s of
the body's heave; the Van Trees bound 1 / (E F + J_prior) holds for any estimator given a
prior (here Gaussian, sd 15 %: the ±15 % payload). A causal estimator has only t s at time t, so
its static-load error at a front wheel is at least 610 N / 15 % × the posterior sd at t
(610 N: the static load change of +15 % m_s, measured); Eq. 34 over a 9 s run scored from 1 s
turns that into a least MRMSE. Four corners observed independently is an upper bound on the
information the five body signals carry (heave, pitch and roll mix the four corners).

usage: python3 scripts/payload_bound.py
"""
import numpy as np

MS0, MU, K, C, KT = 1370.0 / 4, 40.0, 30000.0, 3000.0, 240000.0
V = 60 / 3.6
FS = 1000.0
FRONT_STATIC_N_PER_15_PERCENT = 610.0


def ln_spectrum(f, ms, ln_amplitude, w, noise_psd):
    s = 2j * np.pi * f
    num = KT * (C * s + K)
    den = (ms * s**2 + C * s + K) * (MU * s**2 + C * s + K + KT) - (C * s + K) ** 2
    n = f / V
    road = np.exp(ln_amplitude) * (n / 0.1) ** (-w) / V
    return np.log(np.abs(s**2 * num / den) ** 2 * road + noise_psd)


def relative_sd(seconds, noise_var, slope_unknown=True, corners=1):
    f = np.linspace(0.1, FS / 2, 200_000)
    df = f[1] - f[0]
    theta = np.array([MS0, np.log(16e-6), 2.0])
    which = [0, 1, 2] if slope_unknown else [0, 1]
    grads = []
    for i in which:
        h = np.zeros(3)
        h[i] = 1e-4 * max(abs(theta[i]), 1.0)
        npsd = noise_var / (FS / 2)
        grads.append(
            (ln_spectrum(f, *(theta + h), npsd) - ln_spectrum(f, *(theta - h), npsd)) / (2 * h[i])
        )
    g = np.array(grads)
    fisher = corners * seconds * (g @ g.T) * df
    return np.sqrt(np.linalg.inv(fisher)[0, 0]) / MS0


def main():
    print("Cramér–Rao bound, relative sd of m_s from T s of one corner's body acceleration")
    print("| accelerometer noise sd | T = 1 s | T = 9 s | T = 60 s |")
    print("|---|---|---|---|")
    for sd in [0.0, 0.01, 0.05]:
        cells = [f"{100 * relative_sd(t, max(sd, 1e-6) ** 2):.1f} %" for t in (1.0, 9.0, 60.0)]
        print(f"| {sd} m/s² | " + " | ".join(cells) + " |")
    print()
    print("Van Trees bound on a causal estimate, prior sd 15 %, front-wheel static load")
    print("| corners observed | error at 1 s | error at 9 s | MRMSE of it (Eq. 34, from 1 s) | with `paper`'s 258 N nominal in quadrature |")
    print("|---|---|---|---|---|")
    sd1 = relative_sd(1.0, 1e-12)
    t = np.arange(1, 9001) / 1000.0
    for corners in [1, 4]:
        post = 1 / np.sqrt(1 / 0.15**2 + corners * t / sd1**2)
        e = FRONT_STATIC_N_PER_15_PERCENT / 0.15 * post
        rmse_k = np.sqrt(np.cumsum(e**2) / np.arange(1, len(e) + 1))
        m = np.mean(rmse_k[t >= 1.0])
        print(f"| {corners} | {e[999]:.0f} N | {e[-1]:.0f} N | {m:.0f} N | {np.hypot(m, 258):.0f} N |")


if __name__ == "__main__":
    main()
