//! Checkpoints under `checkpoints/NAME/`: `checkpoint.json` (model and training configs,
//! normalisation statistics, input names, window geometry, dataset fingerprint), the weights
//! as burnpack (`best.bpk`, `last-EPOCH.bpk`), the optimizer state (`optimizer-EPOCH.bpk`),
//! `state.json` (epoch, best validation loss, epoch logs) and `log.csv`.
//!
//! Every file is written to a temporary name and renamed. `state.json` is written last and
//! names the epoch whose files are complete, with the SHA-256 of each (checked when a file
//! is loaded: a flipped byte or an edited normalisation is an error naming the file), so a
//! job killed at any moment resumes from a consistent set; older epoch files are removed
//! only after it, and a new best.bpk takes its name only then.

use super::{EpochLog, TrainConfig};
use crate::dataset::{Dataset, Normalization};
use crate::error::{Error, Result};
use crate::io::{read_json, to_json_bytes, write_atomic};
use crate::model::{LstmEstimator, ModelConfig};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `checkpoint.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    pub roadsense_version: String,
    pub git_revision: String,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub input_names: Vec<String>,
    pub output_names: Vec<String>,
    pub sample_rate_hz: f64,
    pub window: usize,
    pub decimation: usize,
    pub normalization: Normalization,
    pub dataset_fingerprint: String,
    /// With `--init-from`: the `checkpoint.json` of the checkpoint the weights started from
    /// (and so on back), so a fine-tuned or continued checkpoint says how it was made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initialised_from: Option<Box<CheckpointMeta>>,
}

/// Progress of a training run (`state.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// The next epoch to run (0-based) = epochs completed.
    pub next_epoch: usize,
    pub best_validation_loss: f64,
    pub best_epoch: usize,
    pub logs: Vec<EpochLog>,
    /// SHA-256 of every file of this epoch's checkpoint (checkpoint.json, best.bpk,
    /// last-EPOCH.bpk, optimizer-EPOCH.bpk), checked when each is loaded; empty in
    /// checkpoints written before the sums (those are read as they are).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub checksums: std::collections::BTreeMap<String, String>,
}

impl TrainState {
    /// Before the first epoch.
    pub fn new() -> Self {
        TrainState {
            next_epoch: 0,
            best_validation_loss: f64::INFINITY,
            best_epoch: 0,
            logs: vec![],
            checksums: Default::default(),
        }
    }
}

impl Default for TrainState {
    fn default() -> Self {
        Self::new()
    }
}

/// A checkpoint folder, read.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub dir: PathBuf,
    pub meta: CheckpointMeta,
    pub state: TrainState,
    pub model: ModelConfig,
    pub normalization: Normalization,
}

/// True when `dir` holds a checkpoint.
pub fn exists(dir: &Path) -> bool {
    dir.join("state.json").exists() && dir.join("checkpoint.json").exists()
}

/// Whether `dir` holds some of a checkpoint's files but not all that resuming or loading
/// needs (checkpoint.json, state.json, best.bpk): training there would overwrite what is left.
pub fn partial(dir: &Path) -> bool {
    // best.bpk.next stands for best.bpk: a first epoch killed before the rename (read()
    // completes it).
    let have = ["checkpoint.json", "state.json", "best.bpk"]
        .map(|f| dir.join(f).exists() || (f == "best.bpk" && dir.join(BEST_NEXT).exists()));
    have.iter().any(|h| *h) && !have.iter().all(|h| *h)
}

fn save_record(
    path: &Path,
    save: impl FnOnce(&Path) -> std::result::Result<(), burn::store::RecordError>,
) -> Result<()> {
    crate::io::write_atomic_with(path, |tmp| {
        save(tmp).map_err(|e| Error::Invalid(format!("{}: {e:?}", path.display())))
    })
}

/// Check `bytes` (the file at `path`) against the sum `state` records for its name, when it
/// records one (checkpoints written before the sums have none).
fn verify(state: &TrainState, path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    match state.checksums.get(&name) {
        Some(want) => crate::io::check_sha256(path, bytes, want),
        None => Ok(()),
    }
}

/// A new best's weights until state.json names them (then renamed to best.bpk).
const BEST_NEXT: &str = "best.bpk.next";

