//! The LSTM estimator (burn): stacked LSTM layers with dropout between them and before a
//! linear head to the eight outputs (four normal forces, four road heights) in normalised
//! units. The same weights run in two ways: **window** (the paper, Fig. 3: a window of past
//! samples → the outputs at its last sample) and **streaming** (one sample in, one estimate
//! out, the LSTM state carried).

pub mod fir;
pub mod fused;
pub mod memory;
pub mod noise_level;
pub mod stream;

use burn::Tensor;
use burn::module::Module;
use burn::nn::{
    Dropout, DropoutConfig, Initializer, Linear, LinearConfig, Lstm, LstmConfig, LstmState,
};
use burn::prelude::Device;
use burn::tensor::{Distribution, TensorData};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// `layer` applied with its weights detached: a fixed map (the FIR read-out). Detaching the
/// output instead leaves the forward graph hanging on the tracked weights, never consumed by a
/// backward pass: burn's autodiff kept every batch's nodes, its node sets grew, and training
/// slowed from epoch to epoch (49 → 192 s per epoch over 13 epochs, 9.4 GB, rehashing
/// `HashSet<NodeId>` most of the time).
fn fixed_linear(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    burn::tensor::module::linear(
        x,
        layer.weight.val().detach(),
        layer.bias.as_ref().map(|b| b.val().detach()),
    )
}

fn default_layers() -> usize {
    2
}
fn default_hidden() -> usize {
    64
}
fn default_dropout() -> f64 {
    0.2
}

/// Architecture of the estimator (saved in every checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Number of input channels (5 for `paper`, 9 for `body+wheels`).
    pub inputs: usize,
    /// Number of stacked LSTM layers; default 2.
    #[serde(default = "default_layers")]
    pub layers: usize,
    /// Hidden units per layer; default 64.
    #[serde(default = "default_hidden")]
    pub hidden: usize,
    /// Dropout probability between layers and before the head; default 0.2.
    #[serde(default = "default_dropout")]
    pub dropout: f64,
    /// Outputs; 8.
    #[serde(default = "eight")]
    pub outputs: usize,
    /// Which LSTM implementation runs the layers: `fused` (default, [`fused`]) or `burn`
    /// (burn's built-in `Lstm`, the reference). Same weights either way.
    #[serde(default)]
    pub kernel: LstmKernel,
    /// The causal memory front-end ([`memory`]): delayed copies and Laguerre filter banks of
    /// every input; default none (the paper's plain inputs).
    #[serde(default, skip_serializing_if = "memory::MemoryConfig::is_empty")]
    pub memory: memory::MemoryConfig,
    /// A linear path from the last step's input channels (with the memory front-end: its
    /// channels) straight to the outputs, beside the LSTM and its head; default off. The
    /// LSTM then learns what a linear filter of the front-end cannot do.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub linear_skip: bool,
    /// The multi-rate FIR read-out ([`fir`]): a linear map from a long dense history of the
    /// inputs to the outputs, fitted by ridge regression before training and held fixed;
    /// default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fir: Option<fir::FirConfig>,
}

/// The LSTM implementation (a speed choice: both compute the same function of the same weights).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LstmKernel {
    /// One fused backend operation per layer with a hand-written backward pass.
    #[default]
    Fused,
    /// burn's built-in `Lstm` module, step by step.
    Burn,
}

fn eight() -> usize {
    8
}

