//! The fused LSTM layer on plain `f32` slices: forward over a whole sequence and its
//! hand-written backward pass (back-propagation through time over the stored gates).
//!
//! Layout: weights as burn stores them, `w_ih` [inputs, 4·hidden] and `w_hh`
//! [hidden, 4·hidden] row-major, one summed `bias` [4·hidden], gates in the order
//! i, f, g, o (PyTorch's `nn.LSTM` order). Sequences are batch-first `[batch, time, ·]`.
//!
//! The batch is split into a fixed number of chunks, run on the worker threads; each chunk runs its whole time
//! loop on its own (no synchronisation per step) in time-major buffers, so one time step
//! is a contiguous `[rows, ·]` block: the input projection of all steps is a single matrix
//! product, then each step is one `[hidden → 4·hidden]` product plus one pass of gate
//! arithmetic. Weight gradients are single products over all steps, summed over chunks in
//! chunk order (so results are bitwise repeatable on any thread count).

use super::math;
use rayon::prelude::*;

/// Sizes of one fused LSTM call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub batch: usize,
    pub time: usize,
    pub input: usize,
    pub hidden: usize,
}

impl Dims {
    fn gates(&self) -> usize {
        4 * self.hidden
    }
}

/// Borrowed layer weights (layout in the module docs).
#[derive(Debug, Clone, Copy)]
pub struct Weights<'a> {
    pub w_ih: &'a [f32],
    pub w_hh: &'a [f32],
    pub bias: &'a [f32],
}

/// What the forward pass keeps of one batch chunk for the backward pass (time-major).
#[derive(Debug, Clone)]
struct Chunk {
    start: usize,
    rows: usize,
    /// Inputs `[time][rows][input]`.
    x: Vec<f32>,
    /// Hidden states `[time + 1][rows][hidden]`, the initial state first.
    h: Vec<f32>,
    /// Cell states `[time + 1][rows][hidden]`, the initial state first.
    c: Vec<f32>,
    /// tanh of the cell states `[time][rows][hidden]` (steps 1..=time).
    tanh_c: Vec<f32>,
    /// Gate activations (after the nonlinearity) `[time][rows][4·hidden]`.
    gates: Vec<f32>,
}

/// The stored forward pass of one call.
#[derive(Debug, Clone)]
pub struct Cache {
    dims: Dims,
    chunks: Vec<Chunk>,
}

/// Outputs of the forward pass.
#[derive(Debug, Clone)]
pub struct Forward {
    /// Hidden state at every step `[batch, time, hidden]`.
    pub out: Vec<f32>,
    /// Final cell state `[batch, hidden]`.
    pub cell: Vec<f32>,
}

/// Gradients of one call.
#[derive(Debug, Clone)]
pub struct Gradients {
    /// `[batch, time, input]`, when asked for.
    pub x: Option<Vec<f32>>,
    pub w_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub bias: Vec<f32>,
    /// `[batch, hidden]`.
    pub h0: Vec<f32>,
    pub c0: Vec<f32>,
}

/// `c[m×n] = a[m×k] · b[k×n] + beta · c`, with row and column strides for `a` and `b`
/// (so transposed operands cost nothing) and `c` row-major with row stride `n`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        k == 0 || (m - 1) * rsa + (k - 1) * csa < a.len(),
        "gemm: a too short"
    );
    assert!(
        k == 0 || (k - 1) * rsb + (n - 1) * csb < b.len(),
        "gemm: b too short"
    );
    assert!(m * n <= c.len(), "gemm: c too short");
    // SAFETY: the asserts above keep every index the product touches inside the slices;
    // `c` is exclusively borrowed and does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Up to this many rows, the per-step recurrent product is a plain row-times-matrix loop
/// rather than a blocked matrix product (which packs `w_hh` on every call).
const SMALL_ROWS: usize = 4;

/// Chunks per batch: a constant, not the thread count, so the weight gradients (summed over
/// chunks in chunk order) are bitwise the same on any number of threads — a search trial or
/// a training run gives the same weights on a 2-core laptop and a 64-core node.
const CHUNKS: usize = 4;

