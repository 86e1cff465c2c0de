//! Training the LSTM estimator: Adam, step-decay learning rate, weighted MSE, gradient
//! clipping, weight decay, early stopping; checkpoints every epoch (atomic), resume that
//! ends with the same weights as an uninterrupted run; fine-tuning from a checkpoint.

pub mod augment;
pub mod checkpoint;
pub mod export;
pub mod search;
pub mod skip_init;

use crate::dataset::{Dataset, Normalization, RunData, Split, Window};
use crate::error::{Error, Result};
use crate::model::fir::FirInputs;
use crate::model::memory::{FrontEnd, MemoryConfig};
use crate::model::{LstmEstimator, ModelConfig, StreamState};
use burn::Tensor;
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::Device;
use burn::tensor::TensorData;
use checkpoint::{Checkpoint, TrainState};
use nalgebra::DMatrix;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// CPU backend of burn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's pure-Rust Flex backend (the default).
    #[default]
    Flex,
    /// burn-ndarray (deprecated by burn 0.22, kept selectable).
    Ndarray,
}

impl Backend {
    /// The plain (inference) device.
    #[allow(deprecated)]
    pub fn device(self) -> Device {
        match self {
            Backend::Flex => Device::flex(),
            Backend::Ndarray => Device::ndarray(),
        }
    }
}

/// How training presents the data to the LSTM.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TrainingMode {
    /// The paper's: each example is a window of past samples, the loss at its last sample,
    /// the state starting from zero in every window.
    #[default]
    Window,
    /// Truncated back-propagation through time over whole runs: `mini_batch_size` runs side
    /// by side, cut into segments of `sequence_segment_samples`, the state carried (and
    /// detached) from one segment to the next, the loss at every sample after the first
    /// `sequence_warmup_samples` of a run. The model then runs in streaming mode.
    Sequence,
}

/// How the linear skip path starts (`skip_init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SkipInit {
    /// Random, as every other layer.
    #[default]
    Random,
    /// The least-squares (ridge) fit on the training windows.
    LeastSquares,
}

impl SkipInit {
    fn is_random(&self) -> bool {
        *self == SkipInit::Random
    }
}

fn default_segment() -> usize {
    1000
}

fn default_backend() -> Backend {
    Backend::Flex
}
fn one() -> f64 {
    1.0
}
fn default_epsilon() -> f64 {
    1e-8
}

/// A training config (`configs/train/*.json`): the paper's Table 5 names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Dataset folder (relative to this config's folder).
    pub dataset: String,
    /// Checkpoint folder to write (relative to this config's folder).
    pub checkpoint: String,
    /// Architecture (its `inputs` must match the dataset).
    pub model: ModelConfig,
    /// Maximum number of epochs (Table 5: 300).
    pub max_epochs: usize,
    /// Initial learning rate (Table 5: 0.005).
    pub initial_learning_rate: f64,
    /// Learning-rate drop period in epochs (Table 5: 125).
    pub learning_rate_drop_period_epochs: usize,
    /// Learning-rate drop factor (Table 5: 0.2).
    pub learning_rate_drop_factor: f64,
    /// Mini-batch size (Table 5: 100).
    pub mini_batch_size: usize,
    /// Weight of the four force outputs in the loss; default 1.
    #[serde(default = "one")]
    pub force_loss_weight: f64,
    /// Weight of the four road outputs in the loss; default 1.
    #[serde(default = "one")]
    pub road_loss_weight: f64,
    /// Clip the gradient norm at this value; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gradient_clip_norm: Option<f64>,
    /// L2 weight decay; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f64>,
    /// Stop when validation loss has not improved for this many epochs; default never.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub early_stopping_patience_epochs: Option<usize>,
    /// Adam's epsilon; default 1e-8 (PyTorch's and MATLAB's; burn's own default is 1e-5).
    #[serde(default = "default_epsilon")]
    pub adam_epsilon: f64,
    /// Use at most this many training windows per epoch (a random subset each epoch); default all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_windows_per_epoch: Option<usize>,
    /// Window length in samples, overriding the dataset's (windows are views on whole runs,
    /// so any length works without regenerating data); default the dataset's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
    /// `window` (default, the paper's) or `sequence` (truncated BPTT over whole runs).
    #[serde(default)]
    pub training_mode: TrainingMode,
    /// Sequence mode: samples per truncated back-propagation segment; default 1000.
    #[serde(default = "default_segment")]
    pub sequence_segment_samples: usize,
    /// Sequence mode: samples at the start of each run left out of the loss while the state
    /// settles; default the dataset's window length.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence_warmup_samples: Option<usize>,
    /// How the linear skip path (`model.linear_skip`) starts: `random` (default, as every
    /// layer) or `least_squares` (the ridge fit of the targets on the skip's inputs over
    /// the training windows, [`skip_init`]). Only for a fresh start: `--resume` and
    /// `--init-from` keep the weights they load.
    #[serde(default, skip_serializing_if = "SkipInit::is_random")]
    pub skip_init: SkipInit,
    /// With `--init-from`: fit the FIR read-out (`model.fir`) again on this config's training
    /// data before the first epoch — the logged data of the car being fine-tuned to — and
    /// start the LSTM's head at zero, keeping the rest of the loaded LSTM; the read-out's own
    /// config (`model.fir`: taps, bands, noise levels) may then differ from the checkpoint's.
    /// Default false (keep the loaded read-out). `--resume` always keeps what it loads.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub refit_fir_on_init_from: bool,
    /// Sensor noise drawn onto the inputs at training time, fresh every epoch
    /// ([`augment`]); default none (the dataset's signals as they are).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_augmentation: Option<augment::NoiseAugmentation>,
    /// Backend; default flex.
    #[serde(default = "default_backend")]
    pub backend: Backend,
    /// Seed of initialisation, shuffling and dropout.
    pub seed: u64,
}

impl TrainConfig {
    /// Read and validate; relative paths become relative to the config's folder.
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let mut c: TrainConfig = crate::io::read_json(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        c.dataset = crate::io::normalize(&base.join(&c.dataset))
            .display()
            .to_string();
        c.checkpoint = crate::io::normalize(&base.join(&c.checkpoint))
            .display()
            .to_string();
        c.validate(&path.display().to_string())?;
        Ok(c)
    }