impl ModelConfig {
    /// Check the architecture.
    pub fn validate(&self, place: &str) -> crate::Result<()> {
        let bad = |f: &str, m: String| crate::Error::field(format!("{place}: field model.{f}"), m);
        if self.inputs == 0 || self.layers == 0 || self.hidden == 0 || self.outputs == 0 {
            return Err(bad(
                "layers",
                "inputs, layers, hidden and outputs must be at least 1".into(),
            ));
        }
        // Bounds that keep the weights' allocation sane (hidden 4096: 4·4096² floats a layer).
        let place_model = format!("{place}: model");
        crate::error::check_count(&place_model, "inputs", self.inputs, 1, 1024)?;
        crate::error::check_count(&place_model, "layers", self.layers, 1, 16)?;
        crate::error::check_count(&place_model, "hidden", self.hidden, 1, 4096)?;
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(bad(
                "dropout",
                format!("must lie in [0, 1), got {}", self.dropout),
            ));
        }
        self.memory.validate(place)?;
        if let Some(f) = &self.fir {
            f.validate(place)?;
        }
        Ok(())
    }

    /// Features of the FIR read-out: the LSTM's input channels and the history taps.
    pub fn fir_features(&self) -> Option<usize> {
        self.fir
            .as_ref()
            .map(|f| self.lstm_inputs() + f.layout(self.inputs).extra())
    }

    /// Channels into the first LSTM layer: the inputs and the memory front-end's channels.
    pub fn lstm_inputs(&self) -> usize {
        self.inputs * self.memory.channels_per_input()
    }

    /// A freshly initialised estimator on `device`, its weights drawn from seed 0 (for a
    /// model whose weights are loaded next, or a test's).
    pub fn init(&self, device: &Device) -> LstmEstimator {
        self.init_seeded(device, 0)
    }

    /// A freshly initialised estimator on `device`, its weights drawn from `seed` by its own
    /// generator ([`draw_parameters`]: burn's default initialisers' distributions), not
    /// burn's process-wide one.
    pub fn init_seeded(&self, device: &Device, seed: u64) -> LstmEstimator {
        let layers = (0..self.layers)
            .map(|i| {
                LstmConfig::new(
                    if i == 0 {
                        self.lstm_inputs()
                    } else {
                        self.hidden
                    },
                    self.hidden,
                    true,
                )
                .with_initializer(Initializer::Zeros)
                .init(device)
            })
            .collect();
        let mut model = LstmEstimator {
            layers,
            dropout: DropoutConfig::new(self.dropout).init(),
            head: zeroed_linear(self.hidden, self.outputs, device),
            skip: self
                .linear_skip
                .then(|| zeroed_linear(self.lstm_inputs(), self.outputs, device)),
            // One read-out per start-up band and noise level, side by side: outputs
            // `r·outputs..` are read-out r's.
            fir: self.fir_features().zip(self.fir.as_ref()).map(|(f, c)| {
                let readouts = c.layout(self.inputs).readouts();
                zeroed_linear(f, self.outputs * readouts, device)
            }),
            fir_layout: self.fir.as_ref().map(|f| f.layout(self.inputs)),
            kernel: self.kernel,
            dropout_rng: DropoutRng::default(),
        };
        draw_parameters(&mut model, seed);
        // burn draws parameter ids from a process-wide generator and writes them into every
        // record: number them in module order instead, so equal weights give equal bytes
        // (the optimizer's state is keyed by the same ids).
        model.map(&mut NumberParams(0))
    }
}

/// A linear layer whose weights start at zero (no draw from burn's generator; the values
/// come from [`draw_parameters`]).
fn zeroed_linear(d_input: usize, d_output: usize, device: &Device) -> Linear {
    LinearConfig::new(d_input, d_output)
        .with_initializer(Initializer::Zeros)
        .init(device)
}

/// Every weight and bias drawn from `seed` (the [`Purpose::Init`](crate::seeds::Purpose)
/// stream, sampled as burn samples), in a fixed
/// order — per LSTM layer its gates (input, forget, output, cell), each gate's input then
/// hidden transform; then the head, the skip path, the read-out — with the distributions of
/// burn's defaults: the LSTM's Xavier normal (σ = √(2 / (fan_in + fan_out)), gain 1) and the
/// linear layers' Kaiming uniform (±1/√fan_in), biases as their weights.
fn draw_parameters(model: &mut LstmEstimator, seed: u64) {
    let mut rng = crate::seeds::rng(seed, crate::seeds::Purpose::Init, &[]);
    for layer in &mut model.layers {
        let gates = [
            Some(&mut layer.input_gate),
            layer.forget_gate.as_mut(),
            Some(&mut layer.output_gate),
            Some(&mut layer.cell_gate),
        ];
        for gate in gates.into_iter().flatten() {
            for linear in [&mut gate.input_transform, &mut gate.hidden_transform] {
                let [fan_in, fan_out] = linear.weight.dims();
                let std = (2.0 / (fan_in + fan_out) as f64).sqrt();
                fill_linear(linear, Distribution::Normal(0.0, std), &mut rng);
            }
        }
    }
    let linears = [
        Some(&mut model.head),
        model.skip.as_mut(),
        model.fir.as_mut(),
    ];
    for linear in linears.into_iter().flatten() {
        let [fan_in, _] = linear.weight.dims();
        let a = 1.0 / (fan_in as f64).sqrt();
        fill_linear(linear, Distribution::Uniform(-a, a), &mut rng);
    }
}

