//! The **noise-adaptive read-out** (`model.fir.noise`): the FIR read-out is fitted at several
//! sensor-noise levels and, at run time, the level the inputs actually carry is measured
//! online and the read-outs of the two nearest levels are blended — as an adaptive Kalman
//! filter estimates its R and moves its gain with it.
//!
//! **Fit** (`train/skip_init.rs`). The sensor noise of the IMU chain is white and Gaussian,
//! added after the chain (`sensors::measure`), and every read-out feature is a linear filter
//! of the inputs, so the features' noise covariance `Σ_n` is known exactly from the filters'
//! impulse responses ([`noise_covariance`]). Training on inputs with noise of `k` × case 1's
//! variances then has the normal equations `(AᵀA + N·k·Σ_n) w = Aᵀy` in expectation (the
//! noise is independent of the targets): one clean Gram matrix serves every level, with no
//! noisy draw's own scatter in the fit. This is the Wiener filter of the features under that
//! noise.
//!
//! **Run time** ([`NoiseMeter`]). The level of each raw input is its noise floor: the mean of
//! the squared fourth difference over every sample so far, over 70 (the fourth difference of
//! white noise of variance σ² has variance (1 + 16 + 36 + 16 + 1)σ²; the body signals are
//! band-limited far below the 500 Hz Nyquist frequency, so their own fourth difference at
//! 1 kHz is small), divided by that input's case-1 variance. The run's level is the level of
//! least expected error given every input's own level ([`Criterion`], stored with the fit),
//! or, for read-outs fitted before it existed, the mean over the inputs. It is updated after
//! 8, 16, 32, 64, 128 and 256 samples and then every 256 samples, so window inference, the streaming step and the whole-run path see the same value,
//! and the streaming step re-blends its weights only then. Before the first update the level
//! is the prior the meter is given — the read-out's largest level: the most cautious read-out
//! until the noise is known (the paper's MRMSE, the mean of the running RMSE from the first
//! sample, keeps any start-up error for the whole run: the clean read-out on noisy inputs for
//! the first 16 samples alone cost 1 kN of it at case 1).

use nalgebra::DMatrix;

/// Samples of the first update of the level (then at every doubling up to
/// [`UPDATE_EVERY`], then every [`UPDATE_EVERY`]).
const FIRST_UPDATE: usize = 8;
/// Samples between updates of the level once it has settled.
pub const UPDATE_EVERY: usize = 256;
/// Variance of the fourth difference of unit white noise: 1 + 16 + 36 + 16 + 1.
const D4_GAIN: f64 = 70.0;

/// Values per segment of a [`Criterion`] table over `inputs` raw inputs: the clean error's
/// three coefficients, then three per input.
pub fn criterion_stride(inputs: usize) -> usize {
    3 + 3 * inputs
}

/// The **level of least expected error** (`noise_criterion` in a checkpoint's
/// normalisation): the read-outs' blend chosen from each input's own measured level rather
/// than from their mean.
///
/// The read-out blended at `t` between levels `j` and `j + 1`, `w(t) = (1 − t)·w_j + t·w_{j+1}`,
/// has on the fit's clean rows the mean squared error (normalised outputs, summed over the
/// normal forces: `fit::criterion_weights`) `a0 + a1·t + a2·t²`, and white noise of `r_c` × case 1 on input `c` adds
/// `r_c·(n0_c + n1_c·t + n2_c·t²)` — `w(t)ᵀ Σ_c w(t)`, with `Σ_c` the features' noise
/// covariance from input `c` alone ([`noise_covariance`] of a one-hot variance), exact in
/// expectation because every feature is a linear filter of the inputs. The level in force is
/// the `λ_j + t·(λ_{j+1} − λ_j)` of least expected error over every segment and `t ∈ [0, 1]`.
/// Under equal levels on every input this is the Wiener filter's own level, near the mean
/// rule's; with one input far noisier than the others the mean rule reads the run as
/// nearly clean and lets that input's noise through (one noisy heave velocity: 851 N on
/// `paper`, BENCHMARKS.md), which the expected error sees.
///
/// The meter's reading of an input is its noise plus the clean signal's own fourth
/// difference, which the expected error must not count as noise (on `paper`'s clean runs
/// 0.5 % of case 1 for the angular accelerations, enough to move the clean read-out toward
/// a noisier one): the table starts with each input's **signal floor**, its mean reading
/// on the clean training runs, which is taken off the reading (not below 0).
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    levels: Vec<f64>,
    inputs: usize,
    /// The signal floor per input, multiples of case 1.
    floor: Vec<f64>,
    /// Per segment `j` (levels `j`, `j + 1`): `a0, a1, a2`, then `n0, n1, n2` per input.
    table: Vec<f64>,
}

