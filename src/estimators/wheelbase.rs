//! The **wheelbase read-out** (`roadsense fit`, `infer --estimator wheelbase`): a linear
//! estimator of the four normal forces and road heights from the body signals whose history
//! taps follow the car's measured speed.
//!
//! Why (CONVENTIONS.md, "what body sensors cannot see"): with body sensors only, the force
//! warp is visible through the road the front wheels met one wheelbase `l = a1 + a2` earlier,
//! which the rear wheels meet now — and that road reached the body mixed with the rear
//! road of one wheelbase before. For a body response `Y = (H_f + H_r e^{−iωl/v}) R_f` the
//! inverse is `Σ_n (−H_r/H_f)ⁿ e^{−iωnl/v} / H_f`: kernels in **time** (the body's own
//! dynamics, the same at every speed) at shifts of `n` wheelbases in **distance**. The FIR
//! read-out of `checkpoints/paper` holds those shifts in time taps fitted at 60 km/h and
//! fails 5 km/h away (BENCHMARKS.md, "The speed sweep"); here the features are the inputs
//! at time lags from now and at time lags from where the car was `n` wheelbases back
//! (`shifts`), the distance integrated from `meas_speed_mps`, linearly interpolated between
//! samples — so one fit over many speeds serves all of them.
//!
//! Features at sample `i` (inputs normalised by the training split's mean and std; zero
//! before the run's start and, for a shifted tap, beyond `max_history_s`): for every lag `L`
//! of `{0} ∪ taps`, `x[i − L]`; for `n = 1 … shifts` and every lag `L` of `{0} ∪
//! shifted_taps`, `x(p_n − L)` with `p_n` the (fractional) sample at which the distance
//! travelled was `S_i − n·l` (`S_k = Σ_{m<k} max(v_m, 0)·dt`); then block means as the FIR
//! read-out's. Each estimate uses its own and earlier samples only.
//!
//! **Load transfer** (config field `load_transfer`): accelerating or braking moves the
//! quasi-static load `∓ m a_x h / (2 l)` (front −, rear +) between the axles, which no body
//! signal carries linearly (a read-out fitted without it is off by ≈ 230 N per wheel at
//! 2 m/s², BENCHMARKS.md). With the option the read-out is fitted to the forces less that
//! transfer, `a_x` from the measured speed as the fusions take it (low-passed,
//! differentiated: [`AccelerationMeter`]), and adds it back at run time; the gain `m h / (2 l)`
//! comes from the car's file at fit time and is saved in `model.json`.
//!
//! **Fit** (ridge regression on the training runs of a dataset): one read-out per start-up
//! band of the sample's age (as the FIR read-out's start-up gains) and per sensor-noise level:
//! the clean normal equations plus `count·level·Σ_n`, `Σ_n` the features' covariance per row
//! under white noise of case 1's variances, exact from the samples each feature reads and
//! their weights (the interpolation between samples and the block means), averaged over the
//! rows of every `noise_runs_every`-th training run. The ridge per band and output is the candidate of least error on the
//! validation runs. At run time the noise level is measured from the inputs (the FIR
//! read-out's noise meter, at the level of least expected error the fit tabulated:
//! `model::noise_level::Criterion`) and the read-outs of the two nearest levels are blended.

use super::{AccelerationMeter, Estimates, Estimator, check_measurement, sample_time_s};
use crate::dataset::{Dataset, Split};
use crate::error::{Error, Result};
use crate::io::Table;
use crate::model::fir::{
    Blocks, TapSpan, readout_pair, span_lags, startup_band, validate_levels, validate_spans,
};
use crate::model::noise_level::NoiseMeter;
use crate::ridge::Gram;
use crate::sensors::NoiseCase;
use crate::wheel::{PerWheel, Wheel};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The measured speed column the distance is integrated from.
pub const SPEED_COLUMN: &str = "meas_speed_mps";
/// The model file of a wheelbase read-out folder.
pub const MODEL_FILE: &str = "model.json";
/// Its weights: little-endian f64, `readouts × outputs × (features + 1)` (bias last).
pub const WEIGHTS_FILE: &str = "weights.bin";
/// Version of `model.json`.
const FORMAT_VERSION: u32 = 1;

fn paper_inputs() -> Vec<String> {
    crate::dataset::input_names(crate::dataset::InputSet::Paper)
}
fn default_levels() -> Vec<f64> {
    vec![0.0]
}
fn four() -> usize {
    4
}
fn three() -> usize {
    3
}
fn eleven() -> usize {
    11
}
fn default_ridges() -> Vec<f64> {
    vec![1e-8, 1e-7, 1e-6, 1e-5]
}
fn two() -> f64 {
    2.0
}
fn ten() -> f64 {
    10.0
}

/// A wheelbase read-out's config (`configs/readout/*.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelbaseConfig {
    /// Training dataset folder, relative to the config file; it must hold `inputs` and
    /// `meas_speed_mps` among its inputs and the eight outputs.
    pub dataset: String,
    /// Input columns tapped; default the paper's five (Table 1).
    #[serde(default = "paper_inputs")]
    pub inputs: Vec<String>,
    /// Distance between the axles a1 + a2, m.
    pub wheelbase_m: f64,
    /// Wheelbases back whose history is tapped (0 to 8).
    pub shifts: usize,
    /// Tap spans of the history from now (lag 0 is always in).
    pub taps: Vec<TapSpan>,
    /// Tap spans of the history from each wheelbase back (lag 0 is always in).
    #[serde(default)]
    pub shifted_taps: Vec<TapSpan>,
    /// Block means of the history from now; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blocks: Option<Blocks>,
    /// Start-up band edges, samples since the run's start, ascending; default none.
    #[serde(default)]
    pub startup_edges_samples: Vec<usize>,
    /// Noise levels of the read-outs, multiples of case 1's variances, from 0 ascending;
    /// default `[0]` (not noise-adaptive).
    #[serde(default = "default_levels")]
    pub noise_levels: Vec<f64>,
    /// The noise covariance is averaged over the rows of every n-th training run; default 4.
    #[serde(default = "four")]
    pub noise_runs_every: usize,
    /// The fit uses every n-th sample of each run from the last start-up edge on; default 11.
    #[serde(default = "eleven")]
    pub fit_every_samples: usize,
    /// … and every n-th sample in the start-up bands; default 3.
    #[serde(default = "three")]
    pub startup_fit_every_samples: usize,
    /// Ridge candidates per row (the features are standardised); default 1e-8 … 1e-5.
    #[serde(default = "default_ridges")]
    pub ridge_candidates: Vec<f64>,
    /// Oldest sample a shifted tap may reach, s (a car standing still); default 10.
    #[serde(default = "ten")]
    pub max_history_s: f64,
    /// The longitudinal load transfer, modelled instead of fitted; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_transfer: Option<LoadTransferSpec>,
}

/// Config field `load_transfer` of a wheelbase read-out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadTransferSpec {
    /// The car's file (`configs/vehicle/*.json`, relative to the config): total mass, CG
    /// height `nonlinear.longitudinal.cg_height_m`, wheelbase.
    pub vehicle: String,
    /// Corner of the speed's low-pass before it is differentiated, Hz; default 2 (the
    /// fusions' `load_transfer_lowpass_hz`).
    #[serde(default = "two")]
    pub lowpass_hz: f64,
}

/// The load transfer a read-out was fitted with (`model.json` field `load_transfer`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadTransferGain {
    /// `m h / (2 l)`, N per m/s² at each wheel (front −, rear +).
    pub gain_n_per_mps2: f64,
    /// Corner of the speed's low-pass, Hz.
    pub lowpass_hz: f64,
}