/// Rows per chunk, never empty.
fn chunk_rows(batch: usize) -> usize {
    batch.div_ceil(CHUNKS).max(1)
}

/// Forward pass over whole sequences. `x` is `[batch, time, input]`, `h0`/`c0` are
/// `[batch, hidden]`. Returns the outputs and the cache for [`backward`].
pub fn forward(dims: Dims, x: &[f32], w: Weights, h0: &[f32], c0: &[f32]) -> (Forward, Cache) {
    let (f, chunks) = run_forward(dims, x, w, h0, c0, true);
    (f, Cache { dims, chunks })
}

/// Forward pass for inference: the same outputs as [`forward`], without storing the gates
/// for a backward pass (a step's buffers only, so a large batch stays in cache).
pub fn forward_inference(dims: Dims, x: &[f32], w: Weights, h0: &[f32], c0: &[f32]) -> Forward {
    run_forward(dims, x, w, h0, c0, false).0
}

fn run_forward(
    dims: Dims,
    x: &[f32],
    w: Weights,
    h0: &[f32],
    c0: &[f32],
    keep: bool,
) -> (Forward, Vec<Chunk>) {
    let Dims {
        batch,
        time,
        input,
        hidden,
    } = dims;
    assert_eq!(x.len(), batch * time * input, "fused lstm: input size");
    assert_eq!(w.w_ih.len(), input * 4 * hidden, "fused lstm: w_ih size");
    assert_eq!(w.w_hh.len(), hidden * 4 * hidden, "fused lstm: w_hh size");
    assert_eq!(w.bias.len(), 4 * hidden, "fused lstm: bias size");
    assert_eq!(h0.len(), batch * hidden, "fused lstm: h0 size");
    assert_eq!(c0.len(), batch * hidden, "fused lstm: c0 size");
    let per = chunk_rows(batch);
    // Packed once per call: for training `W_hh` (the input projection of all steps is one
    // product beforehand), for inference `[W_ih; W_hh]` stacked, so that a step is one
    // product of `[x_t | h_{t-1}]`.
    let packed = if keep {
        math::PackedMatrix::pack(hidden, 4 * hidden, w.w_hh, (4 * hidden, 1))
    } else {
        let stacked = [w.w_ih, w.w_hh].concat();
        math::PackedMatrix::pack(input + hidden, 4 * hidden, &stacked, (4 * hidden, 1))
    };
    let mut out = vec![0.0f32; batch * time * hidden];
    let mut cell = vec![0.0f32; batch * hidden];
    let chunks: Vec<Chunk> = if batch == 0 {
        Vec::new()
    } else {
        out.par_chunks_mut(per * time * hidden)
            .zip(cell.par_chunks_mut(per * hidden))
            .enumerate()
            .filter_map(|(k, (out, cell))| {
                let start = k * per;
                let rows = cell.len() / hidden.max(1);
                if !keep {
                    stream_chunk(dims, start, rows, x, w, &packed, h0, c0, out, cell);
                    return None;
                }
                let chunk = forward_chunk(dims, start, rows, x, w, &packed, h0, c0);
                // Back to batch-first.
                for t in 0..time {
                    for r in 0..rows {
                        let src = &chunk.h[((t + 1) * rows + r) * hidden..][..hidden];
                        out[(r * time + t) * hidden..][..hidden].copy_from_slice(src);
                    }
                }
                cell.copy_from_slice(&chunk.c[time * rows * hidden..]);
                Some(chunk)
            })
            .collect()
    };
    (Forward { out, cell }, chunks)
}