/// Values of a [`Criterion`]'s stored table for `levels` noise levels and `inputs` inputs.
pub fn criterion_len(levels: usize, inputs: usize) -> usize {
    inputs + levels.saturating_sub(1) * criterion_stride(inputs)
}

impl Criterion {
    /// The criterion of read-outs at `levels` over `inputs` inputs from its stored table
    /// (the signal floor per input, then `criterion_stride(inputs)` values per segment);
    /// `None` unless it has [`criterion_len`] finite values and at least two levels.
    pub fn new(levels: &[f64], inputs: usize, stored: &[f64]) -> Option<Criterion> {
        (levels.len() > 1
            && stored.len() == criterion_len(levels.len(), inputs)
            && stored.iter().all(|v| v.is_finite()))
        .then(|| Criterion {
            levels: levels.to_vec(),
            inputs,
            floor: stored[..inputs].to_vec(),
            table: stored[inputs..].to_vec(),
        })
    }

    /// The level of least expected error for per-input readings `r` (multiples of case 1,
    /// the signal floor included).
    pub fn level(&self, r: &[f64]) -> f64 {
        let r: Vec<f64> = r
            .iter()
            .zip(&self.floor)
            .map(|(r, f)| (r - f).max(0.0))
            .collect();
        let mut best = (f64::INFINITY, self.levels[0]);
        for (j, seg) in self
            .table
            .chunks_exact(criterion_stride(self.inputs))
            .enumerate()
        {
            let mut e = [seg[0], seg[1], seg[2]];
            for (c, &rc) in r.iter().enumerate() {
                for (k, ek) in e.iter_mut().enumerate() {
                    *ek += rc * seg[3 + 3 * c + k];
                }
            }
            let at = |t: f64| e[0] + e[1] * t + e[2] * t * t;
            // The segment's ends, and the parabola's vertex when it lies inside.
            let vertex = (e[2] > 0.0).then(|| -e[1] / (2.0 * e[2]));
            for t in [0.0, 1.0]
                .into_iter()
                .chain(vertex.filter(|t| *t > 0.0 && *t < 1.0))
            {
                let err = at(t);
                if err < best.0 {
                    let (lo, hi) = (self.levels[j], self.levels[j + 1]);
                    best = (err, lo + t * (hi - lo));
                }
            }
        }
        best.1
    }
}

/// Is the level updated after the sample numbered `count` (1-based)?
pub fn updates_after(count: usize) -> bool {
    if count < FIRST_UPDATE {
        return false;
    }
    if count <= UPDATE_EVERY {
        return count.is_power_of_two();
    }
    count.is_multiple_of(UPDATE_EVERY)
}

/// The running noise-floor estimate of a run's raw inputs.
#[derive(Debug, Clone)]
pub struct NoiseMeter {
    /// Case 1's variance of each input, in the units the meter is given.
    reference: Vec<f64>,
    /// The last four samples per input, newest first.
    past: Vec<[f64; 4]>,
    /// Σ (fourth difference)² per input.
    sum: Vec<f64>,
    /// Fourth differences summed, samples taken.
    terms: usize,
    taken: usize,
    level: f64,
    /// The level before the first update.
    prior: f64,
    /// The level from the inputs' own levels (None: their mean).
    criterion: Option<Criterion>,
}

impl NoiseMeter {
    /// A meter for inputs of case-1 variances `reference` (each > 0), at level `prior`
    /// until its first update.
    pub fn new(reference: &[f64], prior: f64) -> NoiseMeter {
        NoiseMeter {
            reference: reference.to_vec(),
            past: vec![[0.0; 4]; reference.len()],
            sum: vec![0.0; reference.len()],
            terms: 0,
            taken: 0,
            level: prior,
            prior,
            criterion: None,
        }
    }