impl LoadTransferGain {
    /// The transfer at output `o` (a force, wheel order; 0 for the roads) for `ax`, m/s².
    fn at(&self, o: usize, ax: f64) -> f64 {
        match Wheel::ALL.get(o) {
            Some(w) if w.is_front() => -self.gain_n_per_mps2 * ax,
            Some(_) => self.gain_n_per_mps2 * ax,
            None => 0.0,
        }
    }
}

impl WheelbaseConfig {
    /// Read and check a config file.
    pub fn load(path: &Path) -> Result<WheelbaseConfig> {
        let c: WheelbaseConfig = crate::io::read_json(path)?;
        c.validate(&path.display().to_string())?;
        Ok(c)
    }

    /// Check every field; `place` names the file.
    pub fn validate(&self, place: &str) -> Result<()> {
        let bad = |f: &str, m: String| Error::field(format!("{place}: field {f}"), m);
        if self.inputs.is_empty() {
            return Err(bad("inputs", "name at least one input column".into()));
        }
        if self.inputs.iter().any(|n| n == SPEED_COLUMN) {
            return Err(bad(
                "inputs",
                format!("{SPEED_COLUMN} is the distance's source, not a tapped input"),
            ));
        }
        if !(self.wheelbase_m > 0.5 && self.wheelbase_m < 10.0) {
            return Err(bad(
                "wheelbase_m",
                format!("must lie in (0.5, 10) m, got {}", self.wheelbase_m),
            ));
        }
        if self.shifts > 8 {
            return Err(bad(
                "shifts",
                format!("must be 0 to 8, got {}", self.shifts),
            ));
        }
        validate_spans(&self.taps, "taps", &bad)?;
        validate_spans(&self.shifted_taps, "shifted_taps", &bad)?;
        if let Some(b) = &self.blocks
            && (b.length_samples == 0 || b.count == 0 || b.length_samples * b.count > 60_000)
        {
            return Err(bad(
                "blocks",
                "length_samples and count must be at least 1 and span at most 60000 samples".into(),
            ));
        }
        let e = &self.startup_edges_samples;
        if e.first() == Some(&0) || e.windows(2).any(|w| w[1] <= w[0]) {
            return Err(bad(
                "startup_edges_samples",
                format!("must ascend from at least 1, got {e:?}"),
            ));
        }
        validate_levels(&self.noise_levels, "noise_levels", &bad)?;
        for (f, v) in [
            ("noise_runs_every", self.noise_runs_every),
            ("fit_every_samples", self.fit_every_samples),
            ("startup_fit_every_samples", self.startup_fit_every_samples),
        ] {
            if v == 0 {
                return Err(bad(f, "must be at least 1".into()));
            }
        }
        if self.ridge_candidates.is_empty()
            || self
                .ridge_candidates
                .iter()
                .any(|r| !(r.is_finite() && *r > 0.0))
        {
            return Err(bad(
                "ridge_candidates",
                format!(
                    "give at least one positive value, got {:?}",
                    self.ridge_candidates
                ),
            ));
        }
        if let Some(a) = &self.load_transfer
            && !(a.lowpass_hz >= 0.05 && a.lowpass_hz <= 20.0)
        {
            return Err(bad(
                "load_transfer.lowpass_hz",
                format!("must lie in [0.05, 20] Hz, got {}", a.lowpass_hz),
            ));
        }
        if !(self.max_history_s > 0.0 && self.max_history_s <= 60.0) {
            return Err(bad(
                "max_history_s",
                format!("must lie in (0, 60] s, got {}", self.max_history_s),
            ));
        }
        Ok(())
    }
}

/// The feature layout a config implies, at sample rate `rate_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub inputs: usize,
    /// Lags from now, samples (0 first).
    pub present: Vec<usize>,
    /// Lags from each wheelbase back, samples (0 first).
    pub shifted: Vec<usize>,
    pub shifts: usize,
    pub wheelbase_m: f64,
    pub block: usize,
    pub blocks: usize,
    pub max_history: usize,
    pub edges: Vec<usize>,
    pub levels: Vec<f64>,
}

impl Layout {
    /// The layout of `c`'s features at `rate_hz`.
    pub fn new(c: &WheelbaseConfig, rate_hz: f64) -> Layout {
        let with_zero = |spans: &[TapSpan]| {
            let mut l = vec![0];
            l.extend(span_lags(spans));
            l
        };
        let (block, blocks) = c
            .blocks
            .as_ref()
            .map_or((1, 0), |b| (b.length_samples, b.count));
        Layout {
            inputs: c.inputs.len(),
            present: with_zero(&c.taps),
            shifted: with_zero(&c.shifted_taps),
            shifts: c.shifts,
            wheelbase_m: c.wheelbase_m,
            block,
            blocks,
            max_history: (c.max_history_s * rate_hz).round() as usize,
            edges: c.startup_edges_samples.clone(),
            levels: c.noise_levels.clone(),
        }
    }

    /// Features per sample (without the bias).
    pub fn features(&self) -> usize {
        self.inputs * self.slots()
    }

    /// Start-up bands (1 without start-up edges).
    pub fn bands(&self) -> usize {
        self.edges.len() + 1
    }

    /// The start-up band of a sample `age` samples after the start.
    pub fn band(&self, age: usize) -> usize {
        startup_band(&self.edges, age)
    }

    /// Read-outs side by side, band-major: read-out `band·levels + level`.
    pub fn readouts(&self) -> usize {
        self.bands() * self.levels.len()
    }

    /// The features of sample `i` of `run` into `out` (`features()` values).
    pub fn fill<T: Feature>(&self, run: &Prepared, i: usize, out: &mut [T]) {
        let n = self.inputs;
        let x = |k: usize| &run.x[k * n..(k + 1) * n];
        let mut o = 0;
        for &lag in &self.present {
            let dst = &mut out[o..o + n];
            if i >= lag {
                for (d, v) in dst.iter_mut().zip(x(i - lag)) {
                    *d = T::of(*v);
                }
            } else {
                dst.fill(T::of(0.0));
            }
            o += n;
        }
        for s in 1..=self.shifts {
            let p = position(&run.distance, i, s as f64 * self.wheelbase_m)
                .filter(|p| i as f64 - p <= self.max_history as f64);
            for &lag in &self.shifted {
                let dst = &mut out[o..o + n];
                match p {
                    Some(p) => {
                        let q = p - lag as f64;
                        let k0 = q.floor();
                        let f = q - k0;
                        let k0 = k0 as isize;
                        if k0 >= 0 {
                            // Both samples inside the run (k0 + 1 ≤ i).
                            let a = &run.x[k0 as usize * n..(k0 as usize + 1) * n];
                            let b = &run.x[(k0 as usize + 1) * n..(k0 as usize + 2) * n];
                            for ((d, a), b) in dst.iter_mut().zip(a).zip(b) {
                                *d = T::of(a * (1.0 - f) + b * f);
                            }
                        } else if k0 == -1 {
                            for (d, b) in dst.iter_mut().zip(&run.x[..n]) {
                                *d = T::of(b * f);
                            }
                        } else {
                            dst.fill(T::of(0.0));
                        }
                    }
                    None => dst.fill(T::of(0.0)),
                }
                o += n;
            }
        }
        let b = self.block as isize;
        for j in 0..self.blocks as isize {
            let hi = (i as isize + 1 - j * b).max(0) as usize;
            let lo = (i as isize + 1 - (j + 1) * b).max(0) as usize;
            for c in 0..n {
                out[o + c] = T::of((run.sums[hi * n + c] - run.sums[lo * n + c]) / b as f64);
            }
            o += n;
        }
    }
}

