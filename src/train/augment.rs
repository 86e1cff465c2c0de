//! Noise augmentation at training time: the dataset keeps the clean signals, and each epoch
//! draws fresh sensor noise onto the inputs of every run — at a random level per run and
//! channel, from none to beyond noise case 2 — so one dataset serves every noise level and a
//! model learns to hold under all of them. Deterministic: the noise of (seed, epoch, run)
//! is always the same, so `--resume` continues exactly.
//!
//! Levels are multiples of noise case 1's variances (case 2 = 4/3, `sensors::NoiseCase`).
//! A run is left clean with probability `clean_fraction`; otherwise each channel's (or the
//! run's, `per_channel: false`) standard deviation is `u·σ_case1·√scale_max`, u uniform in
//! [0, 1] — so the noise variance spans 0 … `scale_max` × case 1.

use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::sensors::NoiseCase;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

fn default_scale_max() -> f64 {
    8.0 / 3.0
}
fn default_clean_fraction() -> f64 {
    0.25
}
fn yes() -> bool {
    true
}

/// The `noise_augmentation` section of a training config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseAugmentation {
    /// Largest noise variance, in multiples of noise case 1's; default 8/3 (2 × case 2).
    #[serde(default = "default_scale_max")]
    pub scale_max: f64,
    /// Share of runs left clean each epoch; default 0.25.
    #[serde(default = "default_clean_fraction")]
    pub clean_fraction: f64,
    /// Draw the level per channel (default) or one level per run.
    #[serde(default = "yes")]
    pub per_channel: bool,
}

/// Which draw of the noise: an epoch's, or the fixed ones of the fits and of validation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Draw {
    /// The training inputs of an epoch (0-based).
    Epoch(usize),
    /// The one draw the least-squares skip start and the FIR read-out are fitted on.
    Fit,
    /// The one draw validation scores every epoch on (so epochs compare fairly).
    Validation,
}

impl Draw {
    fn key(self) -> u64 {
        match self {
            Draw::Epoch(e) => e as u64,
            Draw::Fit => u64::MAX,
            Draw::Validation => u64::MAX - 1,
        }
    }
}

impl NoiseAugmentation {
    /// Check the fields; `place` names the file.
    pub fn validate(&self, place: &str) -> Result<()> {
        if !(self.scale_max.is_finite() && self.scale_max >= 0.0 && self.scale_max <= 100.0) {
            return Err(Error::field(
                format!("{place}: field noise_augmentation.scale_max"),
                format!(
                    "must lie in [0, 100] (multiples of noise case 1), got {}",
                    self.scale_max
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.clean_fraction) {
            return Err(Error::field(
                format!("{place}: field noise_augmentation.clean_fraction"),
                format!("must lie in [0, 1], got {}", self.clean_fraction),
            ));
        }
        Ok(())
    }

    /// Noise standard deviations of case 1 per input channel of `ds` (its unit); an input
    /// the sensor chain does not deliver is refused by name.
    fn sigmas(&self, ds: &Dataset) -> Result<Vec<f64>> {
        let v = NoiseCase::Case1.variances();
        ds.manifest
            .input_names
            .iter()
            .map(|name| {
                v.of_column(name).map(f64::sqrt).ok_or_else(|| {
                    Error::Invalid(format!(
                        "noise_augmentation: input `{name}` has no sensor-noise model (only the `meas_*` signals of CONVENTIONS.md do)"
                    ))
                })
            })
            .collect()
    }

    /// `ds` with this draw's noise on every run's inputs (outputs untouched).
    pub fn apply(&self, ds: &Dataset, seed: u64, draw: Draw) -> Result<Dataset> {
        use rayon::prelude::*;
        let sigmas = self.sigmas(ds)?;
        let mut out = ds.clone();
        let amplitude = self.scale_max.sqrt();
        out.runs.par_iter_mut().enumerate().for_each(|(i, run)| {
            let mut rng = crate::seeds::rng(
                seed,
                crate::seeds::Purpose::Augment,
                &[draw.key(), i as u64],
            );
            if rng.random::<f64>() < self.clean_fraction {
                return;
            }
            let run_level: f64 = rng.random();
            let levels: Vec<f64> = sigmas
                .iter()
                .map(|s| {
                    let u = if self.per_channel {
                        rng.random()
                    } else {
                        run_level
                    };
                    u * amplitude * s
                })
                .collect();
            let n = run.n_inputs;
            for (k, v) in run.inputs.iter_mut().enumerate() {
                let e: f64 = StandardNormal.sample(&mut rng);
                *v = (*v as f64 + levels[k % n] * e) as f32;
            }
        });
        Ok(out)
    }
}
