//! ISO 8608 road classes, the displacement PSD and its synthesis by inverse FFT.
//!
//! `Gd(n) = Gd(n0)·(n/n0)^(−w)` with n0 = 0.1 cycle/m. The profile is a sum of cosines
//! `z(x) = Σ A_k cos(2π n_k x + φ_k)` with `A_k = sqrt(2·Gd(n_k)·Δn)` and random phases,
//! evaluated by one inverse real FFT. The factor 2 makes `Gd` a one-sided PSD: the mean
//! square of the profile is `Σ A_k²/2 = Σ Gd(n_k) Δn ≈ ∫ Gd dn` (the known factor-2 trap).

use crate::error::{Error, Result};
use rand::RngExt;
use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

/// Reference spatial frequency of ISO 8608, cycle/m.
pub const N0_CPM: f64 = 0.1;

/// An ISO 8608 road class, A (smoothest) to H.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RoadClass {
    A,
    B,
    C,
    D,
    E,
    F,
    G,
    H,
}

impl RoadClass {
    /// All classes from A to H.
    pub const ALL: [RoadClass; 8] = [
        RoadClass::A,
        RoadClass::B,
        RoadClass::C,
        RoadClass::D,
        RoadClass::E,
        RoadClass::F,
        RoadClass::G,
        RoadClass::H,
    ];

    /// Geometric-mean displacement PSD at n0 = 0.1 cycle/m, m³ (A 16e-6, ×4 per class).
    pub fn gd_n0_m3(self) -> f64 {
        16e-6 * 4f64.powi(self as i32)
    }

    /// Parse `A`..`H` (case-insensitive).
    pub fn parse(text: &str) -> Option<RoadClass> {
        let upper = text.trim().to_ascii_uppercase();
        RoadClass::ALL
            .into_iter()
            .find(|c| format!("{c:?}") == upper)
    }
}

/// The ISO 8608 displacement PSD of one class: `Gd(n) = gd_n0_m3·(n/n0)^(−waviness)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsoSpectrum {
    /// Gd(n0) in m³.
    pub gd_n0_m3: f64,
    /// Waviness w (dimensionless), 2 in ISO 8608.
    pub waviness: f64,
}

impl IsoSpectrum {
    /// One-sided displacement PSD at spatial frequency `n_cpm` (cycle/m), m³.
    pub fn gd_m3(&self, n_cpm: f64) -> f64 {
        self.gd_n0_m3 * (n_cpm / N0_CPM).powf(-self.waviness)
    }

    /// RMS height over the band [n_min, n_max] in closed form, m.
    pub fn rms_m(&self, n_min_cpm: f64, n_max_cpm: f64) -> f64 {
        let w = self.waviness;
        let variance = if (w - 1.0).abs() < 1e-12 {
            self.gd_n0_m3 * N0_CPM * (n_max_cpm / n_min_cpm).ln()
        } else {
            self.gd_n0_m3 * N0_CPM.powf(w) * (n_min_cpm.powf(1.0 - w) - n_max_cpm.powf(1.0 - w))
                / (w - 1.0)
        };
        variance.sqrt()
    }
}

/// Band of spatial frequencies a synthesised profile covers, cycle/m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    pub min_cpm: f64,
    pub max_cpm: f64,
}

/// Synthesise `count` samples at spacing `dx_m` of a profile with spectrum `spectrum` over
/// `band`, with random phases from `rng`. The FFT period is at least `10/min_cpm` so the
/// low end of the band has enough spectral lines.
pub fn synthesize<R: rand::Rng>(
    spectrum: IsoSpectrum,
    band: Band,
    dx_m: f64,
    count: usize,
    rng: &mut R,
) -> Result<Vec<f64>> {
    let nyquist_cpm = 0.5 / dx_m;
    if band.max_cpm >= nyquist_cpm {
        return Err(Error::Invalid(format!(
            "road spacing dx_m = {dx_m} m cannot carry the band up to {} cycle/m (Nyquist {nyquist_cpm} cycle/m)",
            band.max_cpm
        )));
    }
    let min_period = (10.0 / (band.min_cpm * dx_m)).ceil() as usize;
    let n_fft = count.max(min_period).max(2).next_power_of_two();
    let dn_cpm = 1.0 / (n_fft as f64 * dx_m);
    let mut spectrum_bins = vec![Complex::new(0.0, 0.0); n_fft / 2 + 1];
    for (k, bin) in spectrum_bins.iter_mut().enumerate().take(n_fft / 2).skip(1) {
        // Draw the phase for every bin so the stream does not depend on the band.
        let phase: f64 = rng.random::<f64>() * std::f64::consts::TAU;
        let n_cpm = k as f64 * dn_cpm;
        if n_cpm >= band.min_cpm && n_cpm <= band.max_cpm {
            let amplitude = (2.0 * spectrum.gd_m3(n_cpm) * dn_cpm).sqrt();
            *bin = Complex::from_polar(0.5 * amplitude, phase);
        }
    }
    let mut planner = RealFftPlanner::<f64>::new();
    let inverse = planner.plan_fft_inverse(n_fft);
    let mut out = inverse.make_output_vec();
    inverse
        .process(&mut spectrum_bins, &mut out)
        .map_err(|e| Error::Invalid(format!("road synthesis fft: {e}")))?;
    out.truncate(count);
    Ok(out)
}