impl Layout {
    /// Feature slots per input (a slot is one lag or block, repeated for every input).
    pub fn slots(&self) -> usize {
        self.present.len() + self.shifts * self.shifted.len() + self.blocks
    }

    /// The samples each slot of sample `i` reads, with their weights: `(sample, slot,
    /// weight)` — a feature is `Σ weight·x[sample]` of its input. What white noise on the
    /// inputs does to the features follows from these alone.
    pub fn sample_weights(&self, run: &Prepared, i: usize, out: &mut Vec<(usize, usize, f64)>) {
        out.clear();
        let mut slot = 0;
        for &lag in &self.present {
            if i >= lag {
                out.push((i - lag, slot, 1.0));
            }
            slot += 1;
        }
        for s in 1..=self.shifts {
            let p = position(&run.distance, i, s as f64 * self.wheelbase_m)
                .filter(|p| i as f64 - p <= self.max_history as f64);
            for &lag in &self.shifted {
                if let Some(p) = p {
                    let q = p - lag as f64;
                    let k0 = q.floor();
                    let f = q - k0;
                    let k0 = k0 as isize;
                    if k0 >= 0 {
                        out.push((k0 as usize, slot, 1.0 - f));
                    }
                    if k0 + 1 >= 0 && f > 0.0 {
                        out.push(((k0 + 1) as usize, slot, f));
                    }
                }
                slot += 1;
            }
        }
        let b = self.block as isize;
        for j in 0..self.blocks as isize {
            let hi = (i as isize + 1 - j * b).max(0) as usize;
            let lo = (i as isize + 1 - (j + 1) * b).max(0) as usize;
            for m in lo..hi {
                out.push((m, slot, 1.0 / b as f64));
            }
            slot += 1;
        }
    }

    /// The features' noise covariance per row under white noise of variance `reference[c]`
    /// on input `c` (independent inputs and samples), averaged over `rows`: exact for the
    /// interpolated and block-mean features alike (`Σ_m w_u,m w_v,m · σ_c²` per row).
    pub fn noise_covariance(
        &self,
        runs: &[Option<Prepared>],
        rows: &[(usize, usize)],
        reference: &[f64],
    ) -> nalgebra::DMatrix<f64> {
        use rayon::prelude::*;
        let slots = self.slots();
        // Fixed parts summed in order: deterministic on any thread count.
        let parts = 8.min(rows.len()).max(1);
        let sums: Vec<Vec<f64>> = (0..parts)
            .into_par_iter()
            .map(|k| {
                let mut s = vec![0.0; slots * slots];
                let mut w = Vec::new();
                for &(r, i) in &rows[k * rows.len() / parts..(k + 1) * rows.len() / parts] {
                    self.sample_weights(runs[r].as_ref().expect("prepared"), i, &mut w);
                    w.sort_by_key(|e| e.0);
                    for group in w.chunk_by(|a, b| a.0 == b.0) {
                        for a in group {
                            for b in group {
                                s[a.1 * slots + b.1] += a.2 * b.2;
                            }
                        }
                    }
                }
                s
            })
            .collect();
        let mut s = vec![0.0; slots * slots];
        for part in &sums {
            for (a, b) in s.iter_mut().zip(part) {
                *a += b;
            }
        }
        let n = self.inputs;
        let count = rows.len().max(1) as f64;
        nalgebra::DMatrix::from_fn(slots * n, slots * n, |u, v| {
            let (su, cu) = (u / n, u % n);
            let (sv, cv) = (v / n, v % n);
            if cu == cv {
                s[su * slots + sv] / count * reference[cu]
            } else {
                0.0
            }
        })
    }
}

/// A feature value: f32 for the fit's rows, f64 for estimates.
pub trait Feature: Copy {
    fn of(v: f64) -> Self;
}
impl Feature for f32 {
    fn of(v: f64) -> f32 {
        v as f32
    }
}
impl Feature for f64 {
    fn of(v: f64) -> f64 {
        v
    }
}

/// The fractional sample at which the distance travelled was `distance[i] − back`, or
/// `None` before the first sample held (the run's start, or a stream's oldest kept sample).
fn position(distance: &[f64], i: usize, back: f64) -> Option<f64> {
    let target = distance[i] - back;
    if target < distance[0] {
        return None;
    }
    // The latest sample at or before the target.
    let k = distance[..=i].partition_point(|d| *d <= target) - 1;
    if k >= i {
        return Some(i as f64);
    }
    let step = distance[k + 1] - distance[k];
    Some(
        k as f64
            + if step > 0.0 {
                (target - distance[k]) / step
            } else {
                0.0
            },
    )
}

/// A run ready for the features: normalised inputs, the distance travelled, the inputs'
/// prefix sums.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// samples × inputs, normalised.
    pub x: Vec<f64>,
    /// Distance travelled before each sample, m.
    pub distance: Vec<f64>,
    /// (samples + 1) × inputs: `Σ_{m<k} x_m`.
    pub sums: Vec<f64>,
    /// The longitudinal acceleration per sample, m/s² (empty without the load transfer, and
    /// in a stream's history: the stream keeps only the latest value).
    pub ax: Vec<f64>,
}

impl Prepared {
    /// From normalised inputs (samples × `inputs`) and the measured speed, m/s.
    pub fn new(x: Vec<f64>, inputs: usize, speed_mps: &[f64], dt: f64) -> Prepared {
        let mut distance = Vec::with_capacity(speed_mps.len());
        let mut s = 0.0;
        for v in speed_mps {
            distance.push(s);
            s += v.max(0.0) * dt;
        }
        Prepared::with_distance(x, inputs, distance)
    }

    /// From normalised inputs and the distance travelled before each sample, m.
    pub fn with_distance(x: Vec<f64>, inputs: usize, distance: Vec<f64>) -> Prepared {
        let samples = distance.len();
        let mut sums = vec![0.0; (samples + 1) * inputs];
        for k in 0..samples {
            for c in 0..inputs {
                sums[(k + 1) * inputs + c] = sums[k * inputs + c] + x[k * inputs + c];
            }
        }
        Prepared {
            x,
            distance,
            sums,
            ax: Vec::new(),
        }
    }

    /// With the longitudinal acceleration from the measured speed, low-passed at
    /// `lowpass_hz` ([`AccelerationMeter`]).
    pub fn with_acceleration(mut self, speed_mps: &[f64], dt: f64, lowpass_hz: f64) -> Prepared {
        let mut meter = AccelerationMeter::new(lowpass_hz, dt);
        self.ax = speed_mps.iter().map(|&v| meter.step(v).1).collect();
        self
    }

    /// Samples held.
    pub fn samples(&self) -> usize {
        self.distance.len()
    }
}

/// What the fit reports as it goes.
#[derive(Debug, Clone)]
pub enum FitProgress {
    /// A new stage with this many steps (rows, or solves).
    Stage(String, usize),
    /// Steps done in the current stage.
    Advance(usize),
}

