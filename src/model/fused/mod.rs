#![allow(deprecated)] // burn 0.22 deprecates ndarray, which stays a selectable backend here
//! A fused LSTM layer for burn: one backend operation for a whole sequence, with its own
//! hand-written backward pass, in place of burn's built-in `Lstm` (eight small matrix
//! products and a dozen element-wise autodiff nodes per time step).
//!
//! The operation is a burn backend extension ([`FusedLstmBackend`]): implemented for the
//! Flex and ndarray CPU backends by [`kernel`], and for `Autodiff<B, C>` by registering
//! [`kernel::backward`] as the backward step. [`fused_lstm`] is the tensor-level entry
//! point used by the estimator; the weights are those of burn's `Lstm` (packed per call),
//! so checkpoints and the PyTorch export are the same for both implementations.

pub mod kernel;
pub mod math;

use std::sync::Arc;

use burn::Tensor;
use burn::backend::autodiff::{
    Autodiff,
    checkpoint::{base::Checkpointer, strategy::CheckpointStrategy},
    grads::Gradients,
    ops::{Backward, Ops, OpsKind},
};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, TensorMetadata, backend_extension};
use burn::tensor::{Shape, TensorData};

/// The fused LSTM as a backend operation. (ndarray is deprecated in burn 0.22 but still a
/// selectable backend here, as CONVENTIONS.md asks.)
#[allow(deprecated)]
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait FusedLstmBackend: Backend {
    /// One LSTM layer over whole sequences. `x` [batch, time, input], `w_ih`
    /// [input, 4·hidden], `w_hh` [hidden, 4·hidden], `bias` [4·hidden] (gates i, f, g, o),
    /// `h0`, `c0` [batch, hidden]. Returns `[batch, time + 1, hidden]`: the hidden state at
    /// each step, then the final cell state.
    fn fused_lstm(
        x: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// The same layer when only its final state is wanted (a window model's top layer):
    /// returns `[batch, 2, hidden]`, the final hidden state then the final cell state — no
    /// output sequence to copy out, slice and back-propagate zeros through.
    fn fused_lstm_last(
        x: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// What a call returns: every step's hidden state then the final cell
/// (`[batch, time + 1, hidden]`), or the final hidden and cell states (`[batch, 2, hidden]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Returns {
    Every,
    Last,
}

impl Returns {
    fn steps(self, dims: kernel::Dims) -> usize {
        match self {
            Returns::Every => dims.time,
            Returns::Last => 1,
        }
    }
}

fn to_vec<B: Backend>(t: FloatTensor<B>) -> Vec<f32> {
    let data = burn::tensor::read_sync(B::float_into_data(t))
        .expect("fused lstm: reading a CPU tensor cannot fail");
    data.convert::<f32>()
        .try_into_vec::<f32>()
        .expect("fused lstm: f32 data")
}

fn from_vec<B: Backend>(
    data: Vec<f32>,
    shape: Vec<usize>,
    like: &FloatTensor<B>,
) -> FloatTensor<B> {
    B::float_from_data(TensorData::new(data, Shape::from(shape)), &like.device())
}

struct Inputs {
    dims: kernel::Dims,
    x: Vec<f32>,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    h0: Vec<f32>,
    c0: Vec<f32>,
}

fn read_inputs<B: Backend>(
    x: FloatTensor<B>,
    w_ih: FloatTensor<B>,
    w_hh: FloatTensor<B>,
    bias: FloatTensor<B>,
    h0: FloatTensor<B>,
    c0: FloatTensor<B>,
) -> Inputs {
    let xs = x.shape();
    let hs = w_hh.shape();
    let dims = kernel::Dims {
        batch: xs[0],
        time: xs[1],
        input: xs[2],
        hidden: hs[0],
    };
    Inputs {
        dims,
        x: to_vec::<B>(x),
        w_ih: to_vec::<B>(w_ih),
        w_hh: to_vec::<B>(w_hh),
        bias: to_vec::<B>(bias),
        h0: to_vec::<B>(h0),
        c0: to_vec::<B>(c0),
    }
}

impl Inputs {
    fn weights(&self) -> kernel::Weights<'_> {
        kernel::Weights {
            w_ih: &self.w_ih,
            w_hh: &self.w_hh,
            bias: &self.bias,
        }
    }
}

/// Pack the forward outputs as `[batch, steps + 1, hidden]`: the hidden state of every step
/// (or of the last), then the final cell state.
fn pack(dims: kernel::Dims, f: kernel::Forward, returns: Returns) -> Vec<f32> {
    let kernel::Dims {
        batch,
        time,
        hidden,
        ..
    } = dims;
    let steps = returns.steps(dims);
    let mut packed = Vec::with_capacity(batch * (steps + 1) * hidden);
    for b in 0..batch {
        packed
            .extend_from_slice(&f.out[(b * time + time - steps) * hidden..(b + 1) * time * hidden]);
        packed.extend_from_slice(&f.cell[b * hidden..(b + 1) * hidden]);
    }
    packed
}

fn packed_shape(dims: kernel::Dims, returns: Returns) -> Vec<usize> {
    vec![dims.batch, returns.steps(dims) + 1, dims.hidden]
}

fn forward_cpu<B: Backend>(
    x: FloatTensor<B>,
    w_ih: FloatTensor<B>,
    w_hh: FloatTensor<B>,
    bias: FloatTensor<B>,
    h0: FloatTensor<B>,
    c0: FloatTensor<B>,
    returns: Returns,
) -> FloatTensor<B> {
    let like = x.clone();
    let inputs = read_inputs::<B>(x, w_ih, w_hh, bias, h0, c0);
    let dims = inputs.dims;
    let f = kernel::forward_inference(dims, &inputs.x, inputs.weights(), &inputs.h0, &inputs.c0);
    from_vec::<B>(pack(dims, f, returns), packed_shape(dims, returns), &like)
}

/// The operation on a CPU backend: the kernel's inference pass (no autodiff, no cache).
macro_rules! cpu_backend {
    ($backend:ty) => {
        #[allow(deprecated)]
        impl FusedLstmBackend for $backend {
            fn fused_lstm(
                x: FloatTensor<Self>,
                w_ih: FloatTensor<Self>,
                w_hh: FloatTensor<Self>,
                bias: FloatTensor<Self>,
                h0: FloatTensor<Self>,
                c0: FloatTensor<Self>,
            ) -> FloatTensor<Self> {
                forward_cpu::<Self>(x, w_ih, w_hh, bias, h0, c0, Returns::Every)
            }

            fn fused_lstm_last(
                x: FloatTensor<Self>,
                w_ih: FloatTensor<Self>,
                w_hh: FloatTensor<Self>,
                bias: FloatTensor<Self>,
                h0: FloatTensor<Self>,
                c0: FloatTensor<Self>,
            ) -> FloatTensor<Self> {
                forward_cpu::<Self>(x, w_ih, w_hh, bias, h0, c0, Returns::Last)
            }
        }
    };
}

cpu_backend!(burn::backend::Flex);
cpu_backend!(burn::backend::NdArray);

/// The state the backward step keeps: the forward cache and the weights it used.
#[derive(Debug, Clone)]
struct Saved {
    cache: Arc<kernel::Cache>,
    w_ih: Arc<Vec<f32>>,
    w_hh: Arc<Vec<f32>>,
    bias: Arc<Vec<f32>>,
    dims: kernel::Dims,
    returns: Returns,
}

#[derive(Debug)]
struct FusedLstmStep;

impl<B: Backend> Backward<B, 6> for FusedLstmStep {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 6>, grads: &mut Gradients, _: &mut Checkpointer) {
        let packed = grads.consume::<B>(&ops.node);
        let like = packed.clone();
        let saved = ops.state;
        let kernel::Dims {
            batch,
            time,
            input,
            hidden,
        } = saved.dims;
        let packed = to_vec::<B>(packed);
        let steps = saved.returns.steps(saved.dims);
        let mut grad_out = Vec::with_capacity(batch * steps * hidden);
        let mut grad_cell = Vec::with_capacity(batch * hidden);
        for row in packed.chunks_exact((steps + 1) * hidden) {
            grad_out.extend_from_slice(&row[..steps * hidden]);
            grad_cell.extend_from_slice(&row[steps * hidden..]);
        }
        let grad_out = match saved.returns {
            Returns::Every => kernel::OutputGrad::Every(&grad_out),
            Returns::Last => kernel::OutputGrad::Last(&grad_out),
        };
        let [px, pih, phh, pb, ph0, pc0] = ops.parents;
        let w = kernel::Weights {
            w_ih: &saved.w_ih,
            w_hh: &saved.w_hh,
            bias: &saved.bias,
        };
        let g = kernel::backward(&saved.cache, w, grad_out, Some(&grad_cell), px.is_some());
        let g4 = 4 * hidden;
        macro_rules! put {
            ($node:expr, $data:expr, $shape:expr) => {
                if let Some(node) = $node {
                    grads.register::<B>(node.id, from_vec::<B>($data, $shape, &like));
                }
            };
        }
        if let Some(gx) = g.x {
            put!(px, gx, vec![batch, time, input]);
        }
        put!(pih, g.w_ih, vec![input, g4]);
        put!(phh, g.w_hh, vec![hidden, g4]);
        put!(pb, g.bias, vec![g4]);
        put!(ph0, g.h0, vec![batch, hidden]);
        put!(pc0, g.c0, vec![batch, hidden]);
    }
}

