//! A least-squares start for the linear skip path (`"skip_init": "least_squares"`): before
//! the first epoch, the skip's weights and bias are set to the ridge-regression fit of the
//! normalised targets on the skip's own inputs (the last sample of each training window:
//! the inputs and, with a memory front-end, its delayed and Laguerre channels). The LSTM
//! then starts from the best linear estimator on those channels and learns what is left.
//!
//! Why: `scripts/memory_study.py`'s linear fits on the same channels beat the trained LSTMs
//! (datasets/wheels-160: ≈ 1.1–1.3 mm band-limited road against the LSTM's 1.9–2.5 mm) —
//! gradient descent had not found the linear part that a closed-form fit gets exactly.

use crate::dataset::{Dataset, Window};
use crate::error::{Error, Result};
use nalgebra::DMatrix;

/// Every `STRIDE`-th training window enters the fit (neighbouring windows are nearly the
/// same sample; 1 in 10 keeps ≈ 10⁵ rows for a shipped dataset).
const STRIDE: usize = 10;

/// Ridge parameter relative to the number of rows: the features are standardised (unit
/// variance), so this shrinks by ≈ 10⁻⁴ of each feature's own weight — enough to keep the
/// normal equations of nearly collinear Laguerre channels well posed, too little to bias the fit.
const RIDGE: f64 = 1e-4;

/// Fit `y ≈ W·x + b` over the windows' last samples. Returns `W` as `[inputs, outputs]`
/// row-major (burn's `Linear` layout) and `b`.
pub fn fit(ds: &Dataset, windows: &[Window]) -> Result<(Vec<f32>, Vec<f32>)> {
    let n_in = ds.manifest.input_names.len();
    let n_out = ds.manifest.output_names.len();
    let rows: Vec<Window> = windows.iter().step_by(STRIDE).copied().collect();
    fit_rows(n_in, n_out, rows.len(), RIDGE, |r, x, y| {
        let mut last = Vec::with_capacity(n_in);
        ds.last_inputs(rows[r], &mut last);
        x.copy_from_slice(&last);
        ds.window_targets(rows[r], y);
    })
}