/// The saved model (`model.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelMeta {
    pub format_version: u32,
    pub roadsense_version: String,
    pub git_revision: String,
    pub config: WheelbaseConfig,
    /// The training dataset's fingerprint (SHA-256 over its run checksums).
    pub dataset_fingerprint: String,
    pub sample_rate_hz: f64,
    pub input_names: Vec<String>,
    pub input_mean: Vec<f64>,
    pub input_std: Vec<f64>,
    pub output_names: Vec<String>,
    pub output_mean: Vec<f64>,
    pub output_std: Vec<f64>,
    /// Noise case 1's variance of each input in normalised units (the noise meter's reference).
    pub noise_reference: Vec<f64>,
    /// The level of least expected error (`model::noise_level::Criterion`): the signal floor
    /// per input, then per pair of adjacent noise levels the last band's error coefficients;
    /// absent (read-outs fitted before 2026-12-24): the meter takes the inputs' mean level.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise_criterion: Vec<f64>,
    pub features: usize,
    pub readouts: usize,
    /// The ridge chosen per start-up band and output.
    pub ridge: Vec<Vec<f64>>,
    /// The clean read-out's RMSE per band and output on the validation rows (normalised).
    pub validation_rmse: Vec<Vec<f64>>,
    pub weights_sha256: String,
    /// The load transfer the forces were fitted without and get back (config field
    /// `load_transfer`); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_transfer: Option<LoadTransferGain>,
}

/// A fitted wheelbase read-out.
#[derive(Debug, Clone)]
pub struct WheelbaseModel {
    pub meta: ModelMeta,
    /// readouts × outputs × (features + 1).
    pub weights: Vec<f64>,
}

const OUTPUTS: usize = 8;

/// What a fit reads: the dataset, its training and validation runs prepared for the
/// features (normalised inputs, distance, acceleration), the normalisation and the layout.
struct FitData {
    ds: Dataset,
    layout: Layout,
    input_mean: Vec<f64>,
    input_std: Vec<f64>,
    noise_reference: Vec<f64>,
    load_transfer: Option<LoadTransferGain>,
    /// Per dataset run: prepared if it is a training or validation run.
    prepared: Vec<Option<Prepared>>,
    train: Vec<usize>,
    validation: Vec<usize>,
}

/// One start-up band's read-outs (one per noise level), its ridge and validation RMSE per
/// output.
struct BandFit {
    /// levels × outputs × (features + 1), the bias last.
    weights: Vec<f64>,
    /// The last band's table of the level of least expected error (empty for the others).
    criterion: Vec<f64>,
    ridge: Vec<f64>,
    validation_rmse: Vec<f64>,
}

impl FitData {
    /// Load the dataset `config` names and prepare its training and validation runs.
    fn load(config: &WheelbaseConfig, config_path: &Path) -> Result<FitData> {
        let place = config_path.display().to_string();
        let dir = beside(config_path, &config.dataset);
        let ds = Dataset::load(&dir)?;
        let m = &ds.manifest;
        let column = |name: &str| {
            m.input_names.iter().position(|n| n == name).ok_or_else(|| {
                Error::field(
                    format!("{place}: field inputs"),
                    format!(
                        "the dataset {} has no input `{name}` (it has {})",
                        dir.display(),
                        m.input_names.join(", ")
                    ),
                )
            })
        };
        let cols: Vec<usize> = config
            .inputs
            .iter()
            .map(|n| column(n))
            .collect::<Result<_>>()?;
        let speed = column(SPEED_COLUMN)?;
        if m.output_names.len() != OUTPUTS {
            return Err(Error::Invalid(format!(
                "{}: a wheelbase read-out needs the eight outputs (forces and roads), the dataset has {}",
                dir.display(),
                m.output_names.len()
            )));
        }
        let norm = &m.normalization;
        let input_mean: Vec<f64> = cols.iter().map(|&c| norm.input_mean[c]).collect();
        let input_std: Vec<f64> = cols.iter().map(|&c| norm.input_std[c]).collect();
        let noise_reference = noise_reference(&config.inputs, &input_std)?;
        let dt = 1.0 / m.sample_rate_hz;
        let load_transfer = match &config.load_transfer {
            Some(spec) => Some(load_transfer_gain(spec, config_path)?),
            None => None,
        };
        let split_runs = |s: Split| -> Vec<usize> {
            m.runs
                .iter()
                .enumerate()
                .filter(|(_, e)| e.split == s)
                .map(|(i, _)| i)
                .collect()
        };
        let (train, validation) = (split_runs(Split::Train), split_runs(Split::Validation));
        if train.is_empty() || validation.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: the fit needs training and validation runs ({} and {})",
                dir.display(),
                train.len(),
                validation.len()
            )));
        }
        let prepare = |r: usize| {
            let run = &ds.runs[r];
            let mut x = Vec::with_capacity(run.samples * cols.len());
            let mut v = Vec::with_capacity(run.samples);
            for k in 0..run.samples {
                let row = run.input(k);
                for (j, &c) in cols.iter().enumerate() {
                    x.push((row[c] as f64 - input_mean[j]) / input_std[j]);
                }
                v.push(row[speed] as f64);
            }
            let p = Prepared::new(x, cols.len(), &v, dt);
            match &load_transfer {
                Some(lt) => p.with_acceleration(&v, dt, lt.lowpass_hz),
                None => p,
            }
        };
        let prepared: Vec<Option<Prepared>> = {
            use rayon::prelude::*;
            (0..ds.runs.len())
                .into_par_iter()
                .map(|r| {
                    (m.runs[r].split == Split::Train || m.runs[r].split == Split::Validation)
                        .then(|| prepare(r))
                })
                .collect()
        };
        Ok(FitData {
            layout: Layout::new(config, m.sample_rate_hz),
            ds,
            input_mean,
            input_std,
            noise_reference,
            load_transfer,
            prepared,
            train,
            validation,
        })
    }

    /// The rows (run, sample) of `runs` per start-up band: every `startup_fit_every_samples`-th
    /// sample before the last edge, every `fit_every_samples`-th after, with a per-run phase
    /// that keeps the rows off the tap grid.
    fn rows(&self, config: &WheelbaseConfig, runs: &[usize]) -> Vec<Vec<(usize, usize)>> {
        let layout = &self.layout;
        let last_edge = layout.edges.last().copied().unwrap_or(0);
        let mut rows = vec![Vec::new(); layout.bands()];
        for &r in runs {
            let samples = self.ds.runs[r].samples;
            let early = config.startup_fit_every_samples;
            let mut i = r % early;
            while i < last_edge.min(samples) {
                rows[layout.band(i)].push((r, i));
                i += early;
            }
            let every = config.fit_every_samples;
            let mut i = last_edge + r % every;
            while i < samples {
                rows[layout.band(i)].push((r, i));
                i += every;
            }
        }
        rows
    }

    /// The normalised targets of sample `i` of run `r` into `y`: the forces less the load
    /// transfer (with `load_transfer`), the roads.
    fn targets(&self, r: usize, i: usize, y: &mut Vec<f32>) {
        let norm = &self.ds.manifest.normalization;
        let transfer = |j: usize| match &self.load_transfer {
            Some(lt) => lt.at(j, self.prepared[r].as_ref().expect("prepared").ax[i]),
            None => 0.0,
        };
        for (j, v) in self.ds.runs[r].output(i).iter().enumerate() {
            let v = *v as f64 - transfer(j);
            y.push(((v - norm.output_mean[j]) / norm.output_std[j]) as f32);
        }
    }

    /// The normal equations of `rows`, reported to `progress` as stage `label`.
    fn gram(
        &self,
        label: &str,
        rows: &[(usize, usize)],
        progress: &(dyn Fn(FitProgress) + Sync),
    ) -> Result<Gram> {
        progress(FitProgress::Stage(label.to_string(), rows.len()));
        Gram::of_rows(
            self.layout.features(),
            OUTPUTS,
            rows.len(),
            |row, x, y| {
                let (r, i) = rows[row];
                let run = self.prepared[r].as_ref().expect("prepared");
                self.layout.fill(run, i, x);
                self.targets(r, i, y);
            },
            &|n| {
                progress(FitProgress::Advance(n));
                true
            },
        )
    }

    /// Each input's signal floor (`model::noise_level::signal_floor`) over the clean training
    /// runs, in the read-out's normalised units.
    fn signal_floor(&self) -> Vec<f64> {
        let n = self.layout.inputs;
        let rows: Vec<Vec<f32>> = self
            .train
            .iter()
            .filter_map(|&r| self.prepared[r].as_ref())
            .map(|p| p.x.iter().map(|&v| v as f32).collect())
            .collect();
        crate::model::noise_level::signal_floor(
            &self.noise_reference,
            rows.iter().map(|r| (r.as_slice(), n)),
        )
    }

    /// Start-up band `band`'s read-outs: the ridge of least validation error per output on
    /// the clean normal equations, then one solve per noise level with the features' noise
    /// covariance added.
    fn fit_band(
        &self,
        config: &WheelbaseConfig,
        band: usize,
        train_rows: &[(usize, usize)],
        validation_rows: &[(usize, usize)],
        progress: &(dyn Fn(FitProgress) + Sync),
    ) -> Result<BandFit> {
        let layout = &self.layout;
        let bands = layout.bands();
        let g = self.gram(
            &format!("band {}/{bands}: training rows", band + 1),
            train_rows,
            progress,
        )?;
        let v = self.gram(
            &format!("band {}/{bands}: validation rows", band + 1),
            validation_rows,
            progress,
        )?;
        let mut best = vec![(f64::INFINITY, 0.0); OUTPUTS];
        for &lambda in &config.ridge_candidates {
            let coef = g.solve(&[lambda; OUTPUTS])?;
            for (o, e) in v.mse(&coef).into_iter().enumerate() {
                if e < best[o].0 {
                    best[o] = (e, lambda);
                }
            }
        }
        let ridge: Vec<f64> = best.iter().map(|b| b.1).collect();
        // The rows the noise covariances are averaged over.
        let noise_rows: Vec<(usize, usize)> = train_rows
            .iter()
            .copied()
            .filter(|(r, _)| r % config.noise_runs_every == 0)
            .collect();
        let sigma = (layout.levels.len() > 1)
            .then(|| layout.noise_covariance(&self.prepared, &noise_rows, &self.noise_reference));
        let keep: Vec<usize> = (0..layout.features()).collect();
        let mut weights = Vec::new();
        let mut coefs = Vec::new();
        for &level in &layout.levels {
            let coef = match (&sigma, level > 0.0) {
                (Some(s), true) => g.with_noise(s, &keep, level).solve(&ridge)?,
                _ => g.solve(&ridge)?,
            };
            // coef: (features + 1) × outputs, the bias last → outputs × (features + 1).
            for o in 0..OUTPUTS {
                weights.extend(coef.column(o).iter());
            }
            coefs.push(coef);
        }
        // The last band's level of least expected error: each input's noise alone.
        let criterion = match &sigma {
            Some(_) if band + 1 == bands => {
                let per_input: Vec<nalgebra::DMatrix<f64>> = (0..layout.inputs)
                    .map(|c| {
                        let mut alone = vec![0.0; layout.inputs];
                        alone[c] = self.noise_reference[c];
                        layout.noise_covariance(&self.prepared, &noise_rows, &alone)
                    })
                    .collect();
                let names = &self.ds.manifest.output_names;
                let weight = crate::model::fir::fit::criterion_weights(names);
                let mut stored = self.signal_floor();
                stored.extend(crate::model::fir::fit::criterion_table(
                    &g, &keep, &coefs, &per_input, &weight,
                ));
                stored
            }
            _ => Vec::new(),
        };
        Ok(BandFit {
            weights,
            criterion,
            ridge,
            validation_rmse: best.iter().map(|b| b.0.sqrt()).collect(),
        })
    }
}
/// Samples per chunk of the whole-run estimate.
const CHUNK: usize = 256;

