//! Metrics of CONVENTIONS.md: RMSE(k) (paper Eq. 34), MRMSE, plain RMSE, peak error, the
//! band-limited variants through a zero-phase Butterworth high-pass, warp, and Eq. 35.

/// The settling time Eq. 34's MRMSE starts after unless a config says otherwise, s
/// (CONVENTIONS.md).
pub const DEFAULT_SETTLE_S: f64 = 1.0;

/// RMSE(k) = sqrt((1/k) Σ_{i≤k} (y_i − ŷ_i)²) for every k (paper Eq. 34).
pub fn rmse_k(truth: &[f64], estimate: &[f64]) -> Vec<f64> {
    let mut sum = 0.0;
    truth
        .iter()
        .zip(estimate)
        .enumerate()
        .map(|(i, (y, e))| {
            sum += (y - e) * (y - e);
            (sum / (i + 1) as f64).sqrt()
        })
        .collect()
}

/// MRMSE: the mean of RMSE(k) over the samples with t ≥ `settle_s`.
pub fn mrmse(t_s: &[f64], truth: &[f64], estimate: &[f64], settle_s: f64) -> f64 {
    let r = rmse_k(truth, estimate);
    let (sum, count) = t_s
        .iter()
        .zip(&r)
        .filter(|(t, _)| **t >= settle_s)
        .fold((0.0, 0usize), |(s, c), (_, v)| (s + v, c + 1));
    if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    }
}

/// Plain RMSE over the samples with t ≥ `settle_s`.
pub fn rmse(t_s: &[f64], truth: &[f64], estimate: &[f64], settle_s: f64) -> f64 {
    let (sum, count) = t_s
        .iter()
        .zip(truth.iter().zip(estimate))
        .filter(|(t, _)| **t >= settle_s)
        .fold((0.0, 0usize), |(s, c), (_, (y, e))| {
            (s + (y - e) * (y - e), c + 1)
        });
    if count == 0 {
        f64::NAN
    } else {
        (sum / count as f64).sqrt()
    }
}

/// Largest absolute error over the samples with t ≥ `settle_s`.
pub fn peak_error(t_s: &[f64], truth: &[f64], estimate: &[f64], settle_s: f64) -> f64 {
    t_s.iter()
        .zip(truth.iter().zip(estimate))
        .filter(|(t, _)| **t >= settle_s)
        .map(|(_, (y, e))| (y - e).abs())
        .fold(0.0, f64::max)
}

/// Zero-phase high-pass: the Butterworth filter run forward and backward over the signal
/// extended at both ends by odd reflection (as `scipy.signal.filtfilt` does), so the
/// magnitude response is |H|² = 1/(1 + (fc/f)⁴) and the phase is zero.
pub fn highpass_zero_phase(signal: &[f64], cutoff_hz: f64, sample_rate_hz: f64) -> Vec<f64> {
    let n = signal.len();
    if n < 3 {
        return vec![0.0; n];
    }
    let filter =
        crate::signal::Biquad::butterworth(crate::signal::Pass::High, cutoff_hz, sample_rate_hz);
    let pad = ((3.0 * sample_rate_hz / cutoff_hz).ceil() as usize).min(n - 1);
    let (first, last) = (signal[0], signal[n - 1]);
    let mut extended = Vec::with_capacity(n + 2 * pad);
    extended.extend((1..=pad).rev().map(|i| 2.0 * first - signal[i]));
    extended.extend_from_slice(signal);
    extended.extend((1..=pad).map(|i| 2.0 * last - signal[n - 1 - i]));
    let mut forward = filter.run(&extended);
    forward.reverse();
    let mut both = filter.run(&forward);
    both.reverse();
    both[pad..pad + n].to_vec()
}

/// Warp component of four per-wheel signals: (lf − lr − rf + rr)/4.
pub fn warp(lf: &[f64], lr: &[f64], rf: &[f64], rr: &[f64]) -> Vec<f64> {
    (0..lf.len())
        .map(|i| (lf[i] - lr[i] - rf[i] + rr[i]) / 4.0)
        .collect()
}

/// Relative error to nominal (paper Eq. 35), in per cent: (case − nominal)/nominal·100.
pub fn relative_error_percent(case: f64, nominal: f64) -> f64 {
    (case - nominal) / nominal * 100.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_k_is_the_running_root_mean_square() {
        let r = rmse_k(&[0.0, 0.0, 0.0], &[3.0, 4.0, 0.0]);
        assert!((r[0] - 3.0).abs() < 1e-12);
        assert!((r[1] - (12.5f64).sqrt()).abs() < 1e-12);
        assert!((r[2] - (25.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let t = [0.0, 1.0, 2.0];
        assert!((mrmse(&t, &[0.0; 3], &[3.0, 4.0, 0.0], 1.0) - 0.5 * (r[1] + r[2])).abs() < 1e-12);
    }

    #[test]
    fn zero_phase_highpass_keeps_fast_and_removes_slow_content() {
        let fs = 1000.0;
        let n = 20_000;
        let sine = |f: f64| {
            (0..n)
                .map(|k| (std::f64::consts::TAU * f * k as f64 / fs).sin())
                .collect::<Vec<_>>()
        };
        // Far above the cutoff: unchanged, no phase shift.
        let fast = sine(5.0);
        let out = highpass_zero_phase(&fast, 0.5, fs);
        let worst = out[2000..18000]
            .iter()
            .zip(&fast[2000..18000])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "5 Hz passes: {worst}");
        // At the cutoff, filtfilt halves the amplitude (|H|² = 1/2).
        let at = highpass_zero_phase(&sine(0.5), 0.5, fs);
        let amp = at[5000..15000].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((amp - 0.5).abs() < 0.01, "amplitude at the cutoff {amp}");
        // A constant offset disappears.
        let offset = highpass_zero_phase(&vec![0.3; n], 0.5, fs);
        assert!(offset.iter().all(|v| v.abs() < 1e-9));
    }
}
