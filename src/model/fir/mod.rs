//! A **multi-rate FIR read-out** beside the LSTM (`model.fir`): a linear map from a long,
//! dense history of the inputs straight to the outputs, fitted by ridge regression on the
//! training windows before the first epoch and then held fixed; the LSTM learns the residual.
//!
//! Why (CONVENTIONS.md, "what body sensors cannot see"): with the five body inputs the force
//! warp is seen only through memory of the road the front wheels met (a1 + a2)/v ≈ 0.17 s
//! earlier, and that road was itself mixed with what the rear wheels met one wheelbase before
//! — so the estimate improves with every further wheelbase of full-bandwidth history. A
//! ridge fit on `datasets/paper` (`scripts/fir_study.py`) measured, per extra history:
//! 0.3 s of 2 ms taps 336 N on the front wheels, 0.5 s 274 N, plus 1 ms taps to 60 ms and
//! 3 s of 20 ms block means 259 N — features far too many to feed an LSTM at 1 kHz (≈ 2000),
//! but one linear product per sample.
//!
//! The features at sample `i` of a run, after the LSTM's own input channels at `i` (the
//! inputs, and with a memory front-end its channels): for every lag `L` of the tap spans
//! and every (normalised) input `x`, `x[i − L]`; then for every block `j` of `B` samples
//! and every input, the block mean `(S[i + 1 − jB] − S[i + 1 − (j + 1)B]) / B` with
//! `S[k] = Σ_{m<k} x[m]` summed in f64 from the run's start; samples before the start are
//! zero (the normalised mean). The same sums run in training (from whole-run arrays),
//! window inference and streaming (from ring buffers), so all three see the same bits.
//!
//! The read-out in one place: its config, layout and features (here), its inputs over a
//! dataset ([`FirInputs`]), its fit per start-up band and noise level ([`fit`]) from the
//! lag-structured normal equations ([`lag_gram`]) and [`crate::ridge`]. Beside it: the
//! features' noise covariance and the online noise meter (`model/noise_level.rs`), the
//! per-sample step inside the model's stream (`model/stream.rs`) and the export
//! (`train/export.rs`).

pub mod fit;
mod inputs;
pub mod lag_gram;

pub use fit::{FirFit, GramMethod, fit_fir};
pub use inputs::FirInputs;

use serde::{Deserialize, Serialize};

fn default_ridge() -> f64 {
    1e-7
}
fn one() -> usize {
    1
}

/// A span of taps: lags `every, 2·every, …` past the previous span's last lag, up to `until`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TapSpan {
    /// Spacing of the taps, samples.
    pub every_samples: usize,
    /// The span's oldest lag, samples.
    pub until_samples: usize,
}

/// The start-up band of a sample `age` samples after the start: the band edges at or below
/// it (0 without edges).
pub fn startup_band(edges: &[usize], age: usize) -> usize {
    edges.partition_point(|&e| e <= age)
}

/// The two read-outs (band-major: read-out `band·levels + level`) a sample `age` samples
/// after the start uses at measured noise `level`, with their weights: its start-up band's
/// read-outs of the two levels nearest `level` ([`super::noise_level::blend`]). The FIR
/// read-out's and the wheelbase read-out's selection.
pub fn readout_pair(edges: &[usize], levels: &[f64], age: usize, level: f64) -> [(usize, f64); 2] {
    let base = startup_band(edges, age) * levels.len();
    let (j, t) = super::noise_level::blend(levels, level);
    let next = (j + 1).min(levels.len() - 1);
    [(base + j, 1.0 - t), (base + next, t)]
}

/// The lags of tap spans (newest first), samples, ascending.
pub fn span_lags(spans: &[TapSpan]) -> Vec<usize> {
    let mut lags = Vec::new();
    let mut last = 0;
    for s in spans {
        let mut l = last + s.every_samples;
        while l <= s.until_samples {
            lags.push(l);
            l += s.every_samples;
        }
        last = lags.last().copied().unwrap_or(last);
    }
    lags
}