/// Inference for one chunk, step by step with one step's buffers, writing `out`
/// (`[rows, time, hidden]`) and the final `cell` (`[rows, hidden]`). Each step is one
/// product `[x_t | h_{t-1}] · [W_ih; W_hh]` (`w_stacked`, packed) and one pass of gate
/// arithmetic.
#[allow(clippy::too_many_arguments)]
fn stream_chunk(
    dims: Dims,
    start: usize,
    rows: usize,
    x: &[f32],
    w: Weights,
    w_stacked: &math::PackedMatrix,
    h0: &[f32],
    c0: &[f32],
    out: &mut [f32],
    cell: &mut [f32],
) {
    let Dims {
        time,
        input,
        hidden,
        ..
    } = dims;
    let g4 = dims.gates();
    let k = input + hidden;
    let block = rows * hidden;
    let mut xh = vec![0.0f32; rows * k];
    let mut g = vec![0.0f32; rows * g4];
    let mut h = h0[start * hidden..(start + rows) * hidden].to_vec();
    let mut c = c0[start * hidden..(start + rows) * hidden].to_vec();
    let (mut c_new, mut tanh_c) = (vec![0.0f32; block], vec![0.0f32; block]);
    for t in 0..time {
        for r in 0..rows {
            let row = &mut xh[r * k..(r + 1) * k];
            row[..input].copy_from_slice(&x[((start + r) * time + t) * input..][..input]);
            row[input..].copy_from_slice(&h[r * hidden..(r + 1) * hidden]);
        }
        math::matmul_packed(&xh, w_stacked, &mut g, false);
        math::cell_forward(&mut g, w.bias, &c, &mut c_new, &mut tanh_c, &mut h);
        std::mem::swap(&mut c, &mut c_new);
        for r in 0..rows {
            out[(r * time + t) * hidden..][..hidden]
                .copy_from_slice(&h[r * hidden..(r + 1) * hidden]);
        }
    }
    cell.copy_from_slice(&c);
}

/// A stack of layers for [`forward_stack_last`]: layer `l`'s input is layer `l − 1`'s hidden
/// state (the first layer's, the sequence `x`), each from a zero state.
pub struct Stack<'a> {
    pub batch: usize,
    pub time: usize,
    pub input: usize,
    /// Each layer's weights and hidden width, bottom first.
    pub layers: Vec<(Weights<'a>, usize)>,
}

/// Inference through a stack of layers, a step at a time through all of them: at step `t`
/// every layer in turn, the one below's new hidden state its input, so no layer's output
/// sequence is ever stored (a window model's batch at 2 × 128 would otherwise write out and
/// copy 61 MB per 1000 windows). Returns the top layer's final hidden state
/// `[batch, hidden_top]`. Each layer's step is [`stream_chunk`]'s arithmetic on the same rows,
/// so the result is bitwise that of the layers run one after the other with
/// [`forward_inference`].
pub fn forward_stack_last(x: &[f32], stack: &Stack) -> Vec<f32> {
    let Stack {
        batch,
        time,
        input,
        ref layers,
    } = *stack;
    assert!(!layers.is_empty(), "fused lstm stack: no layer");
    assert_eq!(
        x.len(),
        batch * time * input,
        "fused lstm stack: input size"
    );
    let mut width = input;
    let packed: Vec<math::PackedMatrix> = layers
        .iter()
        .map(|(w, hidden)| {
            let g4 = 4 * hidden;
            assert_eq!(w.w_ih.len(), width * g4, "fused lstm stack: w_ih size");
            assert_eq!(w.w_hh.len(), hidden * g4, "fused lstm stack: w_hh size");
            assert_eq!(w.bias.len(), g4, "fused lstm stack: bias size");
            let stacked = [w.w_ih, w.w_hh].concat();
            let p = math::PackedMatrix::pack(width + hidden, g4, &stacked, (g4, 1));
            width = *hidden;
            p
        })
        .collect();
    let top = layers[layers.len() - 1].1;
    let mut out = vec![0.0f32; batch * top];
    if batch == 0 {
        return out;
    }
    let per = chunk_rows(batch);
    out.par_chunks_mut(per * top)
        .enumerate()
        .for_each(|(k, out)| {
            let start = k * per;
            let rows = out.len() / top.max(1);
            stack_chunk(x, stack, &packed, start, rows, out);
        });
    out
}

