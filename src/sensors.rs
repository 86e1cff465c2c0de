//! The IMU chain (CONVENTIONS.md, paper Section II-B): the IMU measures heave
//! acceleration, roll rate and pitch rate; vertical speed is the integral of acceleration
//! through a first-order high-pass (a leaky integrator, `1/(s + ω_hp)`), roll and pitch
//! accelerations are derivatives of the rates through a first-order low-pass
//! (`s·ω_lp/(s + ω_lp)`). Gaussian noise is added to every delivered signal with the
//! variance of its case, in that signal's own unit, as the paper's Fig. 10 shows it.

use crate::error::{Error, Result};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

fn default_highpass_hz() -> f64 {
    0.1
}
fn default_lowpass_hz() -> f64 {
    30.0
}

/// Corner frequencies of the IMU chain's filters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// High-pass corner of the integrated vertical speed, Hz; default 0.1.
    #[serde(default = "default_highpass_hz")]
    pub heave_speed_highpass_hz: f64,
    /// Low-pass corner of the differentiated roll and pitch rates, Hz; default 30.
    #[serde(default = "default_lowpass_hz")]
    pub rate_derivative_lowpass_hz: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            heave_speed_highpass_hz: default_highpass_hz(),
            rate_derivative_lowpass_hz: default_lowpass_hz(),
        }
    }
}