/// The FIR read-out's fit (`model.fir`): the targets on the LSTM channels of the last sample
/// and the history features; one fit per start-up band (`config.startup`): the last band (or
/// the only one) on every `fit_every_windows`-th training window that ends in it, each earlier
/// band on every `fit_every_samples`-th sample of the training runs in it. The ridge is
/// `config.ridge`, or with `config.ridge_candidates` the candidate of least error per band and
/// output on the same rows of the `validation` runs (then also returned, per band). Returns
/// `W` as `[inputs, bands·outputs]` row-major (band b's outputs at columns `b·outputs..`), `b`.
///
/// Features that are zero on every row of a start-up band (taps and blocks older than the
/// band's oldest age) are left out of that band's fit (their weights are 0): the normal
/// equations of the early bands are a fraction of the full size. With noise levels
/// (`config.noise`) each band is fitted once per level from the same sums, with
/// `count·level·noise` added to `AᵀA` (`noise`: the features' noise covariance at case 1,
/// [`crate::model::noise_level::noise_covariance`]); read-out `band·levels + level`.
pub fn fit_fir(
    ds: &Dataset,
    fir: &super::FirInputs,
    windows: &[Window],
    validation: &[Window],
    config: &crate::model::fir::FirConfig,
    noise: Option<&DMatrix<f64>>,
    method: GramMethod,
    progress: &dyn Fn(usize, usize) -> bool,
) -> Result<(Vec<f32>, Vec<f32>, Vec<RidgeChoice>)> {
    let n_ch = ds.manifest.input_names.len();
    let n_out = ds.manifest.output_names.len();
    let layout = fir.layout();
    let n_in = n_ch + layout.extra();
    let levels = &layout.levels;
    if layout.adaptive() && noise.is_none_or(|s| s.nrows() != n_in) {
        return Err(Error::Invalid(
            "model.fir.noise: the fit needs the features' noise covariance".into(),
        ));
    }
    // The features that are not zero on every row of a band whose ages end before `hi`.
    let active = |hi: Option<usize>| -> Vec<usize> {
        let hi = hi.unwrap_or(usize::MAX);
        let n = layout.inputs;
        let mut keep: Vec<usize> = (0..n_ch).collect();
        let mut o = n_ch;
        for &l in &layout.lags {
            if l < hi {
                keep.extend(o..o + n);
            }
            o += n;
        }
        for j in 0..layout.count {
            if j * layout.block < hi {
                keep.extend(o..o + n);
            }
            o += n;
        }
        keep
    };
    // Rows summed so far, of `total` (set once every band's rows are listed).
    let (done, total) = (std::cell::Cell::new(0usize), std::cell::Cell::new(0usize));
    let tick = |rows: usize| {
        done.set(done.get() + rows);
        progress(done.get(), total.get())
    };
    // The lag-structured sums (`lag_gram`) when the rows are a stride per run, else row by row.
    let lag_gram = |rows: &[Window], keep: &[usize]| -> Option<Result<Gram>> {
        let listed: Vec<(usize, usize)> = rows
            .iter()
            .map(|w| (w.run as usize, w.end as usize))
            .collect();
        let (stride, runs) = super::lag_gram::progressions(&listed)?;
        let n = layout.inputs;
        let taps = layout.lags.len() * n;
        let history: Vec<super::lag_gram::LagFeature> = keep[n_ch..]
            .iter()
            .map(|&f| {
                let e = f - n_ch;
                if e < taps {
                    super::lag_gram::LagFeature {
                        signal: e % n,
                        lag: layout.lags[e / n],
                    }
                } else {
                    super::lag_gram::LagFeature {
                        signal: n + (e - taps) % n,
                        lag: (e - taps) / n * layout.block,
                    }
                }
            })
            .collect();
        let source = FirLagSource { ds, fir };
        let sums =
            super::lag_gram::normal_equations(&source, n_ch, n_out, &history, stride, &runs, &tick);
        Some(match sums {
            None => Err(Error::Invalid(
                "stopped during the read-out's least-squares fit".into(),
            )),
            Some((ata, aty, yty, count)) => Ok(Gram {
                n_in: keep.len(),
                n_out,
                count,
                ata,
                aty,
                yty,
            }),
        })
    };
    let gram = |rows: &[Window], keep: &[usize]| {
        if method == GramMethod::Lags
            && keep[..n_ch.min(keep.len())].iter().copied().eq(0..n_ch)
            && let Some(g) = lag_gram(rows, keep)
        {
            return g;
        }
        Gram::of_rows(
            keep.len(),
            n_out,
            rows.len(),
            |r, x, y| {
                let (mut last, mut extra) = (Vec::with_capacity(n_ch), Vec::new());
                ds.last_inputs(rows[r], &mut last);
                fir.window_features(ds, rows[r], &mut extra);
                for (xi, &f) in x.iter_mut().zip(keep) {
                    *xi = if f < n_ch { last[f] } else { extra[f - n_ch] };
                }
                ds.window_targets(rows[r], y);
            },
            &tick,
        )
    };
    let candidates = &config.ridge_candidates;
    // One band's read-outs, one per noise level: (W over every feature, b) and the ridge
    // choices.
    type Fitted = Vec<((Vec<f32>, Vec<f32>), Option<RidgeChoice>)>;
    let fit = |rows: &[Window], held: &[Window], lo: usize, keep: &[usize]| -> Result<Fitted> {
        let train = gram(rows, keep)?;
        let validation = if candidates.is_empty() {
            None
        } else {
            let v = gram(held, keep)?;
            if v.count == 0 {
                return Err(Error::Invalid(
                    "ridge_candidates: the validation split has no rows to choose the ridge on"
                        .into(),
                ));
            }
            Some(v)
        };
        let spread = |(w, b): (Vec<f32>, Vec<f32>)| {
            let mut full = vec![0.0f32; n_in * n_out];
            for (i, &f) in keep.iter().enumerate() {
                full[f * n_out..][..n_out].copy_from_slice(&w[i * n_out..][..n_out]);
            }
            (full, b)
        };
        let mut out = Vec::with_capacity(levels.len());
        for &level in levels {
            let load = |g: &Gram| match noise {
                Some(sigma) if level > 0.0 => g.with_noise(sigma, keep, level),
                _ => g.clone(),
            };
            match &validation {
                None => {
                    // The noise added inside the solve: no copy of the Gram per level.
                    let term = noise
                        .filter(|_| level > 0.0)
                        .map(|sigma| (sigma, keep, level));
                    let coef = train.solve_with_noise(term, &vec![config.ridge; n_out])?;
                    out.push((spread(train.split(&coef)), None));
                }
                Some(v) => {
                    let train = load(&train);
                    let (wb, mut choice) = fit_validated(&train, &load(v), candidates, lo)?;
                    choice.noise_level = level;
                    out.push((spread(wb), Some(choice)));
                }
            }
        }
        Ok(out)
    };
    let edges = &layout.edges;
    let band_error = |lo: usize, hi: Option<usize>, e: Error| {
        if edges.is_empty() {
            return e;
        }
        let hi = hi.map_or("on".to_string(), |h| format!("to {h}"));
        Error::Invalid(format!(
            "model.fir.startup: the read-out of ages {lo} {hi} samples: {e}"
        ))
    };
    let runs_of = |windows: &[Window]| {
        let mut runs: Vec<u32> = windows.iter().map(|w| w.run).collect();
        runs.sort_unstable();
        runs.dedup();
        runs
    };
    let (runs, held_runs) = (runs_of(windows), runs_of(validation));
    let every = config.startup.as_ref().map_or(1, |s| s.fit_every_samples);
    // A start-up band's rows: every `every`-th sample of each run in [lo, hi).
    let band_rows = |runs: &[u32], lo: usize, hi: usize| -> Vec<Window> {
        runs.iter()
            .flat_map(|&run| {
                let samples = ds.runs[run as usize].samples;
                (lo..hi.min(samples)).step_by(every).map(move |end| Window {
                    run,
                    end: end as u32,
                })
            })
            .collect()
    };
    // The last band's rows: the windows that end in it.
    let last_rows = |windows: &[Window], lo: usize| -> Vec<Window> {
        windows
            .iter()
            .filter(|w| w.end as usize >= lo)
            .step_by(config.fit_every_windows.max(1))
            .copied()
            .collect()
    };
    // Every band's rows (training, validation), its first age and its end.
    let mut bands_rows = Vec::with_capacity(edges.len() + 1);
    let mut lo = 0;
    for hi in edges.iter().copied().map(Some).chain([None]) {
        let (rows, held) = match hi {
            Some(hi) => (band_rows(&runs, lo, hi), band_rows(&held_runs, lo, hi)),
            None => (last_rows(windows, lo), last_rows(validation, lo)),
        };
        bands_rows.push((rows, held, lo, hi));
        if let Some(hi) = hi {
            lo = hi;
        }
    }
    let held_used = !candidates.is_empty();
    total.set(
        bands_rows
            .iter()
            .map(|(r, h, _, _)| r.len() + if held_used { h.len() } else { 0 })
            .sum(),
    );
    let mut fits = Vec::with_capacity(bands_rows.len() * levels.len());
    let mut choices = Vec::new();
    for (rows, held, lo, hi) in &bands_rows {
        let band = fit(rows, held, *lo, &active(*hi)).map_err(|e| band_error(*lo, *hi, e))?;
        for (wb, choice) in band {
            fits.push(wb);
            choices.extend(choice);
        }
    }
    let readouts = fits.len();
    let mut w = vec![0.0f32; n_in * readouts * n_out];
    let mut bias = vec![0.0f32; readouts * n_out];
    for (r, (wr, br)) in fits.iter().enumerate() {
        for j in 0..n_in {
            w[(j * readouts + r) * n_out..][..n_out].copy_from_slice(&wr[j * n_out..][..n_out]);
        }
        bias[r * n_out..][..n_out].copy_from_slice(br);
    }
    Ok((w, bias, choices))
}