/// Check tap spans (field `field`, e.g. `taps`): every spacing at least 1, each span's
/// oldest lag past the previous one's and within the longest history. `bad(field, message)`
/// makes the error that names the file and field.
pub fn validate_spans(
    spans: &[TapSpan],
    field: &str,
    bad: &dyn Fn(&str, String) -> crate::Error,
) -> crate::Result<()> {
    let mut last = 0;
    for (i, s) in spans.iter().enumerate() {
        if s.every_samples == 0 {
            return Err(bad(
                &format!("{field}[{i}].every_samples"),
                "must be at least 1".into(),
            ));
        }
        if s.until_samples <= last || s.until_samples > MAX_HISTORY {
            return Err(bad(
                &format!("{field}[{i}].until_samples"),
                format!(
                    "must lie in ({last}, {MAX_HISTORY}] (past the previous span), got {}",
                    s.until_samples
                ),
            ));
        }
        last = s.until_samples;
    }
    Ok(())
}

/// Check noise levels (field `field`): from 0 ascending, at most 12, each at most 10⁴ × case 1.
pub fn validate_levels(
    levels: &[f64],
    field: &str,
    bad: &dyn Fn(&str, String) -> crate::Error,
) -> crate::Result<()> {
    let l = levels;
    if l.is_empty()
        || l.len() > 12
        || l[0] != 0.0
        || l.windows(2).any(|w| !(w[1] > w[0]))
        || l.iter().any(|v| !v.is_finite() || *v > 1e4)
    {
        return Err(bad(
            field,
            format!(
                "must start at 0 and ascend (at most 12 levels, each at most 10⁴ × case 1), got {l:?}"
            ),
        ));
    }
    Ok(())
}

/// Means of consecutive blocks of past samples: the coarse history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blocks {
    /// Samples per block.
    pub length_samples: usize,
    /// Number of blocks (block 0 ends at the current sample).
    pub count: usize,
}

/// Start-up gains: a separate read-out for each band of the sample's age (samples since the
/// run's start). With zeros before the start, the history features mean something else while
/// the history fills; a Kalman filter's gain likewise moves from its start to its steady
/// state. Band `b` holds the ages `[edges[b − 1], edges[b])`; the last band, from the last
/// edge on, is fitted on the training windows as the single read-out is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Startup {
    /// Band edges, samples since the start, ascending.
    pub edges_samples: Vec<usize>,
    /// The start-up bands' fit uses every `fit_every_samples`-th sample of each training run
    /// in the band (the windows are too sparse there); default 4.
    #[serde(default = "four")]
    pub fit_every_samples: usize,
}

fn four() -> usize {
    4
}

/// The read-out's config (part of the model config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FirConfig {
    /// Tap spans, newest first.
    pub taps: Vec<TapSpan>,
    /// The coarse history; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blocks: Option<Blocks>,
    /// Ridge parameter of the fit per training row (the inputs are standardised); default 1e-7.
    #[serde(default = "default_ridge")]
    pub ridge: f64,
    /// Ridge parameters to choose from, per start-up band and output, by the error of each
    /// fit on the same rows of the validation runs (`ridge` is then not used); default none.
    /// The choice and every candidate's validation error go to `fir-fit.json` in the run's
    /// checkpoint folder.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ridge_candidates: Vec<f64>,
    /// The fit uses every `fit_every_windows`-th training window; default 1 (all). The
    /// normal equations cost rows × features²: with ≈ 3000 features and 8·10⁵ windows,
    /// 4 keeps the fit to minutes.
    #[serde(default = "one")]
    pub fit_every_windows: usize,
    /// Start-up gains per age band; default none (one read-out for every age).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub startup: Option<Startup>,
    /// The noise-adaptive read-out ([`super::noise_level`]): one read-out per noise level
    /// (per start-up band), blended by the noise level measured online; default none (one
    /// read-out, fitted on the data as it is).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseLevels>,
}

/// The `model.fir.noise` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseLevels {
    /// Noise levels the read-out is fitted at, in multiples of noise case 1's variances
    /// (case 2 = 4/3), ascending from 0; e.g. `[0, 0.25, 1, 2.667, 6]`. The measured level
    /// blends the two nearest (beyond the last: the last).
    pub levels: Vec<f64>,
}

