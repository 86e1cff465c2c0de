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
//! vectors. So the whole history block of `AᵀA` costs the row pass of the lag-0 entries
//! (rows × signal phases × virtual lags), two products over the runs (runs × virtual lags²)
//! and one pass along the diagonals — against rows × features² directly. The virtual lags
//! are every q from 0 to the largest a phase needs (the recursion walks through all of
//! them). The LSTM channels of the current sample, the bias and the targets are lag 0 only
//! and are summed row by row with the history features.
//!
//! The same sums as the direct normal equations over the same f32 feature values, in
//! another order (test: `the_lag_gram_is_the_direct_gram`).

use nalgebra::DMatrix;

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
    let cols = Columns::new(history, stride.max(1));
    let sums = cols.sum_runs(source, n_now, n_out, runs, progress)?;
    let gm = cols.diagonals(&sums);
    let (ata, aty, yty) = cols.assemble(&sums, &gm, n_now, n_out);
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

/// One run's share of the sums: the row pass (lag-0 groups × virtual columns, lag-0 values
/// × everything) and the head and tail vectors.
struct Part {
    first: DMatrix<f64>, // ng × nv: Σ_t u^ρ[t] · v(t) for each virtual column v
    now: DMatrix<f64>,   // n_lag0 × (n_lag0 + nf): lag-0 values × [lag-0 values, features]
    head: Vec<f64>,      // nv
    tail: Vec<f64>,      // nv
}