/// How the read-out's normal equations are summed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GramMethod {
    /// From the features' lag structure ([`super::lag_gram`]) wherever a band's rows are
    /// one stride per run (the training windows and start-up rows are); row by row otherwise.
    Lags,
    /// Row by row, `Σ a aᵀ` (the reference the lag method is tested against).
    Rows,
}

/// The read-out's features for the lag-structured sums: the history signals of a run and
/// the LSTM channels and targets of a row.
struct FirLagSource<'a> {
    ds: &'a Dataset,
    fir: &'a super::FirInputs,
}

impl super::lag_gram::LagSource for FirLagSource<'_> {
    fn signals(&self, run: usize) -> Vec<Vec<f64>> {
        self.fir.history_signals(self.ds, run)
    }

    fn now(&self, run: usize, end: usize, out: &mut [f64]) {
        let w = Window {
            run: run as u32,
            end: end as u32,
        };
        let (mut x, mut y) = (Vec::new(), Vec::new());
        self.ds.last_inputs(w, &mut x);
        self.ds.window_targets(w, &mut y);
        for (o, v) in out.iter_mut().zip(x.iter().chain(&y)) {
            *o = *v as f64;
        }
    }
}

/// Rows per block of the normal equations, and blocks computed side by side (a fixed
/// number, so the sums run in the same order on any machine: deterministic).
const BLOCK_ROWS: usize = 2048;
const PARTS: usize = 4;