    /// Check the fields.
    pub fn validate(&self, place: &str) -> Result<()> {
        let bad = |f: &str, m: String| Error::field(format!("{place}: field {f}"), m);
        self.model.validate(place)?;
        if let Some(a) = &self.noise_augmentation {
            a.validate(place)?;
        }
        if self.learning_rate_drop_period_epochs == 0 {
            return Err(bad(
                "learning_rate_drop_period_epochs",
                "must be at least 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.learning_rate_drop_factor) {
            return Err(bad(
                "learning_rate_drop_factor",
                format!("must lie in [0, 1], got {}", self.learning_rate_drop_factor),
            ));
        }
        use crate::error::{check_count, check_positive, check_real};
        check_count(place, "max_epochs", self.max_epochs, 1, 1_000_000)?;
        check_positive(
            place,
            "initial_learning_rate",
            self.initial_learning_rate,
            10.0,
        )?;
        check_count(place, "mini_batch_size", self.mini_batch_size, 1, 1_000_000)?;
        check_real(place, "force_loss_weight", self.force_loss_weight, 0.0, 1e6)?;
        check_real(place, "road_loss_weight", self.road_loss_weight, 0.0, 1e6)?;
        if self.force_loss_weight + self.road_loss_weight == 0.0 {
            return Err(bad(
                "road_loss_weight",
                "force_loss_weight and road_loss_weight are both 0: nothing to learn".into(),
            ));
        }
        if let Some(c) = self.gradient_clip_norm {
            check_positive(place, "gradient_clip_norm", c, 1e9)?;
        }
        if let Some(w) = self.weight_decay {
            check_real(place, "weight_decay", w, 0.0, 1.0)?;
        }
        check_positive(place, "adam_epsilon", self.adam_epsilon, 1.0)?;
        if let Some(p) = self.early_stopping_patience_epochs {
            check_count(place, "early_stopping_patience_epochs", p, 1, 1_000_000)?;
        }
        if let Some(m) = self.max_windows_per_epoch {
            check_count(place, "max_windows_per_epoch", m, 1, usize::MAX)?;
        }
        if let Some(w) = self.window {
            check_count(place, "window", w, 1, 100_000)?;
        }
        check_count(
            place,
            "sequence_segment_samples",
            self.sequence_segment_samples,
            1,
            10_000_000,
        )?;
        if self.skip_init == SkipInit::LeastSquares && !self.model.linear_skip {
            return Err(bad(
                "skip_init",
                "least_squares needs a skip path to start: set model.linear_skip to true".into(),
            ));
        }
        if self.model.fir.is_some() {
            if self.skip_init == SkipInit::LeastSquares {
                return Err(bad(
                    "skip_init",
                    "model.fir is already the least-squares start (the skip path then starts at zero): leave skip_init out".into(),
                ));
            }
            if self.training_mode == TrainingMode::Sequence {
                return Err(bad(
                    "model.fir",
                    "the FIR read-out is for window training; sequence training does not run it"
                        .into(),
                ));
            }
        } else if self.refit_fir_on_init_from {
            return Err(bad(
                "refit_fir_on_init_from",
                "the model has no FIR read-out to refit (model.fir)".into(),
            ));
        }
        Ok(())
    }

    /// Learning rate of a (0-based) epoch: step decay.
    pub fn learning_rate(&self, epoch: usize) -> f64 {
        self.initial_learning_rate
            * self
                .learning_rate_drop_factor
                .powi((epoch / self.learning_rate_drop_period_epochs) as i32)
    }

    fn optimizer(&self) -> ModuleOptimizer {
        let mut adam = AdamConfig::new().with_epsilon(self.adam_epsilon as f32);
        if let Some(wd) = self.weight_decay {
            adam = adam.with_weight_decay(Some(WeightDecayConfig::new(wd as f32)));
        }
        if let Some(clip) = self.gradient_clip_norm {
            adam = adam.with_grad_clipping(Some(GradientClippingConfig::Norm(clip as f32)));
        }
        adam.init()
    }
}

/// One epoch's log line.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpochLog {
    pub epoch: usize,
    pub learning_rate: f64,
    pub train_loss: f64,
    pub validation_loss: f64,
    pub seconds: f64,
}

/// Progress reported to the command layer.
pub trait TrainObserver {
    /// Called after each mini-batch with (epoch, batch, batches).
    fn batch(&self, _epoch: usize, _batch: usize, _batches: usize) {}
    /// Called after each epoch.
    fn epoch(&self, _log: &EpochLog) {}
    /// Called while the FIR read-out is fitted (before the first epoch) with the rows summed
    /// so far and all of them.
    fn fit(&self, _rows_done: usize, _rows: usize) {}
    /// Called once the read-out is fitted, with the fit's wall time in seconds (its normal
    /// equations, every ridge and noise level, the solves).
    fn fit_done(&self, _seconds: f64) {}
    /// Polled between batches (and during the read-out's fit): stop after saving when true
    /// (Ctrl-C).
    fn should_stop(&self) -> bool {
        false
    }
}

/// A batch of normalised windows as tensors.
pub fn batch_tensors(ds: &Dataset, windows: &[Window], device: &Device) -> (Tensor<3>, Tensor<2>) {
    let c = &ds.manifest.config;
    let n_in = ds.manifest.input_names.len();
    let mut x = Vec::with_capacity(windows.len() * c.window * n_in);
    let mut y = Vec::with_capacity(windows.len() * 8);
    let (mut wx, mut wy) = (Vec::new(), Vec::new());
    for w in windows {
        ds.window_inputs(*w, &mut wx);
        ds.window_targets(*w, &mut wy);
        x.extend_from_slice(&wx);
        y.extend_from_slice(&wy);
    }
    let b = windows.len();
    let n_out = ds.manifest.output_names.len();
    (
        Tensor::from_data(TensorData::new(x, [b, c.window, n_in]), device),
        Tensor::from_data(TensorData::new(y, [b, n_out]), device),
    )
}

fn loss_weights(config: &TrainConfig, device: &Device) -> Tensor<2> {
    let w: Vec<f32> = (0..8)
        .map(|i| {
            if i < 4 {
                config.force_loss_weight as f32
            } else {
                config.road_loss_weight as f32
            }
        })
        .collect();
    Tensor::from_data(TensorData::new(w, [1, 8]), device)
}

/// Mean weighted squared error of a batch.
fn weighted_mse(pred: Tensor<2>, target: Tensor<2>, weights: Tensor<2>) -> Tensor<1> {
    let diff = pred - target;
    (diff.clone() * diff * weights).mean()
}

/// A run's normalised inputs `[steps × n_in]` and targets `[steps × n_out]` at the dataset's
/// decimation (every `decimation`-th sample), and the number of steps.
fn run_sequence(ds: &Dataset, run: usize) -> (Vec<f32>, Vec<f32>, usize) {
    let r = &ds.runs[run];
    let n = &ds.manifest.normalization;
    let dec = ds.manifest.config.decimation.max(1);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let mut steps = 0;
    for k in (0..r.samples).step_by(dec) {
        for (j, v) in r.input(k).iter().enumerate() {
            x.push(n.input(j, *v as f64));
        }
        for (j, v) in r.output(k).iter().enumerate() {
            y.push(n.output(j, *v as f64));
        }
        steps += 1;
    }
    (x, y, steps)
}

/// The runs of a split, for sequence mode (which needs the by-run split).
fn split_runs(ds: &Dataset, split: Split) -> Result<Vec<usize>> {
    if ds.manifest.config.split != crate::dataset::config::SplitMode::ByRun {
        return Err(Error::Invalid(
            "training_mode sequence needs a dataset split by run (dataset config split \"by-run\"); this one splits shuffled windows".into(),
        ));
    }
    Ok(ds
        .manifest
        .runs
        .iter()
        .enumerate()
        .filter(|(_, e)| e.split == split)
        .map(|(i, _)| i)
        .collect())
}

/// Warm-up steps (at the dataset's decimation) left out of a sequence's loss.
fn warmup_steps(config: &TrainConfig, ds: &Dataset) -> usize {
    let dec = ds.manifest.config.decimation.max(1);
    config
        .sequence_warmup_samples
        .map_or(ds.manifest.config.window, |w| w.div_ceil(dec))
}

/// `[lanes, len, features]` slices `t0..t0 + len` of several sequences.
fn lanes_tensor(
    seqs: &[&[f32]],
    features: usize,
    t0: usize,
    len: usize,
    device: &Device,
) -> Tensor<3> {
    let mut data = Vec::with_capacity(seqs.len() * len * features);
    for s in seqs {
        data.extend_from_slice(&s[t0 * features..(t0 + len) * features]);
    }
    Tensor::from_data(TensorData::new(data, [seqs.len(), len, features]), device)
}

fn detach(state: StreamState) -> StreamState {
    StreamState {
        layers: state
            .layers
            .into_iter()
            .map(|s| burn::nn::LstmState::new(s.cell.detach(), s.hidden.detach()))
            .collect(),
    }
}

/// Weighted squared error summed over the steps from `from` on, and the number of
/// (step, lane) terms; `pred` and `target` are `[lanes, len, 8]`.
fn sequence_loss_sum(
    pred: Tensor<3>,
    target: Tensor<3>,
    weights: Tensor<2>,
    from: usize,
) -> Option<(Tensor<1>, usize)> {
    let [lanes, len, outs] = pred.dims();
    if from >= len {
        return None;
    }
    let pred = pred.slice([0..lanes, from..len, 0..outs]);
    let target = target.slice([0..lanes, from..len, 0..outs]);
    let diff = pred - target;
    let w = weights.reshape([1, 1, outs]);
    Some(((diff.clone() * diff * w).sum(), lanes * (len - from)))
}

/// Validation loss of sequence mode: each run of the split streamed from the zero state,
/// the loss averaged over the steps after the warm-up.
pub fn evaluate_sequence_loss(
    model: &LstmEstimator,
    ds: &Dataset,
    split: Split,
    config: &TrainConfig,
    device: &Device,
) -> Result<f64> {
    let runs = split_runs(ds, split)?;
    let weights = loss_weights(config, device);
    let warmup = warmup_steps(config, ds);
    let (n_in, n_out) = (
        ds.manifest.input_names.len(),
        ds.manifest.output_names.len(),
    );
    let (mut total, mut count) = (0.0, 0usize);
    for run in runs {
        let (x, y, steps) = run_sequence(ds, run);
        let xt = lanes_tensor(&[&x], n_in, 0, steps, device);
        let yt = lanes_tensor(&[&y], n_out, 0, steps, device);
        let (pred, _) = model.forward_sequence(xt, None);
        if let Some((sum, n)) = sequence_loss_sum(pred, yt, weights.clone(), warmup) {
            total += sum.into_scalar::<f32>() as f64;
            count += n * n_out;
        }
    }
    Ok(if count == 0 {
        f64::NAN
    } else {
        total / count as f64
    })
}

/// Validation loss (no dropout, no autodiff) over all windows of a split.
pub fn evaluate_loss(
    model: &LstmEstimator,
    ds: &Dataset,
    fir: Option<&FirInputs>,
    split: Split,
    config: &TrainConfig,
    device: &Device,
) -> f64 {
    let windows = ds.windows(split);
    if windows.is_empty() {
        return f64::NAN;
    }
    let weights = loss_weights(config, device);
    let mut total = 0.0;
    for chunk in windows.chunks(1000) {
        let (x, y) = batch_tensors(ds, chunk, device);
        let extra = fir.map(|f| f.batch(ds, chunk, device));
        let loss = weighted_mse(model.forward_with(x, extra), y, weights.clone());
        total += loss.into_scalar::<f32>() as f64 * chunk.len() as f64;
    }
    total / windows.len() as f64
}

/// Noise case 1's variance of each input column (a noise-adaptive read-out's reference), by
/// its CONVENTIONS.md name.
fn noise_reference(names: &[String], config_path: &Path) -> Result<Vec<f64>> {
    let case1 = crate::sensors::NoiseCase::Case1.variances();
    names
        .iter()
        .map(|name| {
            case1.of_column(name).ok_or_else(|| {
                Error::field(
                    format!("{}: field model.fir.noise", config_path.display()),
                    format!(
                        "input {name} has no noise case 1 variance (the noise-adaptive read-out needs one for every input; CONVENTIONS.md lists the measured columns)"
                    ),
                )
            })
        })
        .collect()
}

/// A run's inputs normalised with the dataset's statistics, `samples × inputs`.
fn normalised_run_inputs(ds: &Dataset, run: usize) -> Vec<f32> {
    let (r, n) = (&ds.runs[run], &ds.manifest.normalization);
    let ni = r.n_inputs;
    r.inputs
        .iter()
        .enumerate()
        .map(|(i, v)| n.input(i % ni, *v as f64))
        .collect()
}

/// Statistics of the memory front-end's extra channels over the training runs.
fn memory_stats(ds: &Dataset, memory: &MemoryConfig) -> Result<(Vec<f64>, Vec<f64>)> {
    use rayon::prelude::*;
    let train: Vec<Vec<f32>> = (0..ds.runs.len())
        .into_par_iter()
        .filter(|&i| ds.manifest.runs[i].split == Split::Train)
        .map(|i| normalised_run_inputs(ds, i))
        .collect();
    let warm = memory.warm_mask(&ds.manifest.input_names, "model")?;
    Ok(crate::model::memory::extra_channel_stats(
        memory,
        &warm,
        ds.manifest.sample_rate_hz,
        &train,
    ))
}

/// The dataset as the LSTM sees it through the memory front-end: each run's inputs
/// replaced by the front-end's channels, already normalised (so the returned manifest's
/// input statistics are 0 and 1), computed over the whole run at the full sample rate.
pub(crate) fn through_memory(
    ds: Dataset,
    memory: &MemoryConfig,
    normalization: &Normalization,
) -> Result<Dataset> {
    use rayon::prelude::*;
    let inputs = ds.manifest.input_names.len();
    let warm = memory.warm_mask(&ds.manifest.input_names, "model")?;
    let rate = ds.manifest.sample_rate_hz;
    let runs: Vec<RunData> = (0..ds.runs.len())
        .into_par_iter()
        .map(|i| {
            let mut fe = FrontEnd::new(
                memory,
                inputs,
                rate,
                &normalization.memory_mean,
                &normalization.memory_std,
            )
            .warm_started(warm.clone());
            let x = fe.run(&normalised_run_inputs(&ds, i));
            RunData {
                samples: ds.runs[i].samples,
                n_inputs: fe.channels(),
                n_outputs: ds.runs[i].n_outputs,
                inputs: x,
                outputs: ds.runs[i].outputs.clone(),
            }
        })
        .collect();
    let names = memory.channel_names(&ds.manifest.input_names);
    let mut manifest = ds.manifest;
    manifest.normalization.input_mean = vec![0.0; names.len()];
    manifest.normalization.input_std = vec![1.0; names.len()];
    manifest.input_names = names;
    Ok(Dataset { manifest, runs })
}

/// Fit the FIR read-out (`model.fir`) by ridge regression of the normalised targets on its
/// features over the training windows, and zero the LSTM's head, so training starts from
/// the linear multi-rate filter and the LSTM learns what it leaves.
fn fit_fir(
    model: &mut LstmEstimator,
    ds: &Dataset,
    fir: &FirInputs,
    windows: &[Window],
    config: &TrainConfig,
    normalization: &Normalization,
    observer: &dyn TrainObserver,
) -> Result<()> {
    let dir = Path::new(&config.checkpoint);
    let fc = config
        .model
        .fir
        .as_ref()
        .ok_or_else(|| Error::Invalid("model.fir: the config has no read-out".into()))?;
    let validation = ds.windows(Split::Validation);
    let progress = |done: usize, total: usize| {
        observer.fit(done, total);
        !observer.should_stop()
    };
    let begun = std::time::Instant::now();
    let per_input = read_out_noise(ds, fir, config, normalization);
    // Every input's noise together (the sum in input order: the same sums as one covariance
    // of every input's variance).
    let noise = per_input
        .split_first()
        .map(|(first, rest)| rest.iter().fold(first.clone(), |acc, s| acc + s));
    let crate::model::fir::FirFit {
        w,
        bias: b,
        choices,
        criterion,
    } = crate::model::fir::fit_fir(
        ds,
        fir,
        windows,
        &validation,
        fc,
        noise.as_ref(),
        &per_input,
        crate::model::fir::GramMethod::Lags,
        &progress,
    )
    .map_err(|e| match observer.should_stop() {
        true => Error::Invalid(format!(
            "{e} (interrupted; nothing was saved, the next run fits again)"
        )),
        false => e,
    })?;
    observer.fit_done(begun.elapsed().as_secs_f64());
    if !choices.is_empty() {
        // The ridge chosen on the validation runs, and every candidate's score: a record
        // of the fit, beside the checkpoint it made.
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        crate::io::write_atomic(
            &dir.join("fir-fit.json"),
            &crate::io::to_json_bytes(&choices),
        )?;
    }
    if let Some(layout) = model.fir_layout.as_mut()
        && !criterion.is_empty()
    {
        let mut stored = signal_floor(ds, layout);
        stored.extend(criterion);
        layout.criterion = stored;
    }
    start_from_read_out(model, w, b)
}

/// Each raw input's signal floor (`model::noise_level::Criterion`): the noise meter's
/// reading at the end of each clean training run, averaged over the runs.
fn signal_floor(ds: &Dataset, layout: &crate::model::fir::FirLayout) -> Vec<f64> {
    let train = (0..ds.runs.len())
        .filter(|&i| ds.manifest.runs[i].split == Split::Train)
        .map(|i| (ds.runs[i].inputs.as_slice(), ds.runs[i].n_inputs));
    crate::model::noise_level::signal_floor(&layout.reference, train)
}

/// A noise-adaptive read-out's features' noise covariance at case 1 from each input alone
/// (the memory front-end's channels by their impulse responses over 20 s; their sum is the
/// covariance of every input's noise together); empty for any other read-out.
fn read_out_noise(
    ds: &Dataset,
    fir: &FirInputs,
    config: &TrainConfig,
    normalization: &Normalization,
) -> Vec<DMatrix<f64>> {
    if !fir.layout().adaptive() {
        return Vec::new();
    }
    let layout = fir.layout();
    let (memory, rate) = (&config.model.memory, ds.manifest.sample_rate_hz);
    let responses = crate::model::memory::impulse_responses(
        memory,
        layout.inputs,
        rate,
        &normalization.memory_mean,
        &normalization.memory_std,
        (20.0 * rate) as usize,
    );
    let history = crate::model::noise_level::History {
        inputs: layout.inputs,
        lags: &layout.lags,
        block: layout.block,
        count: layout.count,
    };
    (0..layout.inputs)
        .map(|c| {
            let mut alone = vec![0.0; layout.inputs];
            alone[c] = layout.reference[c];
            crate::model::noise_level::noise_covariance(
                &history,
                ds.manifest.input_names.len(),
                &responses,
                &alone,
            )
        })
        .collect()
}

/// Start from the fitted read-out: set its weights, and zero the skip path and the LSTM's
/// head, so the LSTM learns what the read-out leaves.
fn start_from_read_out(model: &mut LstmEstimator, w: Vec<f32>, b: Vec<f32>) -> Result<()> {
    let layer = model
        .fir
        .as_mut()
        .ok_or_else(|| Error::Invalid("model.fir: the model has no read-out".into()))?;
    set_linear(layer, w, b);
    if let Some(skip) = model.skip.as_mut() {
        let [n_in, n_out] = skip.weight.dims();
        set_linear(skip, vec![0.0; n_in * n_out], vec![0.0; n_out]);
    }
    let [hidden, outputs] = model.head.weight.dims();
    set_linear(
        &mut model.head,
        vec![0.0; hidden * outputs],
        vec![0.0; outputs],
    );
    Ok(())
}

/// Overwrite a Linear's weight (`[in, out]` row-major) and bias, keeping its parameters'
/// identities and gradient flags.
fn set_linear(layer: &mut burn::nn::Linear, w: Vec<f32>, b: Vec<f32>) {
    let [n_in, n_out] = layer.weight.dims();
    layer.weight = layer.weight.clone().map(|t| {
        Tensor::from_data(TensorData::new(w, [n_in, n_out]), &t.device())
            .set_require_grad(t.is_require_grad())
    });
    if let Some(bias) = layer.bias.take() {
        layer.bias = Some(bias.map(|t| {
            Tensor::from_data(TensorData::new(b, [n_out]), &t.device())
                .set_require_grad(t.is_require_grad())
        }));
    }
}

/// Train (or resume, or fine-tune from `init_from`) as `config` says; returns the epoch logs.
///
/// The phases, in order: load and check the dataset; check the checkpoint folder; find the
/// starting weights; complete the normalisation; build the views of the data the epochs
/// see; the fits before the first epoch; then the epochs, each saved when it ends.
pub fn train(
    config: &TrainConfig,
    config_path: &Path,
    resume: bool,
    init_from: Option<&Path>,
    observer: &dyn TrainObserver,
) -> Result<Vec<EpochLog>> {
    let ds = load_dataset(config, config_path)?;
    let train_windows = ds.windows(Split::Train);
    let dir = checkpoint_folder(config, resume)?;
    let plain = config.backend.device();
    let device = plain.clone().autodiff();
    let (mut start, ds) = starting_point(config, ds, &dir, resume, init_from, &device)?;
    let (input_names, fingerprint) = (ds.manifest.input_names.clone(), ds.fingerprint());
    complete_normalization(config, config_path, &ds, &mut start)?;
    let views = Views::new(config, &start.normalization, ds)?;
    let fir = views.initial_fits(&mut start.model, &train_windows, start.kind, observer)?;
    // What the checkpoint keeps of the fit besides the weights: the level of least expected
    // error (a fresh fit's, or the one the starting checkpoint carried).
    let mut saved = start.normalization.clone();
    if let Some(layout) = start.model.fir_layout.as_ref() {
        saved.noise_criterion = layout.criterion.clone();
    }
    let saver = Saver {
        dir,
        config,
        ds: &views.ds,
        input_names,
        fingerprint,
        normalization: &saved,
        origin: start.origin.as_ref(),
    };
    let context = EpochContext {
        config,
        device: &device,
        plain: &plain,
        weights: loss_weights(config, &device),
        observer,
        views: &views,
        fir: &fir,
        train_windows: &train_windows,
    };
    let (mut model, mut optim, mut state) = (start.model, start.optim, start.state);
    let mut logs = state.logs.clone();
    for epoch in state.next_epoch..config.max_epochs {
        let (trained, log) = run_epoch(&context, model, &mut optim, epoch)?;
        model = trained;
        saver.record(&log, &model, &optim, &mut state)?;
        logs.push(log.clone());
        observer.epoch(&log);
        if let Some(p) = config.early_stopping_patience_epochs
            && epoch + 1 - state.best_epoch >= p
        {
            break;
        }
        if observer.should_stop() {
            break;
        }
    }
    Ok(logs)
}

/// Load the config's dataset (with its `window` override) and check that it fits the
/// model: the input count, the warm-started inputs, the full sample rate for a read-out,
/// and windows to train and validate on.
fn load_dataset(config: &TrainConfig, config_path: &Path) -> Result<Dataset> {
    let place = config_path.display().to_string();
    let mut ds = Dataset::load(Path::new(&config.dataset))?;
    if let Some(w) = config.window {
        if w == 0 {
            return Err(Error::field(
                format!("{place}: field window"),
                "must be at least 1",
            ));
        }
        ds.manifest.config.window = w;
    }
    if ds.manifest.input_names.len() != config.model.inputs {
        return Err(Error::field(
            format!("{place}: field model.inputs"),
            format!(
                "is {}, but dataset {} has {} inputs ({})",
                config.model.inputs,
                config.dataset,
                ds.manifest.input_names.len(),
                ds.manifest.input_names.join(", ")
            ),
        ));
    }
    config
        .model
        .memory
        .warm_mask(&ds.manifest.input_names, &place)?;
    if config.model.fir.is_some() && ds.manifest.config.decimation > 1 {
        return Err(Error::field(
            format!("{place}: field model.fir"),
            format!(
                "the FIR read-out runs at the full sample rate, but dataset {} is decimated by {}",
                config.dataset, ds.manifest.config.decimation
            ),
        ));
    }
    if ds.windows(Split::Train).is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no training windows",
            config.dataset
        )));
    }
    if ds.windows(Split::Validation).is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no validation windows (validation_fraction 0, or runs shorter than a window); training needs them to choose the best epoch",
            config.dataset
        )));
    }
    Ok(ds)
}

