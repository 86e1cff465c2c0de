//! Random hyper-parameter search (the paper's Table 5 ranges and the architecture).
//!
//! Trial k's hyper-parameters and seed are a pure function of (search seed, k), so trial 7
//! is the same on any machine and a job array can run trials by index. Each trial trains
//! into `OUT/trials/trial-KKKK/` and writes `result.json` atomically when it ends (done,
//! pruned, out of budget or failed); a re-run skips trials with a result and resumes the
//! others from their checkpoints. Poor trials stop early by asynchronous successive halving
//! (ASHA): at each rung (an epoch count) a trial records its validation loss under
//! `OUT/rungs/` and stops unless it is within the best `keep_fraction` of the trials that
//! reached that rung so far. (So which trials are pruned depends on the order trials reach
//! a rung, as in any asynchronous scheme; the hyper-parameters never do.)

use super::{TrainConfig, TrainObserver};
use crate::dataset::{Dataset, Split};
use crate::error::{Error, Result};
use crate::io::{to_json_bytes, write_atomic};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One dimension of the search space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Dimension {
    /// Uniform on [min, max].
    Uniform { min: f64, max: f64 },
    /// Log-uniform on [min, max], min > 0.
    LogUniform { min: f64, max: f64 },
    /// Integer uniform on {min, …, max}.
    Int { min: i64, max: i64 },
    /// One of the listed values, equally likely.
    Choice { values: Vec<Value> },
}

/// Per-trial budget.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Cap on epochs; the drop period is scaled by the same factor so the learning-rate
    /// schedule keeps its shape.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_epochs: Option<usize>,
    /// Stop a trial (after saving) when its training has run this long, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_seconds: Option<f64>,
}

/// Asynchronous successive halving.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Halving {
    /// Epoch counts at which trials are compared, ascending.
    pub rungs_epochs: Vec<usize>,
    /// Fraction of the trials at a rung that go on; default 0.5.
    #[serde(default = "half")]
    pub keep_fraction: f64,
    /// Trials that must have reached a rung before any is stopped there; default 3.
    #[serde(default = "three")]
    pub min_trials: usize,
}

fn half() -> f64 {
    0.5
}
fn three() -> usize {
    3
}

/// A search config (`configs/search/*.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchConfig {
    /// The train config every trial starts from (relative to this file).
    pub base: String,
    /// Number of trials.
    pub trials: usize,
    /// Search seed: trial k's parameters and seed derive from (seed, k).
    pub seed: u64,
    /// Dimension name → distribution.
    pub space: BTreeMap<String, Dimension>,
    #[serde(default)]
    pub budget: Budget,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub halving: Option<Halving>,
}

/// The dimensions a search may vary, and whether each is an integer.
pub const DIMENSIONS: &[(&str, bool)] = &[
    ("max_epochs", true),
    ("initial_learning_rate", false),
    ("learning_rate_drop_period_epochs", true),
    ("learning_rate_drop_factor", false),
    ("mini_batch_size", true),
    ("window", true),
    ("layers", true),
    ("hidden", true),
    ("dropout", false),
    ("force_loss_weight", false),
    ("road_loss_weight", false),
    ("weight_decay", false),
    ("gradient_clip_norm", false),
];

