//! The read-out's inputs over a dataset: every run's prefix sums of the raw inputs and its
//! measured noise level, from which the history features of any window are read.

use super::FirLayout;
use crate::dataset::{Dataset, Window};
use crate::model::LstmEstimator;
use burn::Tensor;
use burn::prelude::Device;
use burn::tensor::TensorData;

/// The FIR read-out's history of every run (`model.fir`): prefix sums of the raw inputs
/// (the first channels of the dataset as the LSTM sees it), for window batches.
pub struct FirInputs {
    layout: FirLayout,
    sums: Vec<Vec<f64>>,
    /// The measured noise level at every sample of every run (zeros unless the read-out
    /// is noise-adaptive).
    levels: Vec<Vec<f32>>,
}

impl FirInputs {
    /// For a dataset as the LSTM sees it (after the memory front-end); a noise-adaptive
    /// layout must carry its noise reference (`LstmEstimator::set_noise_reference`).
    pub fn new(ds: &Dataset, layout: &FirLayout) -> FirInputs {
        use rayon::prelude::*;
        let (sums, levels) = ds
            .runs
            .par_iter()
            .map(|r| {
                (
                    layout.prefix_sums(&r.inputs, r.n_inputs),
                    layout.level_track(&r.inputs, r.n_inputs),
                )
            })
            .unzip();
        FirInputs {
            layout: layout.clone(),
            sums,
            levels,
        }
    }

    /// For a model's read-out, when it has one.
    pub fn of_model(ds: &Dataset, model: &LstmEstimator) -> Option<FirInputs> {
        model.fir_layout.as_ref().map(|l| FirInputs::new(ds, l))
    }

    /// The history features of a window's last sample, into `out` (resized to `extra()`).
    pub fn window_features(&self, ds: &Dataset, w: Window, out: &mut Vec<f32>) {
        let run = &ds.runs[w.run as usize];
        out.resize(self.layout.extra(), 0.0);
        self.layout.features_at(
            &run.inputs,
            run.n_inputs,
            &self.sums[w.run as usize],
            w.end as usize,
            out,
        );
    }

    /// What the model's `forward_with` takes for a window: its history features and, with
    /// more than one read-out, the selector of its last sample (`width()` values).
    pub fn window_row(&self, ds: &Dataset, w: Window, out: &mut Vec<f32>) {
        self.window_features(ds, w, out);
        let e = self.layout.extra();
        out.resize(self.layout.width(), 0.0);
        let level = self.levels[w.run as usize][w.end as usize] as f64;
        self.layout
            .write_selector(w.end as usize, level, &mut out[e..]);
    }

    /// The feature layout.
    pub fn layout(&self) -> &FirLayout {
        &self.layout
    }

    /// A run's history signals, every sample: the raw inputs `x_c`, then the 1-block means
    /// `b_c` (block j at sample i is `b_c[i − jB]`), in the f32 values
    /// [`FirLayout::features_at`] gives them.
    pub fn history_signals(&self, ds: &Dataset, run: usize) -> Vec<Vec<f64>> {
        let (r, sums) = (&ds.runs[run], &self.sums[run]);
        let n = self.layout.inputs;
        let b = self.layout.block;
        let inv = 1.0 / b as f64;
        let mut out: Vec<Vec<f64>> = (0..n)
            .map(|c| {
                (0..r.samples)
                    .map(|k| r.inputs[k * r.n_inputs + c] as f64)
                    .collect()
            })
            .collect();
        out.extend((0..n).map(|c| {
            (0..r.samples)
                .map(|k| {
                    let lo = (k + 1).saturating_sub(b);
                    let s_lo = if lo == 0 { 0.0 } else { sums[lo * n + c] };
                    ((sums[(k + 1) * n + c] - s_lo) * inv) as f32 as f64
                })
                .collect()
        }));
        out
    }

    /// The model's read-out rows of a batch of windows, `[windows, width]`.
    pub fn batch(&self, ds: &Dataset, windows: &[Window], device: &Device) -> Tensor<2> {
        let e = self.layout.width();
        let mut data = Vec::with_capacity(windows.len() * e);
        let mut row = Vec::new();
        for w in windows {
            self.window_row(ds, *w, &mut row);
            data.extend_from_slice(&row);
        }
        Tensor::from_data(TensorData::new(data, [windows.len(), e]), device)
    }
}