/// Longest history the read-out may reach, samples (60 s at 1 kHz).
const MAX_HISTORY: usize = 60_000;

impl FirConfig {
    /// Check the values; `place` names the config file.
    pub fn validate(&self, place: &str) -> crate::Result<()> {
        let bad =
            |f: &str, m: String| crate::Error::field(format!("{place}: field model.fir.{f}"), m);
        validate_spans(&self.taps, "taps", &bad)?;
        if let Some(b) = &self.blocks
            && (b.length_samples == 0
                || b.count == 0
                || b.length_samples.saturating_mul(b.count) > MAX_HISTORY)
        {
            return Err(bad(
                "blocks",
                format!(
                    "length_samples and count must be at least 1 and span at most {MAX_HISTORY} samples, got {} × {}",
                    b.length_samples, b.count
                ),
            ));
        }
        if self.taps.is_empty() && self.blocks.is_none() {
            return Err(bad("taps", "give at least one tap span or blocks".into()));
        }
        if let Some(st) = &self.startup {
            if st.edges_samples.is_empty()
                || st.edges_samples[0] == 0
                || st.edges_samples.windows(2).any(|w| w[1] <= w[0])
                || st.edges_samples.iter().any(|&e| e > MAX_HISTORY)
            {
                return Err(bad(
                    "startup.edges_samples",
                    format!(
                        "must be ascending, at least 1 and at most {MAX_HISTORY}, got {:?}",
                        st.edges_samples
                    ),
                ));
            }
            if st.fit_every_samples == 0 {
                return Err(bad(
                    "startup.fit_every_samples",
                    "must be at least 1".into(),
                ));
            }
        }
        if let Some(noise) = &self.noise {
            validate_levels(&noise.levels, "noise.levels", &bad)?;
        }
        if self.fit_every_windows == 0 {
            return Err(bad("fit_every_windows", "must be at least 1".into()));
        }
        if let Some((i, r)) = self
            .ridge_candidates
            .iter()
            .enumerate()
            .find(|(_, r)| !(r.is_finite() && **r > 0.0))
        {
            return Err(bad(
                &format!("ridge_candidates[{i}]"),
                format!("must be positive, got {r}"),
            ));
        }
        if !(self.ridge.is_finite() && self.ridge > 0.0) {
            return Err(bad(
                "ridge",
                format!("must be positive, got {}", self.ridge),
            ));
        }
        Ok(())
    }

    /// The tap lags, samples, ascending.
    pub fn lags(&self) -> Vec<usize> {
        span_lags(&self.taps)
    }

    /// The shape of the features for `inputs` raw input channels.
    pub fn layout(&self, inputs: usize) -> FirLayout {
        let (block, count) = self
            .blocks
            .as_ref()
            .map_or((1, 0), |b| (b.length_samples, b.count));
        FirLayout {
            inputs,
            lags: self.lags(),
            block,
            count,
            edges: self
                .startup
                .as_ref()
                .map_or_else(Vec::new, |s| s.edges_samples.clone()),
            levels: self
                .noise
                .as_ref()
                .map_or_else(|| vec![0.0], |n| n.levels.clone()),
            reference: Vec::new(),
            criterion: Vec::new(),
        }
    }
}

/// The read-out's feature layout beyond the LSTM's own channels.
#[derive(Debug, Clone, PartialEq)]
pub struct FirLayout {
    /// Raw input channels (the first `inputs` of the LSTM's channels).
    pub inputs: usize,
    pub lags: Vec<usize>,
    /// Samples per block, and blocks.
    pub block: usize,
    pub count: usize,
    /// Start-up band edges, samples since the start (empty: one band).
    pub edges: Vec<usize>,
    /// Noise levels of the read-outs per band (`[0]`: not noise-adaptive).
    pub levels: Vec<f64>,
    /// Case 1's noise variance of each raw input in the model's normalised units, for the
    /// noise meter (set from the checkpoint's normalisation; empty until then, and without
    /// noise levels).
    pub reference: Vec<f64>,
    /// The level of least expected error's table ([`super::noise_level::Criterion`]), from
    /// the fit; empty: the meter takes the inputs' mean level.
    pub criterion: Vec<f64>,
}