/// The checkpoint folder, checked: no incomplete checkpoint there, and no complete one
/// unless training resumes it. Nothing is changed when it fails (stale temporaries of an
/// interrupted write are removed).
fn checkpoint_folder(config: &TrainConfig, resume: bool) -> Result<PathBuf> {
    let dir = PathBuf::from(&config.checkpoint);
    crate::io::remove_stale_temporaries(&dir);
    if checkpoint::partial(&dir) {
        return Err(Error::Invalid(format!(
            "{}: an incomplete checkpoint is there (checkpoint.json, state.json or best.bpk missing); move it away or train into another folder (nothing was changed)",
            dir.display()
        )));
    }
    if !resume && checkpoint::exists(&dir) {
        return Err(Error::Invalid(format!(
            "{}: a checkpoint is already there; continue it with --resume, or train into another folder (nothing was changed)",
            dir.display()
        )));
    }
    Ok(dir)
}

/// How the starting weights were obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StartKind {
    /// Initialised at random (and fitted where the config says).
    Fresh,
    /// The last epoch of the checkpoint being continued (`--resume`).
    Resumed,
    /// Another checkpoint's best weights (`--init-from`).
    InitFrom,
}

/// Where training starts.
struct Start {
    model: LstmEstimator,
    optim: ModuleOptimizer,
    state: TrainState,
    normalization: Normalization,
    /// The checkpoint.json of the checkpoint the weights started from (`--init-from`).
    origin: Option<checkpoint::CheckpointMeta>,
    kind: StartKind,
}