impl SearchConfig {
    /// Read and validate; `base` becomes relative to the current folder.
    pub fn load(path: &Path) -> Result<SearchConfig> {
        let mut c: SearchConfig = crate::io::read_json(path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        c.base = crate::io::normalize(&dir.join(&c.base))
            .display()
            .to_string();
        c.validate(&path.display().to_string())?;
        // The base must be a valid train config before anything is written for the search.
        TrainConfig::load(Path::new(&c.base)).map_err(|e| {
            Error::field(
                format!("{}: field base", path.display()),
                format!("{} cannot be used: {e}", c.base),
            )
        })?;
        Ok(c)
    }

    /// Check every field; errors name the field.
    pub fn validate(&self, place: &str) -> Result<()> {
        let bad = |f: &str, m: String| Error::field(format!("{place}: field {f}"), m);
        if self.trials == 0 {
            return Err(bad("trials", "must be at least 1".into()));
        }
        if self.space.is_empty() {
            return Err(bad("space", "names no dimension".into()));
        }
        for (name, dim) in &self.space {
            let field = format!("space.{name}");
            let Some(&(_, integer)) = DIMENSIONS.iter().find(|(n, _)| n == name) else {
                let known: Vec<&str> = DIMENSIONS.iter().map(|(n, _)| *n).collect();
                return Err(bad(
                    &field,
                    format!("unknown dimension (known: {})", known.join(", ")),
                ));
            };
            match dim {
                Dimension::Uniform { min, max } | Dimension::LogUniform { min, max } => {
                    if !(min.is_finite() && max.is_finite() && min < max) {
                        return Err(bad(
                            &field,
                            format!("empty or inverted range [{min}, {max}]"),
                        ));
                    }
                    if matches!(dim, Dimension::LogUniform { .. }) && *min <= 0.0 {
                        return Err(bad(&field, format!("log-uniform needs min > 0, got {min}")));
                    }
                    if integer {
                        return Err(bad(
                            &field,
                            "is an integer: use \"int\" or \"choice\"".into(),
                        ));
                    }
                }
                Dimension::Int { min, max } => {
                    if min > max {
                        return Err(bad(&field, format!("inverted range [{min}, {max}]")));
                    }
                }
                Dimension::Choice { values } => {
                    if values.is_empty() {
                        return Err(bad(&field, "choice of no values".into()));
                    }
                }
            }
        }
        if let Some(h) = &self.halving {
            if h.rungs_epochs.is_empty() || h.rungs_epochs.windows(2).any(|w| w[0] >= w[1]) {
                return Err(bad(
                    "halving.rungs_epochs",
                    "must be a non-empty ascending list".into(),
                ));
            }
            if !(h.keep_fraction > 0.0 && h.keep_fraction <= 1.0) {
                return Err(bad(
                    "halving.keep_fraction",
                    format!("must lie in (0, 1], got {}", h.keep_fraction),
                ));
            }
        }
        if let Some(s) = self.budget.max_seconds
            && !(s > 0.0)
        {
            return Err(bad(
                "budget.max_seconds",
                format!("must be positive, got {s}"),
            ));
        }
        if self.budget.max_epochs == Some(0) {
            return Err(bad("budget.max_epochs", "must be at least 1".into()));
        }
        Ok(())
    }

    /// Trial k's hyper-parameters and training seed: a pure function of (seed, k).
    pub fn trial(&self, k: usize) -> (BTreeMap<String, Value>, u64) {
        let mut rng = crate::seeds::rng(self.seed, crate::seeds::Purpose::Trial, &[k as u64]);
        let mut params = BTreeMap::new();
        // BTreeMap: dimensions are drawn in name order, whatever the file's order.
        for (name, dim) in &self.space {
            let v = match dim {
                Dimension::Uniform { min, max } => Value::from(rng.random_range(*min..=*max)),
                Dimension::LogUniform { min, max } => {
                    Value::from(rng.random_range(min.ln()..=max.ln()).exp())
                }
                Dimension::Int { min, max } => Value::from(rng.random_range(*min..=*max)),
                Dimension::Choice { values } => values[rng.random_range(0..values.len())].clone(),
            };
            params.insert(name.clone(), v);
        }
        let seed = rng.random::<u64>() >> 1;
        (params, seed)
    }
}

/// Folder of trial k.
pub fn trial_dir(out: &Path, k: usize) -> PathBuf {
    out.join("trials").join(format!("trial-{k:04}"))
}

/// The train config of trial k: the base with the trial's parameters, its seed and
/// checkpoint folder; `budgeted` applies the search's budget.
pub fn trial_config(
    search: &SearchConfig,
    out: &Path,
    k: usize,
    budgeted: bool,
) -> Result<TrainConfig> {
    let base = TrainConfig::load(Path::new(&search.base))?;
    let (params, seed) = search.trial(k);
    let mut v = serde_json::to_value(&base).map_err(|e| Error::Invalid(e.to_string()))?;
    for (name, value) in &params {
        match name.as_str() {
            "layers" | "hidden" | "dropout" => v["model"][name] = value.clone(),
            _ => v[name] = value.clone(),
        }
    }
    v["seed"] = Value::from(seed);
    v["checkpoint"] = Value::from(trial_dir(out, k).join("checkpoint").display().to_string());
    let mut c: TrainConfig =
        serde_json::from_value(v).map_err(|e| Error::Invalid(format!("trial {k}: {e}")))?;
    if budgeted
        && let Some(cap) = search.budget.max_epochs
        && cap < c.max_epochs
    {
        let scale = cap as f64 / c.max_epochs as f64;
        c.learning_rate_drop_period_epochs =
            ((c.learning_rate_drop_period_epochs as f64 * scale).round() as usize).max(1);
        c.max_epochs = cap;
    }
    c.validate(&format!("trial {k}"))
        .map_err(|e| Error::Invalid(format!("search trial {k} has an invalid config: {e}")))?;
    Ok(c)
}

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialStatus {
    /// Trained to its (budgeted) epoch count or early stopping.
    Done,
    /// Stopped by successive halving at a rung.
    Pruned,
    /// Stopped by the wall-time budget.
    Budget,
    /// Failed (diverged, bad config, crashed); `reason` says why.
    Failed,
}

/// A trial's result (`result.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    pub trial: usize,
    pub status: TrialStatus,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub params: BTreeMap<String, Value>,
    pub seed: u64,
    pub epochs: usize,
    pub best_epoch: usize,
    /// Best validation loss (normalised units); NaN-free: failed trials have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_loss: Option<f64>,
    /// Test-split RMSE per output of the best weights, physical units (N, m).
    pub test_rmse: BTreeMap<String, f64>,
    /// Mean of the four force RMSEs, N, and of the four road RMSEs, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_force_rmse_n: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_road_rmse_mm: Option<f64>,
    /// MRMSE per output (CONVENTIONS.md, over the window ends at t ≥ 1 s, mean over runs),
    /// physical units, on the validation and the test split.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub validation_mrmse: BTreeMap<String, f64>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub test_mrmse: BTreeMap<String, f64>,
    /// Mean of the four force MRMSEs, N, and of the four road MRMSEs, mm (test split).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_force_mrmse_n: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_road_mrmse_mm: Option<f64>,
    pub wall_s: f64,
    /// The train config that ran (budget applied).
    pub config: TrainConfig,
}