impl FirLayout {
    /// Features beyond the LSTM's channels.
    pub fn extra(&self) -> usize {
        self.inputs * (self.lags.len() + self.count)
    }

    /// Read-outs (age bands): 1 without start-up gains.
    pub fn bands(&self) -> usize {
        self.edges.len() + 1
    }

    /// The band of a sample `age` samples after the start.
    pub fn band(&self, age: usize) -> usize {
        startup_band(&self.edges, age)
    }

    /// Read-outs side by side: one per start-up band and noise level (band-major: read-out
    /// `band·levels + level`).
    pub fn readouts(&self) -> usize {
        self.bands() * self.levels.len()
    }

    /// Is the read-out noise-adaptive (more than one level)?
    pub fn adaptive(&self) -> bool {
        self.levels.len() > 1
    }

    /// Values per sample the model's `forward_with` takes: the extra features and, with
    /// more than one read-out, the selector after them.
    pub fn width(&self) -> usize {
        self.extra()
            + if self.readouts() > 1 {
                self.readouts()
            } else {
                0
            }
    }

    /// The weight of each read-out at a sample `age` samples after the start with measured
    /// noise `level`: the band of the age, the blend of the nearest levels (see
    /// [`super::noise_level::blend`]), as `(read-out, weight)` pairs.
    pub fn selection(&self, age: usize, level: f64) -> [(usize, f32); 2] {
        readout_pair(&self.edges, &self.levels, age, level).map(|(r, w)| (r, w as f32))
    }

    /// Write the selector of `age` and `level` into `out` (`readouts()` values: the
    /// one-hot band, blended over the levels; nothing with one read-out).
    pub fn write_selector(&self, age: usize, level: f64, out: &mut [f32]) {
        if self.readouts() > 1 {
            out.fill(0.0);
            for (r, w) in self.selection(age, level) {
                out[r] += w;
            }
        }
    }

    /// The noise meter of this layout's raw inputs (at the largest level until it has
    /// measured).
    pub fn meter(&self) -> super::noise_level::NoiseMeter {
        super::noise_level::NoiseMeter::new(&self.reference, self.prior_level())
            .with_criterion(self.level_criterion())
    }

    /// The level of least expected error, when the fit gave one.
    pub fn level_criterion(&self) -> Option<super::noise_level::Criterion> {
        super::noise_level::Criterion::new(&self.levels, self.inputs, &self.criterion)
    }

    /// The level before the meter's first update: the largest.
    pub fn prior_level(&self) -> f64 {
        self.levels.last().copied().unwrap_or(0.0)
    }

    /// The measured level at every sample of a run (`rows`: `samples × stride`, the raw
    /// inputs first); zeros without noise levels.
    pub fn level_track(&self, rows: &[f32], stride: usize) -> Vec<f32> {
        if self.adaptive() {
            super::noise_level::level_track(
                &self.reference,
                self.prior_level(),
                self.level_criterion(),
                rows,
                stride,
            )
        } else {
            vec![0.0; rows.len() / stride.max(1)]
        }
    }

    /// Prefix sums `S[k]`, `(samples + 1) × inputs`, of a run's rows (`samples × stride`,
    /// the raw inputs in the first `inputs` columns).
    pub fn prefix_sums(&self, rows: &[f32], stride: usize) -> Vec<f64> {
        let n = self.inputs;
        let samples = rows.len() / stride;
        let mut s = vec![0.0f64; (samples + 1) * n];
        for k in 0..samples {
            for c in 0..n {
                s[(k + 1) * n + c] = s[k * n + c] + rows[k * stride + c] as f64;
            }
        }
        s
    }

