//! The FIR read-out's fit: the ridge fit of the targets on the read-out's features, one per
//! start-up band and noise level, from the normal equations summed along the features' lag
//! structure ([`super::lag_gram`]) or row by row.

use super::FirInputs;
use crate::dataset::{Dataset, Window};
use crate::error::{Error, Result};
use crate::ridge::{Gram, RidgeChoice, fit_validated};
use nalgebra::DMatrix;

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
///
/// With `per_input` (the features' noise covariance at case 1 from each input alone, which
/// sum to `noise`), also the last band's table of the level of least expected error
/// ([`crate::model::noise_level::Criterion`]).
#[allow(clippy::too_many_arguments)]
pub fn fit_fir(
    ds: &Dataset,
    fir: &FirInputs,
    windows: &[Window],
    validation: &[Window],
    config: &super::FirConfig,
    noise: Option<&DMatrix<f64>>,
    per_input: &[DMatrix<f64>],
    method: GramMethod,
    progress: &dyn Fn(usize, usize) -> bool,
) -> Result<FirFit> {
    let n_ch = ds.manifest.input_names.len();
    let fit = Fit {
        ds,
        fir,
        config,
        noise,
        method,
        progress,
        n_ch,
        n_out: ds.manifest.output_names.len(),
        n_in: n_ch + fir.layout().extra(),
        done: std::cell::Cell::new(0),
        total: std::cell::Cell::new(0),
    };
    if fir.layout().adaptive() && noise.is_none_or(|s| s.nrows() != fit.n_in) {
        return Err(Error::Invalid(
            "model.fir.noise: the fit needs the features' noise covariance".into(),
        ));
    }
    let bands = fit.bands(windows, validation);
    let held_used = !config.ridge_candidates.is_empty();
    fit.total.set(
        bands
            .iter()
            .map(|b| b.rows.len() + if held_used { b.held.len() } else { 0 })
            .sum(),
    );
    let mut fits = Vec::with_capacity(bands.len() * fir.layout().levels.len());
    let mut choices = Vec::new();
    let mut criterion = Vec::new();
    for b in &bands {
        let keep = fit.active(b.hi);
        let want = b.hi.is_none() && fir.layout().adaptive() && !per_input.is_empty();
        let (band, table) = fit
            .band(&b.rows, &b.held, b.lo, &keep, want.then_some(per_input))
            .map_err(|e| fit.band_error(b.lo, b.hi, e))?;
        criterion.extend(table);
        for (wb, choice) in band {
            fits.push(wb);
            choices.extend(choice);
        }
    }
    let (w, bias) = fit.side_by_side(&fits);
    Ok(FirFit {
        w,
        bias,
        choices,
        criterion,
    })
}

/// What [`fit_fir`] fitted.
pub struct FirFit {
    /// `W` as `[inputs, bands·outputs]` row-major, and `b`.
    pub w: Vec<f32>,
    pub bias: Vec<f32>,
    /// The ridge chosen per band (with `ridge_candidates`).
    pub choices: Vec<RidgeChoice>,
    /// The level of least expected error's table (empty unless asked for).
    pub criterion: Vec<f64>,
}

/// The outputs the level of least expected error is chosen for: the normal forces (`fz_*`)
/// when there are any, else every output. One level serves every output; on `paper` the
/// forces' expected error alone chose better than every output's summed (selection seeds
/// 201–205, one noisy input at 2 × case 2: up to 21 N less force error, the band-limited road
/// within 0.07 mm; BENCHMARKS.md, "The level of least expected error").
pub(crate) fn criterion_weights(names: &[String]) -> Vec<f64> {
    let force = |n: &String| n.starts_with("fz_");
    let any = names.iter().any(force);
    names
        .iter()
        .map(|n| if force(n) || !any { 1.0 } else { 0.0 })
        .collect()
}