impl TrialResult {
    /// A result not yet filled in: status done, nothing measured.
    fn new(trial: usize, params: BTreeMap<String, Value>, seed: u64, config: TrainConfig) -> Self {
        TrialResult {
            trial,
            status: TrialStatus::Done,
            reason: None,
            params,
            seed,
            epochs: 0,
            best_epoch: 0,
            validation_loss: None,
            test_rmse: BTreeMap::new(),
            test_force_rmse_n: None,
            test_road_rmse_mm: None,
            validation_mrmse: BTreeMap::new(),
            test_mrmse: BTreeMap::new(),
            test_force_mrmse_n: None,
            test_road_mrmse_mm: None,
            wall_s: 0.0,
            config,
        }
    }
}

/// Record trial k as failed with `reason` (its config if it has a valid one, else the base).
pub fn record_failure(
    search: &SearchConfig,
    out: &Path,
    k: usize,
    reason: String,
    wall_s: f64,
) -> Result<TrialResult> {
    let (params, seed) = search.trial(k);
    let config = match trial_config(search, out, k, true) {
        Ok(c) => c,
        Err(_) => TrainConfig::load(Path::new(&search.base))?,
    };
    let mut r = TrialResult::new(k, params, seed, config);
    r.status = TrialStatus::Failed;
    r.reason = Some(reason);
    r.wall_s = wall_s;
    write_result(out, &r)?;
    Ok(r)
}

