//! The FIR read-out's normal equations from the **lag structure** of its features, not row
//! by row.
//!
//! Every history feature is a signal at a lag: raw input `c` at tap lag `L`, or the 1-block
//! mean `b_c` (`b_c[k]` = the mean of input c over samples k − B + 1 ..= k) at lag `jB`
//! (block j). A band's rows in one run are every `s`-th sample `a, a + s, …, a + (n − 1)s`.
//! Write a lag as `L = q·s + ρ` (0 ≤ ρ < s): the feature at row t is `u[a − ρ + (t − q)s]`,
//! the decimated signal `u^ρ[t] = u[a − ρ + t·s]` at lag q. Two such features' product
//! summed over the rows, `G(q1, q2) = Σ_t u^ρ1[t − q1] w^ρ2[t − q2]`, then obeys
//!
//! `G(q1 + 1, q2 + 1) = G(q1, q2) + u^ρ1[−1 − q1] w^ρ2[−1 − q2] − u^ρ1[n − 1 − q1] w^ρ2[n − 1 − q2]`
//!
//! (the rows shifted by one: one row enters at the head, one leaves at the tail). Summed over
//! the runs, the two edge terms are the entries of `HᵀH − TᵀT` for the runs' head and tail
//! vectors. So the whole history block of `AᵀA` costs the lag-0 row and column (the
//! correlations of each phase's rows with every phase's history), two products over the runs
//! (runs × virtual lags²) and one pass along the diagonals — against rows × features²
//! directly. The correlations are summed as cross-spectra over the runs and transformed back
//! once per pair of phases (runs × phases² × FFT bins, against rows × phases × virtual lags
//! by products). The virtual lags are every q from 0 to the largest a phase needs (the
//! recursion walks through all of them). The LSTM channels of the current sample, the bias
//! and the targets are lag 0 only and are summed row by row with the history features.
//!
//! The same sums as the direct normal equations over the same f32 feature values, in
//! another order, the correlations through FFTs in f64 (test:
//! `the_lag_gram_is_the_direct_gram`, to 1e-9 of the largest entry; the fit to 1e-6 in
//! tests/lstm.rs).

use nalgebra::DMatrix;
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

/// One run's rows: every `stride`-th sample from `first`, `count` of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunRows {
    pub run: usize,
    pub first: usize,
    pub count: usize,
}

/// The rows of a band as arithmetic progressions per run with one stride, if they are
/// (rows listed run by run, ascending within a run); `None` otherwise.
pub fn progressions(rows: &[(usize, usize)]) -> Option<(usize, Vec<RunRows>)> {
    let mut runs: Vec<RunRows> = Vec::new();
    let mut stride: Option<usize> = None;
    for &(run, end) in rows {
        match runs.last_mut() {
            Some(r) if r.run == run => {
                let step = end.checked_sub(r.first + (r.count - 1) * stride.unwrap_or(0))?;
                match stride {
                    None if r.count == 1 && step > 0 => stride = Some(step),
                    Some(s) if step == s => {}
                    _ => return None,
                }
                r.count += 1;
            }
            Some(r) if r.run > run => return None,
            _ => runs.push(RunRows {
                run,
                first: end,
                count: 1,
            }),
        }
    }
    if runs
        .iter()
        .map(|r| r.run)
        .collect::<std::collections::BTreeSet<_>>()
        .len()
        != runs.len()
    {
        return None;
    }
    Some((stride.unwrap_or(1), runs))
}

/// What the sums need of one run: its history signals (`signals[u][k]`, sample k; zero
/// before the start) and, per row, the lag-0 values (LSTM channels, then the targets).
pub trait LagSource: Sync {
    /// History signals per run (the same count for every run).
    fn signals(&self, run: usize) -> Vec<Vec<f64>>;
    /// The lag-0 values at sample `end` of `run`: `now` channels then `targets` into `out`.
    fn now(&self, run: usize, end: usize, out: &mut [f64]);
}