/// The ridge fit over `count` rows with shrinkage `ridge·count` (the bias is not shrunk);
/// `fill(r, x, y)` writes row `r`'s inputs into `x` (length `n_in`) and its targets into
/// `y` (cleared first).
fn fit_rows(
    n_in: usize,
    n_out: usize,
    count: usize,
    ridge: f64,
    fill: impl Fn(usize, &mut [f32], &mut Vec<f32>) + Sync,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let gram = Gram::of_rows(n_in, n_out, count, fill, &|_| true)?;
    let coef = gram.solve(&vec![ridge; n_out])?;
    Ok(gram.split(&coef))
}

/// The normal equations of a set of rows: `AᵀA`, `AᵀY` and `Σ y²` per output, where `A`
/// holds the inputs and a 1 for the bias.
#[derive(Clone)]
pub(crate) struct Gram {
    n_in: usize,
    n_out: usize,
    count: usize,
    ata: DMatrix<f64>,
    aty: DMatrix<f64>,
    yty: Vec<f64>,
}

impl Gram {
    /// Sum the normal equations over `count` rows; `fill` as in `fit_rows`. `progress(rows)`
    /// is told each group of rows summed and stops the sums (an error) by returning false.
    pub(crate) fn of_rows(
        n_in: usize,
        n_out: usize,
        count: usize,
        fill: impl Fn(usize, &mut [f32], &mut Vec<f32>) + Sync,
        progress: &dyn Fn(usize) -> bool,
    ) -> Result<Gram> {
        use rayon::prelude::*;
        let p = n_in + 1;
        // The rows in a fixed number of contiguous parts (the same on any machine), each
        // summed block by block into its own AᵀA, Aᵀ[Y] and Σ y² (buffers allocated once:
        // a fresh p × p product per block was a page fault per entry at ≈ 4000 features),
        // the parts added in order at the end: deterministic on any thread count.
        let parts = PARTS.min(count.div_ceil(BLOCK_ROWS)).max(1);
        let bound = |k: usize| k * count / parts;
        struct Part {
            ata: Vec<f64>,
            aty: Vec<f64>,
            yy: Vec<f64>,
            a: Vec<f64>,
            t: Vec<f64>,
        }
        let mut accs: Vec<Part> = (0..parts)
            .map(|_| Part {
                ata: vec![0.0; p * p],
                aty: vec![0.0; p * n_out],
                yy: vec![0.0; n_out],
                a: vec![0.0; BLOCK_ROWS * p],
                t: vec![0.0; BLOCK_ROWS * n_out],
            })
            .collect();
        let rounds = (0..parts)
            .map(|k| (bound(k + 1) - bound(k)).div_ceil(BLOCK_ROWS))
            .max()
            .unwrap_or(0);
        for round in 0..rounds {
            let done: Vec<Result<usize>> = accs
                .par_iter_mut()
                .enumerate()
                .map(|(k, acc)| {
                    let start = bound(k) + round * BLOCK_ROWS;
                    let end = bound(k + 1);
                    if start >= end {
                        return Ok(0);
                    }
                    let len = BLOCK_ROWS.min(end - start);
                    let (mut x, mut y) = (vec![0.0f32; n_in], Vec::new());
                    for r in 0..len {
                        y.clear();
                        fill(start + r, &mut x, &mut y);
                        if y.len() != n_out {
                            return Err(Error::Invalid(format!(
                                "least-squares fit: a sample has {} targets, expected {n_out}",
                                y.len()
                            )));
                        }
                        for (j, v) in x.iter().enumerate() {
                            acc.a[r * p + j] = *v as f64;
                        }
                        acc.a[r * p + n_in] = 1.0;
                        for (j, v) in y.iter().enumerate() {
                            acc.t[r * n_out + j] = *v as f64;
                            acc.yy[j] += (*v as f64) * (*v as f64);
                        }
                    }
                    // SAFETY: the buffers hold exactly the shapes and strides passed (the
                    // first `len` rows of `a` and `t`).
                    unsafe {
                        let ap = acc.a.as_ptr();
                        matrixmultiply::dgemm(
                            p,
                            len,
                            p,
                            1.0,
                            ap,
                            1,
                            p as isize,
                            ap,
                            p as isize,
                            1,
                            1.0,
                            acc.ata.as_mut_ptr(),
                            p as isize,
                            1,
                        );
                        matrixmultiply::dgemm(
                            p,
                            len,
                            n_out,
                            1.0,
                            ap,
                            1,
                            p as isize,
                            acc.t.as_ptr(),
                            n_out as isize,
                            1,
                            1.0,
                            acc.aty.as_mut_ptr(),
                            n_out as isize,
                            1,
                        );
                    }
                    Ok(len)
                })
                .collect();
            let mut rows = 0;
            for d in done {
                rows += d?;
            }
            if !progress(rows) {
                return Err(Error::Invalid(
                    "stopped during the read-out's least-squares fit".into(),
                ));
            }
        }
        let mut ata = DMatrix::<f64>::zeros(p, p);
        let mut aty = DMatrix::<f64>::zeros(p, n_out);
        let mut yty = vec![0.0f64; n_out];
        for acc in &accs {
            ata += DMatrix::from_row_slice(p, p, &acc.ata);
            aty += DMatrix::from_row_slice(p, n_out, &acc.aty);
            for (s, v) in yty.iter_mut().zip(&acc.yy) {
                *s += v;
            }
        }
        Ok(Gram {
            n_in,
            n_out,
            count,
            ata,
            aty,
            yty,
        })
    }

