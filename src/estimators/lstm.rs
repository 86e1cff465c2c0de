//! The trained LSTM as an [`Estimator`]: reads the checkpoint's input columns from a run,
//! normalises them with the checkpoint's statistics and estimates in window mode (the paper)
//! or streaming mode (one sample in, one estimate out, state carried).

use super::{Estimates, Estimator, sample_time_s};
use crate::error::{Error, Result};
use crate::io::Table;
use crate::model::LstmEstimator;
use crate::model::memory::FrontEnd;
use crate::model::stream::StreamingLstm;
use crate::train::Backend;
use crate::train::checkpoint::Checkpoint;
use crate::wheel::Wheel;
use burn::Tensor;
use burn::module::Module;
use burn::prelude::Device;
use burn::tensor::TensorData;
use std::path::Path;

/// Window (paper) or streaming inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LstmMode {
    /// For every sample, the window of past samples ending there (fewer at the start).
    Window,
    /// One step per sample with the LSTM state carried.
    Streaming,
}

/// A loaded checkpoint ready to estimate.
pub struct LstmRunner {
    pub checkpoint: Checkpoint,
    pub model: LstmEstimator,
    pub device: Device,
    pub mode: LstmMode,
    /// Windows per inference batch in window mode.
    pub batch: usize,
    /// Streaming mode: step sample by sample as a car does, instead of the whole logged run
    /// at once (`StreamingLstm::run`, the same function to float rounding); default false.
    pub per_sample: bool,
    /// The streaming form of the model, copied out of the tensors once at load (a
    /// noise-adaptive read-out holds 60 read-outs: copying them per run cost ≈ 20 ms).
    stream: StreamingLstm,
    /// The payload option: the car whose heave balance gives the sprung mass online, its
    /// static load carried in the forces ([`super::dkf_ui::add_payload_estimate`]); default
    /// none (the nominal load the checkpoint was trained on).
    pub payload: Option<crate::vehicle::VehicleParams>,
    /// The load-transfer option: the car whose CG height and wheelbase give the longitudinal
    /// load transfer from the measured speed `meas_speed_mps`
    /// ([`super::dkf_ui::LoadTransfer`]); default none (the constant speed the
    /// checkpoints were trained at).
    pub load_transfer: Option<super::dkf_ui::LoadTransfer>,
}

