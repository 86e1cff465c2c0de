//! The LSTM's element-wise arithmetic over contiguous rows, written so the compiler
//! vectorises it: `exp` by Cephes' `expf` (range reduction by ln 2, degree-6 polynomial,
//! relative error ≈ 1e-7) instead of libm calls, which cost 40 % of a training step when
//! profiled. Each function runs on AVX2 + FMA when the CPU has them (checked at run
//! time) and on baseline x86-64 / other targets otherwise; both give the same bits (the
//! only fused multiply-adds are explicit `mul_add`, correctly rounded on either path).

/// `e^x` for f32, Cephes `expf` (Moshier), clamped to the normal range.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // 1.5 · 2^23: adding it rounds to the nearest integer, which then sits in the low
    // mantissa bits (no float → int conversion, so the loop vectorises).
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.0).min(88.0);
    let z = x * LOG2E + ROUND;
    let n = z - ROUND;
    // ln 2 in two parts (Cephes C1, C2), so r is exact enough.
    let r = x - n * 0.693_359_4 - n * (-2.121_944_4e-4);
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 5.000_000_1e-1;
    let p = p * r * r + r + 1.0;
    // 2^n: (n + 127) in the exponent field; the shift drops ROUND's own bits.
    let two_n = f32::from_bits(z.to_bits().wrapping_add(127) << 23);
    p * two_n
}

/// Logistic sigmoid.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// Hyperbolic tangent from `e^(−2|x|)` (absolute error ≈ 1e-7).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let e = exp(-2.0 * x.abs());
    ((1.0 - e) / (1.0 + e)).copysign(x)
}

/// Whether the CPU has every feature the AVX-512 paths are compiled for (`avx512f`, and the
/// `avx2` and `fma` their `target_feature` also enables).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
}

/// Runs `$body` (a call of an `#[inline(always)]` function) compiled for AVX-512, or AVX2 +
/// FMA, when the CPU has them, else for the baseline target. The vector width changes how
/// many elements one instruction handles, not any element's arithmetic: the same bits.
macro_rules! multiversion {
    (fn $name:ident($($arg:ident: $ty:ty),*) => $generic:ident) => {
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn avx512($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                if has_avx512() {
                    // SAFETY: the CPU supports the features the function was compiled for.
                    unsafe { avx512($($arg),*) };
                    return;
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports the features the function was compiled for.
                    unsafe { avx2($($arg),*) };
                    return;
                }
            }
            $generic($($arg),*)
        }
    };
}

/// One time step of gate arithmetic for `rows` rows. `gates` holds the pre-activations
/// `[rows][i f g o]` (without bias) and is overwritten by the activations; `c_prev` is the
/// previous cell state, `c`, `tanh_c`, `h` receive the new cell state, its tanh and the
/// hidden state (all `[rows][hidden]`).
#[inline(always)]
fn cell_forward_generic(
    gates: &mut [f32],
    bias: &[f32],
    c_prev: &[f32],
    c: &mut [f32],
    tanh_c: &mut [f32],
    h: &mut [f32],
) {
    let hidden = bias.len() / 4;
    let rows = c_prev.len() / hidden;
    assert!(gates.len() == rows * 4 * hidden && c.len() == rows * hidden);
    assert!(tanh_c.len() == rows * hidden && h.len() == rows * hidden);
    let (bi, rest) = bias.split_at(hidden);
    let (bf, rest) = rest.split_at(hidden);
    let (bg, bo) = rest.split_at(hidden);
    for r in 0..rows {
        let g = &mut gates[r * 4 * hidden..(r + 1) * 4 * hidden];
        let (gi, rest) = g.split_at_mut(hidden);
        let (gf, rest) = rest.split_at_mut(hidden);
        let (gg, go) = rest.split_at_mut(hidden);
        let span = r * hidden..(r + 1) * hidden;
        let cp = &c_prev[span.clone()];
        let cn = &mut c[span.clone()];
        let tn = &mut tanh_c[span.clone()];
        let hn = &mut h[span];
        // Activations in place, one simple loop per gate (these vectorise).
        for (v, b) in gi.iter_mut().zip(bi) {
            *v = sigmoid(*v + b);
        }
        for (v, b) in gf.iter_mut().zip(bf) {
            *v = sigmoid(*v + b);
        }
        for (v, b) in gg.iter_mut().zip(bg) {
            *v = tanh(*v + b);
        }
        for (v, b) in go.iter_mut().zip(bo) {
            *v = sigmoid(*v + b);
        }
        for (((cn, cp), (i, f)), g) in cn
            .iter_mut()
            .zip(cp)
            .zip(gi.iter().zip(gf.iter()))
            .zip(gg.iter())
        {
            *cn = f * cp + i * g;
        }
        for (t, c) in tn.iter_mut().zip(cn.iter()) {
            *t = tanh(*c);
        }
        for ((h, t), o) in hn.iter_mut().zip(tn.iter()).zip(go.iter()) {
            *h = o * t;
        }
    }
}