impl SensorConfig {
    /// Check the corner frequencies against the sample rate.
    pub fn validate(&self, place: &str, sample_rate_hz: f64) -> Result<()> {
        for (name, v) in [
            ("heave_speed_highpass_hz", self.heave_speed_highpass_hz),
            (
                "rate_derivative_lowpass_hz",
                self.rate_derivative_lowpass_hz,
            ),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 0.5 * sample_rate_hz) {
                return Err(Error::field(
                    format!("{place}.{name}"),
                    format!(
                        "must be positive and below half the sample rate ({} Hz), got {v}",
                        0.5 * sample_rate_hz
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Sensor-noise case of the paper's robustness study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NoiseCase {
    /// Noise-free (the paper's nominal Table 6 scenario).
    #[default]
    None,
    /// Case 1 (contaminated).
    Case1,
    /// Case 2 (more contaminated): Case 1 × 4/3.
    Case2,
}

impl NoiseCase {
    /// Noise variances of this case, each in its signal's unit squared.
    pub fn variances(self) -> NoiseVariances {
        let scale = match self {
            NoiseCase::None => return NoiseVariances::default(),
            NoiseCase::Case1 => 1.0,
            NoiseCase::Case2 => 4.0 / 3.0,
        };
        // Paper Section IV-B / CONVENTIONS.md: zs_ddot 0.06, pitch_rate 0.3, zs_dot 0.02,
        // roll_acc 0.2, pitch_acc 0.2. The paper gives no figure for the roll gyro, the
        // wheel accelerometers or the height signal: the roll gyro takes the pitch gyro's
        // variance, the wheel accelerometers the body accelerometer's, and the height
        // signal 1e-6 m² (1 mm standard deviation).
        NoiseVariances {
            zs_m2: 1e-6 * scale,
            zs_dot_m2ps2: 0.02 * scale,
            zs_ddot_m2ps4: 0.06 * scale,
            roll_rate_d2ps2: 0.3 * scale,
            roll_acc_d2ps4: 0.2 * scale,
            pitch_rate_d2ps2: 0.3 * scale,
            pitch_acc_d2ps4: 0.2 * scale,
            zu_ddot_m2ps4: [0.06 * scale; 4],
            speed_m2ps2: SPEED_CASE1_VARIANCE_M2PS2 * scale,
        }
    }
}

/// Noise variance per delivered signal.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct NoiseVariances {
    pub zs_m2: f64,
    pub zs_dot_m2ps2: f64,
    pub zs_ddot_m2ps4: f64,
    pub roll_rate_d2ps2: f64,
    pub roll_acc_d2ps4: f64,
    pub pitch_rate_d2ps2: f64,
    pub pitch_acc_d2ps4: f64,
    /// The four wheel accelerometers, in the wheel order lf, lr, rf, rr (CONVENTIONS.md).
    pub zu_ddot_m2ps4: [f64; 4],
    /// The bus speed signal `meas_speed_mps` ([`measure_speed`]), (m/s)².
    pub speed_m2ps2: f64,
}

impl NoiseVariances {
    /// Every variance × `factor`.
    pub fn scaled(&self, factor: f64) -> NoiseVariances {
        NoiseVariances {
            zs_m2: self.zs_m2 * factor,
            zs_dot_m2ps2: self.zs_dot_m2ps2 * factor,
            zs_ddot_m2ps4: self.zs_ddot_m2ps4 * factor,
            roll_rate_d2ps2: self.roll_rate_d2ps2 * factor,
            roll_acc_d2ps4: self.roll_acc_d2ps4 * factor,
            pitch_rate_d2ps2: self.pitch_rate_d2ps2 * factor,
            pitch_acc_d2ps4: self.pitch_acc_d2ps4 * factor,
            zu_ddot_m2ps4: self.zu_ddot_m2ps4.map(|v| v * factor),
            speed_m2ps2: self.speed_m2ps2 * factor,
        }
    }

    /// The variance of the delivered column `name` (as [`NoiseVariances::of_column`] names
    /// them) × `factor`; each wheel accelerometer has its own. `None` for a column the sensor
    /// chain does not deliver.
    pub fn scale_column(&mut self, name: &str, factor: f64) -> Option<()> {
        let v = match name {
            "meas_zs_m" => &mut self.zs_m2,
            "meas_zs_dot_mps" => &mut self.zs_dot_m2ps2,
            "meas_zs_ddot_mps2" => &mut self.zs_ddot_m2ps4,
            "meas_roll_rate_dps" => &mut self.roll_rate_d2ps2,
            "meas_roll_acc_dps2" => &mut self.roll_acc_d2ps4,
            "meas_pitch_rate_dps" => &mut self.pitch_rate_d2ps2,
            "meas_pitch_acc_dps2" => &mut self.pitch_acc_d2ps4,
            "meas_speed_mps" => &mut self.speed_m2ps2,
            _ => &mut self.zu_ddot_m2ps4[wheel_accelerometer(name)?],
        };
        *v *= factor;
        Some(())
    }

    /// The variance of a delivered column (CONVENTIONS.md names, e.g. `meas_zs_ddot_mps2`,
    /// `meas_zu_ddot_rr_mps2`), in that column's unit squared; `None` for a column the
    /// sensor chain does not deliver.
    pub fn of_column(&self, name: &str) -> Option<f64> {
        Some(match name {
            "meas_zs_m" => self.zs_m2,
            "meas_zs_dot_mps" => self.zs_dot_m2ps2,
            "meas_zs_ddot_mps2" => self.zs_ddot_m2ps4,
            "meas_roll_rate_dps" => self.roll_rate_d2ps2,
            "meas_roll_acc_dps2" => self.roll_acc_d2ps4,
            "meas_pitch_rate_dps" => self.pitch_rate_d2ps2,
            "meas_pitch_acc_dps2" => self.pitch_acc_d2ps4,
            "meas_speed_mps" => self.speed_m2ps2,
            _ => self.zu_ddot_m2ps4[wheel_accelerometer(name)?],
        })
    }
}

/// The index (wheel order lf, lr, rf, rr) of a wheel accelerometer's column
/// `meas_zu_ddot_{lf,lr,rf,rr}_mps2`; `None` for any other name.
fn wheel_accelerometer(name: &str) -> Option<usize> {
    crate::wheel::Wheel::ALL
        .into_iter()
        .position(|w| crate::wheel::wheel_column("meas_zu_ddot", w, "mps2") == name)
}

/// Case 1's variance of the speed signal: σ = 0.02 m/s (the paper gives none; a wheel-speed
/// average over four ABS sensors).
pub const SPEED_CASE1_VARIANCE_M2PS2: f64 = 4e-4;
/// Bus rate of the speed signal, Hz (held between updates).
pub const SPEED_BUS_RATE_HZ: f64 = 100.0;
/// Resolution of the speed signal: 0.05 km/h.
pub const SPEED_RESOLUTION_MPS: f64 = 0.05 / 3.6;

/// The vehicle speed as a car's bus delivers it (`meas_speed_mps`, CONVENTIONS.md): from
/// the wheel speeds, updated at [`SPEED_BUS_RATE_HZ`] and held in between, with Gaussian
/// noise of `variance_m2ps2`, quantised to [`SPEED_RESOLUTION_MPS`].
pub fn measure_speed<R: rand::Rng>(
    speed_mps: &[f64],
    dt_s: f64,
    variance_m2ps2: f64,
    rng: &mut R,
) -> Vec<f64> {
    let hold = ((1.0 / SPEED_BUS_RATE_HZ) / dt_s).round().max(1.0) as usize;
    let sd = variance_m2ps2.sqrt();
    let mut current = 0.0;
    speed_mps
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            if k % hold == 0 {
                let n: f64 = StandardNormal.sample(rng);
                current = ((v + sd * n) / SPEED_RESOLUTION_MPS).round() * SPEED_RESOLUTION_MPS;
            }
            current
        })
        .collect()
}

/// True body and wheel signals at each sample, the input of the sensor chain.
#[derive(Debug, Clone, Default)]
pub struct TrueSignals {
    pub zs_m: Vec<f64>,
    pub zs_ddot_mps2: Vec<f64>,
    pub roll_rate_dps: Vec<f64>,
    pub pitch_rate_dps: Vec<f64>,
    pub zu_ddot_mps2: [Vec<f64>; 4],
}

/// What the sensors deliver (the `meas_*` columns).
#[derive(Debug, Clone, Default)]
pub struct Measurements {
    pub zs_m: Vec<f64>,
    pub zs_dot_mps: Vec<f64>,
    pub zs_ddot_mps2: Vec<f64>,
    pub roll_rate_dps: Vec<f64>,
    pub roll_acc_dps2: Vec<f64>,
    pub pitch_rate_dps: Vec<f64>,
    pub pitch_acc_dps2: Vec<f64>,
    pub zu_ddot_mps2: [Vec<f64>; 4],
}

/// Vertical speed from acceleration: exact discretisation of `v̇ = a − ω v` with the
/// acceleration taken linear between samples (trapezoid), starting from v = 0.
pub fn integrate_highpass(acc: &[f64], dt_s: f64, corner_hz: f64) -> Vec<f64> {
    let omega = std::f64::consts::TAU * corner_hz;
    let decay = (-omega * dt_s).exp();
    let gain = (1.0 - decay) / omega;
    let mut v = 0.0;
    let mut out = Vec::with_capacity(acc.len());
    for (k, &a) in acc.iter().enumerate() {
        if k > 0 {
            v = decay * v + gain * 0.5 * (a + acc[k - 1]);
        }
        out.push(v);
    }
    out
}

/// Rate derivative through a first-order low-pass: `y = LP(u)`, output `(y_k − y_{k−1})/dt`,
/// the low-pass state starting at the first sample (no start-up kick).
pub fn differentiate_lowpass(rate: &[f64], dt_s: f64, corner_hz: f64) -> Vec<f64> {
    let decay = (-std::f64::consts::TAU * corner_hz * dt_s).exp();
    let mut y = rate.first().copied().unwrap_or(0.0);
    rate.iter()
        .map(|&u| {
            let next = decay * y + (1.0 - decay) * u;
            let d = (next - y) / dt_s;
            y = next;
            d
        })
        .collect()
}

/// Run the sensor chain on the true signals with noise from `rng`.
pub fn measure<R: rand::Rng>(
    truth: &TrueSignals,
    dt_s: f64,
    config: &SensorConfig,
    noise: NoiseVariances,
    rng: &mut R,
) -> Measurements {
    let mut noisy = |signal: Vec<f64>, variance: f64| -> Vec<f64> {
        let sd = variance.sqrt();
        // Draw for every sample even at zero variance so the stream is case-independent.
        signal
            .into_iter()
            .map(|v| {
                let n: f64 = StandardNormal.sample(rng);
                v + sd * n
            })
            .collect()
    };
    let zs_dot = integrate_highpass(&truth.zs_ddot_mps2, dt_s, config.heave_speed_highpass_hz);
    let roll_acc = differentiate_lowpass(
        &truth.roll_rate_dps,
        dt_s,
        config.rate_derivative_lowpass_hz,
    );
    let pitch_acc = differentiate_lowpass(
        &truth.pitch_rate_dps,
        dt_s,
        config.rate_derivative_lowpass_hz,
    );
    Measurements {
        zs_m: noisy(truth.zs_m.clone(), noise.zs_m2),
        zs_dot_mps: noisy(zs_dot, noise.zs_dot_m2ps2),
        zs_ddot_mps2: noisy(truth.zs_ddot_mps2.clone(), noise.zs_ddot_m2ps4),
        roll_rate_dps: noisy(truth.roll_rate_dps.clone(), noise.roll_rate_d2ps2),
        roll_acc_dps2: noisy(roll_acc, noise.roll_acc_d2ps4),
        pitch_rate_dps: noisy(truth.pitch_rate_dps.clone(), noise.pitch_rate_d2ps2),
        pitch_acc_dps2: noisy(pitch_acc, noise.pitch_acc_d2ps4),
        zu_ddot_mps2: [0, 1, 2, 3]
            .map(|i| noisy(truth.zu_ddot_mps2[i].clone(), noise.zu_ddot_m2ps4[i])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_speed_signal_is_held_at_the_bus_rate_quantised_and_noisy() {
        // 2 s of a ramp 10 → 12 m/s at 1 kHz: a new value every 10 ms, each a multiple of
        // 0.05 km/h; without noise within half a step of the truth at its update.
        let v: Vec<f64> = (0..2000).map(|k| 10.0 + k as f64 * 1e-3).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let clean = measure_speed(&v, 1e-3, 0.0, &mut rng);
        for (k, m) in clean.iter().enumerate() {
            let update = k - k % 10;
            assert!(
                (m - v[update]).abs() <= 0.5 * SPEED_RESOLUTION_MPS + 1e-12,
                "k {k}"
            );
            let steps = m / SPEED_RESOLUTION_MPS;
            assert!((steps - steps.round()).abs() < 1e-9);
            assert_eq!(*m, clean[update]);
        }
        // With case 1's variance: the updates scatter by σ = 0.02 m/s about the ramp.
        let noisy = measure_speed(&v, 1e-3, SPEED_CASE1_VARIANCE_M2PS2, &mut rng);
        let errors: Vec<f64> = (0..2000).step_by(10).map(|k| noisy[k] - v[k]).collect();
        let var = errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64;
        // 200 updates: the sample variance within ±30 %; quantisation adds Δ²/12 ≈ 6e-5.
        let want = SPEED_CASE1_VARIANCE_M2PS2 + SPEED_RESOLUTION_MPS.powi(2) / 12.0;
        assert!(
            (var / want - 1.0).abs() < 0.3,
            "variance {var}, want {want}"
        );
    }

    #[test]
    fn highpass_integrator_tracks_a_sine_above_its_corner() {
        // a = A ω cos ωt → v = A sin ωt; 1/(s+ω_hp) has gain ω/sqrt(ω²+ω_hp²) at ω.
        let (dt, f, fc) = (0.001, 2.0, 0.1);
        let w = std::f64::consts::TAU * f;
        let acc: Vec<f64> = (0..20_000).map(|k| w * (w * k as f64 * dt).cos()).collect();
        let v = integrate_highpass(&acc, dt, fc);
        let tail = &v[10_000..];
        let amp = tail.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let expected = w / (w * w + (std::f64::consts::TAU * fc).powi(2)).sqrt();
        assert!(
            (amp - expected).abs() < 2e-3,
            "amplitude {amp}, expected {expected}"
        );
    }

    #[test]
    fn lowpass_differentiator_recovers_a_slow_derivative() {
        // d/dt sin(ωt) = ω cos(ωt); well below the corner the gain is ≈ 1.
        let (dt, f, fc) = (0.001, 1.0, 30.0);
        let w = std::f64::consts::TAU * f;
        let rate: Vec<f64> = (0..5000).map(|k| (w * k as f64 * dt).sin()).collect();
        let d = differentiate_lowpass(&rate, dt, fc);
        let amp = d[2000..].iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!((amp / w - 1.0).abs() < 0.01, "gain {}", amp / w);
    }

    #[test]
    fn noise_has_the_case_variance() {
        let n = 200_000;
        let truth = TrueSignals {
            zs_m: vec![0.0; n],
            zs_ddot_mps2: vec![0.0; n],
            roll_rate_dps: vec![0.0; n],
            pitch_rate_dps: vec![0.0; n],
            zu_ddot_mps2: std::array::from_fn(|_| vec![0.0; n]),
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let m = measure(
            &truth,
            0.001,
            &SensorConfig::default(),
            NoiseCase::Case1.variances(),
            &mut rng,
        );
        let var = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64;
        assert!((var(&m.zs_ddot_mps2) / 0.06 - 1.0).abs() < 0.02);
        assert!((var(&m.pitch_rate_dps) / 0.3 - 1.0).abs() < 0.02);
        let case2 = NoiseCase::Case2.variances();
        assert!((case2.zs_ddot_m2ps4 - 0.08).abs() < 1e-12);
    }
}