/// The starting weights, optimizer and state, and the dataset carrying the start's
/// normalisation: fresh (seeded by `config.seed`), the
/// checkpoint's last epoch when resuming one that exists, or `init_from`'s best weights and
/// normalisation (fine-tuning keeps the pretrained normalisation, so the weights see the
/// inputs they know).
fn starting_point(
    config: &TrainConfig,
    ds: Dataset,
    dir: &Path,
    resume: bool,
    init_from: Option<&Path>,
    device: &Device,
) -> Result<(Start, Dataset)> {
    let start = start_weights(config, &ds, dir, resume, init_from, device)?;
    let ds = Dataset {
        manifest: crate::dataset::store::Manifest {
            normalization: start.normalization.clone(),
            ..ds.manifest
        },
        runs: ds.runs,
    };
    Ok((start, ds))
}

/// [`starting_point`]'s weights, optimizer, state and normalisation.
fn start_weights(
    config: &TrainConfig,
    ds: &Dataset,
    dir: &Path,
    resume: bool,
    init_from: Option<&Path>,
    device: &Device,
) -> Result<Start> {
    let model = config.model.init_seeded(device, config.seed);
    let optim = config.optimizer();
    if resume && checkpoint::exists(dir) {
        let ck = Checkpoint::read(dir)?;
        ck.check_compatible(config, ds)?;
        return Ok(Start {
            model: ck.load_model_last(model)?,
            optim: ck.load_optimizer(optim)?,
            state: ck.state.clone(),
            normalization: ck.normalization.clone(),
            origin: ck.meta.initialised_from.as_deref().cloned(),
            kind: StartKind::Resumed,
        });
    }
    if let Some(from) = init_from {
        return start_from_checkpoint(config, from, model, optim, device);
    }
    Ok(Start {
        model,
        optim,
        state: TrainState::new(),
        normalization: ds.manifest.normalization.clone(),
        origin: None,
        kind: StartKind::Fresh,
    })
}