multiversion!(fn cell_forward(gates: &mut [f32], bias: &[f32], c_prev: &[f32], c: &mut [f32], tanh_c: &mut [f32], h: &mut [f32]) => cell_forward_generic);

/// One time step of the backward gate arithmetic for `rows` rows of `hidden` units:
/// from the gate activations `gates`, the previous cell state `c_prev`, `tanh_c` of this
/// step and the gradient `dh` of the hidden state, the gradients `da` of the
/// pre-activations; `dc` holds the gradient of this step's cell state and is updated in
/// place to that of the previous one.
#[inline(always)]
fn cell_backward_generic(
    hidden: usize,
    gates: &[f32],
    c_prev: &[f32],
    tanh_c: &[f32],
    dh: &[f32],
    dc: &mut [f32],
    da: &mut [f32],
) {
    let rows = c_prev.len() / hidden.max(1);
    assert!(gates.len() == rows * 4 * hidden && da.len() == rows * 4 * hidden);
    assert!(tanh_c.len() == rows * hidden && dh.len() == rows * hidden);
    assert!(dc.len() == rows * hidden);
    for r in 0..rows {
        let g = &gates[r * 4 * hidden..(r + 1) * 4 * hidden];
        let (gi, rest) = g.split_at(hidden);
        let (gf, rest) = rest.split_at(hidden);
        let (gg, go) = rest.split_at(hidden);
        let d = &mut da[r * 4 * hidden..(r + 1) * 4 * hidden];
        let (dai, rest) = d.split_at_mut(hidden);
        let (daf, rest) = rest.split_at_mut(hidden);
        let (dag, dao) = rest.split_at_mut(hidden);
        let span = r * hidden..(r + 1) * hidden;
        let cp = &c_prev[span.clone()];
        let tc = &tanh_c[span.clone()];
        let dhr = &dh[span.clone()];
        let dcr = &mut dc[span];
        let n = hidden;
        let (gi, gf, gg, go) = (&gi[..n], &gf[..n], &gg[..n], &go[..n]);
        let (dai, daf, dag, dao) = (&mut dai[..n], &mut daf[..n], &mut dag[..n], &mut dao[..n]);
        let (cp, tc, dhr, dcr) = (&cp[..n], &tc[..n], &dhr[..n], &mut dcr[..n]);
        for j in 0..n {
            let (i, f, gc, o) = (gi[j], gf[j], gg[j], go[j]);
            let t = tc[j];
            let d_c = dcr[j] + dhr[j] * o * (1.0 - t * t);
            dai[j] = d_c * gc * i * (1.0 - i);
            daf[j] = d_c * cp[j] * f * (1.0 - f);
            dag[j] = d_c * i * (1.0 - gc * gc);
            dao[j] = dhr[j] * t * o * (1.0 - o);
            dcr[j] = d_c * f;
        }
    }
}

multiversion!(fn cell_backward(hidden: usize, gates: &[f32], c_prev: &[f32], tanh_c: &[f32], dh: &[f32], dc: &mut [f32], da: &mut [f32]) => cell_backward_generic);

/// `c[m×n] += a[m×k] · b[k×n]`, all row-major: a row of `b` times a scalar added to a row of
/// `c`, no packing. For the few-row products of streaming and single-window inference,
/// where a blocked matrix product spends more time packing `b` than multiplying.
#[inline(always)]
fn matmul_acc_generic(k: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    let n = b.len() / k.max(1);
    let m = a.len() / k.max(1);
    assert!(b.len() == k * n && a.len() == m * k && c.len() == m * n);
    for r in 0..m {
        let crow = &mut c[r * n..(r + 1) * n];
        for (kk, &av) in a[r * k..(r + 1) * k].iter().enumerate() {
            for (cv, bv) in crow.iter_mut().zip(&b[kk * n..(kk + 1) * n]) {
                *cv += av * bv;
            }
        }
    }
}