/// A history feature: signal `u` at lag `lag`.
#[derive(Debug, Clone, Copy)]
pub struct LagFeature {
    pub signal: usize,
    pub lag: usize,
}

/// The normal equations `(AᵀA, AᵀY, Σy², rows)` of the features `[now channels (n_now),
/// history features, bias]` over the rows, targets `n_out`; `AᵀA` is `(n_now + h + 1)²`.
///
/// `progress(rows)` is told each group of runs summed and stops the sums (`None`) by
/// returning false.
pub fn normal_equations(
    source: &dyn LagSource,
    n_now: usize,
    n_out: usize,
    history: &[LagFeature],
    stride: usize,
    runs: &[RunRows],
    progress: &dyn Fn(usize) -> bool,
) -> Option<(DMatrix<f64>, DMatrix<f64>, Vec<f64>, usize)> {
    normal_equations_by_blocks(
        source,
        (n_now, n_out),
        history,
        stride,
        runs,
        progress,
        GRAM_BLOCK_COLUMNS,
    )
}

/// [`normal_equations`] with D computed `block_columns` columns at a time.
fn normal_equations_by_blocks(
    source: &dyn LagSource,
    (n_now, n_out): (usize, usize),
    history: &[LagFeature],
    stride: usize,
    runs: &[RunRows],
    progress: &dyn Fn(usize) -> bool,
    block_columns: usize,
) -> Option<(DMatrix<f64>, DMatrix<f64>, Vec<f64>, usize)> {
    let cols = Columns::new(history, stride.max(1));
    let sums = cols.sum_runs(source, n_now, n_out, runs, progress)?;
    let (ata, aty, yty) = cols.assemble(&sums, n_now, n_out, block_columns);
    let count = runs.iter().map(|r| r.count).sum();
    Some((ata, aty, yty, count))
}

/// The virtual columns: per (signal, phase) group, every q from 0 to the largest a feature
/// needs, and where each history feature sits among them.
struct Columns {
    stride: usize,
    groups: Vec<(usize, usize)>,
    max_q: Vec<usize>,
    /// A group's first virtual column, and the count of them.
    offset: Vec<usize>,
    nv: usize,
    /// Each history feature's virtual column.
    hist_cols: Vec<usize>,
    /// The virtual columns that are features, ascending, and each one's place among them
    /// (`usize::MAX` for the others): the lag-0 values meet only these (the others exist for
    /// the recursion along the diagonals), so their products are taken with these alone —
    /// with the start-up bands' small strides, a fraction of the virtual columns.
    feature_cols: Vec<usize>,
    compact: Vec<usize>,
}

/// One run's share of the sums: the spectra of its groups' rows and histories (for the
/// lag-0 × virtual-column sums), the lag-0 values × everything, and the head and tail
/// vectors.
struct Part {
    /// Per group (ng × bins, group-major): the spectrum of its lag-0 values over the rows,
    /// `x_g[t] = u^ρ[t]`, t < n, zero-padded to the transform's length.
    rows: Vec<Complex<f64>>,
    /// Per group: the spectrum of `y_g[i] = u^ρ[i − M]`, i < n + M (M: the largest q of any
    /// group; zero below M − max_q of the group).
    history: Vec<Complex<f64>>,
    now: DMatrix<f64>, // n_lag0 × (n_lag0 + nf): lag-0 values × [lag-0 values, features]
    head: Vec<f64>,    // nv
    tail: Vec<f64>,    // nv
}

/// Every run's parts summed in order (`heads`/`tails`: one row per run).
struct Sums {
    /// ng × nv: `Σ_rows u^ρ[t] · v(t)` for each group's lag-0 value and virtual column v.
    first: DMatrix<f64>,
    now: DMatrix<f64>,
    heads: DMatrix<f64>,
    tails: DMatrix<f64>,
}

/// The real transforms of one length for the runs' correlations: long enough that the
/// correlation of n rows with n + M history samples at every lag 0 ..= M does not wrap.
struct Transforms {
    len: usize,
    bins: usize,
    /// M: the history before the first row that every group's lags reach.
    history: usize,
    forward: std::sync::Arc<dyn RealToComplex<f64>>,
    inverse: std::sync::Arc<dyn ComplexToReal<f64>>,
}

