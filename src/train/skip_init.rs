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
/// and the history features, ridge `config.ridge` per row; one fit per start-up band
/// (`config.startup`): the last band (or the only one) on every `fit_every_windows`-th
/// training window that ends in it, each earlier band on every `fit_every_samples`-th sample
/// of the training runs in it. Returns `W` as `[inputs, bands·outputs]` row-major (band b's
/// outputs at columns `b·outputs..`) and `b`.
pub fn fit_fir(
    ds: &Dataset,
    fir: &super::FirInputs,
    windows: &[Window],
    config: &crate::model::fir::FirConfig,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let n_ch = ds.manifest.input_names.len();
    let n_out = ds.manifest.output_names.len();
    let layout = fir.layout();
    let n_in = n_ch + layout.extra();
    let fit = |rows: &[Window]| {
        fit_rows(n_in, n_out, rows.len(), config.ridge, |r, x, y| {
            let (mut last, mut extra) = (Vec::with_capacity(n_ch), Vec::new());
            ds.last_inputs(rows[r], &mut last);
            fir.window_features(ds, rows[r], &mut extra);
            x[..n_ch].copy_from_slice(&last);
            x[n_ch..].copy_from_slice(&extra);
            ds.window_targets(rows[r], y);
        })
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
    let mut runs: Vec<u32> = windows.iter().map(|w| w.run).collect();
    runs.sort_unstable();
    runs.dedup();
    let every = config.startup.as_ref().map_or(1, |s| s.fit_every_samples);
    let mut fits = Vec::with_capacity(edges.len() + 1);
    let mut lo = 0;
    for &hi in edges {
        // A start-up band: every `every`-th sample of each training run in [lo, hi).
        let rows: Vec<Window> = runs
            .iter()
            .flat_map(|&run| {
                let samples = ds.runs[run as usize].samples;
                (lo..hi.min(samples)).step_by(every).map(move |end| Window {
                    run,
                    end: end as u32,
                })
            })
            .collect();
        fits.push(fit(&rows).map_err(|e| band_error(lo, Some(hi), e))?);
        lo = hi;
    }
    // The last band (or the only one): the training windows that end in it.
    let rows: Vec<Window> = windows
        .iter()
        .filter(|w| w.end as usize >= lo)
        .step_by(config.fit_every_windows.max(1))
        .copied()
        .collect();
    fits.push(fit(&rows).map_err(|e| band_error(lo, None, e))?);
    let bands = fits.len();
    let mut w = vec![0.0f32; n_in * bands * n_out];
    let mut bias = vec![0.0f32; bands * n_out];
    for (b, (wb, bb)) in fits.iter().enumerate() {
        for j in 0..n_in {
            w[(j * bands + b) * n_out..][..n_out].copy_from_slice(&wb[j * n_out..][..n_out]);
        }
        bias[b * n_out..][..n_out].copy_from_slice(bb);
    }
    Ok((w, bias))
}

/// Rows per block of the normal equations, and blocks computed side by side (a fixed
/// number, so the sums run in the same order on any machine: deterministic).
const BLOCK_ROWS: usize = 2048;
const GROUP: usize = 4;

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
    use rayon::prelude::*;
    let p = n_in + 1;
    if count < p {
        return Err(Error::Invalid(format!(
            "least-squares fit: {count} training samples are too few to fit {p} coefficients per output"
        )));
    }
    // One block: AᵀA (p × p) and Aᵀ[Y] (p × n_out), row-major, by matrixmultiply.
    let block = |start: usize| -> Result<(Vec<f64>, Vec<f64>)> {
        let len = BLOCK_ROWS.min(count - start);
        let mut a = vec![0.0f64; len * p];
        let mut t = vec![0.0f64; len * n_out];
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
                a[r * p + j] = *v as f64;
            }
            a[r * p + n_in] = 1.0;
            for (j, v) in y.iter().enumerate() {
                t[r * n_out + j] = *v as f64;
            }
        }
        let mut ata = vec![0.0f64; p * p];
        let mut aty = vec![0.0f64; p * n_out];
        // SAFETY: the buffers hold exactly the shapes and strides passed.
        unsafe {
            let ap = a.as_ptr();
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
                0.0,
                ata.as_mut_ptr(),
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
                t.as_ptr(),
                n_out as isize,
                1,
                0.0,
                aty.as_mut_ptr(),
                n_out as isize,
                1,
            );
        }
        Ok((ata, aty))
    };
    let starts: Vec<usize> = (0..count).step_by(BLOCK_ROWS).collect();
    let mut ata = DMatrix::<f64>::zeros(p, p);
    let mut aty = DMatrix::<f64>::zeros(p, n_out);
    for group in starts.chunks(GROUP) {
        let parts: Vec<Result<(Vec<f64>, Vec<f64>)>> =
            group.par_iter().map(|&s| block(s)).collect();
        for part in parts {
            let (ba, by) = part?;
            ata += DMatrix::from_row_slice(p, p, &ba);
            aty += DMatrix::from_row_slice(p, n_out, &by);
        }
    }
    let lambda = ridge * count as f64;
    for j in 0..n_in {
        ata[(j, j)] += lambda; // the bias column is not shrunk
    }
    let chol = ata.cholesky().ok_or_else(|| {
        Error::Invalid(
            "least-squares fit: the normal equations are not positive definite (non-finite inputs?)"
                .into(),
        )
    })?;
    let coef = chol.solve(&aty); // p × n_out
    if coef.iter().any(|v| !v.is_finite()) {
        return Err(Error::Invalid(
            "least-squares fit: the fit is not finite".into(),
        ));
    }
    let w = (0..n_in)
        .flat_map(|j| (0..n_out).map(move |o| (j, o)))
        .map(|(j, o)| coef[(j, o)] as f32)
        .collect();
    let b = (0..n_out).map(|o| coef[(n_in, o)] as f32).collect();
    Ok((w, b))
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

    #[test]
    fn too_few_samples_is_an_error() {
        let err = fit_rows(3, 1, 2, RIDGE, |_, _, y| y.push(0.0)).unwrap_err();
        assert!(err.to_string().contains("too few"), "{err}");
    }
}