multiversion!(fn matmul_acc(k: usize, a: &[f32], b: &[f32], c: &mut [f32]) => matmul_acc_generic);

/// `out[n] = Σ_terms a·B` for one row: each term a vector `a[k]` times a row-major `B[k×n]`
/// (the streaming step's `x·W_ih + h·W_hh`), in column blocks of `W` accumulators that stay
/// in registers while the rows of every term stream past — each weight is loaded once and
/// nothing is stored until a block is done. [`matmul_acc`] instead loads and stores its
/// output row once per row of `B`, which made the 1 kHz step load/store bound.
#[inline(always)]
fn matvec_generic<const W: usize>(terms: &[(&[f32], &[f32])], out: &mut [f32]) {
    let n = out.len();
    for (a, b) in terms {
        assert_eq!(a.len() * n, b.len(), "matvec: operand sizes");
    }
    let mut j0 = 0;
    while j0 < n {
        let cols = W.min(n - j0);
        let mut acc = [0.0f32; W];
        if cols == W {
            for (a, b) in terms {
                for (kk, &av) in a.iter().enumerate() {
                    let row: &[f32; W] = b[kk * n + j0..][..W].try_into().expect("W columns");
                    for j in 0..W {
                        acc[j] = av.mul_add(row[j], acc[j]);
                    }
                }
            }
        } else {
            for (a, b) in terms {
                for (kk, &av) in a.iter().enumerate() {
                    let row = &b[kk * n + j0..][..cols];
                    for (s, &bv) in acc.iter_mut().zip(row) {
                        *s = av.mul_add(bv, *s);
                    }
                }
            }
        }
        out[j0..j0 + cols].copy_from_slice(&acc[..cols]);
        j0 += cols;
    }
}

/// `out = Σ_terms a·B` for one row (see [`matvec_generic`]): 128 columns at a time in eight
/// AVX-512 registers, 64 in eight AVX2 registers, or baseline, chosen at run time. Each
/// element is the same ordered chain of fused multiply-adds on every path (the same bits).
pub fn matvec(terms: &[(&[f32], &[f32])], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn avx512(terms: &[(&[f32], &[f32])], out: &mut [f32]) {
            matvec_generic::<128>(terms, out)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(terms: &[(&[f32], &[f32])], out: &mut [f32]) {
            matvec_generic::<64>(terms, out)
        }
        if has_avx512() {
            // SAFETY: the CPU has the features the function was compiled for.
            unsafe { avx512(terms, out) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above.
            unsafe { avx2(terms, out) };
            return;
        }
    }
    matvec_generic::<64>(terms, out)
}

/// The FIR read-out's history product for eight outputs ([`history_dot8`]): `Σ_l Σ_c
/// ring[base − l·n + c] · W[(l, c), :] + Σ_r blocks[r] · Wb[r, :]`, eight lags at a time in eight
/// accumulators (streaming only; training and window inference multiply the same features
/// with burn).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn history_dot8_generic(
    ring: &[f32],
    base: usize,
    n: usize,
    lags: &[usize],
    w_taps: &[f32],
    blocks: &[f32],
    w_blocks: &[f32],
    out: &mut [f32; 8],
) {
    #[inline(always)]
    fn fma(s: &mut [f32; 8], x: &[f32], w: &[f32]) {
        for (c, &v) in x.iter().enumerate() {
            let wr: &[f32; 8] = w[c * 8..c * 8 + 8].try_into().expect("8 columns");
            for j in 0..8 {
                s[j] = v.mul_add(wr[j], s[j]);
            }
        }
    }
    // Eight accumulators (an FMA's latency is four cycles, two issue per cycle). Measured
    // against four on the same checkpoint: 70.2 → 69.4 ms per 9 s run — the product is bound
    // by reading the weights, not by the FMA chains.
    let mut s = [[0.0f32; 8]; 8];
    let stride = n * 8;
    let mut chunks = lags.chunks_exact(8);
    let mut k = 0;
    for l8 in &mut chunks {
        for (a, (acc, &l)) in s.iter_mut().zip(l8).enumerate() {
            fma(
                acc,
                &ring[base - l * n..][..n],
                &w_taps[(k + a) * stride..][..stride],
            );
        }
        k += 8;
    }
    for (a, &l) in chunks.remainder().iter().enumerate() {
        fma(
            &mut s[a],
            &ring[base - l * n..][..n],
            &w_taps[k * stride..][..stride],
        );
        k += 1;
    }
    for (r, b) in blocks.chunks_exact(n).enumerate() {
        fma(&mut s[r & 7], b, &w_blocks[r * stride..][..stride]);
    }
    for j in 0..8 {
        out[j] = ((s[0][j] + s[1][j]) + (s[2][j] + s[3][j]))
            + ((s[4][j] + s[5][j]) + (s[6][j] + s[7][j]));
    }
}

