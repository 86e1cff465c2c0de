//! Streaming inference for deployment: one sample in, one estimate out, the LSTM state
//! carried, on plain `f32` buffers allocated once. [`StreamingLstm::step`] allocates
//! nothing and calls no tensor framework, so a car can run it at 1 kHz at O(1) cost per
//! sample. It computes the same function as [`LstmEstimator::step`] (checked in the tests).

use super::fir::FirStream;
use super::fused::math;
use super::noise_level::NoiseMeter;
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
    /// Per read-out (start-up band × noise level; one without either): weights
    /// `[features, outputs]` and bias.
    readouts: Vec<(Vec<f32>, Vec<f32>)>,
    /// A noise-adaptive read-out's meter ([`super::noise_level`]).
    meter: Option<NoiseMeter>,
    /// The blend of two read-outs in use (when the level lies between two), its weights and
    /// bias: recomputed only when the selection changes (at the meter's updates).
    blend: Blend,
    extra: Vec<f32>,
    out: Vec<f32>,
}

/// Two read-outs' weighted sum, kept while the selection holds.
#[derive(Debug, Clone)]
struct Blend {
    selection: [(usize, f32); 2],
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Blend {
    /// The weights and bias of `selection`: one read-out's own, or their blend (made in
    /// place when the selection changed; no allocation).
    fn weights<'a>(
        &'a mut self,
        readouts: &'a [(Vec<f32>, Vec<f32>)],
        selection: [(usize, f32); 2],
    ) -> (&'a [f32], &'a [f32]) {
        let [(ra, ta), (rb, tb)] = selection;
        if tb == 0.0 || ra == rb {
            return (&readouts[ra].0, &readouts[ra].1);
        }
        if ta == 0.0 {
            return (&readouts[rb].0, &readouts[rb].1);
        }
        if self.selection != selection {
            let ((wa, ba), (wb, bb)) = (&readouts[ra], &readouts[rb]);
            self.w.resize(wa.len(), 0.0);
            self.b.resize(ba.len(), 0.0);
            for ((w, a), b) in self.w.iter_mut().zip(wa).zip(wb) {
                *w = ta * a + tb * b;
            }
            for ((w, a), b) in self.b.iter_mut().zip(ba).zip(bb) {
                *w = ta * a + tb * b;
            }
            self.selection = selection;
        }
        (&self.w, &self.b)
    }
}

/// `c (+)= a · b` for row-major `a` (`m × k`), `b` (`k × n`), `c` (`m × n`).
fn sgemm(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32], accumulate: bool) {
    let beta = if accumulate { 1.0 } else { 0.0 };
    super::fused::kernel::gemm(m, k, n, a, (k, 1), b, (n, 1), beta, c);
}

impl Fir {
    /// One streaming step of the read-out: adds this step's LSTM channels `x`, then the
    /// history, times the weights of the start-up band of this sample's age, to `y`.
    fn step(&mut self, x: &[f32], y: &mut [f32]) {
        let age = self.history.age();
        let n = self.history.layout().inputs;
        let level = self.meter.as_mut().map_or(0.0, |m| m.step(&x[..n]));
        let selection = self.history.layout().selection(age, level);
        let (w, b) = self.blend.weights(&self.readouts, selection);
        let outputs = b.len();
        let (w_x, w_extra) = w.split_at(x.len() * outputs);
        if let Ok(out8) = <&mut [f32; 8]>::try_from(self.out.as_mut_slice()) {
            let mut now = [0.0f32; 8];
            math::matvec(&[(x, w_x)], &mut now);
            self.history.step_dot8(x, w_extra, &mut self.extra, out8);
            for (j, yi) in y.iter_mut().enumerate() {
                *yi += now[j] + out8[j] + b[j];
            }
        } else {
            self.history.step(x, &mut self.extra);
            math::matvec(&[(x, w_x), (&self.extra, w_extra)], &mut self.out);
            for ((yi, ri), bi) in y.iter_mut().zip(&self.out).zip(b) {
                *yi += ri + bi;
            }
        }
    }