/// A linear layer's weight, then its bias, drawn from `distribution`.
fn fill_linear(layer: &mut Linear, distribution: Distribution, rng: &mut rand_chacha::ChaCha8Rng) {
    let [n_in, n_out] = layer.weight.dims();
    let w = TensorData::random::<f32, _, _>([n_in, n_out], distribution, rng);
    layer.weight = layer
        .weight
        .clone()
        .map(|t| Tensor::from_data(w, &t.device()).set_require_grad(t.is_require_grad()));
    if let Some(bias) = layer.bias.take() {
        let b = TensorData::random::<f32, _, _>([n_out], distribution, rng);
        layer.bias = Some(
            bias.map(|t| Tensor::from_data(b, &t.device()).set_require_grad(t.is_require_grad())),
        );
    }
}

/// Gives a module's parameters the ids 0, 1, 2, … in traversal order.
struct NumberParams(u64);

impl burn::module::ModuleMapper for NumberParams {
    fn map_float<const D: usize>(
        &mut self,
        mut param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        param.id = burn::module::ParamId::from(self.0);
        self.0 += 1;
        param
    }
}

/// The estimator module.
#[derive(Module, Debug)]
pub struct LstmEstimator {
    pub layers: Vec<Lstm>,
    pub dropout: Dropout,
    pub head: Linear,
    /// The linear skip path (`model.linear_skip`), input channels → outputs.
    pub skip: Option<Linear>,
    /// The FIR read-out (`model.fir`), features → outputs; held fixed in training.
    pub fir: Option<Linear>,
    /// The FIR read-out's feature layout (from the config; not saved in the weights).
    #[module(skip)]
    pub fir_layout: Option<fir::FirLayout>,
    /// The LSTM implementation (not a parameter; not saved in the weights).
    #[module(skip)]
    pub kernel: LstmKernel,
    /// Where dropout's masks come from in training (not saved in the weights): this
    /// model's own generator, reseeded by the training loop each epoch.
    #[module(skip)]
    pub dropout_rng: DropoutRng,
}

/// The generator of an estimator's dropout masks: one per model (its copies share it), no
/// process-wide state, so two trainings in one process do not draw from each other's
/// stream. Training reseeds it each epoch with the epoch's
/// [`Purpose::Dropout`](crate::seeds::Purpose) stream; each mask's seed is two uniform f32
/// drawn as burn's device RNG draws them.
#[derive(Debug, Clone)]
pub struct DropoutRng(std::sync::Arc<std::sync::Mutex<rand_chacha::ChaCha8Rng>>);

impl Default for DropoutRng {
    fn default() -> Self {
        DropoutRng(std::sync::Arc::new(std::sync::Mutex::new(
            crate::seeds::rng(0, crate::seeds::Purpose::Dropout, &[]),
        )))
    }
}

impl DropoutRng {
    /// Continue from `rng` (every copy of the model shares the change).
    pub fn reseed(&self, rng: rand_chacha::ChaCha8Rng) {
        if let Ok(mut current) = self.0.lock() {
            *current = rng;
        }
    }

    /// The next mask's seed: two uniform f32 in [0, 1) (as `Tensor::random` draws them), bits
    /// side by side.
    fn next_seed(&self) -> u64 {
        let mut rng = match self.0.lock() {
            Ok(rng) => rng,
            Err(poisoned) => poisoned.into_inner(),
        };
        let draw = TensorData::random::<f32, _, _>([2], Distribution::Uniform(0.0, 1.0), &mut *rng);
        let halves: Vec<f32> = draw.try_to_vec::<f32>().expect("f32 draws");
        (u64::from(halves[0].to_bits()) << 32) | u64::from(halves[1].to_bits())
    }
}

