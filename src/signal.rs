//! Signal processing shared by the datasets, the LSTM's inputs and the metrics: the one
//! second-order Butterworth design (bilinear transform with pre-warping) and its biquad.

/// Which Butterworth section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    Low,
    High,
}

/// A biquad `y[n] = b0 x[n] + b1 x[n−1] + b2 x[n−2] − a1 y[n−1] − a2 y[n−2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    /// `[b0, b1, b2, a1, a2]`.
    pub coefficients: [f64; 5],
    pass: Pass,
}

impl Biquad {
    /// The second-order Butterworth low- or high-pass at `cutoff_hz` for `sample_rate_hz`:
    /// `k = tan(π f_c/f_s)`, `n = 1 + √2 k + k²`, low-pass `b = k²/n·[1, 2, 1]`, high-pass
    /// `b = [1, −2, 1]/n`, both `a = [2(k² − 1)/n, (1 − √2 k + k²)/n]`.
    pub fn butterworth(pass: Pass, cutoff_hz: f64, sample_rate_hz: f64) -> Biquad {
        let k = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
        let sqrt2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + sqrt2 * k + k * k);
        let (b0, b1, b2) = match pass {
            Pass::Low => (k * k * norm, 2.0 * k * k * norm, k * k * norm),
            Pass::High => (norm, -2.0 * norm, norm),
        };
        Biquad {
            coefficients: [
                b0,
                b1,
                b2,
                2.0 * (k * k - 1.0) * norm,
                (1.0 - sqrt2 * k + k * k) * norm,
            ],
            pass,
        }
    }

    /// Run causally over `x` from the steady state of a constant input equal to `x[0]` (the
    /// input history at x[0]; the output history at x[0] for a low-pass, 0 for a high-pass:
    /// scipy's `lfilter_zi`), so a signal that starts off zero gives no start-up kick.
    pub fn run(&self, x: &[f64]) -> Vec<f64> {
        let mut state = self.settled_at(x.first().copied().unwrap_or(0.0));
        x.iter().map(|&x0| state.step(x0)).collect()
    }

    /// The filter one sample at a time, settled at a constant input `first` (as [`run`]
    /// starts): a stream's causal filter gives `run`'s values bit for bit.
    ///
    /// [`run`]: Biquad::run
    pub fn settled_at(&self, first: f64) -> BiquadState {
        let y_start = match self.pass {
            Pass::Low => first,
            Pass::High => 0.0,
        };
        BiquadState {
            coefficients: self.coefficients,
            x: [first, first],
            y: [y_start, y_start],
        }
    }
}

/// A [`Biquad`]'s two past inputs and outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiquadState {
    coefficients: [f64; 5],
    x: [f64; 2],
    y: [f64; 2],
}

impl BiquadState {
    /// The next output for input `x0`.
    pub fn step(&mut self, x0: f64) -> f64 {
        let c = &self.coefficients;
        let y0 =
            c[0] * x0 + c[1] * self.x[0] + c[2] * self.x[1] - c[3] * self.y[0] - c[4] * self.y[1];
        self.x = [x0, self.x[0]];
        self.y = [y0, self.y[0]];
        y0
    }
}

/// The anti-alias filter before taking every `decimation`-th sample: the causal Butterworth
/// low-pass at 0.4 × the decimated rate (EXPORT.md); the signal itself when `decimation` is 1.
pub fn anti_alias(x: &[f64], decimation: usize, sample_rate_hz: f64) -> Vec<f64> {
    if decimation > 1 {
        Biquad::butterworth(
            Pass::Low,
            0.4 * sample_rate_hz / decimation as f64,
            sample_rate_hz,
        )
        .run(x)
    } else {
        x.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The magnitude response at the cut-off is 1/√2 (−3 dB) for both passes, and the DC
    /// gains are 1 (low) and 0 (high): the Butterworth definition, |H|² = 1/(1 + (f/fc)^±4).
    #[test]
    fn responses_follow_the_butterworth_definition() {
        let (fc, fs) = (30.0, 1000.0);
        for (pass, dc) in [(Pass::Low, 1.0), (Pass::High, 0.0)] {
            let q = Biquad::butterworth(pass, fc, fs);
            let c = q.coefficients;
            let gain = |f: f64| {
                let w = std::f64::consts::TAU * f / fs;
                let z1 = num_complex_like(-w);
                let z2 = num_complex_like(-2.0 * w);
                let num = add3((c[0], 0.0), mul((c[1], 0.0), z1), mul((c[2], 0.0), z2));
                let den = add3((1.0, 0.0), mul((c[3], 0.0), z1), mul((c[4], 0.0), z2));
                (num.0.hypot(num.1)) / (den.0.hypot(den.1))
            };
            assert!(
                (gain(fc) - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12,
                "{pass:?}"
            );
            assert!((gain(0.0) - dc).abs() < 1e-12, "{pass:?}");
        }
    }

    fn num_complex_like(phase: f64) -> (f64, f64) {
        (phase.cos(), phase.sin())
    }
    fn mul(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
        (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
    }
    fn add3(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> (f64, f64) {
        (a.0 + b.0 + c.0, a.1 + b.1 + c.1)
    }
}