/// Write the state after an epoch.
#[allow(clippy::too_many_arguments)]
pub fn write(
    dir: &Path,
    config: &TrainConfig,
    ds: &Dataset,
    input_names: &[String],
    fingerprint: &str,
    normalization: &Normalization,
    model: &LstmEstimator,
    optim: &ModuleOptimizer,
    state: &TrainState,
    improved: bool,
    initialised_from: Option<&CheckpointMeta>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let meta = CheckpointMeta {
        roadsense_version: crate::VERSION.into(),
        git_revision: crate::GIT_REVISION.into(),
        model: config.model.clone(),
        train: config.clone(),
        input_names: input_names.to_vec(),
        output_names: ds.manifest.output_names.clone(),
        sample_rate_hz: ds.manifest.sample_rate_hz,
        window: ds.manifest.config.window,
        decimation: ds.manifest.config.decimation,
        normalization: normalization.clone(),
        dataset_fingerprint: fingerprint.into(),
        initialised_from: initialised_from.map(|m| Box::new(m.clone())),
    };
    let meta_bytes = to_json_bytes(&meta);
    write_atomic(&dir.join("checkpoint.json"), &meta_bytes)?;
    let epoch = state.next_epoch;
    let (last, opt) = (
        format!("last-{epoch:05}.bpk"),
        format!("optimizer-{epoch:05}.bpk"),
    );
    save_record(&dir.join(&last), |p| model.clone().into_record().save(p))?;
    save_record(&dir.join(&opt), |p| optim.save(p))?;
    // A new best goes to best.bpk.next and takes best.bpk's name only after state.json (the
    // commit) names its sum: a job killed in between leaves the old best and its old sum.
    if improved {
        save_record(&dir.join(BEST_NEXT), |p| {
            model.clone().into_record().save(p)
        })?;
    }
    let sum_of = |f: &str| -> Result<String> {
        let path = dir.join(f);
        Ok(crate::io::sha256_hex(
            &std::fs::read(&path).map_err(|e| Error::io(&path, e))?,
        ))
    };
    let mut state = state.clone();
    state.checksums = [
        (
            "checkpoint.json".to_string(),
            crate::io::sha256_hex(&meta_bytes),
        ),
        (last.clone(), sum_of(&last)?),
        (opt.clone(), sum_of(&opt)?),
        (
            "best.bpk".to_string(),
            sum_of(if improved { BEST_NEXT } else { "best.bpk" })?,
        ),
    ]
    .into_iter()
    .collect();
    let state = &state;
    let csv = log_csv(&state.logs, &dir.join("log.csv"))?;
    write_atomic(&dir.join("log.csv"), &csv)?;
    write_atomic(&dir.join("state.json"), &to_json_bytes(state))?;
    if improved {
        std::fs::rename(dir.join(BEST_NEXT), dir.join("best.bpk"))
            .map_err(|e| Error::io(&dir.join("best.bpk"), e))?;
    }
    // Older epochs' files are no longer needed once state.json names this one.
    remove_older_epochs(dir, epoch);
    Ok(())
}