    /// The 1-block mean of raw input `c` ending at sample `k` (`k ≥ 0`), from the run's
    /// prefix sums: `(S[k + 1] − S[k + 1 − B])/B`, samples before the start counted as 0.
    /// Block `j` at sample `i` is this at `k = i − jB`.
    pub fn block_mean_at(&self, sums: &[f64], k: usize, c: usize) -> f32 {
        let n = self.inputs;
        let lo = (k + 1).saturating_sub(self.block);
        let s_lo = if lo == 0 { 0.0 } else { sums[lo * n + c] };
        ((sums[(k + 1) * n + c] - s_lo) * (1.0 / self.block as f64)) as f32
    }

    /// The extra features at sample `i` of a run, from its rows and prefix sums, into `out`
    /// (`extra()` values).
    pub fn features_at(
        &self,
        rows: &[f32],
        stride: usize,
        sums: &[f64],
        i: usize,
        out: &mut [f32],
    ) {
        let n = self.inputs;
        let mut o = 0;
        for &l in &self.lags {
            if i >= l {
                out[o..o + n].copy_from_slice(&rows[(i - l) * stride..(i - l) * stride + n]);
            } else {
                out[o..o + n].fill(0.0);
            }
            o += n;
        }
        let s = |k: isize, c: usize| {
            if k <= 0 {
                0.0
            } else {
                sums[k as usize * n + c]
            }
        };
        let b = self.block as isize;
        let inv = 1.0 / self.block as f64;
        for j in 0..self.count as isize {
            let hi = i as isize + 1 - j * b;
            let lo = hi - b;
            for c in 0..n {
                out[o + c] = ((s(hi, c) - s(lo, c)) * inv) as f32;
            }
            o += n;
        }
    }
}

/// The read-out's running history for streaming: one step per sample, allocation-free
/// after `new`, the same values as [`FirLayout::features_at`] over a whole run. Both rings
/// are stored twice over (each row written at `r` and `r + len`), so every lag reads one
/// contiguous row without a modulo (a division per tap was most of the step's cost).
#[derive(Debug, Clone)]
pub struct FirStream {
    layout: FirLayout,
    /// Past inputs, `2·ring_len × inputs`.
    ring: Vec<f32>,
    ring_len: usize,
    /// Past prefix sums `S[i + 1 − d]`, `2·sums_len × inputs`.
    sums: Vec<f64>,
    sums_len: usize,
    total: Vec<f64>,
    head: usize,
    sums_head: usize,
    /// Samples taken since the start (saturating).
    seen: usize,
}

impl FirStream {
    /// Zero history.
    pub fn new(layout: &FirLayout) -> FirStream {
        let n = layout.inputs;
        let ring_len = layout.lags.last().copied().unwrap_or(0) + 1;
        let sums_len = layout.block * layout.count + 1;
        FirStream {
            layout: layout.clone(),
            ring: vec![0.0; 2 * ring_len * n],
            ring_len,
            sums: vec![0.0; 2 * sums_len * n],
            sums_len,
            total: vec![0.0; n],
            head: 0,
            sums_head: 0,
            seen: 0,
        }
    }

    /// The start-up band of the next sample.
    pub fn band(&self) -> usize {
        self.layout.band(self.seen)
    }

    /// The age of the next sample: samples taken since the start (saturating).
    pub fn age(&self) -> usize {
        self.seen
    }

    /// The layout this history follows.
    pub fn layout(&self) -> &FirLayout {
        &self.layout
    }

    /// Back to zero history.
    pub fn reset(&mut self) {
        self.ring.fill(0.0);
        self.sums.fill(0.0);
        self.total.fill(0.0);
        self.head = 0;
        self.sums_head = 0;
        self.seen = 0;
    }

    /// Take one sample (`inputs` raw normalised values) and write the extra features.
    pub fn step(&mut self, x: &[f32], out: &mut [f32]) {
        let n = self.layout.inputs;
        let (row, len) = (self.push(x), self.ring_len);
        // Lag l (1 ≤ l < len) sits at row + len − l of the doubled ring.
        // Element by element: a `copy_from_slice` of 5 values per lag was a memcpy call each.
        for (o, &l) in out.chunks_exact_mut(n).zip(&self.layout.lags) {
            let past = &self.ring[(row + len - l) * n..][..n];
            for c in 0..n {
                o[c] = past[c];
            }
        }
        self.block_means(&mut out[self.layout.lags.len() * n..]);
    }