    /// The read-out over a whole run from the zero history (see [`StreamingLstm::run`]):
    /// `xs` is `samples × n_ch` (the LSTM's channels, the raw inputs first); returns
    /// `samples × outputs`. Every feature is a signal at a lag — the LSTM channels at lag 0,
    /// the raw inputs at the tap lags, and the 1-block means at the lags `jB` (block `j` at
    /// sample `i` is block 0 at `i − jB`, the same sums as [`super::fir::FirLayout::features_at`])
    /// — laid out zero-padded so a block of samples of one feature is contiguous.
    fn run(&self, xs: &[f32], n_ch: usize, samples: usize) -> Vec<f32> {
        let outputs = self.out.len();
        let layout = self.history.layout();
        let mut y = vec![0.0f32; samples * outputs];
        if outputs != 8 {
            // Any other output count: the streaming steps (not a shipped shape).
            let mut fir = self.clone();
            fir.history.reset();
            if let Some(m) = fir.meter.as_mut() {
                m.reset();
            }
            for (x, row) in xs.chunks_exact(n_ch).zip(y.chunks_exact_mut(outputs)) {
                fir.step(x, row);
            }
            return y;
        }
        let n = layout.inputs;
        let blk = math::shifted_block();
        let block_lag = |j: usize| j * layout.block;
        let pad = layout
            .lags
            .last()
            .copied()
            .unwrap_or(0)
            .max(block_lag(layout.count.max(1) - 1));
        let len = pad + samples + blk;
        // Signals: raw inputs 0..n, 1-block means n..2n, LSTM channels 2n..2n + n_ch.
        let mut sig = vec![0.0f32; (2 * n + n_ch) * len];
        let sums = layout.prefix_sums(xs, n_ch);
        for k in 0..samples {
            for c in 0..n_ch {
                sig[(2 * n + c) * len + pad + k] = xs[k * n_ch + c];
            }
            for c in 0..n {
                sig[c * len + pad + k] = xs[k * n_ch + c];
                sig[(n + c) * len + pad + k] = layout.block_mean_at(&sums, k, c);
            }
        }
        // Each feature's offset in `sig` at sample 0, in the weights' row order.
        let mut bases = Vec::with_capacity(n_ch + layout.extra());
        bases.extend((0..n_ch).map(|c| (2 * n + c) * len + pad));
        for &l in &layout.lags {
            bases.extend((0..n).map(|c| c * len + pad - l));
        }
        for j in 0..layout.count {
            bases.extend((0..n).map(|c| (n + c) * len + pad - block_lag(j)));
        }
        let mut out = vec![[0.0f32; 8]; blk];
        // Runs of samples with one selection (start-up band, measured noise level).
        let levels = layout.level_track(xs, n_ch);
        let selection = |t: usize| layout.selection(t, levels[t] as f64);
        let mut blend = self.blend.clone();
        let mut lo = 0;
        while lo < samples {
            let here = selection(lo);
            let mut hi = lo + 1;
            while hi < samples && selection(hi) == here {
                hi += 1;
            }
            let (w, b) = blend.weights(&self.readouts, here);
            let mut t0 = lo;
            while t0 < hi {
                math::shifted_dot8(&sig[t0..], &bases, w, &mut out);
                for (t, o) in (t0..hi.min(t0 + blk)).zip(&out) {
                    for j in 0..8 {
                        y[t * 8 + j] = o[j] + b[j];
                    }
                }
                t0 += blk;
            }
            lo = hi;
        }
        y
    }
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
                    // Columns r·outputs.. of the side-by-side read-outs are read-out r's.
                    let w = values(f.weight.val());
                    let outputs = cols / layout.readouts();
                    let readouts = (0..layout.readouts())
                        .map(|r| {
                            let wr = (0..rows)
                                .flat_map(|j| &w[j * cols + r * outputs..][..outputs])
                                .copied()
                                .collect();
                            (wr, b[r * outputs..][..outputs].to_vec())
                        })
                        .collect();
                    Fir {
                        history: FirStream::new(layout),
                        readouts,
                        meter: layout.adaptive().then(|| layout.meter()),
                        blend: Blend {
                            selection: [(usize::MAX, 0.0); 2],
                            w: vec![0.0; rows * outputs],
                            b: vec![0.0; outputs],
                        },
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
            if let Some(m) = f.meter.as_mut() {
                m.reset();
            }
        }
    }

    /// A whole run from the zero state: `xs` is `samples × inputs` (normalised, row-major),
    /// `ys` gets `samples × outputs`. The same function as [`StreamingLstm::step`] after
    /// [`StreamingLstm::reset`] sample by sample, to float rounding (the sums run in another
    /// order; the tests bound the difference), computed for logged data: layer by layer,
    /// each layer's input products for all samples as one matrix product and only the
    /// recurrent product per step; the FIR read-out over the whole run by
    /// [`math::shifted_dot8`], on the second core beside the LSTM. This object's own state
    /// is not touched.
    pub fn run(&self, xs: &[f32], ys: &mut [f32]) {
        let (n_in, n_out) = (self.inputs(), self.outputs());
        let samples = xs.len() / n_in;
        assert_eq!(xs.len(), samples * n_in, "streaming lstm: run inputs");
        assert_eq!(ys.len(), samples * n_out, "streaming lstm: run outputs");
        let (lstm, fir) = rayon::join(
            || self.run_lstm(xs, samples),
            || self.fir.as_ref().map(|f| f.run(xs, n_in, samples)),
        );
        ys.copy_from_slice(&lstm);
        if let Some(fir) = fir {
            for (y, r) in ys.iter_mut().zip(fir) {
                *y += r;
            }
        }
    }

    /// The LSTM layers, head and skip over a whole run (see [`StreamingLstm::run`]).
    fn run_lstm(&self, xs: &[f32], samples: usize) -> Vec<f32> {
        let (n_in, n_out) = (self.inputs(), self.outputs());
        let mut input = std::borrow::Cow::Borrowed(xs);
        let mut width = n_in;
        for layer in &self.layers {
            let g = layer.bias.len();
            let hidden = g / 4;
            let mut pre = vec![0.0f32; samples * g];
            sgemm(samples, width, g, &input, &layer.w_ih, &mut pre, false);
            let (mut h, mut c) = (vec![0.0f32; hidden], vec![0.0f32; hidden]);
            let (mut h_new, mut c_new) = (vec![0.0f32; hidden], vec![0.0f32; hidden]);
            let (mut gates, mut tanh_c) = (vec![0.0f32; g], vec![0.0f32; hidden]);
            let mut out = vec![0.0f32; samples * hidden];
            for t in 0..samples {
                // The input product enters as a one-row term: 1 · pre[t].
                math::matvec(
                    &[(&h, &layer.w_hh), (&[1.0], &pre[t * g..(t + 1) * g])],
                    &mut gates,
                );
                math::cell_forward(
                    &mut gates,
                    &layer.bias,
                    &c,
                    &mut c_new,
                    &mut tanh_c,
                    &mut h_new,
                );
                std::mem::swap(&mut c, &mut c_new);
                std::mem::swap(&mut h, &mut h_new);
                out[t * hidden..(t + 1) * hidden].copy_from_slice(&h);
            }
            input = std::borrow::Cow::Owned(out);
            width = hidden;
        }
        let mut y = vec![0.0f32; samples * n_out];
        sgemm(samples, width, n_out, &input, &self.head_w, &mut y, false);
        let mut bias = self.head_b.clone();
        if let Some((w, b)) = &self.skip {
            sgemm(samples, n_in, n_out, xs, w, &mut y, true);
            for (s, v) in bias.iter_mut().zip(b) {
                *s += v;
            }
        }
        for row in y.chunks_exact_mut(n_out) {
            for (v, b) in row.iter_mut().zip(&bias) {
                *v += b;
            }
        }
        y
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
            f.step(x, y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// A read-out on 2 raw inputs (+1 LSTM channel) with taps, blocks and two start-up bands,
    /// random weights for `outputs` outputs.
    fn fir(outputs: usize) -> Fir {
        let config: super::super::fir::FirConfig = serde_json::from_value(serde_json::json!({
            "taps": [{"every_samples": 3, "until_samples": 30}],
            "blocks": {"length_samples": 7, "count": 4},
            "startup": {"edges_samples": [40]}
        }))
        .unwrap();
        let layout = config.layout(2);
        let features = 3 + layout.extra();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let readouts = (0..layout.readouts())
            .map(|_| {
                let w = (0..features * outputs)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let b = (0..outputs).map(|_| rng.random_range(-1.0..1.0)).collect();
                (w, b)
            })
            .collect();
        Fir {
            history: FirStream::new(&layout),
            readouts,
            meter: None,
            blend: Blend {
                selection: [(usize::MAX, 0.0); 2],
                w: vec![0.0; features * outputs],
                b: vec![0.0; outputs],
            },
            extra: vec![0.0; layout.extra()],
            out: vec![0.0; outputs],
        }
    }

    /// The whole-run read-out (lag-structured dot products for 8 outputs, the steps for any
    /// other count) is the per-sample step's, across the start-up edge and after the taps and
    /// blocks fill.
    #[test]
    fn the_whole_run_read_out_is_its_steps_for_any_output_count() {
        let samples = 150;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let xs: Vec<f32> = (0..samples * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for outputs in [8, 3] {
            let f = fir(outputs);
            let whole = f.run(&xs, 3, samples);
            let mut stepped = f.clone();
            let mut worst = 0.0f32;
            for (k, x) in xs.chunks_exact(3).enumerate() {
                let mut y = vec![0.0f32; outputs];
                stepped.step(x, &mut y);
                for (a, b) in y.iter().zip(&whole[k * outputs..(k + 1) * outputs]) {
                    worst = worst.max((a - b).abs());
                }
            }
            assert!(
                worst < 1e-4,
                "{outputs} outputs: largest difference {worst:e}"
            );
        }
    }
}