/// [`forward_stack_last`] for the rows `start..start + rows`, into `out` (`[rows, hidden_top]`).
fn stack_chunk(
    x: &[f32],
    stack: &Stack,
    packed: &[math::PackedMatrix],
    start: usize,
    rows: usize,
    out: &mut [f32],
) {
    struct Layer {
        k: usize,
        hidden: usize,
        xh: Vec<f32>,
        g: Vec<f32>,
        h: Vec<f32>,
        c: Vec<f32>,
        c_new: Vec<f32>,
        tanh_c: Vec<f32>,
    }
    let mut below = stack.input;
    let mut state: Vec<Layer> = stack
        .layers
        .iter()
        .map(|&(_, hidden)| {
            let k = below + hidden;
            below = hidden;
            Layer {
                k,
                hidden,
                xh: vec![0.0; rows * k],
                g: vec![0.0; rows * 4 * hidden],
                h: vec![0.0; rows * hidden],
                c: vec![0.0; rows * hidden],
                c_new: vec![0.0; rows * hidden],
                tanh_c: vec![0.0; rows * hidden],
            }
        })
        .collect();
    let (time, input) = (stack.time, stack.input);
    for t in 0..time {
        for l in 0..state.len() {
            let (done, rest) = state.split_at_mut(l);
            let layer = &mut rest[0];
            let (k, hidden) = (layer.k, layer.hidden);
            let width = k - hidden;
            for r in 0..rows {
                let row = &mut layer.xh[r * k..(r + 1) * k];
                match done.last() {
                    None => row[..width]
                        .copy_from_slice(&x[((start + r) * time + t) * input..][..input]),
                    Some(prev) => row[..width].copy_from_slice(&prev.h[r * width..(r + 1) * width]),
                }
                row[width..].copy_from_slice(&layer.h[r * hidden..(r + 1) * hidden]);
            }
            math::matmul_packed(&layer.xh, &packed[l], &mut layer.g, false);
            math::cell_forward(
                &mut layer.g,
                stack.layers[l].0.bias,
                &layer.c,
                &mut layer.c_new,
                &mut layer.tanh_c,
                &mut layer.h,
            );
            std::mem::swap(&mut layer.c, &mut layer.c_new);
        }
    }
    out.copy_from_slice(&state[state.len() - 1].h);
}

#[allow(clippy::too_many_arguments)]
fn forward_chunk(
    dims: Dims,
    start: usize,
    rows: usize,
    x: &[f32],
    w: Weights,
    w_hh_packed: &math::PackedMatrix,
    h0: &[f32],
    c0: &[f32],
) -> Chunk {
    let Dims {
        time,
        input,
        hidden,
        ..
    } = dims;
    let g4 = dims.gates();
    let mut xt = vec![0.0f32; time * rows * input];
    for r in 0..rows {
        for t in 0..time {
            let src = &x[((start + r) * time + t) * input..][..input];
            xt[(t * rows + r) * input..][..input].copy_from_slice(src);
        }
    }
    let mut h = vec![0.0f32; (time + 1) * rows * hidden];
    let mut c = vec![0.0f32; (time + 1) * rows * hidden];
    h[..rows * hidden].copy_from_slice(&h0[start * hidden..(start + rows) * hidden]);
    c[..rows * hidden].copy_from_slice(&c0[start * hidden..(start + rows) * hidden]);
    // The input projection of every step at once.
    let mut tanh_c = vec![0.0f32; time * rows * hidden];
    let mut gates = vec![0.0f32; time * rows * g4];
    gemm(
        time * rows,
        input,
        g4,
        &xt,
        (input, 1),
        w.w_ih,
        (g4, 1),
        0.0,
        &mut gates,
    );
    let block = rows * hidden;
    for t in 0..time {
        let g = &mut gates[t * rows * g4..(t + 1) * rows * g4];
        let (h_done, h_next) = h.split_at_mut((t + 1) * block);
        let h_prev = &h_done[t * block..];
        if rows <= SMALL_ROWS {
            math::matmul_acc(hidden, h_prev, w.w_hh, g);
        } else {
            math::matmul_packed(h_prev, w_hh_packed, g, true);
        }
        let (c_done, c_next) = c.split_at_mut((t + 1) * block);
        math::cell_forward(
            g,
            w.bias,
            &c_done[t * block..],
            &mut c_next[..block],
            &mut tanh_c[t * block..(t + 1) * block],
            &mut h_next[..block],
        );
    }
    Chunk {
        start,
        rows,
        x: xt,
        h,
        c,
        tanh_c,
        gates,
    }
}