/// Every run's parts summed in order (`heads`/`tails`: one row per run).
struct Sums {
    first: DMatrix<f64>,
    now: DMatrix<f64>,
    heads: DMatrix<f64>,
    tails: DMatrix<f64>,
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
        // The per-run matrices (rows × virtual columns: hundreds of MB for the main band) live
        // in buffers that are reused from run to run, one per concurrent worker, instead of
        // fresh zeroed allocations: every entry is written before it is read, and a fresh
        // allocation each run cost its size again in page faults (a quarter of the fit).
        let scratch_pool = std::sync::Mutex::new(Vec::<Scratch>::new());
        let mut sums = Sums {
            first: DMatrix::<f64>::zeros(ng, nv),
            now: DMatrix::<f64>::zeros(n_lag0, n_lag0 + nf),
            heads: DMatrix::<f64>::zeros(runs.len(), nv),
            tails: DMatrix::<f64>::zeros(runs.len(), nv),
        };
        for (c, chunk) in runs.chunks(8).enumerate() {
            let parts: Vec<Part> = chunk
                .par_iter()
                .map(|r| self.part(source, r, n_now, n_out, &scratch_pool))
                .collect();
            for (k, p) in parts.into_iter().enumerate() {
                sums.first += p.first;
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
        Some(sums)
    }

    /// One run's part, in a worker's reusable buffers from `pool`.
    fn part(
        &self,
        source: &dyn LagSource,
        r: &RunRows,
        n_now: usize,
        n_out: usize,
        pool: &std::sync::Mutex<Vec<Scratch>>,
    ) -> Part {
        let (s, nv, ng) = (self.stride, self.nv, self.groups.len());
        let n_lag0 = n_now + n_out + 1;
        let mut scratch = pool
            .lock()
            .map(|mut p| p.pop())
            .unwrap_or(None)
            .unwrap_or_default();
        let sig = source.signals(r.run);
        let n = r.count;
        let mut av = scratch.av.view(n, nv);
        let mut z = DMatrix::<f64>::zeros(n, n_lag0);
        let mut now = vec![0.0; n_now + n_out];
        // Column by column (nalgebra stores columns contiguously; row by row, every write
        // was a cache miss and the fill took most of the fit).
        for g in 0..ng {
            let rho = self.groups[g].1 as isize;
            for q in 0..=self.max_q[g] {
                let base = r.first as isize - rho - (q * s) as isize;
                let col = av.column_mut(self.offset[g] + q);
                for (t, v) in col.into_iter().enumerate() {
                    *v = self.value(&sig, g, base + (t * s) as isize);
                }
            }
        }
        for t in 0..n {
            let end = r.first + t * s;
            source.now(r.run, end, &mut now);
            for (j, v) in now.iter().enumerate() {
                z[(t, j)] = *v;
            }
            z[(t, n_now + n_out)] = 1.0;
        }
        let mut a0 = scratch.a0.view(n, ng);
        for (g, &c) in self.offset.iter().enumerate() {
            a0.set_column(g, &av.column(c));
        }
        let first = a0.transpose() * &av;
        let mut zall = scratch.zall.view(n, n_lag0 + self.feature_cols.len());
        zall.columns_mut(0, n_lag0).copy_from(&z);
        for (i, &c) in self.feature_cols.iter().enumerate() {
            zall.set_column(n_lag0 + i, &av.column(c));
        }
        let now_m = z.transpose() * &zall;
        let mut head = vec![0.0; nv];
        let mut tail = vec![0.0; nv];
        for g in 0..ng {
            let rho = self.groups[g].1 as isize;
            for q in 0..=self.max_q[g] {
                // t = −1 and t = n − 1 of u^ρ at lag q.
                let base = r.first as isize - rho - (q * s) as isize;
                head[self.offset[g] + q] = self.value(&sig, g, base - s as isize);
                tail[self.offset[g] + q] = self.value(&sig, g, base + ((n - 1) * s) as isize);
            }
        }
        if let Ok(mut p) = pool.lock() {
            p.push(scratch);
        }
        Part {
            first,
            now: now_m,
            head,
            tail,
        }
    }

    /// G over every pair of virtual columns: D = HᵀH − TᵀT, then G along the diagonals
    /// from its lag-0 row and column, in D's own storage: column by column (nalgebra stores
    /// columns contiguously), each entry from its up-left neighbour's G and D, the previous
    /// column's D kept aside before it was overwritten (the same sums as into a separate
    /// matrix, without another nv × nv).
    fn diagonals(&self, sums: &Sums) -> DMatrix<f64> {
        let nv = self.nv;
        let mut gm = gram_difference(&sums.heads, &sums.tails);
        let mut group_of_col = vec![(0usize, 0usize); nv];
        for g in 0..self.groups.len() {
            for q in 0..=self.max_q[g] {
                group_of_col[self.offset[g] + q] = (g, q);
            }
        }
        let mut prev_d = vec![0.0f64; nv];
        let mut this_d = vec![0.0f64; nv];
        for v in 0..nv {
            let (g2, q2) = group_of_col[v];
            this_d.copy_from_slice(gm.column(v).as_slice());
            for u in 0..nv {
                let (g1, q1) = group_of_col[u];
                // (At q1 = q2 = 0 the column's value, as the lag-0 column was always written last.)
                gm[(u, v)] = if q2 == 0 {
                    sums.first[(g2, u)]
                } else if q1 == 0 {
                    sums.first[(g1, v)]
                } else {
                    gm[(u - 1, v - 1)] + prev_d[u - 1]
                };
            }
            std::mem::swap(&mut prev_d, &mut this_d);
        }
        gm
    }

    /// `[now channels, history, bias]` × the same (`AᵀA`) and × the targets (`AᵀY`), and Σy².
    fn assemble(
        &self,
        sums: &Sums,
        gm: &DMatrix<f64>,
        n_now: usize,
        n_out: usize,
    ) -> (DMatrix<f64>, DMatrix<f64>, Vec<f64>) {
        let n_lag0 = n_now + n_out + 1;
        let p = n_now + self.hist_cols.len() + 1;
        // Where each input of the result sits among the lag-0 values or the virtual columns.
        #[derive(Clone, Copy)]
        enum At {
            Lag0(usize),
            Virtual(usize),
        }
        let at: Vec<At> = (0..n_now)
            .map(At::Lag0)
            .chain(self.hist_cols.iter().map(|&c| At::Virtual(c)))
            .chain([At::Lag0(n_now + n_out)])
            .collect();
        let now = &sums.now;
        let entry = |a: At, b: At| -> f64 {
            match (a, b) {
                (At::Lag0(i), At::Lag0(j)) => now[(i, j)],
                (At::Lag0(i), At::Virtual(v)) | (At::Virtual(v), At::Lag0(i)) => {
                    now[(i, n_lag0 + self.compact[v])]
                }
                (At::Virtual(u), At::Virtual(v)) => gm[(u, v)],
            }
        };
        let mut ata = DMatrix::<f64>::zeros(p, p);
        for i in 0..p {
            for j in 0..p {
                ata[(i, j)] = entry(at[i], at[j]);
            }
        }
        let mut aty = DMatrix::<f64>::zeros(p, n_out);
        for i in 0..p {
            for o in 0..n_out {
                aty[(i, o)] = entry(at[i], At::Lag0(n_now + o));
            }
        }
        let yty = (0..n_out).map(|o| now[(n_now + o, n_now + o)]).collect();
        (ata, aty, yty)
    }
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

/// One worker's buffers for [`normal_equations`]' per-run matrices.
#[derive(Default)]
struct Scratch {
    av: Buffer,
    a0: Buffer,
    zall: Buffer,
}

/// `HᵀH − TᵀT` by matrixmultiply's GEMM straight into the output: its column blocks
/// computed side by side (each block by the same two products, `TᵀT` subtracted onto `HᵀH`
/// by the GEMM itself; no sum across threads: the same bits on any thread count), each block
/// only down to its diagonal and the lower triangle mirrored from the upper. nalgebra's
/// `tr_mul` takes a dot product per entry and was most of the fit; per-block buffers and a
/// separate `TᵀT` cost their size again in page faults.
fn gram_difference(h: &DMatrix<f64>, t: &DMatrix<f64>) -> DMatrix<f64> {
    use rayon::prelude::*;
    assert_eq!(h.shape(), t.shape(), "head and tail matrices of one shape");
    let (k, n) = h.shape();
    let mut out = DMatrix::<f64>::zeros(n, n);
    if n == 0 {
        return out;
    }
    let block = n.div_ceil(16).max(1);
    // Column-major: (r, v) at v·k + r; the output's column blocks are disjoint slices.
    out.as_mut_slice()
        .par_chunks_mut(block * n)
        .enumerate()
        .for_each(|(b, columns)| {
            let c0 = b * block;
            let w = block.min(n - c0);
            let m = c0 + w; // rows 0 .. c0 + w: the block's part on and above the diagonal
            for (data, alpha, beta) in [(h.as_slice(), 1.0, 0.0), (t.as_slice(), -1.0, 1.0)] {
                // SAFETY: `data` holds k × n values with the strides given; `columns` holds
                // the w columns c0 .. c0 + w of the n × n output, of which rows 0 .. m are
                // written.
                unsafe {
                    matrixmultiply::dgemm(
                        m,
                        k,
                        w,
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
    // The lower triangle from the upper (outside the diagonal blocks, which hold both).
    for j in 0..n {
        let c0 = j / block * block;
        for r in 0..c0 {
            out[(j, r)] = out[(r, j)];
        }
    }
    out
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

    /// The blocked, mirrored `HᵀH − TᵀT` is nalgebra's (a dot product per entry), for a
    /// width that the 16 column blocks do not divide.
    #[test]
    fn the_blocked_gram_difference_is_h_transpose_h_less_t_transpose_t() {
        let x = DMatrix::<f64>::from_fn(7, 37, |r, c| (((r * 13 + c * 7) % 19) as f64 - 9.0) / 5.0);
        let y = DMatrix::<f64>::from_fn(7, 37, |r, c| (((r * 5 + c * 11) % 17) as f64 - 8.0) / 3.0);
        let want = x.transpose() * &x - y.transpose() * &y;
        let got = gram_difference(&x, &y);
        assert!(
            (&got - &want).amax() < 1e-12 * want.amax(),
            "{got} vs {want}"
        );
        assert_eq!(got, got.transpose(), "symmetric");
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