/// A claim on a trial: `trials/trial-K/claim` (host and PID), made with create-new so two
/// pools or array tasks on one shared folder never train the same trial at once. Removed when
/// dropped; one left by a killed process on this host is stale and taken over.
pub struct Claim {
    path: PathBuf,
}

impl Drop for Claim {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown-host".into())
}

fn claim_path(out: &Path, k: usize) -> PathBuf {
    trial_dir(out, k).join("claim")
}

/// Whether the claim's process still runs roadsense: alive, and (where /proc shows it) its
/// command line names roadsense — after a reboot the PID may belong to something else.
fn holder_alive(pid: i32) -> bool {
    if !crate::io::process_alive(pid) {
        return false;
    }
    match std::fs::read(format!("/proc/{pid}/cmdline")) {
        Ok(cmd) => String::from_utf8_lossy(&cmd).contains("roadsense"),
        Err(_) => true,
    }
}

/// Who holds trial k's claim, when it is a live process other than this one (or one on
/// another host, which cannot be checked from here).
pub fn claimed_by_other(out: &Path, k: usize) -> Option<String> {
    let text = std::fs::read_to_string(claim_path(out, k)).ok()?;
    let (host, pid) = text.trim().rsplit_once(' ')?;
    let pid: i32 = pid.parse().ok()?;
    if host == host_name() && (pid as u32 == std::process::id() || !holder_alive(pid)) {
        return None;
    }
    Some(format!("process {pid} on {host}"))
}

/// Claim trial k for this process; an error names the live holder.
pub fn claim(out: &Path, k: usize) -> Result<Claim> {
    let dir = trial_dir(out, k);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let path = claim_path(out, k);
    for _ in 0..2 {
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
        {
            Ok(mut f) => {
                use std::io::Write;
                writeln!(f, "{} {}", host_name(), std::process::id())
                    .map_err(|e| Error::io(&path, e))?;
                return Ok(Claim { path });
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                if let Some(holder) = claimed_by_other(out, k) {
                    return Err(Error::Invalid(format!(
                        "trial {k} is being run by {holder} ({}); skipped",
                        path.display()
                    )));
                }
                // Stale (its process is gone): take it over.
                let _ = std::fs::remove_file(&path);
            }
            Err(e) => return Err(Error::io(&path, e)),
        }
    }
    Err(Error::Invalid(format!(
        "{}: could not claim trial {k}",
        path.display()
    )))
}

/// Whether trial k still has to run: no result yet, or a failed one (retried).
pub fn needs_run(out: &Path, k: usize) -> bool {
    read_result(out, k).is_none_or(|r| r.status == TrialStatus::Failed)
}

/// Read a trial's result if it has one.
pub fn read_result(out: &Path, k: usize) -> Option<TrialResult> {
    let path = trial_dir(out, k).join("result.json");
    crate::io::read_json(&path).ok()
}

/// Write a trial's result atomically.
pub fn write_result(out: &Path, r: &TrialResult) -> Result<()> {
    let dir = trial_dir(out, r.trial);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    write_atomic(&dir.join("result.json"), &to_json_bytes(r))
}

/// The observer of a trial: forwards progress, applies the wall-time budget and ASHA.
struct TrialObserver<'a> {
    inner: &'a dyn TrainObserver,
    out: &'a Path,
    k: usize,
    halving: Option<&'a Halving>,
    deadline: Option<std::time::Instant>,
    stop: std::sync::atomic::AtomicU8,
}