multiversion!(fn history_dot8(ring: &[f32], base: usize, n: usize, lags: &[usize], w_taps: &[f32], blocks: &[f32], w_blocks: &[f32], out: &mut [f32; 8]) => history_dot8_generic);

/// The FIR read-out over a whole run at once ([`shifted_dot8`]), `T` consecutive samples per
/// call: `out[t][o] = Σ_e sig[bases[e] + t] · w[e][o]` for `t < T` — every feature of the
/// read-out is a signal (an input, a block mean, an LSTM channel) at a fixed lag, so `T`
/// samples of one feature are contiguous and each weight is read once per `T` samples
/// instead of once per sample as in streaming. Each element is the same ordered chain of
/// fused multiply-adds for any `T` (the same bits on every path).
#[inline(always)]
fn shifted_dot8_generic<const T: usize>(
    sig: &[f32],
    bases: &[usize],
    w: &[f32],
    out: &mut [[f32; 8]],
) {
    assert!(w.len() == bases.len() * 8 && out.len() >= T);
    let mut acc = [[0.0f32; T]; 8];
    for (e, &base) in bases.iter().enumerate() {
        let xs: &[f32; T] = sig[base..base + T].try_into().expect("T samples");
        let we: &[f32; 8] = w[e * 8..e * 8 + 8].try_into().expect("8 outputs");
        for o in 0..8 {
            for t in 0..T {
                acc[o][t] = xs[t].mul_add(we[o], acc[o][t]);
            }
        }
    }
    for t in 0..T {
        for o in 0..8 {
            out[t][o] = acc[o][t];
        }
    }
}

/// Samples per call of [`shifted_dot8`] on this CPU: 16 with AVX-512 (eight registers of
/// accumulators), else 8.
pub fn shifted_block() -> usize {
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        return 16;
    }
    8
}

/// See [`shifted_dot8_generic`]; `out` holds [`shifted_block`] rows and `sig` reaches
/// `bases[e] + shifted_block()` for every `e`. On x86-64 with AVX-512 or AVX2 + FMA by
/// intrinsics (the compiler's own vectorisation of the generic loop gathered and scattered
/// across the outputs: 1.5× slower than streaming); the same fused multiply-adds in the same
/// order as the generic loop, so the same bits.
pub fn shifted_dot8(sig: &[f32], bases: &[usize], w: &[f32], out: &mut [[f32; 8]]) {
    assert!(w.len() == bases.len() * 8, "shifted_dot8: weights");
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        let reach = bases.iter().copied().max().unwrap_or(0);
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn avx512(sig: &[f32], bases: &[usize], w: &[f32], out: &mut [[f32; 8]]) {
            // SAFETY (whole body): every load reads sig[base..base + 16] with base ≤ reach,
            // and w[e·8..e·8 + 8], both checked by the caller below.
            unsafe {
                let mut acc = [_mm512_setzero_ps(); 8];
                for (e, &base) in bases.iter().enumerate() {
                    let x = _mm512_loadu_ps(sig.as_ptr().add(base));
                    let we = w.as_ptr().add(e * 8);
                    for (o, a) in acc.iter_mut().enumerate() {
                        *a = _mm512_fmadd_ps(x, _mm512_set1_ps(*we.add(o)), *a);
                    }
                }
                let mut lanes = [[0.0f32; 16]; 8];
                for (l, a) in lanes.iter_mut().zip(acc) {
                    _mm512_storeu_ps(l.as_mut_ptr(), a);
                }
                for (t, row) in out.iter_mut().take(16).enumerate() {
                    for o in 0..8 {
                        row[o] = lanes[o][t];
                    }
                }
            }
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(sig: &[f32], bases: &[usize], w: &[f32], out: &mut [[f32; 8]]) {
            // SAFETY (whole body): as above with 8 samples.
            unsafe {
                let mut acc = [_mm256_setzero_ps(); 8];
                for (e, &base) in bases.iter().enumerate() {
                    let x = _mm256_loadu_ps(sig.as_ptr().add(base));
                    let we = w.as_ptr().add(e * 8);
                    for (o, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_fmadd_ps(x, _mm256_set1_ps(*we.add(o)), *a);
                    }
                }
                let mut lanes = [[0.0f32; 8]; 8];
                for (l, a) in lanes.iter_mut().zip(acc) {
                    _mm256_storeu_ps(l.as_mut_ptr(), a);
                }
                for (t, row) in out.iter_mut().take(8).enumerate() {
                    for o in 0..8 {
                        row[o] = lanes[o][t];
                    }
                }
            }
        }
        if has_avx512() {
            assert!(
                reach.checked_add(16).is_some_and(|r| r <= sig.len()) && out.len() >= 16,
                "shifted_dot8: bounds"
            );
            // SAFETY: the CPU has the features; the bounds are checked just above.
            unsafe { avx512(sig, bases, w, out) };
            return;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            assert!(
                reach.checked_add(8).is_some_and(|r| r <= sig.len()) && out.len() >= 8,
                "shifted_dot8: bounds"
            );
            // SAFETY: as above.
            unsafe { avx2(sig, bases, w, out) };
            return;
        }
    }
    shifted_dot8_generic::<8>(sig, bases, w, out)
}