impl WheelbaseModel {
    /// The level of least expected error, when the fit gave one (else the meter's mean).
    fn criterion(&self) -> Option<crate::model::noise_level::Criterion> {
        crate::model::noise_level::Criterion::new(
            &self.meta.config.noise_levels,
            self.meta.noise_reference.len(),
            &self.meta.noise_criterion,
        )
    }

    /// Fit on the dataset the config names (`config_path`: the config's file, for relative
    /// paths and messages): the runs prepared ([`FitData::load`]), their rows per start-up
    /// band, then each band's read-outs ([`FitData::fit_band`]).
    pub fn fit(
        config: &WheelbaseConfig,
        config_path: &Path,
        progress: &(dyn Fn(FitProgress) + Sync),
    ) -> Result<WheelbaseModel> {
        let data = FitData::load(config, config_path)?;
        let train_rows = data.rows(config, &data.train);
        let validation_rows = data.rows(config, &data.validation);
        let layout = &data.layout;
        let nf = layout.features();
        let mut weights = Vec::with_capacity(layout.readouts() * OUTPUTS * (nf + 1));
        let (mut ridges, mut rmse, mut criterion) = (Vec::new(), Vec::new(), Vec::new());
        for band in 0..layout.bands() {
            let fitted = data.fit_band(
                config,
                band,
                &train_rows[band],
                &validation_rows[band],
                progress,
            )?;
            weights.extend(fitted.weights);
            ridges.push(fitted.ridge);
            rmse.push(fitted.validation_rmse);
            criterion.extend(fitted.criterion);
        }
        let m = &data.ds.manifest;
        let bytes = weights_bytes(&weights);
        Ok(WheelbaseModel {
            meta: ModelMeta {
                format_version: FORMAT_VERSION,
                roadsense_version: crate::VERSION.into(),
                git_revision: crate::GIT_REVISION.into(),
                config: config.clone(),
                dataset_fingerprint: data.ds.fingerprint(),
                sample_rate_hz: m.sample_rate_hz,
                input_names: config.inputs.clone(),
                output_names: m.output_names.clone(),
                output_mean: m.normalization.output_mean.clone(),
                output_std: m.normalization.output_std.clone(),
                features: nf,
                readouts: layout.readouts(),
                load_transfer: data.load_transfer,
                ridge: ridges,
                validation_rmse: rmse,
                weights_sha256: crate::io::sha256_hex(&bytes),
                input_mean: data.input_mean,
                input_std: data.input_std,
                noise_reference: data.noise_reference,
                noise_criterion: criterion,
            },
            weights,
        })
    }