    /// Write a sample into both rings (the input ring and, with `S[i + 1] = S[i] + x[i]`,
    /// the prefix sums; slots never written hold S = 0, before the start) and move them on.
    /// Returns the input ring's row the sample went to.
    fn push(&mut self, x: &[f32]) -> usize {
        let n = self.layout.inputs;
        let (row, len) = (self.head, self.ring_len);
        self.ring[row * n..(row + 1) * n].copy_from_slice(&x[..n]);
        self.ring[(row + len) * n..(row + len + 1) * n].copy_from_slice(&x[..n]);
        self.head = if row + 1 == len { 0 } else { row + 1 };
        let (srow, slen) = (self.sums_head, self.sums_len);
        for c in 0..n {
            self.total[c] += x[c] as f64;
        }
        self.sums[srow * n..(srow + 1) * n].copy_from_slice(&self.total);
        self.sums[(srow + slen) * n..(srow + slen + 1) * n].copy_from_slice(&self.total);
        self.sums_head = if srow + 1 == slen { 0 } else { srow + 1 };
        self.seen = self.seen.saturating_add(1);
        row
    }

    /// The block means at the current sample (after the rings moved on), `count × inputs`.
    fn block_means(&self, out: &mut [f32]) {
        let n = self.layout.inputs;
        let slen = self.sums_len;
        // The row just written.
        let srow = if self.sums_head == 0 {
            slen - 1
        } else {
            self.sums_head - 1
        };
        let b = self.layout.block;
        let inv = 1.0 / b as f64;
        for (j, o) in out.chunks_exact_mut(n).take(self.layout.count).enumerate() {
            let hi = (srow + slen - j * b) * n;
            let lo = hi - b * n;
            for c in 0..n {
                o[c] = ((self.sums[hi + c] - self.sums[lo + c]) * inv) as f32;
            }
        }
    }