/// Columns per panel of a [`PackedMatrix`]: two AVX2 registers.
const NR: usize = 16;

/// The right operand of the recurrent products (`w_hh` or its transpose), packed once per
/// call into panels of [`NR`] columns, each `k × NR` contiguous (the last one zero-padded),
/// so the per-step products do not re-pack it on every time step as a general matrix
/// product does (packing was 14 % of a training step when profiled).
#[derive(Debug, Clone)]
pub struct PackedMatrix {
    k: usize,
    n: usize,
    data: Vec<f32>,
}

impl PackedMatrix {
    /// Pack `b[k×n]` given with row stride `rs` and column stride `cs`.
    pub fn pack(k: usize, n: usize, b: &[f32], (rs, cs): (usize, usize)) -> PackedMatrix {
        let panels = n.div_ceil(NR);
        let mut data = vec![0.0f32; panels * k * NR];
        for p in 0..panels {
            let cols = NR.min(n - p * NR);
            for kk in 0..k {
                let dst = &mut data[(p * k + kk) * NR..][..cols];
                for (j, d) in dst.iter_mut().enumerate() {
                    *d = b[kk * rs + (p * NR + j) * cs];
                }
            }
        }
        PackedMatrix { k, n, data }
    }

    /// Columns.
    pub fn cols(&self) -> usize {
        self.n
    }
}

/// One `R × NR` block: `c[r][..cols] (+)= Σ_kk a[r][kk] · panel[kk][..]`.
#[inline(always)]
fn block<const R: usize>(
    k: usize,
    a: &[f32],
    panel: &[f32],
    c: &mut [f32],
    ldc: usize,
    cols: usize,
    accumulate: bool,
) {
    assert!(a.len() >= (R - 1) * k + k && panel.len() >= k * NR);
    let mut acc = [[0.0f32; NR]; R];
    for kk in 0..k {
        // SAFETY: kk < k and r < R, so r·k + kk < R·k ≤ a.len() and (kk + 1)·NR ≤
        // panel.len() (asserted above); unchecked so the accumulators stay in registers.
        let b: &[f32; NR] = unsafe { &*(panel.as_ptr().add(kk * NR) as *const [f32; NR]) };
        for r in 0..R {
            let av = unsafe { *a.get_unchecked(r * k + kk) };
            for j in 0..NR {
                // An explicit fused multiply-add: one instruction on FMA hardware, and
                // the same correctly rounded result from libm's `fmaf` elsewhere.
                acc[r][j] = av.mul_add(b[j], acc[r][j]);
            }
        }
    }
    for r in 0..R {
        let row = &mut c[r * ldc..r * ldc + cols];
        if accumulate {
            for (cv, v) in row.iter_mut().zip(&acc[r]) {
                *cv += v;
            }
        } else {
            row.copy_from_slice(&acc[r][..cols]);
        }
    }
}