    /// Write `model.json` and `weights.bin` into `dir` (atomically, the weights first).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        crate::io::write_atomic(&dir.join(WEIGHTS_FILE), &weights_bytes(&self.weights))?;
        crate::io::write_atomic(&dir.join(MODEL_FILE), &crate::io::to_json_bytes(&self.meta))
    }

    /// Read a folder `save` wrote, checking the weights' checksum and shape.
    pub fn load(dir: &Path) -> Result<WheelbaseModel> {
        let path = dir.join(MODEL_FILE);
        if !path.exists() {
            let hint = if dir.join("checkpoint.json").exists() {
                ": it is an LSTM checkpoint (--estimator lstm)"
            } else {
                " (roadsense fit writes one)"
            };
            return Err(Error::Invalid(format!(
                "{}: not a wheelbase read-out, no {MODEL_FILE}{hint}",
                dir.display()
            )));
        }
        let meta: ModelMeta = crate::io::read_json(&path)?;
        let place = path.display().to_string();
        if meta.format_version != FORMAT_VERSION {
            return Err(Error::field(
                format!("{place}: field format_version"),
                format!(
                    "this roadsense reads version {FORMAT_VERSION}, got {}",
                    meta.format_version
                ),
            ));
        }
        meta.config.validate(&place)?;
        let layout = Layout::new(&meta.config, meta.sample_rate_hz);
        let n = meta.input_names.len();
        if layout.features() != meta.features
            || layout.readouts() != meta.readouts
            || meta.input_mean.len() != n
            || meta.input_std.len() != n
            || meta.noise_reference.len() != n
            || meta.output_mean.len() != OUTPUTS
            || meta.output_std.len() != OUTPUTS
            || meta
                .input_std
                .iter()
                .chain(&meta.output_std)
                .any(|s| !(*s > 0.0))
        {
            return Err(Error::Invalid(format!(
                "{place}: the layout, normalisation or sizes disagree with the config (an edited file?)"
            )));
        }
        if !meta.noise_criterion.is_empty()
            && crate::model::noise_level::Criterion::new(
                &meta.config.noise_levels,
                n,
                &meta.noise_criterion,
            )
            .is_none()
        {
            return Err(Error::Invalid(format!(
                "{place}: field noise_criterion: {} values, not the {} finite ones its {} inputs and {} noise levels need",
                meta.noise_criterion.len(),
                crate::model::noise_level::criterion_len(meta.config.noise_levels.len(), n),
                n,
                meta.config.noise_levels.len()
            )));
        }
        let wpath = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&wpath).map_err(|e| Error::io(&wpath, e))?;
        crate::io::check_sha256(&wpath, &bytes, &meta.weights_sha256)?;
        let want = meta.readouts * OUTPUTS * (meta.features + 1);
        if bytes.len() != 8 * want {
            return Err(Error::Invalid(format!(
                "{}: {} bytes, the model promises {}",
                wpath.display(),
                bytes.len(),
                8 * want
            )));
        }
        let weights = bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        Ok(WheelbaseModel { meta, weights })
    }

    /// Estimates over a run's measurement columns: the features of 256-sample chunks times
    /// the read-outs they use ([`WheelbaseModel::chunk`]), on both cores.
    pub fn run(&self, run: &Table, source: &str) -> Result<Estimates> {
        let (prepared, levels) = self.prepare(run, source)?;
        let layout = Layout::new(&self.meta.config, self.meta.sample_rate_hz);
        let samples = prepared.samples();
        // Fixed chunks: the same bits on any thread count.
        let out: Vec<[f64; OUTPUTS]> = {
            use rayon::prelude::*;
            let chunks: Vec<usize> = (0..samples).step_by(CHUNK).collect();
            let parts: Vec<Vec<[f64; OUTPUTS]>> = chunks
                .par_iter()
                .map(|&start| self.chunk(&layout, &prepared, &levels, start))
                .collect();
            parts.into_iter().flatten().collect()
        };
        let mut est = Estimates {
            fz_n: PerWheel::from_fn(|_| Vec::with_capacity(samples)),
            road_m: PerWheel::from_fn(|_| Vec::with_capacity(samples)),
            extra: Vec::new(),
        };
        for y in &out {
            for w in Wheel::ALL {
                est.fz_n[w].push(y[w.index()]);
                est.road_m[w].push(y[4 + w.index()]);
            }
        }
        Ok(est)
    }

    /// A run's inputs checked and prepared for the features, and the noise level in force at
    /// each sample (the FIR read-out's meter, causal).
    fn prepare(&self, run: &Table, source: &str) -> Result<(Prepared, Vec<f64>)> {
        let meta = &self.meta;
        let dt = sample_time_s(run, source)?;
        if ((1.0 / dt) / meta.sample_rate_hz - 1.0).abs() > 1e-6 {
            return Err(Error::Invalid(format!(
                "{source}: sampled at {:.3} Hz, the wheelbase read-out was fitted at {} Hz",
                1.0 / dt,
                meta.sample_rate_hz
            )));
        }
        let n = meta.input_names.len();
        let mut columns = Vec::with_capacity(n);
        for name in &meta.input_names {
            let c = run.column(name, source)?;
            check_measurement(name, c, source)?;
            columns.push(c);
        }
        let speed = run.get(SPEED_COLUMN).ok_or_else(|| {
            Error::Invalid(format!(
                "{source}: the wheelbase read-out needs the column {SPEED_COLUMN} (the car's measured speed)"
            ))
        })?;
        check_measurement(SPEED_COLUMN, speed, source)?;
        let samples = speed.len();
        let mut x = Vec::with_capacity(samples * n);
        for k in 0..samples {
            for j in 0..n {
                x.push((columns[j][k] - meta.input_mean[j]) / meta.input_std[j]);
            }
        }
        let mut prepared = Prepared::new(x, n, speed, dt);
        if let Some(lt) = &meta.load_transfer {
            prepared = prepared.with_acceleration(speed, dt, lt.lowpass_hz);
        }
        let prior = *meta.config.noise_levels.last().expect("levels");
        let mut meter =
            NoiseMeter::new(&meta.noise_reference, prior).with_criterion(self.criterion());
        let mut row = vec![0.0f32; n];
        let levels = (0..samples)
            .map(|k| {
                for (r, v) in row.iter_mut().zip(&prepared.x[k * n..(k + 1) * n]) {
                    *r = *v as f32;
                }
                meter.step(&row)
            })
            .collect();
        Ok((prepared, levels))
    }

    /// The estimates of the samples `start ..` (at most [`CHUNK`]) of a prepared run: their
    /// features as one matrix times the read-outs they use (their band and the two noise
    /// levels nearest their measured level) side by side, by one GEMM; every sample then
    /// takes its own blend, denormalised, with the load transfer.
    fn chunk(
        &self,
        layout: &Layout,
        prepared: &Prepared,
        levels: &[f64],
        start: usize,
    ) -> Vec<[f64; OUTPUTS]> {
        let meta = &self.meta;
        let nf = layout.features();
        let per_readout = OUTPUTS * (nf + 1);
        let len = CHUNK.min(prepared.samples() - start);
        // The features in f64 (the fit summed them rounded to f32: ≈ 1e-7 apart).
        let mut features = vec![0.0f64; len * nf];
        let mut pairs = Vec::with_capacity(len);
        for r in 0..len {
            let k = start + r;
            let row = &mut features[r * nf..(r + 1) * nf];
            layout.fill(prepared, k, row);
            pairs.push(readout_pair(&layout.edges, &layout.levels, k, levels[k]));
        }
        let mut needed: Vec<usize> = pairs
            .iter()
            .flatten()
            .filter(|(_, w)| *w != 0.0)
            .map(|(r, _)| *r)
            .collect();
        needed.sort_unstable();
        needed.dedup();
        // The needed read-outs side by side (nf × 8·needed, row-major): one GEMM, one
        // packing of the features.
        let cols = OUTPUTS * needed.len();
        let mut stacked = vec![0.0f64; nf * cols];
        for (n, &readout) in needed.iter().enumerate() {
            let wr = &self.weights[readout * per_readout..(readout + 1) * per_readout];
            for o in 0..OUTPUTS {
                for (fi, v) in wr[o * (nf + 1)..o * (nf + 1) + nf].iter().enumerate() {
                    stacked[fi * cols + n * OUTPUTS + o] = *v;
                }
            }
        }
        let mut product = vec![0.0f64; len * cols];
        // SAFETY: `features` is len × nf, `stacked` nf × cols, `product` len × cols, all
        // row-major.
        unsafe {
            matrixmultiply::dgemm(
                len,
                nf,
                cols,
                1.0,
                features.as_ptr(),
                nf as isize,
                1,
                stacked.as_ptr(),
                cols as isize,
                1,
                0.0,
                product.as_mut_ptr(),
                cols as isize,
                1,
            );
        }
        let mut y = vec![[0.0f64; OUTPUTS]; len];
        for (r, pair) in pairs.iter().enumerate() {
            for &(which, w) in pair {
                if w == 0.0 {
                    continue;
                }
                let n = needed.binary_search(&which).expect("needed");
                let bias = which * per_readout;
                for o in 0..OUTPUTS {
                    y[r][o] += w
                        * (product[r * cols + n * OUTPUTS + o]
                            + self.weights[bias + o * (nf + 1) + nf]);
                }
            }
        }
        for (r, yr) in y.iter_mut().enumerate() {
            for (o, yo) in yr.iter_mut().enumerate() {
                *yo = *yo * meta.output_std[o] + meta.output_mean[o];
                if let Some(lt) = &meta.load_transfer {
                    *yo += lt.at(o, prepared.ax[start + r]);
                }
            }
        }
        y
    }
}