impl LstmEstimator {
    /// Give a noise-adaptive read-out (`model.fir.noise`) the case-1 noise variance of each
    /// raw input from the normalisation it was trained with (`noise_reference`, each input's
    /// unit², over its std²). Nothing to do without one; an error when the normalisation
    /// has no reference for every input.
    pub fn set_noise_reference(
        &mut self,
        normalization: &crate::dataset::store::Normalization,
    ) -> crate::Result<()> {
        let Some(layout) = self.fir_layout.as_mut().filter(|l| l.adaptive()) else {
            return Ok(());
        };
        let n = layout.inputs;
        let reference = &normalization.noise_reference;
        if reference.len() != n || normalization.input_std.len() < n {
            return Err(crate::Error::Invalid(format!(
                "model.fir.noise: the normalisation has a case-1 noise variance for {} of the {n} inputs (noise_reference)",
                reference.len()
            )));
        }
        layout.reference = (0..n)
            .map(|c| reference[c] / (normalization.input_std[c] * normalization.input_std[c]))
            .collect();
        let table = &normalization.noise_criterion;
        if !table.is_empty()
            && crate::model::noise_level::Criterion::new(&layout.levels, n, table).is_none()
        {
            return Err(crate::Error::Invalid(format!(
                "model.fir.noise: noise_criterion holds {} values, not {} finite ones (one signal floor per input, then {} per pair of adjacent noise levels)",
                table.len(),
                crate::model::noise_level::criterion_len(layout.levels.len(), n),
                crate::model::noise_level::criterion_stride(n)
            )));
        }
        layout.criterion = table.clone();
        Ok(())
    }
}

/// The carried state of streaming inference: one (cell, hidden) pair per layer.
#[derive(Debug, Clone)]
pub struct StreamState {
    pub layers: Vec<LstmState<2>>,
}

/// A layer's gate controllers in PyTorch's (and the fused kernel's) order i, f, g, o.
fn gates_ifgo(layer: &Lstm) -> [&burn::nn::GateController; 4] {
    let forget = layer
        .forget_gate
        .as_ref()
        .expect("roadsense LSTMs have a forget gate");
    [
        &layer.input_gate,
        forget,
        &layer.cell_gate,
        &layer.output_gate,
    ]
}

/// A tensor's values as `f32`, row-major.
pub(crate) fn f32_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

/// One layer's weights packed as the fused kernel takes them: `w_ih` [in, 4H], `w_hh`
/// [H, 4H] and the summed biases [4H], gates i, f, g, o (built from the module's own
/// parameters, so gradients flow back to them).
fn packed_weights(layer: &Lstm) -> (Tensor<2>, Tensor<2>, Tensor<1>) {
    let gates = gates_ifgo(layer);
    let bias = |l: &Linear| l.bias.as_ref().expect("LSTM gates have biases").val();
    let w_ih = Tensor::cat(
        gates
            .iter()
            .map(|g| g.input_transform.weight.val())
            .collect(),
        1,
    );
    let w_hh = Tensor::cat(
        gates
            .iter()
            .map(|g| g.hidden_transform.weight.val())
            .collect(),
        1,
    );
    let b = Tensor::cat(
        gates
            .iter()
            .map(|g| bias(&g.input_transform) + bias(&g.hidden_transform))
            .collect(),
        0,
    );
    (w_ih, w_hh, b)
}

