//! Streaming inference for deployment: one sample in, one estimate out, the LSTM state
//! carried, on plain `f32` buffers allocated once. [`StreamingLstm::step`] allocates
//! nothing and calls no tensor framework, so a car can run it at 1 kHz at O(1) cost per
//! sample. It computes the same function as [`LstmEstimator::step`] (checked in the tests).

use super::fir::FirStream;
use super::fused::math;
use super::{LstmEstimator, f32_values as values, packed_weights};

/// One layer's weights, packed as the fused kernel takes them.
#[derive(Debug, Clone)]
struct Layer {
    input: usize,
    /// `[input, 4·hidden]`.
    w_ih: Vec<f32>,
    /// `[hidden, 4·hidden]`.
    w_hh: Vec<f32>,
    /// `[4·hidden]`, input and hidden biases summed.
    bias: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Fir {
    history: FirStream,
    /// Per start-up band (one without): weights `[features, outputs]` and bias.
    bands: Vec<(Vec<f32>, Vec<f32>)>,
    extra: Vec<f32>,
    out: Vec<f32>,
}

/// An estimator ready to stream, with its state.
#[derive(Debug, Clone)]
pub struct StreamingLstm {
    layers: Vec<Layer>,
    /// Head `[hidden, outputs]` (burn's layout) and bias.
    head_w: Vec<f32>,
    head_b: Vec<f32>,
    /// Linear skip `[inputs, outputs]` and bias, when the model has one.
    skip: Option<(Vec<f32>, Vec<f32>)>,
    /// The FIR read-out, when the model has one: its history, weights `[features, outputs]`
    /// (the LSTM channels' rows first), bias, and its history features.
    fir: Option<Fir>,
    /// Carried state per layer, `[hidden]` each.
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    // Scratch.
    gates: Vec<f32>,
    c_new: Vec<f32>,
    h_new: Vec<f32>,
    tanh_c: Vec<f32>,
}

impl StreamingLstm {
    /// Copy the weights out of a (trained) estimator; the state starts at zero.
    pub fn new(model: &LstmEstimator) -> StreamingLstm {
        let layers: Vec<Layer> = model
            .layers
            .iter()
            .map(|l| {
                let (w_ih, w_hh, bias) = packed_weights(l);
                let input = w_ih.dims()[0];
                Layer {
                    input,
                    w_ih: values(w_ih),
                    w_hh: values(w_hh),
                    bias: values(bias),
                }
            })
            .collect();
        let hidden = layers[0].bias.len() / 4;
        let head_b = match &model.head.bias {
            Some(b) => values(b.val()),
            None => vec![0.0; model.head.weight.dims()[1]],
        };
        StreamingLstm {
            h: vec![vec![0.0; hidden]; layers.len()],
            c: vec![vec![0.0; hidden]; layers.len()],
            layers,
            head_w: values(model.head.weight.val()),
            head_b,
            skip: model.skip.as_ref().map(|s| {
                let b = match &s.bias {
                    Some(b) => values(b.val()),
                    None => vec![0.0; s.weight.dims()[1]],
                };
                (values(s.weight.val()), b)
            }),
            fir: model
                .fir
                .as_ref()
                .zip(model.fir_layout.as_ref())
                .map(|(f, layout)| {
                    let [rows, cols] = f.weight.dims();
                    let b = match &f.bias {
                        Some(b) => values(b.val()),
                        None => vec![0.0; cols],
                    };
                    // Columns b·outputs.. of the side-by-side read-outs are band b's.
                    let w = values(f.weight.val());
                    let outputs = cols / layout.bands();
                    let bands = (0..layout.bands())
                        .map(|band| {
                            let wb = (0..rows)
                                .flat_map(|j| &w[j * cols + band * outputs..][..outputs])
                                .copied()
                                .collect();
                            (wb, b[band * outputs..][..outputs].to_vec())
                        })
                        .collect();
                    Fir {
                        history: FirStream::new(layout),
                        bands,
                        extra: vec![0.0; layout.extra()],
                        out: vec![0.0; outputs],
                    }
                }),
            gates: vec![0.0; 4 * hidden],
            c_new: vec![0.0; hidden],
            h_new: vec![0.0; hidden],
            tanh_c: vec![0.0; hidden],
        }
    }

    /// Number of inputs per sample.
    pub fn inputs(&self) -> usize {
        self.layers[0].input
    }

    /// Number of outputs per sample.
    pub fn outputs(&self) -> usize {
        self.head_b.len()
    }

    /// Back to the zero state.
    pub fn reset(&mut self) {
        for v in self.h.iter_mut().chain(self.c.iter_mut()) {
            v.fill(0.0);
        }
        if let Some(f) = self.fir.as_mut() {
            f.history.reset();
        }
    }

    /// One sample `x` (normalised inputs) → `y` (normalised outputs); the state moves on.
    pub fn step(&mut self, x: &[f32], y: &mut [f32]) {
        assert_eq!(x.len(), self.inputs(), "streaming lstm: inputs");
        assert_eq!(y.len(), self.outputs(), "streaming lstm: outputs");
        for l in 0..self.layers.len() {
            let (below, rest) = self.h.split_at_mut(l);
            let h = &mut rest[0];
            let input: &[f32] = if l == 0 { x } else { &below[l - 1] };
            let layer = &self.layers[l];
            math::matvec(&[(input, &layer.w_ih), (h, &layer.w_hh)], &mut self.gates);
            math::cell_forward(
                &mut self.gates,
                &layer.bias,
                &self.c[l],
                &mut self.c_new,
                &mut self.tanh_c,
                &mut self.h_new,
            );
            std::mem::swap(&mut self.c[l], &mut self.c_new);
            std::mem::swap(h, &mut self.h_new);
        }
        let last = self.h.last().expect("at least one layer");
        match &self.skip {
            Some((w, b)) => {
                math::matvec(&[(last, &self.head_w), (x, w)], y);
                for (yi, bi) in y.iter_mut().zip(b) {
                    *yi += bi;
                }
            }
            None => math::matvec(&[(last, &self.head_w)], y),
        }
        for (yi, bi) in y.iter_mut().zip(&self.head_b) {
            *yi += bi;
        }
        if let Some(f) = self.fir.as_mut() {
            // The read-out: this step's LSTM channels, then the history, times its weights.
            // The start-up band of this sample's age.
            let (w, b) = &f.bands[f.history.band()];
            let outputs = b.len();
            let (w_x, w_extra) = w.split_at(x.len() * outputs);
            if let Ok(out8) = <&mut [f32; 8]>::try_from(f.out.as_mut_slice()) {
                let mut now = [0.0f32; 8];
                math::matvec(&[(x, w_x)], &mut now);
                f.history.step_dot8(x, w_extra, &mut f.extra, out8);
                for (j, yi) in y.iter_mut().enumerate() {
                    *yi += now[j] + out8[j] + b[j];
                }
            } else {
                f.history.step(x, &mut f.extra);
                math::matvec(&[(x, w_x), (&f.extra, w_extra)], &mut f.out);
                for ((yi, ri), bi) in y.iter_mut().zip(&f.out).zip(b) {
                    *yi += ri + bi;
                }
            }
        }
    }
}
