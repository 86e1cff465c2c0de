//! Dataset storage: one binary file of f32 per run plus a JSON manifest with checksums.
//!
//! Run file: the 8 bytes `RSRUN01\0`, then u32 samples, u32 inputs, u32 outputs (little
//! endian), then the inputs row-major (samples × inputs) and the outputs row-major, f32 LE.

use super::config::{DataConfig, SplitMode};
use crate::error::{Error, Result};
use crate::io::{to_json_bytes, write_atomic};
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"RSRUN01\0";

/// One run: inputs and outputs sampled at the dataset's rate.
#[derive(Debug, Clone, PartialEq)]
pub struct RunData {
    pub samples: usize,
    pub n_inputs: usize,
    pub n_outputs: usize,
    /// samples × n_inputs, row-major.
    pub inputs: Vec<f32>,
    /// samples × n_outputs, row-major.
    pub outputs: Vec<f32>,
}

impl RunData {
    /// Serialise to the run-file format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(20 + 4 * (self.inputs.len() + self.outputs.len()));
        out.extend_from_slice(MAGIC);
        for v in [self.samples, self.n_inputs, self.n_outputs] {
            out.extend_from_slice(&(v as u32).to_le_bytes());
        }
        for v in self.inputs.iter().chain(&self.outputs) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Parse a run file; `path` names it in messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<RunData> {
        let bad = |m: &str| Error::Invalid(format!("{}: {m}", path.display()));
        if bytes.len() < 20 || &bytes[..8] != MAGIC {
            return Err(bad("not a roadsense run file (bad magic)"));
        }
        let word = |i: usize| {
            u32::from_le_bytes(bytes[8 + 4 * i..12 + 4 * i].try_into().expect("4 bytes")) as usize
        };
        let (samples, n_inputs, n_outputs) = (word(0), word(1), word(2));
        let expected = 20 + 4 * samples * (n_inputs + n_outputs);
        if bytes.len() != expected {
            return Err(bad(&format!(
                "{} bytes, the header promises {expected}",
                bytes.len()
            )));
        }
        let floats: Vec<f32> = bytes[20..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let (inputs, outputs) = floats.split_at(samples * n_inputs);
        Ok(RunData {
            samples,
            n_inputs,
            n_outputs,
            inputs: inputs.to_vec(),
            outputs: outputs.to_vec(),
        })
    }

    /// Input row `k`.
    pub fn input(&self, k: usize) -> &[f32] {
        &self.inputs[k * self.n_inputs..(k + 1) * self.n_inputs]
    }

    /// Output row `k`.
    pub fn output(&self, k: usize) -> &[f32] {
        &self.outputs[k * self.n_outputs..(k + 1) * self.n_outputs]
    }
}

/// Which split a run (or window) belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Validation,
    Test,
}

/// Per-channel mean and standard deviation, from the training split only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub input_mean: Vec<f64>,
    pub input_std: Vec<f64>,
    pub output_mean: Vec<f64>,
    pub output_std: Vec<f64>,
    /// A checkpoint with a memory front-end (`model.memory`): mean and std of its extra
    /// channels (computed on the normalised training inputs); empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub memory_mean: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub memory_std: Vec<f64>,
    /// A checkpoint with a noise-adaptive read-out (`model.fir.noise`): noise case 1's
    /// variance of each input, in its unit² (`sensors::NoiseCase::Case1`, by column name);
    /// empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise_reference: Vec<f64>,
    /// A noise-adaptive read-out's level of least expected error, from its fit
    /// (`model::noise_level::Criterion`: per pair of adjacent levels, the clean error's and
    /// each input's noise error's coefficients); empty for read-outs fitted before it, whose
    /// meter takes the inputs' mean level.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise_criterion: Vec<f64>,
}

impl Normalization {
    /// Input `j` normalised: `(v − mean)/std` (the one definition; EXPORT.md).
    pub fn input(&self, j: usize, v: f64) -> f32 {
        ((v - self.input_mean[j]) / self.input_std[j]) as f32
    }

    /// Output `j` normalised: `(v − mean)/std`.
    pub fn output(&self, j: usize, v: f64) -> f32 {
        ((v - self.output_mean[j]) / self.output_std[j]) as f32
    }

    /// A normalised output `j` back in its unit: `v·std + mean`.
    pub fn denormalise_output(&self, j: usize, v: f32) -> f64 {
        v as f64 * self.output_std[j] + self.output_mean[j]
    }