/// A wheelbase read-out as an [`Estimator`].
pub struct WheelbaseReadout {
    pub model: WheelbaseModel,
    pub dir: PathBuf,
}

impl WheelbaseReadout {
    /// Load a read-out folder (`model.json`, `weights.bin`).
    pub fn load(dir: &Path) -> Result<WheelbaseReadout> {
        Ok(WheelbaseReadout {
            model: WheelbaseModel::load(dir)?,
            dir: dir.to_path_buf(),
        })
    }
}

impl Estimator for WheelbaseReadout {
    fn label(&self) -> String {
        format!("wheelbase read-out ({})", self.dir.display())
    }
    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        self.model.run(run, source)
    }
}

/// The read-out one sample at a time, as a car runs it ([`WheelbaseModel::stream`]): the
/// same features and blend as [`WheelbaseModel::run`], from a history that keeps what the
/// taps reach (older samples are dropped in blocks, so a drive of any length runs in bounded
/// memory).
pub struct WheelbaseStream<'a> {
    model: &'a WheelbaseModel,
    layout: Layout,
    history: Prepared,
    meter: NoiseMeter,
    /// The acceleration from the measured speed (with the load transfer) and its latest value.
    acceleration: Option<AccelerationMeter>,
    ax: f64,
    /// Samples since the start.
    age: usize,
    last_speed_mps: f64,
    dt: f64,
    /// Samples the taps may reach back.
    reach: usize,
    features: Vec<f64>,
    row: Vec<f32>,
    /// The two read-outs' weights blended for the current band and level, and for which.
    blended: Vec<f64>,
    blended_for: Option<(usize, usize, f64)>,
}

/// `Σ a_k b_k` in four interleaved sums (vectorisable; a fixed order: the same bits on any
/// machine).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut s = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            s[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

impl WheelbaseModel {
    /// A stream at the start of a run.
    pub fn stream(&self) -> WheelbaseStream<'_> {
        let layout = Layout::new(&self.meta.config, self.meta.sample_rate_hz);
        let n = layout.inputs;
        let reach = [
            layout.present.last().copied().unwrap_or(0),
            layout.shifted.last().copied().unwrap_or(0) + layout.max_history + 2,
            layout.block * layout.blocks,
        ]
        .into_iter()
        .max()
        .unwrap_or(0)
            + 1;
        let prior = *layout.levels.last().expect("levels");
        WheelbaseStream {
            model: self,
            meter: NoiseMeter::new(&self.meta.noise_reference, prior)
                .with_criterion(self.criterion()),
            history: Prepared {
                x: Vec::new(),
                distance: Vec::new(),
                sums: vec![0.0; n],
                ax: Vec::new(),
            },
            acceleration: self
                .meta
                .load_transfer
                .map(|lt| AccelerationMeter::new(lt.lowpass_hz, 1.0 / self.meta.sample_rate_hz)),
            ax: 0.0,
            features: vec![0.0; layout.features()],
            row: vec![0.0; n],
            blended: vec![0.0; OUTPUTS * (layout.features() + 1)],
            blended_for: None,
            layout,
            age: 0,
            last_speed_mps: 0.0,
            dt: 1.0 / self.meta.sample_rate_hz,
            reach,
        }
    }
}

impl WheelbaseStream<'_> {
    /// One sample: the raw inputs in the model's order (`meta.input_names`) and the measured
    /// speed, m/s; returns the four forces (N) and the four road heights (m), wheel order.
    pub fn step(&mut self, inputs: &[f64], speed_mps: f64) -> [f64; OUTPUTS] {
        let meta = &self.model.meta;
        let n = self.layout.inputs;
        let h = &mut self.history;
        let d = h
            .distance
            .last()
            .map_or(0.0, |d| d + self.last_speed_mps.max(0.0) * self.dt);
        h.distance.push(d);
        self.last_speed_mps = speed_mps;
        let base = h.sums.len() - n;
        for j in 0..n {
            let v = (inputs[j] - meta.input_mean[j]) / meta.input_std[j];
            h.x.push(v);
            let s = h.sums[base + j] + v;
            h.sums.push(s);
            self.row[j] = v as f32;
        }
        if let Some(a) = &mut self.acceleration {
            self.ax = a.step(speed_mps).1;
        }
        // Keep what the taps reach: drop the oldest `reach` samples once twice that is held.
        if h.distance.len() > 2 * self.reach {
            h.x.drain(..self.reach * n);
            h.distance.drain(..self.reach);
            h.sums.drain(..self.reach * n);
        }
        let level = self.meter.step(&self.row);
        let i = h.distance.len() - 1;
        self.layout.fill(h, i, &mut self.features);
        let layout = &self.layout;
        let nf = layout.features();
        let per_readout = OUTPUTS * (nf + 1);
        let [(ra, wa), (rb, wb)] = readout_pair(&layout.edges, &layout.levels, self.age, level);
        // The blended weights change only with the band and the measured level (every 256
        // samples once settled): blended once then, one dot product per output per step.
        let key = (ra, rb, wb);
        if self.blended_for != Some(key) {
            let w = &self.model.weights;
            let (a, b) = (
                &w[key.0 * per_readout..(key.0 + 1) * per_readout],
                &w[key.1 * per_readout..(key.1 + 1) * per_readout],
            );
            for ((c, x), y) in self.blended.iter_mut().zip(a).zip(b) {
                *c = wa * x + wb * y;
            }
            self.blended_for = Some(key);
        }
        let mut y = [0.0; OUTPUTS];
        for (o, yo) in y.iter_mut().enumerate() {
            let c = &self.blended[o * (nf + 1)..(o + 1) * (nf + 1)];
            *yo = dot(&c[..nf], &self.features) + c[nf];
            *yo = *yo * meta.output_std[o] + meta.output_mean[o];
            if let Some(lt) = &meta.load_transfer {
                *yo += lt.at(o, self.ax);
            }
        }
        self.age += 1;
        y
    }
}

/// The load-transfer gain `m h / (2 l)` of the car `spec` names (relative to `config_path`).
fn load_transfer_gain(spec: &LoadTransferSpec, config_path: &Path) -> Result<LoadTransferGain> {
    let path = crate::io::normalize(&beside(config_path, &spec.vehicle));
    let car: crate::vehicle::VehicleParams = crate::io::read_json(&path)?;
    let place = path.display().to_string();
    car.validate(&place)?;
    let h = car.cg_height_m().ok_or_else(|| {
        Error::field(
            format!("{place}: field nonlinear.longitudinal.cg_height_m"),
            "the load transfer needs the centre of gravity's height",
        )
    })?;
    Ok(LoadTransferGain {
        gain_n_per_mps2: car.total_mass_kg() * h / (2.0 * car.wheelbase_m()),
        lowpass_hz: spec.lowpass_hz,
    })
}