/// One-sided Welch PSD estimate of `signal` sampled at spacing `dx_m`: Hann windows of
/// `segment` samples with 50 % overlap. Returns (frequency in cycle/m, PSD in m³).
pub fn welch_psd(signal: &[f64], dx_m: f64, segment: usize) -> (Vec<f64>, Vec<f64>) {
    let segment = segment.min(signal.len()).max(2);
    let window: Vec<f64> = (0..segment)
        .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / segment as f64).cos())
        .collect();
    let window_power: f64 = window.iter().map(|w| w * w).sum();
    let mut planner = RealFftPlanner::<f64>::new();
    let forward = planner.plan_fft_forward(segment);
    let mut input = forward.make_input_vec();
    let mut output = forward.make_output_vec();
    let mut psd = vec![0.0; segment / 2 + 1];
    let step = segment / 2;
    let mut count = 0usize;
    let mut start = 0;
    while start + segment <= signal.len() {
        let chunk = &signal[start..start + segment];
        let mean = chunk.iter().sum::<f64>() / segment as f64;
        for ((x, w), s) in input.iter_mut().zip(&window).zip(chunk) {
            *x = (s - mean) * w;
        }
        forward
            .process(&mut input, &mut output)
            .expect("buffer sizes come from the same plan");
        for (p, c) in psd.iter_mut().zip(&output) {
            *p += c.norm_sqr();
        }
        count += 1;
        start += step;
    }
    // One-sided: double every bin except DC and Nyquist. Scale by dx/Σw² for a density.
    let scale = dx_m / (window_power * count.max(1) as f64);
    let last = psd.len() - 1;
    for (k, p) in psd.iter_mut().enumerate() {
        *p *= scale
            * if k == 0 || (k == last && segment % 2 == 0) {
                1.0
            } else {
                2.0
            };
    }
    let freqs = (0..psd.len())
        .map(|k| k as f64 / (segment as f64 * dx_m))
        .collect();
    (freqs, psd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn class_values_are_the_geometric_means() {
        // ISO 8608 Table 1 (geometric means): A 16, B 64, C 256, D 1024, E 4096 ×1e−6 m³.
        let expected = [16.0, 64.0, 256.0, 1024.0, 4096.0];
        for (class, gd) in RoadClass::ALL.iter().zip(expected) {
            assert!((class.gd_n0_m3() - gd * 1e-6).abs() < 1e-15);
        }
        assert_eq!(RoadClass::parse("c"), Some(RoadClass::C));
        assert_eq!(RoadClass::parse("Z"), None);
    }

    #[test]
    fn closed_form_rms_matches_the_conventions() {
        // CONVENTIONS.md: class C over 0.011–2.83 cycle/m has RMS 15.2 mm, D 30.5 mm.
        let c = IsoSpectrum {
            gd_n0_m3: RoadClass::C.gd_n0_m3(),
            waviness: 2.0,
        };
        let d = IsoSpectrum {
            gd_n0_m3: RoadClass::D.gd_n0_m3(),
            waviness: 2.0,
        };
        assert!((c.rms_m(0.011, 2.83) * 1e3 - 15.2).abs() < 0.05);
        assert!((d.rms_m(0.011, 2.83) * 1e3 - 30.5).abs() < 0.05);
    }

    #[test]
    fn synthesis_rejects_a_spacing_too_coarse_for_the_band() {
        let spectrum = IsoSpectrum {
            gd_n0_m3: 1e-4,
            waviness: 2.0,
        };
        let band = Band {
            min_cpm: 0.011,
            max_cpm: 2.83,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        assert!(synthesize(spectrum, band, 0.2, 100, &mut rng).is_err());
    }
}