    /// Check the statistics (a hand-edited file could hold anything): every mean finite,
    /// every std finite and positive, means and stds of equal length. `place` names the file.
    pub fn validate(&self, place: &str) -> Result<()> {
        for (name, mean, std) in [
            ("input", &self.input_mean, &self.input_std),
            ("output", &self.output_mean, &self.output_std),
            ("memory", &self.memory_mean, &self.memory_std),
        ] {
            let field =
                |m: String| Error::field(format!("{place}: field normalization.{name}_std"), m);
            if mean.len() != std.len() {
                return Err(field(format!(
                    "has {} values, {name}_mean {}",
                    std.len(),
                    mean.len()
                )));
            }
            if let Some(i) = mean.iter().position(|v| !v.is_finite()) {
                return Err(Error::field(
                    format!("{place}: field normalization.{name}_mean"),
                    format!("value {i} is {}", mean[i]),
                ));
            }
            if let Some(i) = std.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(field(format!(
                    "value {i} is {}; a std must be positive",
                    std[i]
                )));
            }
        }
        Ok(())
    }

    /// Statistics of the given runs (std floored at 1e-12 so a constant channel maps to 0).
    pub fn of(runs: &[&RunData]) -> Normalization {
        let stats = |n: usize, rows: &dyn Fn(&RunData, usize) -> &[f32]| {
            let (mut sum, mut sq, mut count) = (vec![0.0f64; n], vec![0.0f64; n], 0usize);
            for r in runs {
                for k in 0..r.samples {
                    for (j, v) in rows(r, k).iter().enumerate() {
                        sum[j] += *v as f64;
                        sq[j] += (*v as f64) * (*v as f64);
                    }
                    count += 1;
                }
            }
            let c = count.max(1) as f64;
            let mean: Vec<f64> = sum.iter().map(|s| s / c).collect();
            let std = sq
                .iter()
                .zip(&mean)
                .map(|(q, m)| (q / c - m * m).max(0.0).sqrt().max(1e-12))
                .collect();
            (mean, std)
        };
        let n_in = runs.first().map_or(0, |r| r.n_inputs);
        let n_out = runs.first().map_or(0, |r| r.n_outputs);
        let (input_mean, input_std) = stats(n_in, &|r, k| r.input(k));
        let (output_mean, output_std) = stats(n_out, &|r, k| r.output(k));
        Normalization {
            input_mean,
            input_std,
            output_mean,
            output_std,
            memory_mean: vec![],
            memory_std: vec![],
            noise_reference: vec![],
            noise_criterion: vec![],
        }
    }
}

/// A run's entry in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunEntry {
    /// File name relative to the dataset folder.
    pub file: String,
    /// SHA-256 of the file, hex.
    pub sha256: String,
    pub samples: usize,
    /// Scenario it came from (or `import`).
    pub scenario: String,
    /// Seed of its road and noise.
    pub seed: u64,
    /// Speed of the run (first point of its profile), km/h.
    pub speed_kmh: f64,
    /// Plant parameter scale factors drawn for it (sprung mass, roll and pitch inertia, tyre
    /// and spring stiffness, damping).
    pub parameter_scales: [f64; 6],
    /// Its split (by-run mode).
    pub split: Split,
}

/// The dataset's manifest (`manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub roadsense_version: String,
    pub git_revision: String,
    /// The config that made it (for an import: a synthetic config describing the import).
    pub config: DataConfig,
    pub input_names: Vec<String>,
    pub output_names: Vec<String>,
    pub sample_rate_hz: f64,
    pub runs: Vec<RunEntry>,
    pub normalization: Normalization,
    pub train_windows: usize,
    pub validation_windows: usize,
    pub test_windows: usize,
    /// For an imported log: where it came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub import: Option<ImportSource>,
}

/// What an imported dataset was made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportSource {
    pub csv: String,
    pub csv_sha256: String,
    pub mapping: String,
    pub mapping_sha256: String,
}

/// A window: the run and the index of its last sample (the one whose outputs it predicts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub run: u32,
    pub end: u32,
}

/// A loaded dataset: runs in memory, windows as (run, end) pairs.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub manifest: Manifest,
    pub runs: Vec<RunData>,
}

pub use crate::io::sha256_hex;