    /// The normal equations of the same rows with white sensor noise of `level` × case 1 on
    /// the inputs, in expectation: `AᵀA + count·level·Σ` (`sigma`: the noise covariance of
    /// every feature at case 1; `keep[i]`: the feature of this Gram's input `i`). The noise
    /// is independent of the targets: `AᵀY` and `Σ y²` stay.
    pub(crate) fn with_noise(&self, sigma: &DMatrix<f64>, keep: &[usize], level: f64) -> Gram {
        let mut g = self.clone();
        let s = self.count as f64 * level;
        for (i, &fi) in keep.iter().enumerate() {
            for (j, &fj) in keep.iter().enumerate() {
                g.ata[(i, j)] += s * sigma[(fi, fj)];
            }
        }
        g
    }

    /// The coefficients (`p × n_out`, the bias last) with shrinkage `ridge[o]·count` for
    /// output `o`; one Cholesky factor per distinct ridge.
    pub(crate) fn solve(&self, ridge: &[f64]) -> Result<DMatrix<f64>> {
        self.solve_with_noise(None, ridge)
    }

    /// [`Self::solve`] of [`Self::with_noise`]`(sigma, keep, level)` for `noise` =
    /// `Some((sigma, keep, level))`, without the copy of `AᵀA` that makes (the same sums in
    /// the same order: `(AᵀA + count·level·Σ) + ridge`).
    pub(crate) fn solve_with_noise(
        &self,
        noise: Option<(&DMatrix<f64>, &[usize], f64)>,
        ridge: &[f64],
    ) -> Result<DMatrix<f64>> {
        let p = self.n_in + 1;
        let noisy = |i: usize, j: usize| -> f64 {
            match noise {
                Some((sigma, keep, level)) if i < keep.len() && j < keep.len() => {
                    self.ata[(i, j)] + self.count as f64 * level * sigma[(keep[i], keep[j])]
                }
                _ => self.ata[(i, j)],
            }
        };
        if self.count < p {
            return Err(Error::Invalid(format!(
                "least-squares fit: {} training samples are too few to fit {p} coefficients per output",
                self.count
            )));
        }
        let mut coef = DMatrix::<f64>::zeros(p, self.n_out);
        let mut done = vec![false; self.n_out];
        for o in 0..self.n_out {
            if done[o] {
                continue;
            }
            let lambda = ridge[o] * self.count as f64;
            // The bias column is not shrunk. Cholesky by faer (blocked, on both cores:
            // ≈ 6× nalgebra's at the read-out's 3700 unknowns).
            let ata = faer::Mat::<f64>::from_fn(p, p, |i, j| {
                noisy(i, j) + if i == j && i < self.n_in { lambda } else { 0.0 }
            });
            let chol = ata.llt(faer::Side::Lower).map_err(|_| {
                Error::Invalid(
                    "least-squares fit: the normal equations are not positive definite (non-finite inputs?)"
                        .into(),
                )
            })?;
            let rhs = faer::Mat::<f64>::from_fn(p, self.n_out, |i, j| self.aty[(i, j)]);
            let solved = {
                use faer::linalg::solvers::Solve;
                let x = chol.solve(&rhs);
                DMatrix::<f64>::from_fn(p, self.n_out, |i, j| x[(i, j)])
            }; // p × n_out
            for q in o..self.n_out {
                if !done[q] && ridge[q] == ridge[o] {
                    coef.set_column(q, &solved.column(q));
                    done[q] = true;
                }
            }
        }
        if coef.iter().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(
                "least-squares fit: the fit is not finite".into(),
            ));
        }
        Ok(coef)
    }

    /// Mean squared error per output of `coef` over these rows, from the sums alone:
    /// `(yᵀy − 2 cᵀAᵀy + cᵀAᵀA c) / count`.
    pub(crate) fn mse(&self, coef: &DMatrix<f64>) -> Vec<f64> {
        (0..self.n_out)
            .map(|o| {
                let c = coef.column(o);
                let cross = c.dot(&self.aty.column(o));
                let quad = c.dot(&(&self.ata * c));
                ((self.yty[o] - 2.0 * cross + quad) / self.count.max(1) as f64).max(0.0)
            })
            .collect()
    }

    /// `W` as `[inputs, outputs]` row-major and `b`, in f32.
    fn split(&self, coef: &DMatrix<f64>) -> (Vec<f32>, Vec<f32>) {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let w = (0..n_in)
            .flat_map(|j| (0..n_out).map(move |o| (j, o)))
            .map(|(j, o)| coef[(j, o)] as f32)
            .collect();
        let b = (0..n_out).map(|o| coef[(n_in, o)] as f32).collect();
        (w, b)
    }
}