/// `init_from`: the checkpoint's best weights (with the train config's read-out when only
/// that differs and `refit_fir_on_init_from` allows it), a fresh optimiser and state.
fn start_from_checkpoint(
    config: &TrainConfig,
    from: &Path,
    model: crate::model::LstmEstimator,
    optim: ModuleOptimizer,
    device: &Device,
) -> Result<Start> {
    let ck = Checkpoint::read(from)?;
    // With the read-out refitted, its own config (taps, bands, noise levels) may change:
    // everything else must be the checkpoint's.
    let without_read_out = |m: &crate::model::ModelConfig| crate::model::ModelConfig {
        fir: None,
        ..m.clone()
    };
    let read_out_only = config.refit_fir_on_init_from
        && ck.model.fir.is_some()
        && config.model.fir.is_some()
        && without_read_out(&ck.model) == without_read_out(&config.model);
    if ck.model != config.model && !read_out_only {
        return Err(Error::Invalid(format!(
            "{}: its model architecture differs from the train config's{}",
            from.display(),
            if config.refit_fir_on_init_from {
                ""
            } else {
                " (a different model.fir needs \"refit_fir_on_init_from\": true)"
            }
        )));
    }
    let model = if ck.model == config.model {
        ck.load_model_best(model)?
    } else {
        // The checkpoint's weights in its own shape, then the train config's read-out
        // (fitted again before the first epoch).
        let old = ck.load_model_best(ck.model.init(device))?;
        crate::model::LstmEstimator {
            fir: model.fir,
            fir_layout: model.fir_layout,
            ..old
        }
    };
    Ok(Start {
        model,
        optim,
        state: TrainState::new(),
        normalization: ck.normalization.clone(),
        origin: Some(ck.meta.clone()),
        kind: StartKind::InitFrom,
    })
}