impl LstmEstimator {
    /// Dropout as burn's `Dropout` does it (active only on an autodiff device, in training;
    /// kept values scaled by 1/(1 − p)), with the mask drawn by ChaCha8 from a seed taken
    /// from the model's own [`DropoutRng`] — so training stays seeded and resumable — and
    /// applied in one multiplication. burn's Bernoulli sampling was 10 % of a fused training
    /// step.
    fn drop<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let p = self.dropout.prob;
        let device = x.device();
        if p == 0.0 || !device.is_autodiff() || !self.dropout.training.is_enabled() {
            return x;
        }
        let seed = self.dropout_rng.next_seed();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let keep = 1.0 - p;
        // P(u32 < threshold) = keep.
        let threshold = (keep * 4_294_967_296.0).min(4_294_967_295.0) as u32;
        let scale = (1.0 / keep) as f32;
        let shape = x.shape();
        let mask: Vec<f32> = (0..shape.num_elements())
            .map(|_| {
                if rng.next_u32() < threshold {
                    scale
                } else {
                    0.0
                }
            })
            .collect();
        x * Tensor::from_data(TensorData::new(mask, shape), &device)
    }

    /// One LSTM layer over `[batch, time, in]` with the configured implementation.
    fn layer_forward(
        &self,
        layer: &Lstm,
        x: Tensor<3>,
        state: Option<LstmState<2>>,
    ) -> (Tensor<3>, LstmState<2>) {
        match self.kernel {
            LstmKernel::Burn => layer.forward(x, state),
            LstmKernel::Fused => {
                let (w_ih, w_hh, bias) = packed_weights(layer);
                let batch = x.dims()[0];
                let hidden = w_hh.dims()[0];
                let (c0, h0) = match state {
                    Some(s) => (s.cell, s.hidden),
                    None => {
                        let zeros = Tensor::zeros([batch, hidden], &x.device());
                        (zeros.clone(), zeros)
                    }
                };
                let (out, h, c) = fused::fused_lstm(x, w_ih, w_hh, bias, h0, c0);
                (out, LstmState::new(c, h))
            }
        }
    }

    /// One LSTM layer over `[batch, time, in]` from a zero state, its final hidden state
    /// `[batch, hidden]` only (a window model's top layer: the fused kernel then neither
    /// returns the output sequence nor back-propagates its zeros).
    fn layer_last(&self, layer: &Lstm, x: Tensor<3>) -> Tensor<2> {
        let [batch, time, _] = x.dims();
        match self.kernel {
            LstmKernel::Burn => {
                let (out, _) = layer.forward(x, None);
                let hidden = out.dims()[2];
                out.slice([0..batch, time - 1..time, 0..hidden])
                    .reshape([batch, hidden])
            }
            LstmKernel::Fused => {
                let (w_ih, w_hh, bias) = packed_weights(layer);
                let zeros = Tensor::zeros([batch, w_hh.dims()[0]], &x.device());
                fused::fused_lstm_last(x, w_ih, w_hh, bias, zeros.clone(), zeros).0
            }
        }
    }

    /// The top layer's final hidden state by the fused kernel through all layers a step at
    /// a time ([`fused::kernel::forward_stack_last`]: no layer's output sequence stored), on a
    /// device without autodiff, where no dropout applies — bitwise the layers one after the
    /// other. `None` elsewhere (training, burn's `Lstm`).
    fn stack_last(&self, x: &Tensor<3>) -> Option<Tensor<2>> {
        let device = x.device();
        if self.kernel != LstmKernel::Fused || device.is_autodiff() {
            return None;
        }
        let [batch, time, input] = x.dims();
        let weights: Vec<(Vec<f32>, Vec<f32>, Vec<f32>, usize)> = self
            .layers
            .iter()
            .map(|layer| {
                let (w_ih, w_hh, bias) = packed_weights(layer);
                let hidden = w_hh.dims()[0];
                (f32_values(w_ih), f32_values(w_hh), f32_values(bias), hidden)
            })
            .collect();
        let stack = fused::kernel::Stack {
            batch,
            time,
            input,
            layers: weights
                .iter()
                .map(|(w_ih, w_hh, bias, hidden)| {
                    (fused::kernel::Weights { w_ih, w_hh, bias }, *hidden)
                })
                .collect(),
        };
        let top = stack.layers.last()?.1;
        let out = fused::kernel::forward_stack_last(&f32_values(x.clone()), &stack);
        Some(Tensor::from_data(
            TensorData::new(out, [batch, top]),
            &device,
        ))
    }

    /// Window mode: inputs `[batch, time, inputs]` → outputs at the last step `[batch, outputs]`.
    /// A model with a FIR read-out needs [`LstmEstimator::forward_with`].
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        self.forward_with(x, None)
    }

    /// Window mode with the FIR read-out's history features `[batch, width]` (see [`fir`]:
    /// the extra features, then with more than one read-out the selector of the last sample:
    /// its one-hot start-up band, blended over the noise levels; the LSTM channels of the last step are taken from `x`). The read-out is held
    /// fixed: no gradient reaches its weights.
    pub fn forward_with(&self, x: Tensor<3>, fir_extra: Option<Tensor<2>>) -> Tensor<2> {
        let [batch, time, inputs] = x.dims();
        let fir = self
            .fir
            .as_ref()
            .zip(self.fir_layout.as_ref())
            .map(|(f, layout)| {
                let extra =
                    fir_extra.expect("a model with a FIR read-out needs its history features");
                let last = x
                    .clone()
                    .slice([0..batch, time - 1..time, 0..inputs])
                    .reshape([batch, inputs]);
                let readouts = layout.readouts();
                if readouts == 1 {
                    return fixed_linear(f, Tensor::cat(vec![last, extra], 1));
                }
                let e = layout.extra();
                let selector = extra.clone().slice([0..batch, e..e + readouts]);
                let all =
                    fixed_linear(f, Tensor::cat(vec![last, extra.slice([0..batch, 0..e])], 1));
                let outputs = all.dims()[1] / readouts;
                (all.reshape([batch, readouts, outputs]) * selector.reshape([batch, readouts, 1]))
                    .sum_dim(1)
                    .reshape([batch, outputs])
            });
        let skip = self.skip.as_ref().map(|s| {
            s.forward(
                x.clone()
                    .slice([0..batch, time - 1..time, 0..inputs])
                    .reshape([batch, inputs]),
            )
        });
        let last = match self.stack_last(&x) {
            Some(last) => last,
            None => {
                let (top, below) = self
                    .layers
                    .split_last()
                    .expect("a model has at least one LSTM layer");
                let mut h = x;
                for layer in below {
                    let (out, _) = self.layer_forward(layer, h, None);
                    h = self.drop(out);
                }
                self.layer_last(top, h)
            }
        };
        let y = self.head.forward(self.drop(last));
        let y = match skip {
            Some(s) => y + s,
            None => y,
        };
        match fir {
            Some(f) => y + f,
            None => y,
        }
    }

    /// Sequence mode: the outputs at every step `[batch, time, outputs]` (for sequence training).
    pub fn forward_sequence(
        &self,
        x: Tensor<3>,
        state: Option<StreamState>,
    ) -> (Tensor<3>, StreamState) {
        assert!(
            self.fir.is_none(),
            "sequence mode does not run the FIR read-out (refused at config validation; streaming uses StreamingLstm)"
        );
        let skip = self.skip.as_ref().map(|s| s.forward(x.clone()));
        let mut h = x;
        let mut states = Vec::with_capacity(self.layers.len());
        let mut incoming = state.map(|s| s.layers.into_iter());
        for (i, layer) in self.layers.iter().enumerate() {
            let init = incoming.as_mut().and_then(|it| it.next());
            let (out, st) = self.layer_forward(layer, h, init);
            states.push(st);
            h = if i + 1 < self.layers.len() {
                self.drop(out)
            } else {
                out
            };
        }
        let y = self.head.forward(self.drop(h));
        let y = match skip {
            Some(s) => y + s,
            None => y,
        };
        (y, StreamState { layers: states })
    }

    /// Streaming mode: one sample per batch element `[batch, inputs]` → `[batch, outputs]`,
    /// state carried from the previous call (None at the start).
    pub fn step(&self, x: Tensor<2>, state: Option<StreamState>) -> (Tensor<2>, StreamState) {
        let [batch, inputs] = x.dims();
        let (y, st) = self.forward_sequence(x.reshape([batch, 1, inputs]), state);
        let outputs = y.dims()[2];
        (y.reshape([batch, outputs]), st)
    }
}