fn beside(config: &Path, rel: &str) -> PathBuf {
    config.parent().unwrap_or(Path::new(".")).join(rel)
}

fn weights_bytes(w: &[f64]) -> Vec<u8> {
    w.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Case 1's variance of each input column in normalised units.
fn noise_reference(names: &[String], std: &[f64]) -> Result<Vec<f64>> {
    let v = NoiseCase::Case1.variances();
    names
        .iter()
        .zip(std)
        .map(|(name, s)| {
            v.of_column(name).map(|var| var / (s * s)).ok_or_else(|| {
                Error::Invalid(format!(
                    "input `{name}`: no sensor-noise figure for this column (CONVENTIONS.md, Sensors)"
                ))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_position_is_where_the_car_was_one_wheelbase_back() {
        // 10 m/s at 1 kHz: 1 cm per sample; 2.78 m back from sample 1000 is sample 722.
        let d: Vec<f64> = (0..2000).map(|k| k as f64 * 0.01).collect();
        let p = position(&d, 1000, 2.78).unwrap();
        assert!((p - 722.0).abs() < 1e-9, "{p}");
        let p = position(&d, 1000, 2.785).unwrap();
        assert!((p - 721.5).abs() < 1e-9, "{p}");
        assert!(position(&d, 100, 2.78).is_none());
    }

    /// The exact noise covariance against the empirical one of features computed from drawn
    /// white noise (an independent route: [`Layout::fill`] on noise signals).
    #[test]
    fn the_noise_covariance_is_that_of_features_of_white_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let n = 4000;
        // A speed that changes, so the interpolation weights vary from row to row.
        let v: Vec<f64> = (0..n)
            .map(|k| 12.0 + 6.0 * (k as f64 / 700.0).sin())
            .collect();
        let config = WheelbaseConfig {
            dataset: String::new(),
            inputs: vec!["meas_zs_ddot_mps2".into(), "meas_pitch_rate_dps".into()],
            wheelbase_m: 2.78,
            shifts: 2,
            taps: vec![TapSpan {
                every_samples: 3,
                until_samples: 30,
            }],
            shifted_taps: vec![TapSpan {
                every_samples: 4,
                until_samples: 12,
            }],
            blocks: Some(Blocks {
                length_samples: 5,
                count: 3,
            }),
            startup_edges_samples: vec![],
            noise_levels: vec![0.0, 1.0],
            noise_runs_every: 1,
            fit_every_samples: 1,
            startup_fit_every_samples: 1,
            ridge_candidates: vec![1e-6],
            max_history_s: 10.0,
            load_transfer: None,
        };
        let layout = Layout::new(&config, 1000.0);
        let reference = [0.5, 2.0];
        let rows: Vec<(usize, usize)> = (1000..n).step_by(13).map(|i| (0, i)).collect();
        let clean = Prepared::new(vec![0.0; 2 * n], 2, &v, 1e-3);
        let exact = layout.noise_covariance(&[Some(clean.clone())], &rows, &reference);
        let f = layout.features();
        let mut empirical = nalgebra::DMatrix::<f64>::zeros(f, f);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let draws = 400;
        let mut x = vec![0.0f32; f];
        for _ in 0..draws {
            let noise: Vec<f64> = (0..2 * n)
                .map(|k| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    z * reference[k % 2].sqrt()
                })
                .collect();
            let run = Prepared::with_distance(noise, 2, clean.distance.clone());
            for &(_, i) in &rows {
                layout.fill(&run, i, &mut x);
                for u in 0..f {
                    for w in 0..f {
                        empirical[(u, w)] += x[u] as f64 * x[w] as f64;
                    }
                }
            }
        }
        empirical /= (draws * rows.len()) as f64;
        // 400 × 231 rows: the empirical entries scatter by ≈ σ²/√(92 400) ≈ 0.3 % of σ².
        for u in 0..f {
            for w in 0..f {
                let scale = (exact[(u, u)] * exact[(w, w)]).sqrt().max(1e-12);
                assert!(
                    (exact[(u, w)] - empirical[(u, w)]).abs() < 0.02 * scale,
                    "({u}, {w}): exact {} empirical {}",
                    exact[(u, w)],
                    empirical[(u, w)]
                );
            }
        }
        // The interpolation shows: a shifted tap's variance lies between ½ and 1 of the input's.
        let shifted = (layout.present.len()) * 2;
        let ratio = exact[(shifted, shifted)] / reference[0];
        assert!(ratio > 0.5 && ratio < 1.0, "{ratio}");
    }

    #[test]
    fn the_acceleration_of_a_speed_ramp_is_its_slope() {
        // v = 15 + 2t m/s from t = 0.5 s (15 m/s before): the low-pass (a 2nd-order
        // Butterworth, unit gain at DC) passes a ramp's slope, so its backward difference
        // settles at 2 m/s².
        let dt = 1e-3;
        let v: Vec<f64> = (0..4000)
            .map(|k| 15.0 + 2.0 * (k as f64 * dt - 0.5).max(0.0))
            .collect();
        let run = Prepared::new(vec![0.0; v.len()], 1, &v, dt).with_acceleration(&v, dt, 2.0);
        assert_eq!(run.ax[0], 0.0);
        assert!(run.ax[400].abs() < 1e-9, "{}", run.ax[400]);
        assert!((run.ax[3999] - 2.0).abs() < 1e-6, "{}", run.ax[3999]);
        // The transfer per wheel: front −, rear +, nothing on the roads (outputs 4–7).
        let lt = LoadTransferGain {
            gain_n_per_mps2: 150.0,
            lowpass_hz: 2.0,
        };
        let at: Vec<f64> = (0..8).map(|o| lt.at(o, 2.0)).collect();
        assert_eq!(at, [-300.0, 300.0, -300.0, 300.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn a_shifted_tap_interpolates_between_samples() {
        // x = sample index: the interpolated value is the fractional position itself.
        let n = 3000;
        let x: Vec<f64> = (0..n).map(|k| k as f64).collect();
        let v = vec![10.0; n];
        let run = Prepared::new(x, 1, &v, 1e-3);
        let config = WheelbaseConfig {
            dataset: String::new(),
            inputs: vec!["meas_zs_ddot_mps2".into()],
            wheelbase_m: 2.785,
            shifts: 2,
            taps: vec![],
            shifted_taps: vec![TapSpan {
                every_samples: 10,
                until_samples: 20,
            }],
            blocks: Some(Blocks {
                length_samples: 4,
                count: 2,
            }),
            startup_edges_samples: vec![],
            noise_levels: vec![0.0],
            noise_runs_every: 4,
            fit_every_samples: 11,
            startup_fit_every_samples: 3,
            ridge_candidates: vec![1e-6],
            max_history_s: 10.0,
            load_transfer: None,
        };
        let layout = Layout::new(&config, 1000.0);
        assert_eq!(layout.features(), 1 + 2 * 3 + 2);
        let mut f = vec![0.0f32; layout.features()];
        layout.fill(&run, 2000, &mut f);
        // now; one wheelbase back (1721.5) at lags 0, 10, 20; two back (1443); block means.
        let want = [
            2000.0, 1721.5, 1711.5, 1701.5, 1443.0, 1433.0, 1423.0, 1998.5, 1994.5,
        ];
        for (a, b) in f.iter().zip(want) {
            assert!((*a as f64 - b).abs() < 1e-3, "{f:?}");
        }
    }
}