    /// Take one sample and return `Σ features·W` for the history features and eight outputs
    /// (`w`: `[extra, 8]` row-major), reading the taps straight out of the ring — the same
    /// features as [`FirStream::step`] without copying ≈ 2700 values out first. `blocks` is
    /// scratch of `count × inputs`.
    pub fn step_dot8(&mut self, x: &[f32], w: &[f32], blocks: &mut [f32], out: &mut [f32; 8]) {
        let n = self.layout.inputs;
        assert_eq!(w.len(), self.layout.extra() * 8, "fir: weights");
        let (row, len) = (self.push(x), self.ring_len);
        let blocks = &mut blocks[..self.layout.count * n];
        self.block_means(blocks);
        let taps = self.layout.lags.len() * n;
        crate::model::fused::math::history_dot8(
            &self.ring,
            (row + len) * n,
            n,
            &self.layout.lags,
            &w[..taps * 8],
            blocks,
            &w[taps * 8..],
            out,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> FirConfig {
        serde_json::from_str(
            r#"{"taps": [{"every_samples": 1, "until_samples": 3}, {"every_samples": 2, "until_samples": 8}],
                "blocks": {"length_samples": 4, "count": 3}}"#,
        )
        .unwrap()
    }

    #[test]
    fn lags_follow_the_spans() {
        assert_eq!(config().lags(), vec![1, 2, 3, 5, 7]);
        assert_eq!(config().layout(2).extra(), 2 * (5 + 3));
    }

    /// Streaming equals the whole-run arrays bit for bit, and both equal the definition
    /// (taps `x[i − L]`, block means of the samples `i − (j+1)B + 1 ..= i − jB`) computed
    /// directly.
    #[test]
    fn streaming_and_arrays_match_the_definition() {
        let layout = config().layout(2);
        let samples = 40;
        let rows: Vec<f32> = (0..samples * 3)
            .map(|k| ((k * 37 % 17) as f32 - 8.0) / 5.0)
            .collect();
        let sums = layout.prefix_sums(&rows, 3);
        let mut stream = FirStream::new(&layout);
        let (mut a, mut b) = (vec![0.0; layout.extra()], vec![0.0; layout.extra()]);
        for i in 0..samples {
            layout.features_at(&rows, 3, &sums, i, &mut a);
            stream.step(&rows[i * 3..i * 3 + 2], &mut b);
            assert_eq!(a, b, "sample {i}");
            let x = |k: isize, c: usize| {
                if k < 0 {
                    0.0
                } else {
                    rows[k as usize * 3 + c] as f64
                }
            };
            let mut o = 0;
            for &l in &layout.lags {
                for c in 0..2 {
                    assert_eq!(a[o + c] as f64, x(i as isize - l as isize, c));
                }
                o += 2;
            }
            for j in 0..3isize {
                for c in 0..2 {
                    let mean: f64 = (0..4).map(|m| x(i as isize - j * 4 - m, c)).sum::<f64>() / 4.0;
                    assert!((a[o + c] as f64 - mean).abs() < 1e-6, "block {j}");
                }
                o += 2;
            }
        }
    }

    /// The streaming product equals the features times the weights (11 lags: one pass of the
    /// eight-at-a-time loop and its remainder).
    #[test]
    fn streaming_product_matches_features_times_weights() {
        let mut c = config();
        c.taps = vec![TapSpan {
            every_samples: 1,
            until_samples: 11,
        }];
        let layout = c.layout(2);
        assert_eq!(layout.lags.len(), 11);
        let e = layout.extra();
        let w: Vec<f32> = (0..e * 8)
            .map(|k| ((k * 29 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let (mut a, mut b) = (FirStream::new(&layout), FirStream::new(&layout));
        let (mut f, mut scratch) = (vec![0.0f32; e], vec![0.0f32; e]);
        for i in 0..40 {
            let x = [
                ((i * 7 % 11) as f32 - 5.0) / 3.0,
                ((i * 5 % 13) as f32 - 6.0) / 4.0,
            ];
            a.step(&x, &mut f);
            let mut got = [0.0f32; 8];
            b.step_dot8(&x, &w, &mut scratch, &mut got);
            for j in 0..8 {
                let want: f32 = (0..e).map(|r| f[r] * w[r * 8 + j]).sum();
                assert!(
                    (want - got[j]).abs() < 1e-4 * (1.0 + want.abs()),
                    "sample {i}: {} vs {want}",
                    got[j]
                );
            }
        }
    }

    /// Band `b` holds the ages `[edges[b − 1], edges[b])`; the stream's band follows its age.
    #[test]
    fn startup_bands_follow_the_age() {
        let mut c = config();
        c.startup = Some(Startup {
            edges_samples: vec![3, 5],
            fit_every_samples: 1,
        });
        let layout = c.layout(2);
        let bands: Vec<usize> = (0..7).map(|a| layout.band(a)).collect();
        assert_eq!(bands, vec![0, 0, 0, 1, 1, 2, 2]);
        assert_eq!(layout.width(), layout.extra() + 3);
        let mut stream = FirStream::new(&layout);
        let mut out = vec![0.0; layout.extra()];
        for (age, want) in bands.iter().enumerate() {
            assert_eq!(stream.band(), *want, "age {age}");
            stream.step(&[0.5, -0.5], &mut out);
        }
        let mut one_hot = vec![9.0; 3];
        layout.write_selector(4, 0.0, &mut one_hot);
        assert_eq!(one_hot, vec![0.0, 1.0, 0.0]);
        c.startup.as_mut().unwrap().edges_samples = vec![0, 5];
        let e = c.validate("f.json").unwrap_err().to_string();
        assert!(e.contains("model.fir.startup.edges_samples"), "{e}");
    }

    #[test]
    fn bad_spans_are_refused_by_field() {
        let mut c = config();
        c.taps[1].until_samples = 2;
        let e = c.validate("f.json").unwrap_err().to_string();
        assert!(e.contains("model.fir.taps[1].until_samples"), "{e}");
    }
}
