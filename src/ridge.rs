//! Ridge regression from its normal equations: the sums `AᵀA`, `Aᵀy`, `yᵀy` over rows
//! (summed in fixed blocks, deterministic on any thread count), solved by faer's Cholesky,
//! with a feature noise covariance added inside the solve and the ridge chosen per output on
//! validation sums. Used by the linear skip path's start (`train::skip_init`), the FIR
//! read-out's fit (`model::fir::fit`) and the wheelbase read-out (`estimators::wheelbase`).

use crate::error::{Error, Result};
use nalgebra::DMatrix;

/// Rows per block of the normal equations, and blocks computed side by side (a fixed
/// number, so the sums run in the same order on any machine: deterministic).
const BLOCK_ROWS: usize = 2048;
const PARTS: usize = 4;

/// The ridge fit over `count` rows with shrinkage `ridge·count` (the bias is not shrunk);
/// `fill(r, x, y)` writes row `r`'s inputs into `x` (length `n_in`) and its targets into
/// `y` (cleared first).
pub(crate) fn fit_rows(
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
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    pub(crate) count: usize,
    pub(crate) ata: DMatrix<f64>,
    pub(crate) aty: DMatrix<f64>,
    pub(crate) yty: Vec<f64>,
}

/// One part's running sums of the normal equations, with the block buffers it fills
/// (allocated once: a fresh p × p product per block was a page fault per entry at ≈ 4000
/// features).
struct PartSums {
    n_in: usize,
    n_out: usize,
    ata: Vec<f64>,
    aty: Vec<f64>,
    yy: Vec<f64>,
    a: Vec<f64>,
    t: Vec<f64>,
}

impl PartSums {
    fn new(n_in: usize, n_out: usize) -> PartSums {
        let p = n_in + 1;
        PartSums {
            n_in,
            n_out,
            ata: vec![0.0; p * p],
            aty: vec![0.0; p * n_out],
            yy: vec![0.0; n_out],
            a: vec![0.0; BLOCK_ROWS * p],
            t: vec![0.0; BLOCK_ROWS * n_out],
        }
    }

    /// Add rows `start..start + len` (`len` ≤ `BLOCK_ROWS`), filled by `fill`; the row count.
    fn add_block(
        &mut self,
        start: usize,
        len: usize,
        fill: &(impl Fn(usize, &mut [f32], &mut Vec<f32>) + Sync),
    ) -> Result<usize> {
        let (n_in, n_out, p) = (self.n_in, self.n_out, self.n_in + 1);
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
                self.a[r * p + j] = *v as f64;
            }
            self.a[r * p + n_in] = 1.0;
            for (j, v) in y.iter().enumerate() {
                self.t[r * n_out + j] = *v as f64;
                self.yy[j] += (*v as f64) * (*v as f64);
            }
        }
        // SAFETY: the buffers hold exactly the shapes and strides passed (the first `len`
        // rows of `a` and `t`).
        unsafe {
            let ap = self.a.as_ptr();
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
                self.ata.as_mut_ptr(),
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
                self.t.as_ptr(),
                n_out as isize,
                1,
                1.0,
                self.aty.as_mut_ptr(),
                n_out as isize,
                1,
            );
        }
        Ok(len)
    }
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
        // The rows in a fixed number of contiguous parts (the same on any machine), each
        // summed block by block into its own sums, the parts added in order at the end:
        // deterministic on any thread count.
        let parts = PARTS.min(count.div_ceil(BLOCK_ROWS)).max(1);
        let bound = |k: usize| k * count / parts;
        let mut sums: Vec<PartSums> = (0..parts).map(|_| PartSums::new(n_in, n_out)).collect();
        let rounds = (0..parts)
            .map(|k| (bound(k + 1) - bound(k)).div_ceil(BLOCK_ROWS))
            .max()
            .unwrap_or(0);
        for round in 0..rounds {
            let done: Vec<Result<usize>> = sums
                .par_iter_mut()
                .enumerate()
                .map(|(k, part)| {
                    let start = bound(k) + round * BLOCK_ROWS;
                    let end = bound(k + 1);
                    if start >= end {
                        return Ok(0);
                    }
                    part.add_block(start, BLOCK_ROWS.min(end - start), &fill)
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
        let p = n_in + 1;
        let mut ata = DMatrix::<f64>::zeros(p, p);
        let mut aty = DMatrix::<f64>::zeros(p, n_out);
        let mut yty = vec![0.0f64; n_out];
        for part in &sums {
            ata += DMatrix::from_row_slice(p, p, &part.ata);
            aty += DMatrix::from_row_slice(p, n_out, &part.aty);
            for (s, v) in yty.iter_mut().zip(&part.yy) {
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
    pub(crate) fn split(&self, coef: &DMatrix<f64>) -> (Vec<f32>, Vec<f32>) {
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
pub(crate) fn fit_validated(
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

    /// The skip path's ridge (`train::skip_init`).
    const RIDGE: f64 = 1e-4;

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
        // Deterministic pseudo-random numbers in [-1, 1), independent per (row, column).
        let rnd = |r: usize, j: usize| {
            let mut state = (r as u64) * 1_000_003 + j as u64;
            let z = crate::seeds::plan_splitmix64(&mut state);
            (z >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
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