/// The gradient of the loss with respect to the layer's hidden states.
#[derive(Debug, Clone, Copy)]
pub enum OutputGrad<'a> {
    /// At every step, `[batch, time, hidden]`.
    Every(&'a [f32]),
    /// At the last step only, `[batch, hidden]` (a window model's top layer): the same
    /// result as `Every` with zeros before the last step, without reading them.
    Last(&'a [f32]),
}

impl OutputGrad<'_> {
    fn len(&self) -> usize {
        match self {
            OutputGrad::Every(g) | OutputGrad::Last(g) => g.len(),
        }
    }

    /// Add the gradient of step `t` of row `row` to `dh`.
    fn add_to(&self, dh: &mut [f32], row: usize, t: usize, dims: Dims) {
        let hidden = dims.hidden;
        let src = match *self {
            OutputGrad::Every(g) => &g[(row * dims.time + t) * hidden..][..hidden],
            OutputGrad::Last(g) if t + 1 == dims.time => &g[row * hidden..][..hidden],
            OutputGrad::Last(_) => return,
        };
        for (d, s) in dh.iter_mut().zip(src) {
            *d += s;
        }
    }
}

/// Backward pass. `grad_out` is the gradient of the loss with respect to the outputs (every
/// step's or the last step's), `grad_cell` (optional) with respect to the final cell state.
/// `want_x` asks for the input gradient (not needed for the first layer).
pub fn backward(
    cache: &Cache,
    w: Weights,
    grad_out: OutputGrad,
    grad_cell: Option<&[f32]>,
    want_x: bool,
) -> Gradients {
    let dims = cache.dims;
    let Dims {
        batch,
        time,
        input,
        hidden,
    } = dims;
    let g4 = dims.gates();
    let steps = match grad_out {
        OutputGrad::Every(_) => time,
        OutputGrad::Last(_) => 1,
    };
    assert_eq!(
        grad_out.len(),
        batch * steps * hidden,
        "fused lstm: grad size"
    );
    // W_hhᵀ [4·hidden × hidden], packed once for every step's dA_t · W_hhᵀ.
    let w_hh_t = math::PackedMatrix::pack(g4, hidden, w.w_hh, (1, g4));
    let parts: Vec<ChunkGrads> = cache
        .chunks
        .par_iter()
        .map(|chunk| backward_chunk(dims, chunk, w, &w_hh_t, grad_out, grad_cell, want_x))
        .collect();
    let mut grads = Gradients {
        x: want_x.then(|| vec![0.0f32; batch * time * input]),
        w_ih: vec![0.0; input * g4],
        w_hh: vec![0.0; hidden * g4],
        bias: vec![0.0; g4],
        h0: vec![0.0; batch * hidden],
        c0: vec![0.0; batch * hidden],
    };
    for (chunk, part) in cache.chunks.iter().zip(parts) {
        add(&mut grads.w_ih, &part.w_ih);
        add(&mut grads.w_hh, &part.w_hh);
        add(&mut grads.bias, &part.bias);
        let span = chunk.start * hidden..(chunk.start + chunk.rows) * hidden;
        grads.h0[span.clone()].copy_from_slice(&part.h0);
        grads.c0[span].copy_from_slice(&part.c0);
        if let (Some(gx), Some(px)) = (grads.x.as_mut(), part.x.as_ref()) {
            for r in 0..chunk.rows {
                for t in 0..time {
                    gx[((chunk.start + r) * time + t) * input..][..input]
                        .copy_from_slice(&px[(t * chunk.rows + r) * input..][..input]);
                }
            }
        }
    }
    grads
}