impl LstmRunner {
    /// Turn on the payload option ([`LstmRunner::payload`]) with the car `vehicle`. The heave
    /// balance needs the wheel accelerometers: a checkpoint without them among its inputs
    /// (the `paper` set) is refused, so the option never adds a sensor the model does not have.
    /// (It takes the roll and pitch gyro rates, from which the IMU chain derives the
    /// accelerations the model sees.)
    pub fn enable_payload(&mut self, vehicle: crate::vehicle::VehicleParams) -> Result<()> {
        let names = &self.checkpoint.meta.input_names;
        let missing: Vec<String> = crate::wheel::Wheel::ALL
            .iter()
            .map(|w| crate::wheel::wheel_column("meas_zu_ddot", *w, "mps2"))
            .filter(|c| !names.contains(c))
            .collect();
        if !missing.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: the payload option needs the wheel accelerometers among the checkpoint's inputs (input set body+wheels); it has {} and lacks {}",
                self.checkpoint.dir.display(),
                names.join(", "),
                missing.join(", ")
            )));
        }
        self.payload = Some(vehicle);
        Ok(())
    }

    /// Load the best weights of a checkpoint on `backend`.
    pub fn load(dir: &Path, backend: Backend, mode: LstmMode) -> Result<LstmRunner> {
        let checkpoint = Checkpoint::read(dir)?;
        if mode == LstmMode::Window
            && checkpoint.meta.train.training_mode == crate::train::TrainingMode::Sequence
        {
            return Err(Error::Invalid(format!(
                "{}: trained on whole runs (training_mode sequence), so its state carries the \
                 whole past; run it in streaming mode (--mode streaming, or \"mode\": \"streaming\" in an eval config)",
                dir.display()
            )));
        }
        let device = backend.device();
        let model = checkpoint
            .load_model_best(checkpoint.model.init(&device))?
            .valid();
        let stream = StreamingLstm::new(&model);
        Ok(LstmRunner {
            checkpoint,
            model,
            device,
            mode,
            batch: 512,
            per_sample: false,
            stream,
            payload: None,
            load_transfer: None,
        })
    }

    fn normalised_inputs(&self, run: &Table, source: &str) -> Result<Vec<Vec<f32>>> {
        let m = &self.checkpoint.meta;
        let dt = sample_time_s(run, source)?;
        if (1.0 / dt - m.sample_rate_hz).abs() > 1e-6 * m.sample_rate_hz {
            return Err(Error::Invalid(format!(
                "{source}: sampled at {:.3} Hz but the checkpoint was trained at {} Hz",
                1.0 / dt,
                m.sample_rate_hz
            )));
        }
        let n = &m.normalization;
        m.input_names
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let col = run.column(name, source).map_err(|_| {
                    Error::Invalid(format!(
                        "{source}: the checkpoint needs column `{name}` (inputs: {})",
                        m.input_names.join(", ")
                    ))
                })?;
                super::check_measurement(name, col, source)?;
                let col = crate::signal::anti_alias(col, m.decimation, m.sample_rate_hz);
                Ok(col.iter().map(|v| n.input(j, *v)).collect())
            })
            .collect()
    }

    /// The channels the LSTM sees: the normalised inputs, and with a memory front-end
    /// (`model.memory`) its delayed and filtered channels, computed over the whole run at
    /// the full sample rate as in training.
    fn lstm_channels(&self, cols: Vec<Vec<f32>>) -> Result<Vec<Vec<f32>>> {
        let m = &self.checkpoint.meta;
        if m.model.memory.is_empty() {
            return Ok(cols);
        }
        let warm = m
            .model
            .memory
            .warm_mask(&m.input_names, &self.checkpoint.dir.display().to_string())?;
        let (n, samples) = (cols.len(), cols.first().map_or(0, Vec::len));
        let mut rows = Vec::with_capacity(n * samples);
        for k in 0..samples {
            rows.extend(cols.iter().map(|c| c[k]));
        }
        let mut fe = FrontEnd::new(
            &m.model.memory,
            n,
            m.sample_rate_hz,
            &m.normalization.memory_mean,
            &m.normalization.memory_std,
        )
        .warm_started(warm);
        let c = fe.channels();
        let out = fe.run(&rows);
        Ok((0..c)
            .map(|j| (0..samples).map(|k| out[k * c + j]).collect())
            .collect())
    }

    fn denormalise(&self, rows: &[f32], out: &mut Estimates) {
        let n = &self.checkpoint.meta.normalization;
        for row in rows.chunks(8) {
            for w in Wheel::ALL {
                let (f, r) = (w.force_output(), w.road_output());
                out.fz_n[w].push(n.denormalise_output(f, row[f]));
                out.road_m[w].push(n.denormalise_output(r, row[r]));
            }
        }
    }

    /// The estimates at the nominal static load the checkpoint was trained on.
    fn estimate_nominal(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        let cols = self.lstm_channels(self.normalised_inputs(run, source)?)?;
        let rows = match self.mode {
            LstmMode::Streaming => self.streaming_rows(&cols, run.rows()),
            LstmMode::Window => self.window_rows(&cols, run.rows())?,
        };
        let mut out = Estimates::default();
        self.denormalise(&rows, &mut out);
        Ok(out)
    }

    /// Streaming: the normalised outputs of every sample (row-major). The allocation-free
    /// deployment path; a model trained on decimated data steps every `decimation` samples
    /// and holds its estimate in between.
    fn streaming_rows(&self, cols: &[Vec<f32>], samples: usize) -> Vec<f32> {
        let n_in = cols.len();
        let dec = self.checkpoint.meta.decimation.max(1);
        if dec == 1 && !self.per_sample {
            let stream = &self.stream; // `run` starts from the zero state itself
            // A logged run: all samples at once (`StreamingLstm::run`, the same function as
            // the per-sample steps to float rounding, and faster).
            let mut xs = vec![0.0f32; samples * n_in];
            for (k, row) in xs.chunks_exact_mut(n_in).enumerate() {
                for (xi, c) in row.iter_mut().zip(cols) {
                    *xi = c[k];
                }
            }
            let mut rows = vec![0.0f32; samples * stream.outputs()];
            stream.run(&xs, &mut rows);
            return rows;
        }
        // Step by step from the zero state: a reset copy.
        let mut stream = self.stream.clone();
        stream.reset();
        let mut x = vec![0.0f32; n_in];
        let mut y = vec![0.0f32; stream.outputs()];
        let mut rows = Vec::with_capacity(samples * y.len());
        for k in 0..samples {
            if k % dec == 0 {
                for (xi, c) in x.iter_mut().zip(cols) {
                    *xi = c[k];
                }
                stream.step(&x, &mut y);
            }
            rows.extend_from_slice(&y);
        }
        rows
    }

    /// Window mode (the paper): the normalised outputs of every sample, each from the window
    /// ending there (before the first full window, the samples seen so far), in batches.
    fn window_rows(&self, cols: &[Vec<f32>], samples: usize) -> Result<Vec<f32>> {
        let n_in = cols.len();
        let fir = self.fir_features(cols, samples);
        let extra = |from: usize, count: usize| {
            fir.as_ref().map(|(all, e)| {
                Tensor::from_data(
                    TensorData::new(all[from * e..(from + count) * e].to_vec(), [count, *e]),
                    &self.device,
                )
            })
        };
        let (window, dec) = (self.checkpoint.meta.window, self.checkpoint.meta.decimation);
        let full = (window - 1) * dec;
        let mut rows = Vec::new();
        let mut k = 0;
        while k < samples.min(full) {
            let len = k / dec + 1;
            let mut x = Vec::with_capacity(len * n_in);
            for step in 0..len {
                let idx = k - (len - 1 - step) * dec;
                x.extend(cols.iter().map(|c| c[idx]));
            }
            let y = self.model.forward_with(
                Tensor::from_data(TensorData::new(x, [1, len, n_in]), &self.device),
                extra(k, 1),
            );
            rows.extend(tensor_values(y)?);
            k += 1;
        }
        while k < samples {
            let b = self.batch.min(samples - k);
            let mut x = Vec::with_capacity(b * window * n_in);
            for e in k..k + b {
                for step in 0..window {
                    let idx = e - (window - 1 - step) * dec;
                    x.extend(cols.iter().map(|c| c[idx]));
                }
            }
            let y = self.model.forward_with(
                Tensor::from_data(TensorData::new(x, [b, window, n_in]), &self.device),
                extra(k, b),
            );
            rows.extend(tensor_values(y)?);
            k += b;
        }
        Ok(rows)
    }

    /// The FIR read-out's history features of every sample, as in training, and their width:
    /// per sample the history features, then (more than one read-out) its selector — the
    /// start-up band, blended over the measured noise level. None without a read-out.
    fn fir_features(&self, cols: &[Vec<f32>], samples: usize) -> Option<(Vec<f32>, usize)> {
        self.model.fir_layout.as_ref().map(|layout| {
            let mut history = crate::model::fir::FirStream::new(layout);
            let mut meter = layout.meter();
            let (e, width) = (layout.extra(), layout.width());
            let mut all = vec![0.0f32; samples * width];
            let mut x = vec![0.0f32; layout.inputs];
            for k in 0..samples {
                for (xi, c) in x.iter_mut().zip(cols) {
                    *xi = c[k];
                }
                let level = if layout.adaptive() {
                    meter.step(&x)
                } else {
                    0.0
                };
                let row = &mut all[k * width..(k + 1) * width];
                history.step(&x, &mut row[..e]);
                layout.write_selector(k, level, &mut row[e..]);
            }
            (all, width)
        })
    }
}

/// A tensor's values as f32, row-major.
fn tensor_values<const D: usize>(y: Tensor<D>) -> Result<Vec<f32>> {
    y.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Invalid(format!("{e:?}")))
}

impl Estimator for LstmRunner {
    fn label(&self) -> String {
        format!("LSTM ({})", self.checkpoint.meta.input_names.len())
    }

    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates> {
        let mut out = self.estimate_nominal(run, source)?;
        if let Some(vehicle) = &self.payload {
            super::dkf_ui::add_payload_estimate(vehicle, run, source, &mut out)?;
        }
        if let Some(lt) = &self.load_transfer {
            lt.add(run, source, &mut out)?;
        }
        Ok(out)
    }
}