const RUNNING: u8 = 0;
const PRUNED: u8 = 1;
const OUT_OF_TIME: u8 = 2;

impl TrainObserver for TrialObserver<'_> {
    fn batch(&self, epoch: usize, batch: usize, batches: usize) {
        self.inner.batch(epoch, batch, batches);
    }

    fn epoch(&self, log: &super::EpochLog) {
        self.inner.epoch(log);
        use std::sync::atomic::Ordering;
        if let Some(h) = self.halving
            && h.rungs_epochs.contains(&log.epoch)
            && log.validation_loss.is_finite()
        {
            let rung = self
                .out
                .join("rungs")
                .join(format!("epoch-{:04}", log.epoch));
            if std::fs::create_dir_all(&rung).is_ok() {
                let _ = write_atomic(
                    &rung.join(format!("trial-{:04}.json", self.k)),
                    &to_json_bytes(
                        &serde_json::json!({"trial": self.k, "validation_loss": log.validation_loss}),
                    ),
                );
                let mut losses: Vec<f64> = std::fs::read_dir(&rung)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .filter_map(|e| {
                        let v: Value = crate::io::read_json(&e.path()).ok()?;
                        v["validation_loss"].as_f64()
                    })
                    .collect();
                losses.sort_by(f64::total_cmp);
                if losses.len() >= h.min_trials {
                    let keep = ((losses.len() as f64 * h.keep_fraction).ceil() as usize).max(1);
                    if log.validation_loss > losses[keep - 1] {
                        self.stop.store(PRUNED, Ordering::SeqCst);
                    }
                }
            }
        }
        if let Some(d) = self.deadline
            && std::time::Instant::now() >= d
        {
            let _ = self.stop.compare_exchange(
                RUNNING,
                OUT_OF_TIME,
                Ordering::SeqCst,
                Ordering::SeqCst,
            );
        }
    }

    fn should_stop(&self) -> bool {
        self.inner.should_stop() || self.stop.load(std::sync::atomic::Ordering::SeqCst) != RUNNING
    }
}

/// RMSE and MRMSE per output (physical units) of a model in window mode on one split.
#[derive(Debug, Clone, Default)]
struct SplitScores {
    rmse: BTreeMap<String, f64>,
    /// CONVENTIONS.md's MRMSE (`eval::metrics::mrmse`): per run, over the window ends (every
    /// `stride` samples) with t ≥ the default settling time, then the mean over the runs.
    mrmse: BTreeMap<String, f64>,
}