impl Transforms {
    fn new(max_rows: usize, history: usize) -> Self {
        let len = (max_rows + history).next_power_of_two().max(2);
        let mut planner = RealFftPlanner::<f64>::new();
        Transforms {
            len,
            bins: len / 2 + 1,
            history,
            forward: planner.plan_fft_forward(len),
            inverse: planner.plan_fft_inverse(len),
        }
    }

    /// The spectrum of `signal` (of the transform's length; used as scratch) into `out`.
    fn spectrum(&self, signal: &mut [f64], out: &mut [Complex<f64>]) {
        self.forward
            .process(signal, out)
            .expect("buffer lengths come from the same plan");
    }
}

impl Columns {
    fn new(history: &[LagFeature], s: usize) -> Self {
        let mut group_of = std::collections::BTreeMap::<(usize, usize), usize>::new();
        let mut max_q: Vec<usize> = Vec::new();
        let mut groups: Vec<(usize, usize)> = Vec::new();
        for f in history {
            let key = (f.signal, f.lag % s);
            let g = *group_of.entry(key).or_insert_with(|| {
                groups.push(key);
                max_q.push(0);
                groups.len() - 1
            });
            max_q[g] = max_q[g].max(f.lag / s);
        }
        let mut offset = Vec::with_capacity(groups.len());
        let mut nv = 0;
        for &q in &max_q {
            offset.push(nv);
            nv += q + 1;
        }
        let column = |f: &LagFeature| offset[group_of[&(f.signal, f.lag % s)]] + f.lag / s;
        let hist_cols: Vec<usize> = history.iter().map(column).collect();
        let mut feature_cols = hist_cols.clone();
        feature_cols.sort_unstable();
        feature_cols.dedup();
        let mut compact = vec![usize::MAX; nv];
        for (i, &c) in feature_cols.iter().enumerate() {
            compact[c] = i;
        }
        Columns {
            stride: s,
            groups,
            max_q,
            offset,
            nv,
            hist_cols,
            feature_cols,
            compact,
        }
    }

    /// Signal `u` of group `g` at sample `pos` (zero outside the run).
    fn value(&self, sig: &[Vec<f64>], g: usize, pos: isize) -> f64 {
        let (u, _) = self.groups[g];
        if pos < 0 {
            0.0
        } else {
            sig[u].get(pos as usize).copied().unwrap_or(0.0)
        }
    }