/// Fill in what the normalisation lacks: the memory front-end's channel statistics and a
/// noise-adaptive read-out's noise reference (noise case 1's variances), and give the
/// reference to the model.
fn complete_normalization(
    config: &TrainConfig,
    config_path: &Path,
    ds: &Dataset,
    start: &mut Start,
) -> Result<()> {
    let (model, normalization) = (&mut start.model, &mut start.normalization);
    if !config.model.memory.is_empty() && normalization.memory_mean.is_empty() {
        let (mean, std) = memory_stats(ds, &config.model.memory)?;
        normalization.memory_mean = mean;
        normalization.memory_std = std;
    }
    let adaptive = model.fir_layout.as_ref().is_some_and(|l| l.adaptive());
    if adaptive && normalization.noise_reference.is_empty() {
        normalization.noise_reference = noise_reference(&ds.manifest.input_names, config_path)?;
    }
    model.set_noise_reference(normalization)
}

/// The data as the LSTM sees it (through the memory front-end, when there is one), and with
/// noise augmentation the clean runs it draws each epoch's, the fits' and validation's noise
/// onto.
struct Views<'a> {
    config: &'a TrainConfig,
    normalization: &'a Normalization,
    /// The clean runs as the LSTM sees them.
    ds: Dataset,
    /// The clean runs before the front-end (noise augmentation only).
    raw: Option<Dataset>,
    /// Validation's fixed draw of noise, as the LSTM sees it (noise augmentation only).
    validation_noisy: Option<Dataset>,
}

impl<'a> Views<'a> {
    fn new(
        config: &'a TrainConfig,
        normalization: &'a Normalization,
        ds: Dataset,
    ) -> Result<Views<'a>> {
        let raw = config.noise_augmentation.as_ref().map(|_| ds.clone());
        let mut views = Views {
            config,
            normalization,
            ds: seen_by(config, normalization, ds)?,
            raw,
            validation_noisy: None,
        };
        views.validation_noisy = views.noisy(augment::Draw::Validation)?;
        Ok(views)
    }

    /// A dataset as the LSTM sees it.
    fn seen(&self, d: Dataset) -> Result<Dataset> {
        seen_by(self.config, self.normalization, d)
    }

    /// A draw of noise on the clean runs, as the LSTM sees it (None without augmentation).
    fn noisy(&self, draw: augment::Draw) -> Result<Option<Dataset>> {
        match (&self.config.noise_augmentation, &self.raw) {
            (Some(a), Some(r)) => Ok(Some(self.seen(a.apply(r, self.config.seed, draw)?)?)),
            _ => Ok(None),
        }
    }

    /// The runs validation scores on (noisy with augmentation).
    fn validation(&self) -> &Dataset {
        self.validation_noisy.as_ref().unwrap_or(&self.ds)
    }
}

/// A dataset as the LSTM of `config` sees it: through its memory front-end, when it has one.
fn seen_by(config: &TrainConfig, normalization: &Normalization, d: Dataset) -> Result<Dataset> {
    if config.model.memory.is_empty() {
        Ok(d)
    } else {
        through_memory(d, &config.model.memory, normalization)
    }
}