/// Score the best weights of a trial on a split, through the memory front-end if it has one.
fn split_scores(config: &TrainConfig, split: Split) -> Result<SplitScores> {
    use crate::eval::metrics;
    let ck = super::checkpoint::Checkpoint::read(Path::new(&config.checkpoint))?;
    let device = config.backend.device();
    let model = ck.load_model_best(ck.model.init(&device))?;
    let mut ds = Dataset::load(Path::new(&config.dataset))?;
    if let Some(w) = config.window {
        ds.manifest.config.window = w;
    }
    ds.manifest.normalization = ck.normalization.clone();
    if !ck.model.memory.is_empty() {
        ds = super::through_memory(ds, &ck.model.memory, &ck.normalization)?;
    }
    let mut windows = ds.windows(split);
    windows.sort_by_key(|w| (w.run, w.end));
    let fir = super::FirInputs::of_model(&ds, &model);
    let names = ds.manifest.output_names.clone();
    let n = &ck.normalization;
    let no = names.len();
    let rate = ds.manifest.sample_rate_hz;
    // Truth and estimate at every window end, denormalised, in window order.
    let (mut truth, mut estimate) = (
        Vec::with_capacity(windows.len() * no),
        Vec::with_capacity(windows.len() * no),
    );
    for chunk in windows.chunks(1000) {
        let (x, y) = super::batch_tensors(&ds, chunk, &device);
        let extra = fir.as_ref().map(|f| f.batch(&ds, chunk, &device));
        let pred = model.forward_with(x, extra).into_data().convert::<f32>();
        let pred = pred
            .as_slice::<f32>()
            .map_err(|e| Error::Invalid(format!("{e:?}")))?;
        let y = y.into_data().convert::<f32>();
        let y = y
            .as_slice::<f32>()
            .map_err(|e| Error::Invalid(format!("{e:?}")))?;
        for (p, t) in pred.chunks(no).zip(y.chunks(no)) {
            for j in 0..no {
                estimate.push(n.denormalise_output(j, p[j]));
                truth.push(n.denormalise_output(j, t[j]));
            }
        }
    }
    // Eq. 34's MRMSE per run (eval::metrics, the same function as every report) over the
    // window ends, then the mean over the runs; the plain RMSE over all window ends.
    let column = |v: &[f64], rows: std::ops::Range<usize>, o: usize| -> Vec<f64> {
        rows.map(|r| v[r * no + o]).collect()
    };
    let mut scores = SplitScores::default();
    let from_start = vec![0.0; windows.len()];
    for (o, name) in names.into_iter().enumerate() {
        let mut per_run = Vec::new();
        let mut i = 0;
        while i < windows.len() {
            let run = windows[i].run;
            let j = i + windows[i..].iter().take_while(|w| w.run == run).count();
            let t: Vec<f64> = windows[i..j].iter().map(|w| w.end as f64 / rate).collect();
            let m = metrics::mrmse(
                &t,
                &column(&truth, i..j, o),
                &column(&estimate, i..j, o),
                metrics::DEFAULT_SETTLE_S,
            );
            if m.is_finite() {
                per_run.push(m);
            }
            i = j;
        }
        if !windows.is_empty() {
            let rows = 0..windows.len();
            let rmse = metrics::rmse(
                &from_start,
                &column(&truth, rows.clone(), o),
                &column(&estimate, rows, o),
                0.0,
            );
            scores.rmse.insert(name.clone(), rmse);
        }
        if !per_run.is_empty() {
            scores
                .mrmse
                .insert(name, per_run.iter().sum::<f64>() / per_run.len() as f64);
        }
    }
    Ok(scores)
}

/// Run (or resume, or skip when finished) trial k; the result is written before returning.
pub fn run_trial(
    search: &SearchConfig,
    out: &Path,
    k: usize,
    observer: &dyn TrainObserver,
) -> Result<TrialResult> {
    if k >= search.trials {
        return Err(Error::Invalid(format!(
            "--trial-index {k}: the search has trials 0 to {}",
            search.trials - 1
        )));
    }
    // A finished trial is kept; a failed one is tried again (its checkpoint, if any, resumes).
    if let Some(r) = read_result(out, k)
        && r.status != TrialStatus::Failed
    {
        return Ok(r);
    }
    let _claim = claim(out, k)?;
    // Another process may have finished it between the check above and the claim.
    if let Some(r) = read_result(out, k)
        && r.status != TrialStatus::Failed
    {
        return Ok(r);
    }
    let start = std::time::Instant::now();
    let (params, seed) = search.trial(k);
    let config = match trial_config(search, out, k, true) {
        Ok(c) => c,
        Err(e) => {
            // A sampled config that cannot train is a failed trial, not a failed search.
            return record_failure(search, out, k, e.to_string(), start.elapsed().as_secs_f64());
        }
    };
    let dir = trial_dir(out, k);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    crate::io::remove_stale_temporaries(&dir);
    write_atomic(&dir.join("train.json"), &to_json_bytes(&config))?;
    let trial_obs = TrialObserver {
        inner: observer,
        out,
        k,
        halving: search.halving.as_ref(),
        deadline: search
            .budget
            .max_seconds
            .map(|s| start + std::time::Duration::from_secs_f64(s)),
        stop: std::sync::atomic::AtomicU8::new(RUNNING),
    };
    let resume = super::checkpoint::exists(Path::new(&config.checkpoint));
    let outcome = super::train(&config, &dir.join("train.json"), resume, None, &trial_obs);
    if observer.should_stop() {
        // Interrupted (Ctrl-C): no result, so a re-run resumes from the checkpoint.
        return Err(Error::Invalid(format!(
            "trial {k} interrupted; run the search again to resume it"
        )));
    }
    let mut r = TrialResult::new(k, params, seed, config.clone());
    match outcome {
        Err(e) => {
            r.status = TrialStatus::Failed;
            r.reason = Some(e.to_string());
        }
        Ok(_) => {
            let stopped = trial_obs.stop.load(std::sync::atomic::Ordering::SeqCst);
            finished_trial(&mut r, &config, stopped)?;
        }
    }
    r.wall_s = start.elapsed().as_secs_f64();
    write_result(out, &r)?;
    Ok(r)
}