    /// Every run's part, in fixed groups of 8 summed in order: deterministic on any thread
    /// count. `None` when `progress` stops it.
    ///
    /// The lag-0 × virtual-column sums are correlations: for groups g1, g2,
    /// `Σ_t x_g1[t] y_g2[t − q + M]` at q = 0 ..= max_q(g2), one run's
    /// `IFFT(conj(X_g1) · Y_g2)` at M − q. The cross-spectra are summed over the runs and
    /// transformed back once per pair of groups: runs × ng² × bins products instead of
    /// rows × ng × nv (a 60th for the stride-4 start-up bands).
    fn sum_runs(
        &self,
        source: &dyn LagSource,
        n_now: usize,
        n_out: usize,
        runs: &[RunRows],
        progress: &dyn Fn(usize) -> bool,
    ) -> Option<Sums> {
        use rayon::prelude::*;
        let (nv, ng, nf) = (self.nv, self.groups.len(), self.feature_cols.len());
        let n_lag0 = n_now + n_out + 1;
        let max_rows = runs.iter().map(|r| r.count).max().unwrap_or(0);
        let fft = Transforms::new(max_rows, self.max_q.iter().copied().max().unwrap_or(0));
        let bins = fft.bins;
        // The per-run matrix of lag-0 values × features lives in buffers reused from run to
        // run, one per concurrent worker: a fresh allocation each run cost its size again in
        // page faults.
        let scratch_pool = std::sync::Mutex::new(Vec::<Buffer>::new());
        let mut cross = vec![Complex::new(0.0, 0.0); ng * ng * bins];
        let mut sums = Sums {
            first: DMatrix::<f64>::zeros(ng, nv),
            now: DMatrix::<f64>::zeros(n_lag0, n_lag0 + nf),
            heads: DMatrix::<f64>::zeros(runs.len(), nv),
            tails: DMatrix::<f64>::zeros(runs.len(), nv),
        };
        for (c, chunk) in runs.chunks(8).enumerate() {
            let parts: Vec<Part> = chunk
                .par_iter()
                .map(|r| self.part(source, r, n_now, n_out, &fft, &scratch_pool))
                .collect();
            // Each g1's cross-spectra by one worker, the runs in order.
            cross
                .par_chunks_mut(ng * bins)
                .enumerate()
                .for_each(|(g1, row)| {
                    for p in &parts {
                        let x = &p.rows[g1 * bins..(g1 + 1) * bins];
                        for (g2, acc) in row.chunks_mut(bins).enumerate() {
                            let y = &p.history[g2 * bins..(g2 + 1) * bins];
                            for ((a, x), y) in acc.iter_mut().zip(x).zip(y) {
                                *a += x.conj() * y;
                            }
                        }
                    }
                });
            for (k, p) in parts.into_iter().enumerate() {
                sums.now += p.now;
                let i = c * 8 + k;
                for v in 0..nv {
                    sums.heads[(i, v)] = p.head[v];
                    sums.tails[(i, v)] = p.tail[v];
                }
            }
            if !progress(chunk.iter().map(|r| r.count).sum()) {
                return None;
            }
        }
        self.correlations(&mut cross, &fft, &mut sums.first);
        Some(sums)
    }

    /// `first[(g1, v)]` for every virtual column v = (g2, q) from the summed cross-spectra
    /// (`cross`, used as scratch): the correlation at M − q, divided by the transform's
    /// length (realfft's inverse is unnormalised).
    fn correlations(&self, cross: &mut [Complex<f64>], fft: &Transforms, first: &mut DMatrix<f64>) {
        use rayon::prelude::*;
        let (ng, bins, m) = (self.groups.len(), fft.bins, fft.history);
        let scale = 1.0 / fft.len as f64;
        let lags: Vec<Vec<f64>> = cross
            .par_chunks_mut(bins)
            .map(|spectrum| {
                // Real sequences' cross-spectra are real at 0 and at half the length.
                spectrum[0].im = 0.0;
                spectrum[bins - 1].im = 0.0;
                let mut out = vec![0.0; fft.len];
                fft.inverse
                    .process(spectrum, &mut out)
                    .expect("buffer lengths come from the same plan");
                out
            })
            .collect();
        for g1 in 0..ng {
            for g2 in 0..ng {
                let c = &lags[g1 * ng + g2];
                for q in 0..=self.max_q[g2] {
                    first[(g1, self.offset[g2] + q)] = c[m - q] * scale;
                }
            }
        }
    }

    /// One run's part, its lag-0 × feature matrix in a worker's reusable buffer from `pool`.
    fn part(
        &self,
        source: &dyn LagSource,
        r: &RunRows,
        n_now: usize,
        n_out: usize,
        fft: &Transforms,
        pool: &std::sync::Mutex<Vec<Buffer>>,
    ) -> Part {
        let sig = source.signals(r.run);
        let mut hist = self.histories(&sig, r, fft);
        let now = self.lag0_products(source, r, (n_now, n_out), &hist, fft, pool);
        let (head, tail) = self.edges(&sig, r);
        let (ng, bins, len, m) = (self.groups.len(), fft.bins, fft.len, fft.history);
        let mut rows = vec![Complex::new(0.0, 0.0); ng * bins];
        let mut history = vec![Complex::new(0.0, 0.0); ng * bins];
        let mut x = vec![0.0; len];
        for g in 0..ng {
            let y = &mut hist[g * len..(g + 1) * len];
            x.fill(0.0);
            x[..r.count].copy_from_slice(&y[m..m + r.count]);
            fft.spectrum(&mut x, &mut rows[g * bins..(g + 1) * bins]);
            fft.spectrum(y, &mut history[g * bins..(g + 1) * bins]);
        }
        Part {
            rows,
            history,
            now,
            head,
            tail,
        }
    }

