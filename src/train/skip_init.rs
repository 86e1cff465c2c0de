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
use crate::error::Result;
use crate::ridge::fit_rows;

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