/// A trial that trained to its end (or was pruned or ran out of time, as `stopped` says):
/// its epochs and best validation loss from its checkpoint, and in window mode its test and
/// validation scores; failed when no validation loss is finite.
fn finished_trial(r: &mut TrialResult, config: &TrainConfig, stopped: u8) -> Result<()> {
    let ck = super::checkpoint::Checkpoint::read(Path::new(&config.checkpoint))?;
    r.epochs = ck.state.next_epoch;
    r.best_epoch = ck.state.best_epoch;
    r.validation_loss = Some(ck.state.best_validation_loss).filter(|v| v.is_finite());
    r.status = match stopped {
        PRUNED => TrialStatus::Pruned,
        OUT_OF_TIME => TrialStatus::Budget,
        _ => TrialStatus::Done,
    };
    if config.training_mode == super::TrainingMode::Window {
        let test = split_scores(config, Split::Test)?;
        r.test_rmse = test.rmse;
        r.test_mrmse = test.mrmse;
        r.validation_mrmse = split_scores(config, Split::Validation)?.mrmse;
        let mean_of = |map: &BTreeMap<String, f64>, prefix: &str, scale: f64| {
            let v: Vec<f64> = map
                .iter()
                .filter(|(n, _)| n.starts_with(prefix))
                .map(|(_, v)| v * scale)
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        r.test_force_rmse_n = mean_of(&r.test_rmse, "fz_", 1.0);
        r.test_road_rmse_mm = mean_of(&r.test_rmse, "road_", 1e3);
        r.test_force_mrmse_n = mean_of(&r.test_mrmse, "fz_", 1.0);
        r.test_road_mrmse_mm = mean_of(&r.test_mrmse, "road_", 1e3);
    }
    if r.validation_loss.is_none() {
        r.status = TrialStatus::Failed;
        r.reason = Some("no finite validation loss".into());
    }
    Ok(())
}

/// All results found under the given search folders (any number of machines' copies),
/// one per trial index (the first folder wins).
pub fn collect(dirs: &[PathBuf]) -> Vec<TrialResult> {
    let mut by_trial: BTreeMap<usize, TrialResult> = BTreeMap::new();
    for dir in dirs {
        let Ok(entries) = std::fs::read_dir(dir.join("trials")) else {
            continue;
        };
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        for p in paths {
            if let Ok(r) = crate::io::read_json::<TrialResult>(&p.join("result.json")) {
                by_trial.entry(r.trial).or_insert(r);
            }
        }
    }
    by_trial.into_values().collect()
}

/// Trials ranked by validation loss (failed ones last, by index).
pub fn leaderboard(mut results: Vec<TrialResult>) -> Vec<TrialResult> {
    results.sort_by(|a, b| match (a.validation_loss, b.validation_loss) {
        (Some(x), Some(y)) => x.total_cmp(&y).then(a.trial.cmp(&b.trial)),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => a.trial.cmp(&b.trial),
    });
    results
}