/// The read-out's history of the clean training runs and of the validation runs as
/// validation sees them (None without a read-out, or for validation without augmentation).
struct ReadOutInputs {
    training: Option<FirInputs>,
    validation: Option<FirInputs>,
}

impl Views<'_> {
    /// The fits before the first epoch: the least-squares skip start (fresh weights with
    /// `"skip_init": "least_squares"`) and the FIR read-out (fresh weights, or `--init-from`
    /// with `refit_fir_on_init_from`). A noise-adaptive read-out is fitted on the clean runs
    /// (the noise enters its normal equations in expectation); anything else on the fit's
    /// draw of noise.
    fn initial_fits(
        &self,
        model: &mut LstmEstimator,
        train_windows: &[Window],
        kind: StartKind,
        observer: &dyn TrainObserver,
    ) -> Result<ReadOutInputs> {
        let (config, views) = (self.config, self);
        let adaptive = model.fir_layout.as_ref().is_some_and(|l| l.adaptive());
        let refit = kind == StartKind::InitFrom && config.refit_fir_on_init_from;
        let fits = kind == StartKind::Fresh || refit;
        let fit_noisy = if fits && !adaptive {
            views.noisy(augment::Draw::Fit)?
        } else {
            None
        };
        let fit_ds = fit_noisy.as_ref().unwrap_or(&views.ds);
        if kind == StartKind::Fresh && config.skip_init == SkipInit::LeastSquares {
            let (w, b) = skip_init::fit(fit_ds, train_windows)?;
            let skip = model.skip.as_mut().ok_or_else(|| {
                Error::Invalid("skip_init least_squares: the model has no skip path".into())
            })?;
            set_linear(skip, w, b);
        }
        let mut training = FirInputs::of_model(&views.ds, model);
        if fits && let Some(f) = &training {
            fit_fir(
                model,
                fit_ds,
                f,
                train_windows,
                config,
                views.normalization,
                observer,
            )?;
            if adaptive {
                // The measured levels under the fit's level of least expected error.
                training = FirInputs::of_model(&views.ds, model);
            }
        }
        let validation = views
            .validation_noisy
            .as_ref()
            .and_then(|d| FirInputs::of_model(d, model));
        Ok(ReadOutInputs {
            training,
            validation,
        })
    }
}

/// What every epoch needs besides its data.
struct EpochContext<'a> {
    config: &'a TrainConfig,
    /// The autodiff device training runs on.
    device: &'a Device,
    /// The plain device validation runs on.
    plain: &'a Device,
    weights: Tensor<2>,
    observer: &'a dyn TrainObserver,
    views: &'a Views<'a>,
    fir: &'a ReadOutInputs,
    train_windows: &'a [Window],
}

/// One epoch: its draw of noise, its training steps and validation; returns the trained
/// model and the epoch's log.
fn run_epoch(
    cx: &EpochContext,
    model: LstmEstimator,
    optim: &mut ModuleOptimizer,
    epoch: usize,
) -> Result<(LstmEstimator, EpochLog)> {
    let (config, views, fir) = (cx.config, cx.views, cx.fir);
    let begun = std::time::Instant::now();
    // Everything random in an epoch derives from (seed, epoch): resume = uninterrupted.
    model.dropout_rng.reseed(crate::seeds::rng(
        config.seed,
        crate::seeds::Purpose::Dropout,
        &[epoch as u64],
    ));
    let epoch_ds = views.noisy(augment::Draw::Epoch(epoch))?;
    // The read-out's history of this epoch's (noisy) inputs.
    let epoch_fir = epoch_ds
        .as_ref()
        .and_then(|d| FirInputs::of_model(d, &model));
    let data = EpochData {
        clean: &views.ds,
        train: epoch_ds.as_ref().unwrap_or(&views.ds),
        train_fir: epoch_fir.as_ref().or(fir.training.as_ref()),
        validation: views.validation(),
        validation_fir: fir.validation.as_ref().or(fir.training.as_ref()),
    };
    let (model, losses) = match config.training_mode {
        TrainingMode::Window => window_epoch(cx, &data, cx.train_windows, model, optim, epoch)?,
        TrainingMode::Sequence => sequence_epoch(cx, &data, model, optim, epoch)?,
    };
    let log = EpochLog {
        epoch: epoch + 1,
        learning_rate: config.learning_rate(epoch),
        train_loss: losses.train_sum / losses.examples.max(1.0),
        validation_loss: losses.validation,
        seconds: begun.elapsed().as_secs_f64(),
    };
    Ok((model, log))
}

/// One epoch's data.
struct EpochData<'a> {
    /// The clean runs as the LSTM sees them (their split and lengths).
    clean: &'a Dataset,
    /// The runs trained on (this epoch's draw of noise with augmentation).
    train: &'a Dataset,
    train_fir: Option<&'a FirInputs>,
    validation: &'a Dataset,
    validation_fir: Option<&'a FirInputs>,
}

/// An epoch's summed training loss, the examples it is summed over, and the validation loss.
struct Losses {
    train_sum: f64,
    examples: f64,
    validation: f64,
}

/// The error of a loss that is not finite.
fn diverged(epoch: usize, value: f64) -> Error {
    Error::Invalid(format!(
        "training diverged at epoch {} (loss {value})",
        epoch + 1
    ))
}

/// An epoch of window training (the paper's): the training windows shuffled (at most
/// `max_windows_per_epoch`), a step per mini-batch, then the validation loss.
fn window_epoch(
    cx: &EpochContext,
    data: &EpochData,
    train_windows: &[Window],
    mut model: LstmEstimator,
    optim: &mut ModuleOptimizer,
    epoch: usize,
) -> Result<(LstmEstimator, Losses)> {
    let config = cx.config;
    let lr = config.learning_rate(epoch);
    let mut rng = epoch_rng(config.seed, epoch);
    let mut order = train_windows.to_vec();
    order.shuffle(&mut rng);
    if let Some(limit) = config.max_windows_per_epoch {
        order.truncate(limit.max(1));
    }
    let batches = order.len().div_ceil(config.mini_batch_size);
    let mut train_sum = 0.0;
    for (b, chunk) in order.chunks(config.mini_batch_size).enumerate() {
        let (x, y) = batch_tensors(data.train, chunk, cx.device);
        let extra = data
            .train_fir
            .map(|f| f.batch(data.train, chunk, cx.device));
        let loss = weighted_mse(model.forward_with(x, extra), y, cx.weights.clone());
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(diverged(epoch, value));
        }
        train_sum += value * chunk.len() as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(lr, model, grads);
        cx.observer.batch(epoch, b + 1, batches);
    }
    let validation = evaluate_loss(
        &model.valid(),
        data.validation,
        data.validation_fir,
        Split::Validation,
        config,
        cx.plain,
    );
    let examples = order.len() as f64;
    Ok((
        model,
        Losses {
            train_sum,
            examples,
            validation,
        },
    ))
}