    /// Per group, `y_g[i] = u^ρ[i − M]` for i from M − max_q(g) to M + n (every value its
    /// virtual columns take over the run's rows), zero elsewhere: ng × the transform's length.
    fn histories(&self, sig: &[Vec<f64>], r: &RunRows, fft: &Transforms) -> Vec<f64> {
        let (s, len, m) = (self.stride as isize, fft.len, fft.history);
        let mut hist = vec![0.0; self.groups.len() * len];
        for (g, y) in hist.chunks_mut(len).enumerate() {
            let rho = self.groups[g].1 as isize;
            for (i, v) in y
                .iter_mut()
                .enumerate()
                .take(m + r.count)
                .skip(m - self.max_q[g])
            {
                *v = self.value(
                    sig,
                    g,
                    r.first as isize - rho + (i as isize - m as isize) * s,
                );
            }
        }
        hist
    }

    /// The lag-0 values (now channels, targets, bias) × [the same, the features] over one
    /// run's rows; the features are slices of the histories (virtual column (g, q) at row t
    /// is `y_g[M + t − q]`).
    fn lag0_products(
        &self,
        source: &dyn LagSource,
        r: &RunRows,
        (n_now, n_out): (usize, usize),
        hist: &[f64],
        fft: &Transforms,
        pool: &std::sync::Mutex<Vec<Buffer>>,
    ) -> DMatrix<f64> {
        let (n, n_lag0, len, m) = (r.count, n_now + n_out + 1, fft.len, fft.history);
        let mut z = DMatrix::<f64>::zeros(n, n_lag0);
        let mut now = vec![0.0; n_now + n_out];
        for t in 0..n {
            source.now(r.run, r.first + t * self.stride, &mut now);
            for (j, v) in now.iter().enumerate() {
                z[(t, j)] = *v;
            }
            z[(t, n_lag0 - 1)] = 1.0;
        }
        let mut buffer = pool
            .lock()
            .map(|mut p| p.pop())
            .unwrap_or(None)
            .unwrap_or_default();
        let mut zall = buffer.view(n, n_lag0 + self.feature_cols.len());
        zall.columns_mut(0, n_lag0).copy_from(&z);
        let mut g = 0;
        for (i, &c) in self.feature_cols.iter().enumerate() {
            while c > self.offset[g] + self.max_q[g] {
                g += 1; // the feature columns ascend, and so do the groups' offsets
            }
            let start = g * len + m - (c - self.offset[g]);
            zall.column_mut(n_lag0 + i)
                .copy_from_slice(&hist[start..start + n]);
        }
        let products = z.transpose() * &zall;
        if let Ok(mut p) = pool.lock() {
            p.push(buffer);
        }
        products
    }

    /// The head and tail vectors: every virtual column at t = −1 and at t = n − 1.
    fn edges(&self, sig: &[Vec<f64>], r: &RunRows) -> (Vec<f64>, Vec<f64>) {
        let (s, n) = (self.stride, r.count);
        let mut head = vec![0.0; self.nv];
        let mut tail = vec![0.0; self.nv];
        for g in 0..self.groups.len() {
            let rho = self.groups[g].1 as isize;
            for q in 0..=self.max_q[g] {
                let base = r.first as isize - rho - (q * s) as isize;
                head[self.offset[g] + q] = self.value(sig, g, base - s as isize);
                tail[self.offset[g] + q] = self.value(sig, g, base + ((n - 1) * s) as isize);
            }
        }
        (head, tail)
    }