/// The table of [`crate::model::noise_level::Criterion`] from one band's normal equations
/// `g` (on the features `keep`, the bias last) and its read-outs `coefs` (one per level,
/// `keep.len() + 1` × outputs): per pair of adjacent levels the clean mean squared error of
/// the blend `(1 − t)·c_j + t·c_{j+1}` as `a0 + a1·t + a2·t²`, summed over the outputs, and per
/// input `c` the noise error `w(t)ᵀ Σ_c w(t)` as `n0 + n1·t + n2·t²`; both summed over the
/// outputs with `weight`.
pub(crate) fn criterion_table(
    g: &Gram,
    keep: &[usize],
    coefs: &[DMatrix<f64>],
    per_input: &[DMatrix<f64>],
    weight: &[f64],
) -> Vec<f64> {
    let count = g.count.max(1) as f64;
    let k = keep.len();
    let dot = |a: &DMatrix<f64>, b: &DMatrix<f64>| {
        (0..a.ncols())
            .map(|o| weight[o] * a.column(o).dot(&b.column(o)))
            .sum::<f64>()
    };
    let gc: Vec<DMatrix<f64>> = coefs.iter().map(|c| &g.ata * c).collect();
    // Σ_c on the kept features, the bias's row and column zero.
    let sc: Vec<Vec<DMatrix<f64>>> = per_input
        .iter()
        .map(|s| {
            let s = DMatrix::<f64>::from_fn(k, k, |a, b| s[(keep[a], keep[b])]);
            coefs.iter().map(|c| &s * c.rows(0, k)).collect()
        })
        .collect();
    let yy: f64 = g.yty.iter().zip(weight).map(|(y, w)| y * w).sum();
    let mut table = Vec::new();
    for j in 0..coefs.len() - 1 {
        let (c, d) = (&coefs[j], &coefs[j + 1] - &coefs[j]);
        table.push((yy - 2.0 * dot(c, &g.aty) + dot(c, &gc[j])) / count);
        table.push(2.0 * (dot(&d, &gc[j]) - dot(&d, &g.aty)) / count);
        table.push((dot(&d, &gc[j + 1]) - dot(&d, &gc[j])) / count);
        let (ck, dk) = (c.rows(0, k).into_owned(), d.rows(0, k).into_owned());
        for s in &sc {
            table.push(dot(&ck, &s[j]));
            table.push(2.0 * dot(&dk, &s[j]));
            table.push(dot(&dk, &s[j + 1]) - dot(&dk, &s[j]));
        }
    }
    table
}

/// One band's read-outs, one per noise level: (W over every feature, b) and the ridge
/// choices.
type Fitted = Vec<((Vec<f32>, Vec<f32>), Option<RidgeChoice>)>;

/// A start-up band's rows (training, validation), its first age and its end (`None`: the
/// last band).
struct BandRows {
    rows: Vec<Window>,
    held: Vec<Window>,
    lo: usize,
    hi: Option<usize>,
}

/// The phases of [`fit_fir`] over what they share.
struct Fit<'a> {
    ds: &'a Dataset,
    fir: &'a FirInputs,
    config: &'a super::FirConfig,
    noise: Option<&'a DMatrix<f64>>,
    method: GramMethod,
    progress: &'a dyn Fn(usize, usize) -> bool,
    /// The LSTM channels, outputs, and every feature (channels and history).
    n_ch: usize,
    n_out: usize,
    n_in: usize,
    /// Rows summed so far, of `total` (set once every band's rows are listed).
    done: std::cell::Cell<usize>,
    total: std::cell::Cell<usize>,
}