/// The validation-chosen ridge of one band: the validation error of each candidate per
/// output, and the ridge chosen per output.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RidgeChoice {
    /// The band's first age, samples.
    pub from_age_samples: usize,
    /// The noise level of the read-out (multiples of case 1; 0 without `model.fir.noise`).
    pub noise_level: f64,
    /// Its rows: training, validation.
    pub training_rows: usize,
    pub validation_rows: usize,
    /// The candidates, as given.
    pub candidates: Vec<f64>,
    /// `validation_mse[c][o]`: candidate `c`'s validation mean squared error on output `o`
    /// (normalised units).
    pub validation_mse: Vec<Vec<f64>>,
    /// The ridge chosen per output (the candidate of least validation error).
    pub chosen: Vec<f64>,
}

/// Fit the rows of `train` with each candidate ridge, score each on `validation`, and keep
/// per output the candidate of least validation error.
fn fit_validated(
    train: &Gram,
    validation: &Gram,
    candidates: &[f64],
    from_age: usize,
) -> Result<((Vec<f32>, Vec<f32>), RidgeChoice)> {
    let n_out = train.n_out;
    let mut scores = Vec::with_capacity(candidates.len());
    let mut coefs = Vec::with_capacity(candidates.len());
    for &r in candidates {
        let coef = train.solve(&vec![r; n_out])?;
        scores.push(validation.mse(&coef));
        coefs.push(coef);
    }
    let mut best = DMatrix::<f64>::zeros(train.n_in + 1, n_out);
    let mut chosen = vec![0.0; n_out];
    for o in 0..n_out {
        // The first of equal scores: the smallest-index candidate wins ties (deterministic).
        let c = (0..candidates.len())
            .min_by(|&a, &b| scores[a][o].total_cmp(&scores[b][o]))
            .unwrap_or(0);
        best.set_column(o, &coefs[c].column(o));
        chosen[o] = candidates[c];
    }
    let choice = RidgeChoice {
        from_age_samples: from_age,
        noise_level: 0.0,
        training_rows: train.count,
        validation_rows: validation.count,
        candidates: candidates.to_vec(),
        validation_mse: scores,
        chosen,
    };
    Ok((train.split(&best), choice))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Recovers the linear map that made the data (the independent reference), to the
    /// ridge's shrinkage: y = W·x + b + noise on 3 inputs, 2 outputs.
    #[test]
    fn recovers_the_map_that_made_the_data() {
        let w_true = [[0.5, -1.0], [2.0, 1.5], [0.0, -0.25]]; // [input][output]
        let b_true = [0.1, -0.3];
        let x_of = |r: usize, j: usize| {
            (((r * 7 + j * 13) % 17) as f32 / 8.0 - 1.0) * (1.0 + j as f32 * 0.1)
        };
        let noise = |r: usize, o: usize| ((r * 31 + o * 7) % 11) as f32 * 1e-3 - 5e-3;
        let (w, b) = fit_rows(3, 2, 5000, RIDGE, |r, x, y| {
            for (j, v) in x.iter_mut().enumerate() {
                *v = x_of(r, j);
            }
            for o in 0..2 {
                y.push((0..3).map(|j| w_true[j][o] * x[j]).sum::<f32>() + b_true[o] + noise(r, o));
            }
        })
        .unwrap();
        for j in 0..3 {
            for o in 0..2 {
                assert!(
                    (w[j * 2 + o] - w_true[j][o]).abs() < 2e-3,
                    "w[{j}][{o}] = {}",
                    w[j * 2 + o]
                );
            }
        }
        for o in 0..2 {
            assert!((b[o] - b_true[o]).abs() < 2e-3, "b[{o}] = {}", b[o]);
        }
    }

    /// The validation error from the sums alone equals the error computed row by row (the
    /// definition), for a fit that is not the least-squares one of these rows.
    #[test]
    fn validation_error_from_the_sums_is_the_direct_one() {
        let x_of = |r: usize, j: usize| ((r * 5 + j * 11) % 13) as f32 / 6.0 - 1.0;
        let y_of = |r: usize, o: usize| ((r * 3 + o * 7) % 5) as f32 / 4.0 - 0.5;
        let fill = |r: usize, x: &mut [f32], y: &mut Vec<f32>| {
            for (j, v) in x.iter_mut().enumerate() {
                *v = x_of(r, j);
            }
            y.extend((0..2).map(|o| y_of(r, o)));
        };
        let gram = Gram::of_rows(3, 2, 300, fill, &|_| true).unwrap();
        let coef = DMatrix::from_row_slice(4, 2, &[0.3, -0.2, 0.1, 0.5, -0.7, 0.0, 0.25, -0.1]);
        let mse = gram.mse(&coef);
        for (o, m) in mse.iter().enumerate() {
            let direct: f64 = (0..300)
                .map(|r| {
                    let pred = (0..3)
                        .map(|j| coef[(j, o)] * x_of(r, j) as f64)
                        .sum::<f64>()
                        + coef[(3, o)];
                    (y_of(r, o) as f64 - pred).powi(2)
                })
                .sum::<f64>()
                / 300.0;
            assert!(
                (m - direct).abs() < 1e-9 * direct.max(1.0),
                "output {o}: {m} vs {direct}"
            );
        }
    }

    /// The ridge chosen on held-out rows: an output that is pure noise on 40 features from
    /// 60 rows is best predicted by its mean (the largest shrinkage wins), an output that
    /// is an exact linear map of the features by the least-shrunk fit.
    #[test]
    fn validation_chooses_the_ridge_per_output() {
        let n_in = 40;
        // Deterministic pseudo-random numbers (splitmix64), independent per (row, column).
        let rnd = |r: usize, j: usize| {
            let mut z = (r as u64 * 1_000_003 + j as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let rows = |offset: usize| {
            move |r: usize, x: &mut [f32], y: &mut Vec<f32>| {
                for (j, v) in x.iter_mut().enumerate() {
                    *v = rnd(r + offset, j);
                }
                y.push(rnd(r + offset, 999)); // noise, unrelated to x
                y.push(
                    x.iter()
                        .enumerate()
                        .map(|(j, v)| v * (j as f32 / 20.0 - 1.0))
                        .sum(),
                );
            }
        };
        let train = Gram::of_rows(n_in, 2, 60, rows(0), &|_| true).unwrap();
        let held = Gram::of_rows(n_in, 2, 2000, rows(10_000), &|_| true).unwrap();
        let candidates = [1e-7, 1e-2, 1e3];
        let (_, choice) = fit_validated(&train, &held, &candidates, 0).unwrap();
        assert_eq!(
            choice.chosen,
            vec![1e3, 1e-7],
            "{:?}",
            choice.validation_mse
        );
        assert_eq!(choice.validation_mse.len(), 3);
        // The least-shrunk fit overfits the noise: its held-out error exceeds the variance.
        assert!(choice.validation_mse[0][0] > 1.2 * choice.validation_mse[2][0]);
    }

    #[test]
    fn too_few_samples_is_an_error() {
        let err = fit_rows(3, 1, 2, RIDGE, |_, _, y| y.push(0.0)).unwrap_err();
        assert!(err.to_string().contains("too few"), "{err}");
    }
}