    /// The history block of `AᵀA` (`ata` from row and column `n_now`) from G along the
    /// diagonals: G over the upper triangle of virtual columns, column by column from its
    /// up-left neighbour's G and D = HᵀH − TᵀT (`G(u, v) = G(u − 1, v − 1) + D(u − 1, v − 1)`,
    /// from the lag-0 row and column), D computed a block of columns at a time and G kept for
    /// one column: memory of a block, not of nv × nv (a fresh nv × nv was 1.5 GB for the
    /// main band, and first touches of fresh memory cost more than the sums on this machine).
    /// The lower triangle is the mirror: its walk adds the same D values in the same order.
    fn history_block(&self, sums: &Sums, ata: &mut DMatrix<f64>, n_now: usize, width: usize) {
        let nv = self.nv;
        let mut group_of_col = vec![(0usize, 0usize); nv];
        for g in 0..self.groups.len() {
            for q in 0..=self.max_q[g] {
                group_of_col[self.offset[g] + q] = (g, q);
            }
        }
        // Where each virtual column sits in `ata` (none, one, or several history features).
        let mut places: Vec<Vec<usize>> = vec![Vec::new(); nv];
        for (i, &c) in self.hist_cols.iter().enumerate() {
            places[c].push(n_now + i);
        }
        let width = width.min(nv).max(1);
        let mut d = vec![0.0f64; nv * width];
        let mut prev_g = vec![0.0f64; nv];
        let mut this_g = vec![0.0f64; nv];
        let mut prev_d = vec![0.0f64; nv];
        for v0 in (0..nv).step_by(width) {
            let w = width.min(nv - v0);
            gram_difference_columns(&sums.heads, &sums.tails, v0, w, &mut d);
            for j in 0..w {
                let v = v0 + j;
                let (g2, q2) = group_of_col[v];
                for u in 0..=v {
                    let (g1, q1) = group_of_col[u];
                    this_g[u] = if q2 == 0 {
                        sums.first[(g2, u)]
                    } else if q1 == 0 {
                        sums.first[(g1, v)]
                    } else {
                        prev_g[u - 1] + prev_d[u - 1]
                    };
                }
                for &pv in &places[v] {
                    for u in 0..=v {
                        for &pu in &places[u] {
                            ata[(pu, pv)] = this_g[u];
                            ata[(pv, pu)] = this_g[u];
                        }
                    }
                }
                std::mem::swap(&mut prev_g, &mut this_g);
                prev_d[..=v].copy_from_slice(&d[j * nv..j * nv + v + 1]);
            }
        }
    }

    /// `[now channels, history, bias]` × the same (`AᵀA`) and × the targets (`AᵀY`), and Σy².
    fn assemble(
        &self,
        sums: &Sums,
        n_now: usize,
        n_out: usize,
        block_columns: usize,
    ) -> (DMatrix<f64>, DMatrix<f64>, Vec<f64>) {
        let n_lag0 = n_now + n_out + 1;
        let p = n_now + self.hist_cols.len() + 1;
        let mut ata = DMatrix::<f64>::zeros(p, p);
        self.history_block(sums, &mut ata, n_now, block_columns);
        // The lag-0 values' rows and columns: the now channels, the bias, the targets.
        let now = &sums.now;
        let lag0: Vec<(usize, usize)> = (0..n_now)
            .map(|i| (i, i))
            .chain([(p - 1, n_now + n_out)])
            .collect();
        let history = |k: usize| now.column(n_lag0 + self.compact[self.hist_cols[k]]);
        for &(i, a) in &lag0 {
            for &(j, b) in &lag0 {
                ata[(i, j)] = now[(a, b)];
            }
            for k in 0..self.hist_cols.len() {
                let x = history(k)[a];
                ata[(i, n_now + k)] = x;
                ata[(n_now + k, i)] = x;
            }
        }
        let mut aty = DMatrix::<f64>::zeros(p, n_out);
        for o in 0..n_out {
            let t = n_now + o;
            for &(i, a) in &lag0 {
                aty[(i, o)] = now[(a, t)];
            }
            for k in 0..self.hist_cols.len() {
                aty[(n_now + k, o)] = history(k)[t];
            }
        }
        let yty = (0..n_out).map(|o| now[(n_now + o, n_now + o)]).collect();
        (ata, aty, yty)
    }
}