/// The epochs' log as CSV (epoch, learning rate, losses, seconds); errors name `path`.
fn log_csv(logs: &[EpochLog], path: &Path) -> Result<Vec<u8>> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    let io = |e: csv::Error| Error::Invalid(format!("{}: {e}", path.display()));
    csv.write_record([
        "epoch",
        "learning_rate",
        "train_loss",
        "validation_loss",
        "seconds",
    ])
    .map_err(io)?;
    for l in logs {
        csv.write_record([
            l.epoch.to_string(),
            l.learning_rate.to_string(),
            l.train_loss.to_string(),
            l.validation_loss.to_string(),
            l.seconds.to_string(),
        ])
        .map_err(io)?;
    }
    csv.into_inner()
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// Remove the `last-*.bpk` and `optimizer-*.bpk` of epochs other than `epoch` (best effort:
/// what cannot be removed stays and is removed next time).
fn remove_older_epochs(dir: &Path, epoch: usize) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let stale = (name.starts_with("last-") || name.starts_with("optimizer-"))
                && name.ends_with(".bpk")
                && !name.contains(&format!("{epoch:05}"));
            if stale {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

impl Checkpoint {
    /// Read a checkpoint folder.
    pub fn read(dir: &Path) -> Result<Checkpoint> {
        let state: TrainState = read_json(&dir.join("state.json"))?;
        let next = dir.join(BEST_NEXT);
        if next.exists() {
            // Killed between the commit and the rename: finish it when state.json names
            // this file's sum, else it was never committed.
            let committed = std::fs::read(&next)
                .ok()
                .zip(state.checksums.get("best.bpk"))
                .is_some_and(|(b, want)| crate::io::sha256_hex(&b) == *want);
            if committed {
                std::fs::rename(&next, dir.join("best.bpk"))
                    .map_err(|e| Error::io(&dir.join("best.bpk"), e))?;
            } else {
                let _ = std::fs::remove_file(&next);
            }
        }
        let meta_path = dir.join("checkpoint.json");
        let meta_bytes = std::fs::read(&meta_path).map_err(|e| Error::io(&meta_path, e))?;
        verify(&state, &meta_path, &meta_bytes)?;
        let meta: CheckpointMeta =
            crate::io::parse_json(&String::from_utf8_lossy(&meta_bytes), &meta_path)?;
        meta.normalization
            .validate(&meta_path.display().to_string())?;
        if !dir.join("best.bpk").exists() {
            return Err(Error::Invalid(format!(
                "{}: no best.bpk weights",
                dir.display()
            )));
        }
        let extra = meta.model.lstm_inputs() - meta.model.inputs;
        let n = &meta.normalization;
        if n.memory_mean.len() != extra || n.memory_std.len() != extra {
            return Err(Error::Invalid(format!(
                "{}: field normalization.memory_mean/memory_std has {}/{} values, the model's memory front-end has {extra} extra channels",
                dir.join("checkpoint.json").display(),
                n.memory_mean.len(),
                n.memory_std.len()
            )));
        }
        Ok(Checkpoint {
            dir: dir.to_path_buf(),
            model: meta.model.clone(),
            normalization: meta.normalization.clone(),
            meta,
            state,
        })
    }

    /// Refuse to resume with a different model or dataset.
    pub fn check_compatible(&self, config: &TrainConfig, ds: &Dataset) -> Result<()> {
        if self.meta.model != config.model {
            return Err(Error::Invalid(format!(
                "{}: the checkpoint's model differs from the config's; cannot resume",
                self.dir.display()
            )));
        }
        if self.meta.dataset_fingerprint != ds.fingerprint() {
            return Err(Error::Invalid(format!(
                "{}: trained on another dataset (fingerprint {}, now {}); cannot resume",
                self.dir.display(),
                self.meta.dataset_fingerprint,
                ds.fingerprint()
            )));
        }
        Ok(())
    }

    fn load(&self, model: LstmEstimator, file: &str) -> Result<LstmEstimator> {
        let path = self.dir.join(file);
        self.verify_file(&path)?;
        let mut model = model
            .try_load_file(&path)
            .map_err(|e| Error::Invalid(format!("{}: {e:?}", path.display())))?;
        model
            .set_noise_reference(&self.normalization)
            .map_err(|e| Error::Invalid(format!("{}: {e}", self.dir.display())))?;
        Ok(model)
    }

    /// Check a file of this checkpoint against the sum state.json records for it.
    fn verify_file(&self, path: &Path) -> Result<()> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        verify(&self.state, path, &bytes)
    }

    /// The best weights (lowest validation loss).
    pub fn load_model_best(&self, model: LstmEstimator) -> Result<LstmEstimator> {
        self.load(model, "best.bpk")
    }

    /// The weights after the last completed epoch.
    pub fn load_model_last(&self, model: LstmEstimator) -> Result<LstmEstimator> {
        self.load(model, &format!("last-{:05}.bpk", self.state.next_epoch))
    }

    /// The optimizer state after the last completed epoch.
    pub fn load_optimizer(&self, optim: ModuleOptimizer) -> Result<ModuleOptimizer> {
        let path = self
            .dir
            .join(format!("optimizer-{:05}.bpk", self.state.next_epoch));
        self.verify_file(&path)?;
        optim
            .load(&path)
            .map_err(|e| Error::Invalid(format!("{}: {e:?}", path.display())))
    }
}