    /// The same meter, its level chosen by `criterion` from the inputs' own levels.
    pub fn with_criterion(mut self, criterion: Option<Criterion>) -> NoiseMeter {
        self.criterion = criterion;
        self
    }

    /// Back to the start of a run.
    pub fn reset(&mut self) {
        self.past.iter_mut().for_each(|p| *p = [0.0; 4]);
        self.sum.fill(0.0);
        self.terms = 0;
        self.taken = 0;
        self.level = self.prior;
    }

    /// Take one sample (its first `reference.len()` values are the raw inputs) and return
    /// the level in force from this sample on, in multiples of case 1 (the prior until the
    /// first update).
    pub fn step(&mut self, x: &[f32]) -> f64 {
        let full = self.taken >= 4;
        for ((p, s), &v) in self.past.iter_mut().zip(&mut self.sum).zip(x) {
            let v = v as f64;
            if full {
                let d4 = v - 4.0 * p[0] + 6.0 * p[1] - 4.0 * p[2] + p[3];
                *s += d4 * d4;
            }
            *p = [v, p[0], p[1], p[2]];
        }
        if full {
            self.terms += 1;
        }
        self.taken += 1;
        if updates_after(self.taken) {
            let readings = self.readings();
            self.level = match &self.criterion {
                Some(c) => c.level(&readings),
                None => readings.iter().sum::<f64>() / self.reference.len().max(1) as f64,
            };
        }
        self.level
    }

    /// The level in force now.
    pub fn level(&self) -> f64 {
        self.level
    }

    /// Each input's reading over every sample so far, multiples of case 1 (0 before the
    /// fifth sample).
    pub fn readings(&self) -> Vec<f64> {
        self.sum
            .iter()
            .zip(&self.reference)
            .map(|(s, r)| s / (self.terms.max(1) as f64 * D4_GAIN) / r)
            .collect()
    }
}

/// Each input's signal floor for a [`Criterion`]: the meter's reading (case-1 variances
/// `reference`) at the end of each clean run, averaged over the runs; `runs` gives each run's
/// rows (`samples × stride`, the raw inputs first).
pub fn signal_floor<'a>(
    reference: &[f64],
    runs: impl Iterator<Item = (&'a [f32], usize)>,
) -> Vec<f64> {
    let mut sum = vec![0.0; reference.len()];
    let mut count = 0usize;
    for (rows, stride) in runs {
        let mut meter = NoiseMeter::new(reference, 0.0);
        for row in rows.chunks_exact(stride) {
            meter.step(row);
        }
        for (s, r) in sum.iter_mut().zip(meter.readings()) {
            *s += r;
        }
        count += 1;
    }
    sum.iter().map(|s| s / count.max(1) as f64).collect()
}

/// The level in force at every sample of a run (`rows`: `samples × stride`, the raw inputs
/// first), as [`NoiseMeter::step`] gives it sample by sample.
pub fn level_track(
    reference: &[f64],
    prior: f64,
    criterion: Option<Criterion>,
    rows: &[f32],
    stride: usize,
) -> Vec<f32> {
    let mut meter = NoiseMeter::new(reference, prior).with_criterion(criterion);
    rows.chunks_exact(stride)
        .map(|r| meter.step(r) as f32)
        .collect()
}

/// The blend of the read-outs fitted at `levels` (ascending, from 0) for a measured `level`:
/// `(j, t)` — read-out `j` with weight `1 − t` and `j + 1` with weight `t` (linear in the
/// level; below 0 the first, beyond the last the last).
pub fn blend(levels: &[f64], level: f64) -> (usize, f64) {
    let last = levels.len().saturating_sub(1);
    if last == 0 || level <= levels[0] {
        return (0, 0.0);
    }
    if level >= levels[last] {
        return (last - 1, 1.0);
    }
    let j = levels.partition_point(|&l| l <= level) - 1;
    (j, (level - levels[j]) / (levels[j + 1] - levels[j]))
}

/// The read-out's history features (as the FIR read-out's layout gives them): `inputs` raw
/// inputs at every tap lag, then `count` block means of `block` samples.
#[derive(Debug, Clone, Copy)]
pub struct History<'a> {
    pub inputs: usize,
    pub lags: &'a [usize],
    pub block: usize,
    pub count: usize,
}