/// Columns of D = HᵀH − TᵀT computed at a time by [`Columns::history_block`] (nv × this
/// many values: 110 MB for the main band's 13 705 virtual columns).
const GRAM_BLOCK_COLUMNS: usize = 1024;

/// Columns `v0 .. v0 + w` of `HᵀH − TᵀT`, rows 0 to each column's diagonal, into `out`
/// (column j at `out[j·nv ..]`, nv = the width of `h`) by matrixmultiply's GEMM straight
/// into the output: sub-blocks of columns side by side (each by the same two products,
/// `TᵀT` subtracted onto `HᵀH` by the GEMM itself; no sum across threads: the same bits on
/// any thread count), each only down to its own last column's diagonal. nalgebra's
/// `tr_mul` takes a dot product per entry and was most of the fit.
fn gram_difference_columns(
    h: &DMatrix<f64>,
    t: &DMatrix<f64>,
    v0: usize,
    w: usize,
    out: &mut [f64],
) {
    use rayon::prelude::*;
    assert_eq!(h.shape(), t.shape(), "head and tail matrices of one shape");
    let (k, n) = h.shape();
    assert!(
        v0 + w <= n && out.len() >= w * n,
        "a block inside the matrix"
    );
    let piece = w.div_ceil(2 * rayon::current_num_threads()).max(1);
    // Column-major: (r, v) at v·k + r; the output's column pieces are disjoint slices.
    out[..w * n]
        .par_chunks_mut(piece * n)
        .enumerate()
        .for_each(|(b, columns)| {
            let c0 = v0 + b * piece;
            let pw = piece.min(v0 + w - c0);
            let m = c0 + pw; // rows 0 .. c0 + pw: the piece's part on and above the diagonal
            for (data, alpha, beta) in [(h.as_slice(), 1.0, 0.0), (t.as_slice(), -1.0, 1.0)] {
                // SAFETY: `data` holds k × n values with the strides given; `columns` holds
                // pw columns of n values, of which rows 0 .. m ≤ n are written.
                unsafe {
                    matrixmultiply::dgemm(
                        m,
                        k,
                        pw,
                        alpha,
                        data.as_ptr(),
                        k as isize,
                        1,
                        data.as_ptr().add(c0 * k),
                        1,
                        k as isize,
                        beta,
                        columns.as_mut_ptr(),
                        1,
                        n as isize,
                    );
                }
            }
        });
}

/// A reusable buffer for a matrix of at most its length (column-major), handed out as a
/// view of the shape asked for; its entries are whatever the last use left.
#[derive(Default)]
struct Buffer(Vec<f64>);

impl Buffer {
    fn view(&mut self, rows: usize, cols: usize) -> nalgebra::DMatrixViewMut<'_, f64> {
        if self.0.len() < rows * cols {
            self.0.resize(rows * cols, 0.0);
        }
        nalgebra::DMatrixViewMut::from_slice(&mut self.0[..rows * cols], rows, cols)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Toy {
        sig: Vec<Vec<Vec<f64>>>,
    }
    impl LagSource for Toy {
        fn signals(&self, run: usize) -> Vec<Vec<f64>> {
            self.sig[run].clone()
        }
        fn now(&self, run: usize, end: usize, out: &mut [f64]) {
            // Two now channels and one target, functions of the signals at `end`.
            let s = &self.sig[run];
            out[0] = s[0][end];
            out[1] = s[1][end] * 0.5 - 0.25;
            out[2] = s[0][end] - 2.0 * s[1][end.saturating_sub(3)];
        }
    }