impl Dataset {
    /// Load a dataset folder, verifying every run file's checksum.
    pub fn load(dir: &Path) -> Result<Dataset> {
        let manifest_path = dir.join("manifest.json");
        // Datasets written before the manifest had a checksum file are read as they are.
        if let Ok(want) = std::fs::read_to_string(dir.join("manifest.sha256")) {
            let bytes = std::fs::read(&manifest_path).map_err(|e| Error::io(&manifest_path, e))?;
            crate::io::check_sha256(&manifest_path, &bytes, want.trim())?;
        }
        let manifest: Manifest = crate::io::read_json(&manifest_path)?;
        manifest
            .normalization
            .validate(&manifest_path.display().to_string())?;
        let mut runs = Vec::with_capacity(manifest.runs.len());
        for entry in &manifest.runs {
            let path = dir.join(&entry.file);
            let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
            crate::io::check_sha256(&path, &bytes, &entry.sha256)?;
            let run = RunData::from_bytes(&bytes, &path)?;
            if run.n_inputs != manifest.input_names.len()
                || run.n_outputs != manifest.output_names.len()
            {
                return Err(Error::Invalid(format!(
                    "{}: channel counts differ from the manifest",
                    path.display()
                )));
            }
            runs.push(run);
        }
        Ok(Dataset { manifest, runs })
    }

    /// Samples a window reaches back: (window − 1)·decimation.
    pub fn reach(&self) -> usize {
        (self.manifest.config.window - 1) * self.manifest.config.decimation
    }

    /// The windows of a split (by run, or the leaky shuffled-window assignment).
    pub fn windows(&self, split: Split) -> Vec<Window> {
        let c = &self.manifest.config;
        let reach = self.reach();
        let mut out = Vec::new();
        for (i, (entry, run)) in self.manifest.runs.iter().zip(&self.runs).enumerate() {
            let mut end = reach;
            while end < run.samples {
                let s = match c.split {
                    SplitMode::ByRun => entry.split,
                    SplitMode::ShuffledWindows => shuffled_split(c, i, end),
                };
                if s == split {
                    out.push(Window {
                        run: i as u32,
                        end: end as u32,
                    });
                }
                end += c.stride;
            }
        }
        out
    }

    /// The normalised input sequence of a window, `window × n_inputs`, into `out`.
    pub fn window_inputs(&self, w: Window, out: &mut Vec<f32>) {
        let c = &self.manifest.config;
        out.clear();
        for step in 0..c.window {
            let k = w.end as usize - (c.window - 1 - step) * c.decimation;
            self.push_sample_inputs(w.run as usize, k, out);
        }
    }

    /// The normalised inputs of a window's last sample, `n_inputs`, into `out`.
    pub fn last_inputs(&self, w: Window, out: &mut Vec<f32>) {
        out.clear();
        self.push_sample_inputs(w.run as usize, w.end as usize, out);
    }

    fn push_sample_inputs(&self, run: usize, k: usize, out: &mut Vec<f32>) {
        let n = &self.manifest.normalization;
        for (j, v) in self.runs[run].input(k).iter().enumerate() {
            out.push(n.input(j, *v as f64));
        }
    }

    /// The normalised targets of a window (its last sample), into `out`.
    pub fn window_targets(&self, w: Window, out: &mut Vec<f32>) {
        let run = &self.runs[w.run as usize];
        let n = &self.manifest.normalization;
        out.clear();
        for (j, v) in run.output(w.end as usize).iter().enumerate() {
            out.push(n.output(j, *v as f64));
        }
    }

    /// A short fingerprint of the dataset: SHA-256 over the run checksums.
    pub fn fingerprint(&self) -> String {
        let joined: String = self
            .manifest
            .runs
            .iter()
            .map(|r| r.sha256.as_str())
            .collect();
        sha256_hex(joined.as_bytes())[..16].to_string()
    }
}

/// The leaky paper split: each window's split drawn from a hash of (seed, run, end).
fn shuffled_split(c: &DataConfig, run: usize, end: usize) -> Split {
    let u = crate::seeds::plan_window_uniform(c.seed, run, end);
    if u < c.test_fraction {
        Split::Test
    } else if u < c.test_fraction + c.validation_fraction {
        Split::Validation
    } else {
        Split::Train
    }
}

/// Write the manifest atomically (last, after every run file: a dataset without a manifest
/// is incomplete and a re-run resumes it).
pub fn write_manifest(dir: &Path, manifest: &Manifest) -> Result<()> {
    let bytes = to_json_bytes(manifest);
    // The old sum goes first: a job killed between the two writes leaves a manifest without
    // a sum (read as written before sums), never a new manifest beside an old sum.
    let _ = std::fs::remove_file(dir.join("manifest.sha256"));
    write_atomic(&dir.join("manifest.json"), &bytes)?;
    // The manifest's own checksum (the runs' are inside it): an edited normalisation or a
    // flipped byte is caught on load.
    write_atomic(&dir.join("manifest.sha256"), sha256_hex(&bytes).as_bytes())
}