impl Fit<'_> {
    fn tick(&self, rows: usize) -> bool {
        self.done.set(self.done.get() + rows);
        (self.progress)(self.done.get(), self.total.get())
    }

    /// The features that are not zero on every row of a band whose ages end before `hi`.
    fn active(&self, hi: Option<usize>) -> Vec<usize> {
        let layout = self.fir.layout();
        let hi = hi.unwrap_or(usize::MAX);
        let n = layout.inputs;
        let mut keep: Vec<usize> = (0..self.n_ch).collect();
        let mut o = self.n_ch;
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
    }

    /// Every band's rows: each start-up band on every `fit_every_samples`-th sample of the
    /// runs in it, the last band on every `fit_every_windows`-th window that ends in it.
    fn bands(&self, windows: &[Window], validation: &[Window]) -> Vec<BandRows> {
        let runs_of = |windows: &[Window]| {
            let mut runs: Vec<u32> = windows.iter().map(|w| w.run).collect();
            runs.sort_unstable();
            runs.dedup();
            runs
        };
        let (runs, held_runs) = (runs_of(windows), runs_of(validation));
        let every = self
            .config
            .startup
            .as_ref()
            .map_or(1, |s| s.fit_every_samples);
        let band_rows = |runs: &[u32], lo: usize, hi: usize| -> Vec<Window> {
            runs.iter()
                .flat_map(|&run| {
                    let samples = self.ds.runs[run as usize].samples;
                    (lo..hi.min(samples)).step_by(every).map(move |end| Window {
                        run,
                        end: end as u32,
                    })
                })
                .collect()
        };
        let last_rows = |windows: &[Window], lo: usize| -> Vec<Window> {
            windows
                .iter()
                .filter(|w| w.end as usize >= lo)
                .step_by(self.config.fit_every_windows.max(1))
                .copied()
                .collect()
        };
        let edges = &self.fir.layout().edges;
        let mut bands = Vec::with_capacity(edges.len() + 1);
        let mut lo = 0;
        for hi in edges.iter().copied().map(Some).chain([None]) {
            let (rows, held) = match hi {
                Some(hi) => (band_rows(&runs, lo, hi), band_rows(&held_runs, lo, hi)),
                None => (last_rows(windows, lo), last_rows(validation, lo)),
            };
            bands.push(BandRows { rows, held, lo, hi });
            if let Some(hi) = hi {
                lo = hi;
            }
        }
        bands
    }

    /// A band's read-outs, one per noise level, on the features `keep`; with `per_input`,
    /// also their table of the level of least expected error.
    fn band(
        &self,
        rows: &[Window],
        held: &[Window],
        lo: usize,
        keep: &[usize],
        per_input: Option<&[DMatrix<f64>]>,
    ) -> Result<(Fitted, Vec<f64>)> {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let candidates = &self.config.ridge_candidates;
        let train = self.gram(rows, keep)?;
        let validation = if candidates.is_empty() {
            None
        } else {
            let v = self.gram(held, keep)?;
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
        let levels = &self.fir.layout().levels;
        let mut out = Vec::with_capacity(levels.len());
        // Each level's read-out as the criterion needs it: keep.len() + 1 rows, bias last.
        let mut coefs = Vec::new();
        let as_coef = |(w, b): &(Vec<f32>, Vec<f32>)| {
            DMatrix::<f64>::from_fn(keep.len() + 1, n_out, |i, o| {
                if i < keep.len() {
                    w[i * n_out + o] as f64
                } else {
                    b[o] as f64
                }
            })
        };
        for &level in levels {
            let load = |g: &Gram| match self.noise {
                Some(sigma) if level > 0.0 => g.with_noise(sigma, keep, level),
                _ => g.clone(),
            };
            match &validation {
                None => {
                    // The noise added inside the solve: no copy of the Gram per level.
                    let term = self
                        .noise
                        .filter(|_| level > 0.0)
                        .map(|sigma| (sigma, keep, level));
                    let coef = train.solve_with_noise(term, &vec![self.config.ridge; n_out])?;
                    let wb = train.split(&coef);
                    if per_input.is_some() {
                        coefs.push(as_coef(&wb));
                    }
                    out.push((spread(wb), None));
                }
                Some(v) => {
                    let noisy = load(&train);
                    let (wb, mut choice) = fit_validated(&noisy, &load(v), candidates, lo)?;
                    choice.noise_level = level;
                    if per_input.is_some() {
                        coefs.push(as_coef(&wb));
                    }
                    out.push((spread(wb), Some(choice)));
                }
            }
        }
        let table = match per_input {
            Some(p) if coefs.len() > 1 => criterion_table(
                &train,
                keep,
                &coefs,
                p,
                &criterion_weights(&self.ds.manifest.output_names),
            ),
            _ => Vec::new(),
        };
        Ok((out, table))
    }

    /// The normal equations of `rows` on the features `keep`: from the lag structure when
    /// the rows are a stride per run (and the method allows), else row by row.
    fn gram(&self, rows: &[Window], keep: &[usize]) -> Result<Gram> {
        let n_ch = self.n_ch;
        if self.method == GramMethod::Lags
            && keep[..n_ch.min(keep.len())].iter().copied().eq(0..n_ch)
            && let Some(g) = self.lag_gram(rows, keep)
        {
            return g;
        }
        let (ds, fir) = (self.ds, self.fir);
        Gram::of_rows(
            keep.len(),
            self.n_out,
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
            &|rows| self.tick(rows),
        )
    }

    /// The lag-structured sums ([`super::lag_gram`]); `None` when the rows are not a stride
    /// per run.
    fn lag_gram(&self, rows: &[Window], keep: &[usize]) -> Option<Result<Gram>> {
        let (layout, n_ch) = (self.fir.layout(), self.n_ch);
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
        let source = FirLagSource {
            ds: self.ds,
            fir: self.fir,
        };
        let sums = super::lag_gram::normal_equations(
            &source,
            n_ch,
            self.n_out,
            &history,
            stride,
            &runs,
            &|rows| self.tick(rows),
        );
        Some(match sums {
            None => Err(Error::Invalid(
                "stopped during the read-out's least-squares fit".into(),
            )),
            Some((ata, aty, yty, count)) => Ok(Gram {
                n_in: keep.len(),
                n_out: self.n_out,
                count,
                ata,
                aty,
                yty,
            }),
        })
    }

    /// A band's error, naming the band when there are several.
    fn band_error(&self, lo: usize, hi: Option<usize>, e: Error) -> Error {
        if self.fir.layout().edges.is_empty() {
            return e;
        }
        let hi = hi.map_or("on".to_string(), |h| format!("to {h}"));
        Error::Invalid(format!(
            "model.fir.startup: the read-out of ages {lo} {hi} samples: {e}"
        ))
    }

    /// The read-outs side by side: `W` as `[inputs, readouts·outputs]` row-major, `b`.
    fn side_by_side(&self, fits: &[(Vec<f32>, Vec<f32>)]) -> (Vec<f32>, Vec<f32>) {
        let (n_in, n_out, readouts) = (self.n_in, self.n_out, fits.len());
        let mut w = vec![0.0f32; n_in * readouts * n_out];
        let mut bias = vec![0.0f32; readouts * n_out];
        for (r, (wr, br)) in fits.iter().enumerate() {
            for j in 0..n_in {
                w[(j * readouts + r) * n_out..][..n_out].copy_from_slice(&wr[j * n_out..][..n_out]);
            }
            bias[r * n_out..][..n_out].copy_from_slice(br);
        }
        (w, bias)
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The table's quadratics are the blend's error computed directly (independent
    /// references: the Gram's own mean squared error of the blended coefficients, and the
    /// noise's quadratic form `w(t)ᵀ Σ_c w(t)` of the blended weights) at t = 0, 0.3, 1, for
    /// three levels' read-outs over two inputs, weighted outputs and a feature left out.
    #[test]
    fn the_criterion_table_is_the_blends_expected_error() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (n_feat, n_out, rows) = (4, 2, 300);
        let data: Vec<(Vec<f32>, Vec<f32>)> = (0..rows)
            .map(|_| {
                let x: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
                let y = vec![x[0] - 0.5 * x[1], 0.3 * x[2] + 0.1];
                (x, y)
            })
            .collect();
        // Features 0, 1, 3 kept (feature 2 left out of this band).
        let keep = [0usize, 1, 3];
        let g = Gram::of_rows(
            3,
            n_out,
            rows,
            |r, x, y| {
                x.copy_from_slice(&data[r].0);
                y.extend_from_slice(&data[r].1);
            },
            &|_| true,
        )
        .unwrap();
        let coefs: Vec<DMatrix<f64>> = (0..3)
            .map(|_| DMatrix::from_fn(4, n_out, |_, _| rng.random_range(-1.0..1.0)))
            .collect();
        let per_input: Vec<DMatrix<f64>> = (0..2)
            .map(|_| {
                let a = DMatrix::from_fn(n_feat, n_feat, |_, _| rng.random_range(-1.0..1.0));
                &a * a.transpose()
            })
            .collect();
        let weight = [1.0, 0.25];
        let table = criterion_table(&g, &keep, &coefs, &per_input, &weight);
        assert_eq!(table.len(), 2 * (3 + 3 * 2));
        for j in 0..2 {
            let seg = &table[j * 9..(j + 1) * 9];
            for t in [0.0, 0.3, 1.0] {
                let c = &coefs[j] * (1.0 - t) + &coefs[j + 1] * t;
                let mse = g.mse(&c);
                let clean: f64 = mse.iter().zip(&weight).map(|(m, w)| m * w).sum();
                let poly = |k: usize| seg[k] + seg[k + 1] * t + seg[k + 2] * t * t;
                assert!((poly(0) - clean).abs() < 1e-9, "segment {j}, t {t}: clean");
                for (ci, s) in per_input.iter().enumerate() {
                    let noise: f64 = (0..n_out)
                        .map(|o| {
                            let w: Vec<f64> = (0..3).map(|i| c[(i, o)]).collect();
                            let q: f64 = (0..3)
                                .flat_map(|a| (0..3).map(move |b| (a, b)))
                                .map(|(a, b)| w[a] * s[(keep[a], keep[b])] * w[b])
                                .sum();
                            weight[o] * q
                        })
                        .sum();
                    assert!(
                        (poly(3 + 3 * ci) - noise).abs() < 1e-9 * noise.abs().max(1.0),
                        "segment {j}, t {t}, input {ci}: {} vs {noise}",
                        poly(3 + 3 * ci)
                    );
                }
            }
        }
    }
}