/// The autodiff operation: the forward pass with its cache, the backward step registered.
fn forward_autodiff<B: Backend, C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<B, C>>,
    w_ih: FloatTensor<Autodiff<B, C>>,
    w_hh: FloatTensor<Autodiff<B, C>>,
    bias: FloatTensor<Autodiff<B, C>>,
    h0: FloatTensor<Autodiff<B, C>>,
    c0: FloatTensor<Autodiff<B, C>>,
    returns: Returns,
) -> FloatTensor<Autodiff<B, C>> {
    let nodes = [
        x.node(),
        w_ih.node(),
        w_hh.node(),
        bias.node(),
        h0.node(),
        c0.node(),
    ];
    let like = x.primitive().clone();
    let inputs = read_inputs::<B>(
        x.into_primitive(),
        w_ih.into_primitive(),
        w_hh.into_primitive(),
        bias.into_primitive(),
        h0.into_primitive(),
        c0.into_primitive(),
    );
    let dims = inputs.dims;
    let shape = packed_shape(dims, returns);
    match FusedLstmStep.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (f, cache) =
                kernel::forward(dims, &inputs.x, inputs.weights(), &inputs.h0, &inputs.c0);
            let output = from_vec::<B>(pack(dims, f, returns), shape, &like);
            let saved = Saved {
                cache: Arc::new(cache),
                w_ih: Arc::new(inputs.w_ih),
                w_hh: Arc::new(inputs.w_hh),
                bias: Arc::new(inputs.bias),
                dims,
                returns,
            };
            prep.finish(saved, output)
        }
        OpsKind::UnTracked(prep) => {
            let f = kernel::forward_inference(
                dims,
                &inputs.x,
                inputs.weights(),
                &inputs.h0,
                &inputs.c0,
            );
            prep.finish(from_vec::<B>(pack(dims, f, returns), shape, &like))
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> FusedLstmBackend for Autodiff<B, C> {
    fn fused_lstm(
        x: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        forward_autodiff::<B, C>(x, w_ih, w_hh, bias, h0, c0, Returns::Every)
    }

    fn fused_lstm_last(
        x: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        forward_autodiff::<B, C>(x, w_ih, w_hh, bias, h0, c0, Returns::Last)
    }
}

/// One fused LSTM layer on burn tensors: returns (outputs `[batch, time, hidden]`,
/// final hidden `[batch, hidden]`, final cell `[batch, hidden]`). Differentiable on an
/// autodiff device.
pub fn fused_lstm(
    x: Tensor<3>,
    w_ih: Tensor<2>,
    w_hh: Tensor<2>,
    bias: Tensor<1>,
    h0: Tensor<2>,
    c0: Tensor<2>,
) -> (Tensor<3>, Tensor<2>, Tensor<2>) {
    let [batch, time, _] = x.dims();
    let hidden = w_hh.dims()[0];
    let packed: Tensor<3> = Tensor::from_dispatch(<Dispatch as FusedLstmBackend>::fused_lstm(
        x.into_dispatch(),
        w_ih.into_dispatch(),
        w_hh.into_dispatch(),
        bias.into_dispatch(),
        h0.into_dispatch(),
        c0.into_dispatch(),
    ));
    let out = packed.clone().slice([0..batch, 0..time, 0..hidden]);
    let cell = packed
        .slice([0..batch, time..time + 1, 0..hidden])
        .reshape([batch, hidden]);
    let last = out
        .clone()
        .slice([0..batch, time - 1..time, 0..hidden])
        .reshape([batch, hidden]);
    (out, last, cell)
}

/// One fused LSTM layer on burn tensors when only its final state is wanted: returns (final
/// hidden `[batch, hidden]`, final cell `[batch, hidden]`), the same values and gradients as
/// [`fused_lstm`]'s last two without its output sequence. Differentiable on an autodiff
/// device.
pub fn fused_lstm_last(
    x: Tensor<3>,
    w_ih: Tensor<2>,
    w_hh: Tensor<2>,
    bias: Tensor<1>,
    h0: Tensor<2>,
    c0: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let batch = x.dims()[0];
    let hidden = w_hh.dims()[0];
    let packed: Tensor<3> = Tensor::from_dispatch(<Dispatch as FusedLstmBackend>::fused_lstm_last(
        x.into_dispatch(),
        w_ih.into_dispatch(),
        w_hh.into_dispatch(),
        bias.into_dispatch(),
        h0.into_dispatch(),
        c0.into_dispatch(),
    ));
    let last = packed
        .clone()
        .slice([0..batch, 0..1, 0..hidden])
        .reshape([batch, hidden]);
    let cell = packed
        .slice([0..batch, 1..2, 0..hidden])
        .reshape([batch, hidden]);
    (last, cell)
}