/// One read-out feature, as a filter of the raw (normalised) inputs.
#[derive(Debug, Clone, Copy)]
enum Feature {
    /// An LSTM channel at the current sample: its impulse response is measured (`responses`).
    Channel(usize),
    /// Raw input `c` `lag` samples ago.
    Lag(usize, usize),
    /// The mean of raw input `c` over block `j` (`B` samples, block 0 ending now).
    Block(usize, usize),
}

/// The covariance of the read-out's features (the `n_ch` LSTM channels at the current
/// sample, then the layout's history features, in the read-out's row order) when white noise
/// of variance `variance[c]` is added to raw input `c`. `responses[c]` is the impulse
/// response of every LSTM channel to a unit impulse on raw input `c`: `len × n_ch` row-major
/// (sample `k` after the impulse, channel `m`); raw input `c` must be LSTM channel `c`
/// itself (the memory front-end passes its inputs through). The history features then have
/// the closed forms of a delta (a tap) and a box of height 1/B (a block mean); a channel's
/// response is truncated at `len` samples.
pub fn noise_covariance(
    history: &History,
    n_ch: usize,
    responses: &[Vec<f64>],
    variance: &[f64],
) -> DMatrix<f64> {
    let n = history.inputs;
    let b = history.block;
    let mut features: Vec<Feature> = (0..n_ch).map(Feature::Channel).collect();
    for &l in history.lags {
        features.extend((0..n).map(|c| Feature::Lag(l, c)));
    }
    for j in 0..history.count {
        features.extend((0..n).map(|c| Feature::Block(j, c)));
    }
    let len = responses.first().map_or(0, |r| r.len() / n_ch.max(1));
    // Channel m's response to input c at sample k, and its prefix sums over k (block means).
    let h = |c: usize, k: usize, m: usize| -> f64 {
        if k < len {
            responses[c][k * n_ch + m]
        } else {
            0.0
        }
    };
    let prefix: Vec<Vec<f64>> = (0..n)
        .map(|c| {
            let mut p = vec![0.0; (len + 1) * n_ch];
            for k in 0..len {
                for m in 0..n_ch {
                    p[(k + 1) * n_ch + m] = p[k * n_ch + m] + h(c, k, m);
                }
            }
            p
        })
        .collect();
    let box_sum = |c: usize, m: usize, lo: usize, hi: usize| -> f64 {
        let (lo, hi) = (lo.min(len), hi.min(len));
        prefix[c][hi * n_ch + m] - prefix[c][lo * n_ch + m]
    };
    let inv_b = 1.0 / b as f64;
    let pair = |f: Feature, g: Feature| -> f64 {
        use Feature::*;
        match (f, g) {
            (Channel(m1), Channel(m2)) => (0..n)
                .map(|c| variance[c] * (0..len).map(|k| h(c, k, m1) * h(c, k, m2)).sum::<f64>())
                .sum(),
            (Channel(m), Lag(l, c)) | (Lag(l, c), Channel(m)) => variance[c] * h(c, l, m),
            (Channel(m), Block(j, c)) | (Block(j, c), Channel(m)) => {
                variance[c] * inv_b * box_sum(c, m, j * b, (j + 1) * b)
            }
            (Lag(l1, c1), Lag(l2, c2)) => {
                if l1 == l2 && c1 == c2 {
                    variance[c1]
                } else {
                    0.0
                }
            }
            (Lag(l, c1), Block(j, c2)) | (Block(j, c2), Lag(l, c1)) => {
                if c1 == c2 && (j * b..(j + 1) * b).contains(&l) {
                    variance[c1] * inv_b
                } else {
                    0.0
                }
            }
            (Block(j1, c1), Block(j2, c2)) => {
                if j1 == j2 && c1 == c2 {
                    variance[c1] * inv_b
                } else {
                    0.0
                }
            }
        }
    };
    let p = features.len();
    let mut sigma = DMatrix::<f64>::zeros(p, p);
    for i in 0..p {
        for j in i..p {
            let v = pair(features[i], features[j]);
            sigma[(i, j)] = v;
            sigma[(j, i)] = v;
        }
    }
    sigma
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// The meter reads white noise of a known variance as that multiple of the reference
    /// (independent value: the variance drawn), within the scatter of 2000 samples, and a
    /// slow sine (the band of the body signals) as nearly nothing.
    #[test]
    fn the_meter_reads_the_noise_variance() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let reference = [0.5, 2.0];
        let (sd0, sd1) = (0.5f64.sqrt() * 1.2, 2.0f64.sqrt() * 0.6);
        let rows: Vec<f32> = (0..4096)
            .flat_map(|k| {
                let slow = (k as f64 * 2.0 * std::f64::consts::PI * 5e-3).sin();
                let a: f64 = StandardNormal.sample(&mut rng);
                let b: f64 = StandardNormal.sample(&mut rng);
                [(slow + sd0 * a) as f32, (3.0 * slow + sd1 * b) as f32]
            })
            .collect();
        let track = level_track(&reference, 7.0, None, &rows, 2);
        // Input 0 at 1.44 × its reference, input 1 at 0.36 ×: the mean is 0.9.
        let last = *track.last().unwrap() as f64;
        assert!((last - 0.9).abs() < 0.05, "level {last}");
        assert_eq!(track[6], 7.0, "the prior before the first update");
        assert_ne!(track[7], 7.0);
        assert_eq!(track[15], track[30], "held between updates");
        assert_ne!(track[31], track[30]);
        let clean: Vec<f32> = (0..4096)
            .flat_map(|k| {
                let s = (k as f64 * 2.0 * std::f64::consts::PI * 5e-3).sin() as f32;
                [s, 3.0 * s]
            })
            .collect();
        let quiet = *level_track(&reference, 7.0, None, &clean, 2)
            .last()
            .unwrap();
        assert!(quiet < 1e-6, "a 5 Hz sine reads {quiet}");
    }

    /// The level of least expected error is the minimiser a fine search over the blends
    /// finds (the independent reference: 10⁵ values of t per pair of levels), after the
    /// signal floor is taken off; a reading at the floor is the clean read-out's level.
    #[test]
    fn the_criterion_takes_the_blend_of_least_expected_error() {
        let levels = [0.0, 1.0, 4.0];
        // Two inputs: floors 0.01 and 0; per pair a0 a1 a2, then n0 n1 n2 per input.
        let stored = [
            0.01, 0.0, //
            1.0, 0.3, 0.1, 5.0, -6.0, 2.0, 1.0, -0.5, 0.1, //
            1.4, 0.3, 0.05, 1.0, -0.8, 0.2, 0.6, -0.3, 0.05,
        ];
        let c = Criterion::new(&levels, 2, &stored).unwrap();
        assert!(
            Criterion::new(&levels, 2, &stored[1..]).is_none(),
            "a short table"
        );
        let expected = |r: [f64; 2]| -> (f64, f64) {
            let rho = [(r[0] - 0.01f64).max(0.0), r[1]];
            let mut best = (f64::INFINITY, 0.0);
            for j in 0..2 {
                let s = &stored[2 + 9 * j..][..9];
                for i in 0..=100_000 {
                    let t = i as f64 / 100_000.0;
                    let q = |k: usize| s[k] + s[k + 1] * t + s[k + 2] * t * t;
                    let e = q(0) + rho[0] * q(3) + rho[1] * q(6);
                    if e < best.0 {
                        best = (e, levels[j] + t * (levels[j + 1] - levels[j]));
                    }
                }
            }
            best
        };
        for r in [
            [0.01, 0.0],
            [0.3, 0.1],
            [1.0, 1.0],
            [0.05, 2.0],
            [3.0, 0.0],
            [9.0, 9.0],
        ] {
            let (_, want) = expected(r);
            let got = c.level(&r);
            assert!((got - want).abs() < 1e-3, "readings {r:?}: {got} vs {want}");
        }
        assert_eq!(
            c.level(&[0.01, 0.0]),
            0.0,
            "at the floor: the clean read-out"
        );
        // A meter with the criterion reads white noise on the second input alone.
        let mut meter = NoiseMeter::new(&[1.0, 1.0], 4.0).with_criterion(Some(c.clone()));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..4096 {
            let e: f64 = StandardNormal.sample(&mut rng);
            meter.step(&[0.0, (2.0f64.sqrt() * e) as f32]);
        }
        let r = meter.readings();
        assert!(r[0] == 0.0 && (r[1] - 2.0).abs() < 0.15, "readings {r:?}");
        assert_eq!(meter.level(), c.level(&r));
    }

    #[test]
    fn the_blend_interpolates_between_the_nearest_levels() {
        let levels = [0.0, 1.0, 4.0];
        assert_eq!(blend(&levels, -1.0), (0, 0.0));
        assert_eq!(blend(&levels, 0.25), (0, 0.25));
        assert_eq!(blend(&levels, 1.0), (1, 0.0));
        assert_eq!(blend(&levels, 2.5), (1, 0.5));
        assert_eq!(blend(&levels, 9.0), (1, 1.0));
        assert_eq!(blend(&[0.0], 3.0), (0, 0.0));
    }

    /// The closed form equals the sample covariance of the features (computed from their
    /// definition) on long runs of white noise (the independent reference), within the
    /// Monte-Carlo scatter; a channel that is a filter of
    /// its input (a one-pole low-pass) checks the measured-response path.
    #[test]
    fn the_feature_noise_covariance_matches_white_noise_runs() {
        // Taps 1, 2, 3, 5, 7 and three blocks of 4 samples of two inputs.
        let lags = [1, 2, 3, 5, 7];
        let history = History {
            inputs: 2,
            lags: &lags,
            block: 4,
            count: 3,
        };
        let extra = 2 * (lags.len() + 3);
        let variance = [0.7, 1.6];
        // LSTM channels: the two inputs, then input 0 through y[k] = 0.8·y[k−1] + 0.5·x[k].
        let n_ch = 3;
        let len = 200;
        let responses: Vec<Vec<f64>> = (0..2)
            .map(|c| {
                let mut r = vec![0.0; len * n_ch];
                r[c] = 1.0;
                if c == 0 {
                    for k in 0..len {
                        r[k * n_ch + 2] = 0.5 * 0.8f64.powi(k as i32);
                    }
                }
                r
            })
            .collect();
        let sigma = noise_covariance(&history, n_ch, &responses, &variance);
        let p = n_ch + extra;
        assert_eq!(sigma.shape(), (p, p));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let samples = 200_000;
        let mut rows = vec![0.0f32; samples * n_ch];
        let mut y = 0.0f64;
        for k in 0..samples {
            for c in 0..2 {
                let e: f64 = StandardNormal.sample(&mut rng);
                rows[k * n_ch + c] = (variance[c].sqrt() * e) as f32;
            }
            y = 0.8 * y + 0.5 * rows[k * n_ch] as f64;
            rows[k * n_ch + 2] = y as f32;
        }
        // The features by their definition: taps x[i − L], then block means of x over
        // i − (j+1)·4 + 1 ..= i − j·4.
        let mut acc = DMatrix::<f64>::zeros(p, p);
        let mut row = vec![0.0f64; p];
        let mut count = 0.0;
        let x = |k: usize, c: usize| rows[k * n_ch + c] as f64;
        for i in (100..samples).step_by(3) {
            for m in 0..n_ch {
                row[m] = rows[i * n_ch + m] as f64;
            }
            let mut o = n_ch;
            for &l in &lags {
                for c in 0..2 {
                    row[o + c] = x(i - l, c);
                }
                o += 2;
            }
            for j in 0..3 {
                for c in 0..2 {
                    row[o + c] = (0..4).map(|m| x(i - j * 4 - m, c)).sum::<f64>() / 4.0;
                }
                o += 2;
            }
            let v = nalgebra::DVector::from_column_slice(&row);
            acc += &v * v.transpose();
            count += 1.0;
        }
        acc /= count;
        // Scatter of a sample covariance over ≈ 66 000 rows: ≈ σ_i σ_j / √count.
        for i in 0..p {
            for j in 0..p {
                let tol = 5.0 * (sigma[(i, i)] * sigma[(j, j)]).sqrt() / count.sqrt();
                assert!(
                    (acc[(i, j)] - sigma[(i, j)]).abs() < tol,
                    "({i}, {j}): sample {} vs closed form {}",
                    acc[(i, j)],
                    sigma[(i, j)]
                );
            }
        }
    }
}