fn add(acc: &mut [f32], part: &[f32]) {
    for (a, p) in acc.iter_mut().zip(part) {
        *a += p;
    }
}

struct ChunkGrads {
    x: Option<Vec<f32>>,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    h0: Vec<f32>,
    c0: Vec<f32>,
}

fn backward_chunk(
    dims: Dims,
    chunk: &Chunk,
    w: Weights,
    w_hh_t: &math::PackedMatrix,
    grad_out: OutputGrad,
    grad_cell: Option<&[f32]>,
    want_x: bool,
) -> ChunkGrads {
    let Dims {
        time,
        input,
        hidden,
        ..
    } = dims;
    let g4 = dims.gates();
    let rows = chunk.rows;
    let start = chunk.start;
    let block = rows * hidden;
    let mut da = vec![0.0f32; time * rows * g4];
    let mut dh = vec![0.0f32; block];
    let mut dc = match grad_cell {
        Some(gc) => gc[start * hidden..(start + rows) * hidden].to_vec(),
        None => vec![0.0f32; block],
    };
    for t in (0..time).rev() {
        for r in 0..rows {
            grad_out.add_to(&mut dh[r * hidden..(r + 1) * hidden], start + r, t, dims);
        }
        let dat = &mut da[t * rows * g4..(t + 1) * rows * g4];
        math::cell_backward(
            hidden,
            &chunk.gates[t * rows * g4..(t + 1) * rows * g4],
            &chunk.c[t * block..(t + 1) * block],
            &chunk.tanh_c[t * block..(t + 1) * block],
            &dh,
            &mut dc,
            dat,
        );
        // dh_{t-1} = dA_t · W_hhᵀ
        math::matmul_packed(dat, w_hh_t, &mut dh, false);
    }
    let steps = time * rows;
    // Both weight gradients from one product [h_{t-1} | x_t]ᵀ · dA over all steps, so
    // matrixmultiply packs dA (the large operand) once, not once per weight.
    let kx = hidden + input;
    let mut hx = vec![0.0f32; steps * kx];
    for (s, row) in hx.chunks_exact_mut(kx).enumerate() {
        row[..hidden].copy_from_slice(&chunk.h[s * hidden..(s + 1) * hidden]);
        row[hidden..].copy_from_slice(&chunk.x[s * input..(s + 1) * input]);
    }
    let mut w_both = vec![0.0f32; kx * g4];
    gemm(kx, steps, g4, &hx, (1, kx), &da, (g4, 1), 0.0, &mut w_both);
    let w_ih = w_both.split_off(hidden * g4);
    let w_hh = w_both;
    let mut bias = vec![0.0f32; g4];
    for row in da.chunks_exact(g4) {
        add(&mut bias, row);
    }
    let x = want_x.then(|| {
        let mut dx = vec![0.0f32; steps * input];
        gemm(
            steps,
            g4,
            input,
            &da,
            (g4, 1),
            w.w_ih,
            (1, g4),
            0.0,
            &mut dx,
        );
        dx
    });
    ChunkGrads {
        x,
        w_ih,
        w_hh,
        bias,
        h0: dh,
        c0: dc,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-scale..scale)).collect()
    }

    /// A layer's inputs, weights and initial state drawn at random (in this order).
    struct Layer {
        x: Vec<f32>,
        w_ih: Vec<f32>,
        w_hh: Vec<f32>,
        bias: Vec<f32>,
        h0: Vec<f32>,
        c0: Vec<f32>,
    }

    impl Layer {
        fn random(rng: &mut ChaCha8Rng, dims: Dims, weight_scale: f32) -> Self {
            let g4 = 4 * dims.hidden;
            Layer {
                x: random(rng, dims.batch * dims.time * dims.input, 1.0),
                w_ih: random(rng, dims.input * g4, weight_scale),
                w_hh: random(rng, dims.hidden * g4, weight_scale),
                bias: random(rng, g4, 0.3),
                h0: random(rng, dims.batch * dims.hidden, 0.5),
                c0: random(rng, dims.batch * dims.hidden, 0.5),
            }
        }

        fn weights(&self) -> Weights<'_> {
            Weights {
                w_ih: &self.w_ih,
                w_hh: &self.w_hh,
                bias: &self.bias,
            }
        }
    }

    /// The stack a step at a time through all layers gives, to the bit, the top layer's last
    /// hidden state of the layers run one after the other from zero states (the window
    /// model's inference before it), for three layers of different widths and a batch that
    /// splits into uneven chunks and register blocks.
    #[test]
    fn the_stack_step_by_step_is_the_layers_one_after_the_other() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let (batch, time, input) = (37, 29, 5);
        let widths = [24usize, 16, 8];
        let mut below = input;
        let layers: Vec<Layer> = widths
            .iter()
            .map(|&hidden| {
                let dims = Dims {
                    batch,
                    time,
                    input: below,
                    hidden,
                };
                below = hidden;
                Layer::random(&mut rng, dims, 0.4)
            })
            .collect();
        let x = layers[0].x.clone();
        let mut h = x.clone();
        let mut width = input;
        for (layer, &hidden) in layers.iter().zip(&widths) {
            let dims = Dims {
                batch,
                time,
                input: width,
                hidden,
            };
            let zeros = vec![0.0f32; batch * hidden];
            h = forward_inference(dims, &h, layer.weights(), &zeros, &zeros).out;
            width = hidden;
        }
        let top = widths[2];
        let want: Vec<f32> = (0..batch)
            .flat_map(|b| h[(b * time + time - 1) * top..(b * time + time) * top].to_vec())
            .collect();
        let stack = Stack {
            batch,
            time,
            input,
            layers: layers
                .iter()
                .zip(&widths)
                .map(|(l, &w)| (l.weights(), w))
                .collect(),
        };
        let got = forward_stack_last(&x, &stack);
        assert_eq!(got.len(), batch * top);
        assert!(
            got.iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "the stack differs from the layers one after the other"
        );
        assert!(want.iter().any(|v| v.abs() > 1e-3), "a non-trivial output");
    }

    /// A scalar loss L = Σ a·out + Σ b·c_T with fixed random a, b, in f64 from the f32 kernel.
    fn loss(
        dims: Dims,
        x: &[f32],
        w: Weights,
        h0: &[f32],
        c0: &[f32],
        a: &[f32],
        b: &[f32],
    ) -> f64 {
        let (f, _) = forward(dims, x, w, h0, c0);
        let s1: f64 = f
            .out
            .iter()
            .zip(a)
            .map(|(o, a)| (*o as f64) * (*a as f64))
            .sum();
        let s2: f64 = f
            .cell
            .iter()
            .zip(b)
            .map(|(o, b)| (*o as f64) * (*b as f64))
            .sum();
        s1 + s2
    }

    /// The inference path (one step's buffers) against the training path (full cache).
    #[test]
    fn inference_path_matches_training_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (batch, time, input, hidden) in [(1, 9, 5, 8), (13, 20, 5, 16), (7, 4, 3, 5)] {
            let dims = Dims {
                batch,
                time,
                input,
                hidden,
            };
            let l = Layer::random(&mut rng, dims, 0.5);
            let (a, _) = forward(dims, &l.x, l.weights(), &l.h0, &l.c0);
            let b = forward_inference(dims, &l.x, l.weights(), &l.h0, &l.c0);
            for (u, v) in a.out.iter().chain(&a.cell).zip(b.out.iter().chain(&b.cell)) {
                assert!((u - v).abs() < 1e-5, "{u} vs {v}");
            }
        }
    }

    /// Central finite differences (an independent check of the hand-written backward pass).
    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let dims = Dims {
            batch: 3,
            time: 5,
            input: 2,
            hidden: 3,
        };
        let Layer {
            x,
            w_ih,
            w_hh,
            bias,
            h0,
            c0,
        } = Layer::random(&mut rng, dims, 0.6);
        let a = random(&mut rng, dims.batch * dims.time * dims.hidden, 1.0);
        let b = random(&mut rng, dims.batch * dims.hidden, 1.0);
        let w = Weights {
            w_ih: &w_ih,
            w_hh: &w_hh,
            bias: &bias,
        };
        let (_, cache) = forward(dims, &x, w, &h0, &c0);
        let g = backward(&cache, w, OutputGrad::Every(&a), Some(&b), true);
        let eps = 1e-2f32;
        let check = |name: &str, analytic: &[f32], perturb: &dyn Fn(usize, f32) -> f64| {
            for (k, &an) in analytic.iter().enumerate() {
                let num = (perturb(k, eps) - perturb(k, -eps)) / (2.0 * eps as f64);
                let err = (num - an as f64).abs();
                assert!(
                    err < 2e-3 * (1.0 + num.abs()),
                    "{name}[{k}]: analytic {an}, numeric {num}"
                );
            }
        };
        let bump = |v: &[f32], k: usize, e: f32| {
            let mut v = v.to_vec();
            v[k] += e;
            v
        };
        check("x", g.x.as_ref().unwrap(), &|k, e| {
            loss(dims, &bump(&x, k, e), w, &h0, &c0, &a, &b)
        });
        check("w_ih", &g.w_ih, &|k, e| {
            let wi = bump(&w_ih, k, e);
            let w = Weights { w_ih: &wi, ..w };
            loss(dims, &x, w, &h0, &c0, &a, &b)
        });
        check("w_hh", &g.w_hh, &|k, e| {
            let wh = bump(&w_hh, k, e);
            let w = Weights { w_hh: &wh, ..w };
            loss(dims, &x, w, &h0, &c0, &a, &b)
        });
        check("bias", &g.bias, &|k, e| {
            let bb = bump(&bias, k, e);
            let w = Weights { bias: &bb, ..w };
            loss(dims, &x, w, &h0, &c0, &a, &b)
        });
        check("h0", &g.h0, &|k, e| {
            loss(dims, &x, w, &bump(&h0, k, e), &c0, &a, &b)
        });
        check("c0", &g.c0, &|k, e| {
            loss(dims, &x, w, &h0, &bump(&c0, k, e), &a, &b)
        });
    }

    /// The last-step gradient is `Every` with zeros before the last step, to the bit.
    #[test]
    fn the_last_step_gradient_is_every_step_with_zeros_before_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let dims = Dims {
            batch: 9,
            time: 7,
            input: 3,
            hidden: 5,
        };
        let l = Layer::random(&mut rng, dims, 0.6);
        let last = random(&mut rng, dims.batch * dims.hidden, 1.0);
        let cell = random(&mut rng, dims.batch * dims.hidden, 1.0);
        let mut every = vec![0.0f32; dims.batch * dims.time * dims.hidden];
        for b in 0..dims.batch {
            let at = (b * dims.time + dims.time - 1) * dims.hidden;
            every[at..at + dims.hidden].copy_from_slice(&last[b * dims.hidden..][..dims.hidden]);
        }
        let w = l.weights();
        let (_, cache) = forward(dims, &l.x, w, &l.h0, &l.c0);
        let a = backward(&cache, w, OutputGrad::Every(&every), Some(&cell), true);
        let b = backward(&cache, w, OutputGrad::Last(&last), Some(&cell), true);
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a.x.as_ref().unwrap()), bits(b.x.as_ref().unwrap()));
        for (u, v) in [
            (&a.w_ih, &b.w_ih),
            (&a.w_hh, &b.w_hh),
            (&a.bias, &b.bias),
            (&a.h0, &b.h0),
            (&a.c0, &b.c0),
        ] {
            assert_eq!(bits(u), bits(v));
        }
    }
}