    /// A block of columns of `HᵀH − TᵀT` is nalgebra's (a dot product per entry) on and
    /// above the diagonal, for blocks that the worker pieces do not divide.
    #[test]
    fn a_block_of_the_gram_difference_is_h_transpose_h_less_t_transpose_t() {
        let x = DMatrix::<f64>::from_fn(7, 37, |r, c| (((r * 13 + c * 7) % 19) as f64 - 9.0) / 5.0);
        let y = DMatrix::<f64>::from_fn(7, 37, |r, c| (((r * 5 + c * 11) % 17) as f64 - 8.0) / 3.0);
        let want = x.transpose() * &x - y.transpose() * &y;
        for (v0, w) in [(0, 37), (5, 11), (30, 7)] {
            let mut got = vec![f64::NAN; 37 * w];
            gram_difference_columns(&x, &y, v0, w, &mut got);
            for j in 0..w {
                for r in 0..=v0 + j {
                    let (g, e) = (got[j * 37 + r], want[(r, v0 + j)]);
                    assert!(
                        (g - e).abs() < 1e-12 * want.amax(),
                        "({r}, {}): {g} vs {e}",
                        v0 + j
                    );
                }
            }
        }
    }

    /// The lag-structured sums equal the direct ones, `Σ_rows a aᵀ` with every feature
    /// evaluated at every row by definition (the independent reference), for a stride that
    /// does not divide the lags, runs of different lengths and first rows, and lags that
    /// reach before the start.
    #[test]
    fn the_lag_gram_is_the_direct_gram() {
        let toy = Toy {
            sig: (0..3)
                .map(|r| {
                    (0..2)
                        .map(|u| {
                            (0..60 + 7 * r)
                                .map(|k| (((k * 31 + u * 17 + r * 5) % 23) as f64 - 11.0) / 7.0)
                                .collect()
                        })
                        .collect()
                })
                .collect(),
        };
        let history: Vec<LagFeature> = [(0, 1), (0, 2), (0, 5), (1, 4), (1, 12), (0, 13), (1, 0)]
            .iter()
            .map(|&(signal, lag)| LagFeature { signal, lag })
            .collect();
        let stride = 3;
        let rows: Vec<(usize, usize)> = [(0usize, 10usize, 12usize), (1, 4, 15), (2, 20, 10)]
            .iter()
            .flat_map(|&(run, first, count)| (0..count).map(move |t| (run, first + t * stride)))
            .collect();
        let (s, runs) = progressions(&rows).unwrap();
        assert_eq!(s, stride);
        let (ata, aty, yty, count) =
            normal_equations(&toy, 2, 1, &history, s, &runs, &|_| true).unwrap();
        assert_eq!(count, rows.len());
        // D a few columns at a time (blocks that do not divide the virtual columns): the
        // same sums in the same order.
        let by_3 =
            normal_equations_by_blocks(&toy, (2, 1), &history, s, &runs, &|_| true, 3).unwrap();
        assert_eq!((&by_3.0, &by_3.1), (&ata, &aty), "blocks of 3 columns");
        let p = 2 + history.len() + 1;
        let mut want = DMatrix::<f64>::zeros(p, p);
        let mut want_y = DMatrix::<f64>::zeros(p, 1);
        let mut want_yy = 0.0;
        for &(run, end) in &rows {
            let mut now = [0.0; 3];
            toy.now(run, end, &mut now);
            let mut a = vec![now[0], now[1]];
            for f in &history {
                a.push(if end >= f.lag {
                    toy.sig[run][f.signal][end - f.lag]
                } else {
                    0.0
                });
            }
            a.push(1.0);
            let a = nalgebra::DVector::from_vec(a);
            want += &a * a.transpose();
            want_y += &a * now[2];
            want_yy += now[2] * now[2];
        }
        assert!((&ata - &want).amax() < 1e-9 * want.amax(), "AᵀA differs");
        assert!(
            (&aty - &want_y).amax() < 1e-9 * want_y.amax(),
            "Aᵀy differs"
        );
        assert!((yty[0] - want_yy).abs() < 1e-9 * want_yy);
        assert!(
            progressions(&[(0, 1), (0, 3), (0, 4)]).is_none(),
            "uneven steps"
        );
        assert!(
            progressions(&[(0, 1), (0, 3), (1, 2), (1, 5)]).is_none(),
            "two strides"
        );
    }
}