/// `c[m×n] (+)= a[m×k] · b` with `a` and `c` row-major (`c`'s row stride `n`), `b` packed,
/// in register blocks of at most `MR` rows. The rows are shared out evenly over the fewest
/// blocks (25 rows in blocks of 12 → 9 + 8 + 8, not 12 + 12 + 1): a block of one row is a
/// single chain of dependent multiply-adds, latency-bound at a fraction of the throughput.
#[inline(always)]
fn matmul_packed_generic<const MR: usize>(
    a: &[f32],
    b: &PackedMatrix,
    c: &mut [f32],
    accumulate: bool,
) {
    let (k, n) = (b.k, b.n);
    let m = a.len() / k.max(1);
    assert!(a.len() == m * k && c.len() == m * n);
    let blocks = m.div_ceil(MR).max(1);
    for p in 0..n.div_ceil(NR) {
        let panel = &b.data[p * k * NR..(p + 1) * k * NR];
        let cols = NR.min(n - p * NR);
        let mut r = 0;
        for q in 0..blocks {
            // Rows of block q: m / blocks, one more for the first m % blocks blocks.
            let rows = m / blocks + usize::from(q < m % blocks);
            let (a, c) = (&a[r * k..], &mut c[r * n + p * NR..]);
            macro_rules! go {
                ($($r:literal)*) => {
                    match rows {
                        $($r => block::<$r>(k, a, panel, c, n, cols, accumulate),)*
                        _ => {}
                    }
                };
            }
            go!(1 2 3 4 5 6 7 8 9 10 11 12);
            r += rows;
        }
    }
}