/// A named weight tensor in PyTorch's layout (row-major data).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedWeight {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

fn matrix_of(linear: &Linear) -> (Vec<f32>, usize, usize) {
    let w = linear.weight.val();
    let [rows, cols] = w.dims();
    (f32_values(w), rows, cols)
}

fn bias_of(linear: &Linear, n: usize) -> Vec<f32> {
    match &linear.bias {
        Some(b) => f32_values(b.val()),
        None => vec![0.0; n],
    }
}

/// A Linear's weight `[out, in]` (transposed from burn's `[in, out]`) and bias, as PyTorch names them.
fn linear_weights(name: &str, linear: &Linear) -> [NamedWeight; 2] {
    let (w, rows, cols) = matrix_of(linear);
    let mut t = Vec::with_capacity(w.len());
    for c in 0..cols {
        for r in 0..rows {
            t.push(w[r * cols + c]);
        }
    }
    [
        NamedWeight {
            name: format!("{name}.weight"),
            shape: vec![cols, rows],
            data: t,
        },
        NamedWeight {
            name: format!("{name}.bias"),
            shape: vec![cols],
            data: bias_of(linear, cols),
        },
    ]
}

impl LstmEstimator {
    /// The weights in PyTorch's `nn.LSTM` + `nn.Linear` layout: `weight_ih_l{k}` [4H, in],
    /// `weight_hh_l{k}` [4H, H], `bias_ih_l{k}`, `bias_hh_l{k}` [4H] with gates in the order
    /// i, f, g, o; then `head.weight` [outputs, H] and `head.bias`. (burn stores Linear
    /// weights as [in, out]; they are transposed here.)
    pub fn pytorch_weights(&self) -> Vec<NamedWeight> {
        let mut out = Vec::new();
        for (k, layer) in self.layers.iter().enumerate() {
            let gates = gates_ifgo(layer);
            for (kind, pick) in [("ih", 0usize), ("hh", 1usize)] {
                let mut weight = Vec::new();
                let mut bias = Vec::new();
                let mut dims = (0, 0);
                for g in gates {
                    let lin = if pick == 0 {
                        &g.input_transform
                    } else {
                        &g.hidden_transform
                    };
                    let (w, rows, cols) = matrix_of(lin);
                    dims = (rows, cols);
                    // [in, H] row-major → [H, in]
                    for c in 0..cols {
                        for r in 0..rows {
                            weight.push(w[r * cols + c]);
                        }
                    }
                    bias.extend(bias_of(lin, cols));
                }
                let (input, hidden) = dims;
                out.push(NamedWeight {
                    name: format!("weight_{kind}_l{k}"),
                    shape: vec![4 * hidden, input],
                    data: weight,
                });
                out.push(NamedWeight {
                    name: format!("bias_{kind}_l{k}"),
                    shape: vec![4 * hidden],
                    data: bias,
                });
            }
        }
        out.extend(linear_weights("head", &self.head));
        if let Some(skip) = &self.skip {
            out.extend(linear_weights("skip", skip));
        }
        if let Some(fir) = &self.fir {
            out.extend(linear_weights("fir", fir));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dropout: on an autodiff device about p of the values are zeroed and the rest scaled
    /// by 1/(1 − p) (the expectation is kept); the same seed gives the same mask; off
    /// without autodiff.
    #[test]
    fn dropout_zeroes_p_and_scales_the_rest() {
        let config = ModelConfig {
            inputs: 5,
            layers: 1,
            hidden: 4,
            dropout: 0.2,
            outputs: 8,
            kernel: LstmKernel::Fused,
            memory: Default::default(),
            linear_skip: false,
            fir: None,
        };
        let device = Device::flex().autodiff();
        let model = config.init(&device);
        model
            .dropout_rng
            .reseed(crate::seeds::rng(3, crate::seeds::Purpose::Dropout, &[]));
        let ones = || Tensor::<2>::ones([200, 500], &device);
        let a = f32_values(model.drop(ones()));
        let zeros = a.iter().filter(|v| **v == 0.0).count() as f64 / a.len() as f64;
        assert!((zeros - 0.2).abs() < 0.005, "zero fraction {zeros}");
        assert!(a.iter().all(|v| *v == 0.0 || (*v - 1.25).abs() < 1e-6));
        let model = config.init(&device);
        model
            .dropout_rng
            .reseed(crate::seeds::rng(3, crate::seeds::Purpose::Dropout, &[]));
        assert_eq!(a, f32_values(model.drop(ones())));
        let plain = Device::flex();
        let valid = config.init(&plain);
        assert!(
            f32_values(valid.drop(Tensor::<2>::ones([3, 4], &plain)))
                .iter()
                .all(|v| *v == 1.0)
        );
    }
}