/// The shuffling RNG of an epoch, a function of (seed, epoch).
fn epoch_rng(seed: u64, epoch: usize) -> rand_chacha::ChaCha8Rng {
    crate::seeds::rng(seed, crate::seeds::Purpose::EpochShuffle, &[epoch as u64])
}

/// An epoch of sequence training: the training runs shuffled, `mini_batch_size` side by
/// side, cut into segments with the state carried, a step per segment, then the validation
/// loss over whole runs.
fn sequence_epoch(
    cx: &EpochContext,
    data: &EpochData,
    mut model: LstmEstimator,
    optim: &mut ModuleOptimizer,
    epoch: usize,
) -> Result<(LstmEstimator, Losses)> {
    let (config, ds) = (cx.config, data.clean);
    let mut runs = split_runs(ds, Split::Train)?;
    runs.shuffle(&mut epoch_rng(config.seed, epoch));
    let (n_in, n_out) = (
        ds.manifest.input_names.len(),
        ds.manifest.output_names.len(),
    );
    let warmup = warmup_steps(config, ds);
    let groups: Vec<&[usize]> = runs.chunks(config.mini_batch_size).collect();
    let seg = config.sequence_segment_samples;
    let steps_of = |g: &[usize]| {
        g.iter().map(|&r| ds.runs[r].samples).min().unwrap_or(0)
            / ds.manifest.config.decimation.max(1)
    };
    let batches: usize = groups.iter().map(|g| steps_of(g).div_ceil(seg)).sum();
    let mut sums = SequenceSums {
        total: 0.0,
        count: 0,
        batch: 0,
        batches,
    };
    for group in groups {
        model = sequence_group(
            cx,
            data,
            group,
            (n_in, n_out, warmup),
            model,
            optim,
            epoch,
            &mut sums,
        )?;
    }
    let (total, count) = (sums.total, sums.count);
    let validation = evaluate_sequence_loss(
        &model.valid(),
        data.validation,
        Split::Validation,
        config,
        cx.plain,
    )?;
    Ok((
        model,
        Losses {
            train_sum: total,
            examples: count as f64,
            validation,
        },
    ))
}

/// The running sums of a sequence epoch: the loss summed over `count` samples, and the
/// mini-batches done of all of them.
struct SequenceSums {
    total: f64,
    count: usize,
    batch: usize,
    batches: usize,
}

/// One group of runs side by side in a sequence epoch: cut into segments with the state
/// carried (and detached) from one to the next, a step per segment whose loss is past the
/// warm-up. `dims` is (inputs, outputs, warm-up samples).
#[allow(clippy::too_many_arguments)]
fn sequence_group(
    cx: &EpochContext,
    data: &EpochData,
    group: &[usize],
    (n_in, n_out, warmup): (usize, usize, usize),
    mut model: LstmEstimator,
    optim: &mut ModuleOptimizer,
    epoch: usize,
    sums: &mut SequenceSums,
) -> Result<LstmEstimator> {
    let lr = cx.config.learning_rate(epoch);
    let seg = cx.config.sequence_segment_samples;
    let seqs: Vec<(Vec<f32>, Vec<f32>, usize)> =
        group.iter().map(|&r| run_sequence(data.train, r)).collect();
    let steps = seqs.iter().map(|s| s.2).min().unwrap_or(0);
    let xs: Vec<&[f32]> = seqs.iter().map(|s| s.0.as_slice()).collect();
    let ys: Vec<&[f32]> = seqs.iter().map(|s| s.1.as_slice()).collect();
    let mut state: Option<StreamState> = None;
    let mut t0 = 0;
    while t0 < steps {
        let len = seg.min(steps - t0);
        let x = lanes_tensor(&xs, n_in, t0, len, cx.device);
        let y = lanes_tensor(&ys, n_out, t0, len, cx.device);
        let (pred, st) = model.forward_sequence(x, state);
        state = Some(detach(st));
        let from = warmup.saturating_sub(t0);
        if let Some((sum, n)) = sequence_loss_sum(pred, y, cx.weights.clone(), from) {
            let loss = sum / (n * n_out) as f32;
            let value = loss.clone().into_scalar::<f32>() as f64;
            if !value.is_finite() {
                return Err(diverged(epoch, value));
            }
            sums.total += value * n as f64;
            sums.count += n;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(lr, model, grads);
        }
        t0 += len;
        sums.batch += 1;
        cx.observer.batch(epoch, sums.batch, sums.batches);
    }
    Ok(model)
}

/// What every epoch's checkpoint carries besides the weights and the state.
struct Saver<'a> {
    dir: PathBuf,
    config: &'a TrainConfig,
    ds: &'a Dataset,
    input_names: Vec<String>,
    fingerprint: String,
    normalization: &'a Normalization,
    origin: Option<&'a checkpoint::CheckpointMeta>,
}

impl Saver<'_> {
    /// Record an epoch in the state (the best epoch so far) and save the checkpoint
    /// atomically; an epoch whose validation loss is not finite is not saved, so the last
    /// good checkpoint stays.
    fn record(
        &self,
        log: &EpochLog,
        model: &LstmEstimator,
        optim: &ModuleOptimizer,
        state: &mut TrainState,
    ) -> Result<()> {
        let (epoch, validation_loss) = (log.epoch - 1, log.validation_loss);
        if !validation_loss.is_finite() {
            return Err(Error::Invalid(format!(
                "{}: validation loss {validation_loss} at epoch {} (diverged); {}; lower initial_learning_rate or set gradient_clip_norm",
                self.config.checkpoint,
                epoch + 1,
                if epoch == 0 {
                    "nothing was saved".to_string()
                } else {
                    format!("the checkpoint of epoch {epoch} is kept")
                }
            )));
        }
        let improved = validation_loss < state.best_validation_loss;
        if improved {
            state.best_validation_loss = validation_loss;
            state.best_epoch = epoch + 1;
        }
        state.next_epoch = epoch + 1;
        state.logs.push(log.clone());
        checkpoint::write(
            &self.dir,
            self.config,
            self.ds,
            &self.input_names,
            &self.fingerprint,
            self.normalization,
            model,
            optim,
            state,
            improved,
            self.origin,
        )
    }
}