/// `c (+)= a · b` for a packed `b`: AVX-512 (12 rows of one 16-lane register each), AVX2 +
/// FMA (6 rows of two 8-lane registers) or baseline, chosen at run time. Every element is
/// the same ordered sum of fused multiply-adds on each path, so all give the same bits.
pub fn matmul_packed(a: &[f32], b: &PackedMatrix, c: &mut [f32], accumulate: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn avx512(a: &[f32], b: &PackedMatrix, c: &mut [f32], accumulate: bool) {
            matmul_packed_generic::<12>(a, b, c, accumulate)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(a: &[f32], b: &PackedMatrix, c: &mut [f32], accumulate: bool) {
            matmul_packed_generic::<6>(a, b, c, accumulate)
        }
        if has_avx512() {
            // SAFETY: the CPU has the features the function was compiled for.
            unsafe { avx512(a, b, c, accumulate) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above.
            unsafe { avx2(a, b, c, accumulate) };
            return;
        }
    }
    matmul_packed_generic::<6>(a, b, c, accumulate)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A base near usize::MAX must not wrap the bounds check into an out-of-bounds read:
    /// the call panics instead (issue 18).
    #[test]
    #[should_panic]
    fn shifted_dot8_refuses_a_base_that_would_wrap() {
        let sig = vec![1.0f32; 64];
        let mut out = [[0.0f32; 8]; 16];
        shifted_dot8(&sig, &[usize::MAX - 4], &[0.5; 8], &mut out);
    }

    /// The run-at-once read-out product on this CPU's path (intrinsics) equals the generic
    /// loop bit for bit, and both equal the definition `Σ_e sig[base_e + t]·w[e][o]` to
    /// rounding (summed in f64 here).
    #[test]
    fn shifted_product_matches_the_generic_loop_and_the_definition() {
        let sig: Vec<f32> = (0..400)
            .map(|k| ((k * 37 % 101) as f32 - 50.0) / 17.0)
            .collect();
        let bases: Vec<usize> = (0..23).map(|e| (e * 13) % 300).collect();
        let w: Vec<f32> = (0..23 * 8)
            .map(|k| ((k * 29 % 31) as f32 - 15.0) / 9.0)
            .collect();
        let blk = shifted_block();
        let mut fast = vec![[0.0f32; 8]; blk];
        shifted_dot8(&sig, &bases, &w, &mut fast);
        let mut generic = vec![[0.0f32; 8]; blk];
        if blk == 16 {
            shifted_dot8_generic::<16>(&sig, &bases, &w, &mut generic);
        } else {
            shifted_dot8_generic::<8>(&sig, &bases, &w, &mut generic);
        }
        assert_eq!(fast, generic);
        for (t, row) in fast.iter().enumerate() {
            for (o, v) in row.iter().enumerate() {
                let exact: f64 = bases
                    .iter()
                    .enumerate()
                    .map(|(e, &b)| sig[b + t] as f64 * w[e * 8 + o] as f64)
                    .sum();
                assert!(
                    (*v as f64 - exact).abs() < 1e-4,
                    "t {t}, o {o}: {v} vs {exact}"
                );
            }
        }
    }

    /// Against the standard library (libm) over the range the LSTM meets.
    #[test]
    fn exp_sigmoid_tanh_match_libm() {
        for k in -20_000..=20_000 {
            let x = k as f32 * 1e-3;
            let e = exp(x);
            assert!((e - x.exp()).abs() <= 3e-7 * x.exp(), "exp({x})");
            assert!(
                (sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs() < 2e-7,
                "sigmoid({x})"
            );
            assert!((tanh(x) - x.tanh()).abs() < 3e-7, "tanh({x})");
        }
        assert!(exp(-200.0) >= 0.0 && exp(-200.0) < 1e-37);
        assert!(exp(200.0).is_finite());
        assert_eq!(tanh(1e4), 1.0);
        assert!((0.0..1e-37).contains(&sigmoid(-1e4)));
    }

    /// The one-row product of several terms against the textbook loop, with a partial
    /// column block (n not a multiple of the block) and an empty term.
    #[test]
    fn matvec_matches_naive() {
        for (k1, k2, n) in [
            (5, 64, 256),
            (60, 64, 256),
            (3, 0, 37),
            (64, 7, 8),
            (2711, 1, 8),
        ] {
            let a1: Vec<f32> = (0..k1).map(|i| ((i * 31) % 7) as f32 * 0.2 - 0.5).collect();
            let a2: Vec<f32> = (0..k2).map(|i| ((i * 17) % 5) as f32 * 0.3 - 0.6).collect();
            let b1: Vec<f32> = (0..k1 * n)
                .map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.6)
                .collect();
            let b2: Vec<f32> = (0..k2 * n)
                .map(|i| ((i * 104_729) % 11) as f32 * 0.1 - 0.5)
                .collect();
            let mut naive = vec![0.0f32; n];
            for (j, v) in naive.iter_mut().enumerate() {
                for kk in 0..k1 {
                    *v += a1[kk] * b1[kk * n + j];
                }
                for kk in 0..k2 {
                    *v += a2[kk] * b2[kk * n + j];
                }
            }
            let mut out = vec![9.0f32; n];
            matvec(&[(&a1, &b1), (&a2, &b2)], &mut out);
            for (x, y) in out.iter().zip(&naive) {
                assert!((x - y).abs() < 1e-4, "{k1}+{k2}x{n}: {x} vs {y}");
            }
        }
    }

    /// The packed product against the textbook triple loop, odd sizes included.
    #[test]
    fn packed_matmul_matches_naive() {
        for (m, k, n) in [(1, 3, 5), (7, 64, 256), (13, 17, 33), (6, 256, 64)] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.6)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 104_729) % 11) as f32 * 0.1 - 0.5)
                .collect();
            let mut naive = vec![0.25f32; m * n];
            for r in 0..m {
                for j in 0..n {
                    for kk in 0..k {
                        naive[r * n + j] += a[r * k + kk] * b[kk * n + j];
                    }
                }
            }
            let packed = PackedMatrix::pack(k, n, &b, (n, 1));
            let mut c = vec![0.25f32; m * n];
            matmul_packed(&a, &packed, &mut c, true);
            for (x, y) in c.iter().zip(&naive) {
                assert!((x - y).abs() < 1e-4, "{m}x{k}x{n}: {x} vs {y}");
            }
            // Transposed operand through the strides, without accumulation.
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let packed_t = PackedMatrix::pack(k, n, &bt, (1, k));
            let mut c2 = vec![9.0f32; m * n];
            matmul_packed(&a, &packed_t, &mut c2, false);
            for (x, y) in c2.iter().zip(&naive) {
                assert!((x - (y - 0.25)).abs() < 1e-4);
            }
        }
    }
}
