//! A fixed causal **memory front-end** in front of the LSTM: for every (normalised) input
//! channel, delayed copies and the outputs of Laguerre filter banks, computed sample by
//! sample over the whole run, so a window of 120 samples at 1 kHz also sees seconds of
//! history.
//!
//! Why (CONVENTIONS.md, "what body sensors cannot see"): the road's band-limited content
//! down to 0.5 Hz needs integration over seconds, and force warp can only be inferred from
//! the road the front wheels met (a1 + a2)/v ≈ 0.17 s earlier at 60 km/h — both beyond the
//! paper's 0.12 s window. A delayed copy of the inputs covers the wheelbase delay; Laguerre
//! functions (an orthonormal basis of causal impulse responses, Wahlberg 1991,
//! "System identification using Laguerre models", IEEE TAC 36(5)) cover the long history
//! with a handful of channels. `scripts/memory_study.py` measures what each part buys with
//! a linear estimator on the same data (BENCHMARKS.md).
//!
//! A discrete Laguerre bank of pole `a = exp(−dt/τ)`: `L0(z) = √(1 − a²)/(1 − a z⁻¹)`, then
//! each next function is the previous one times the all-pass `(z⁻¹ − a)/(1 − a z⁻¹)`.

use serde::{Deserialize, Serialize};

/// One Laguerre filter bank.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaguerreBank {
    /// Time constant τ of the bank's pole, seconds (its functions span ≈ 2·order·τ).
    pub time_constant_s: f64,
    /// Number of Laguerre functions.
    pub order: usize,
}

/// The front-end's config (part of the model config; empty = the paper's plain inputs).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemoryConfig {
    /// Delayed copies of every input, seconds.
    #[serde(default)]
    pub delays_s: Vec<f64>,
    /// Laguerre filter banks applied to every input.
    #[serde(default)]
    pub laguerre: Vec<LaguerreBank>,
    /// Inputs (by column name) whose delays and filters start in the steady state of the
    /// run's first sample instead of at rest: for level signals such as the measured speed
    /// `meas_speed_mps`, which before the run was what it is at its start, not its training
    /// mean. (At rest is right for the zero-mean accelerations and rates: a Laguerre bank's
    /// steady state is √((1 + a)/(1 − a)) ≈ 45 times its input at τ = 1 s.)
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warm_start: Vec<String>,
}

impl MemoryConfig {
    /// No delays and no banks: the LSTM sees the inputs only.
    pub fn is_empty(&self) -> bool {
        self.delays_s.is_empty() && self.laguerre.is_empty()
    }

    /// Channels the LSTM sees per input channel (1 = the input itself).
    pub fn channels_per_input(&self) -> usize {
        1 + self.delays_s.len() + self.laguerre.iter().map(|b| b.order).sum::<usize>()
    }

    /// Which inputs start warm ([`MemoryConfig::warm_start`]), one flag per input name;
    /// a name that is not an input is an error naming the field.
    pub fn warm_mask(&self, inputs: &[String], place: &str) -> crate::Result<Vec<bool>> {
        let mut mask = vec![false; inputs.len()];
        for (i, name) in self.warm_start.iter().enumerate() {
            let Some(j) = inputs.iter().position(|n| n == name) else {
                return Err(crate::Error::field(
                    format!("{place}: field model.memory.warm_start[{i}]"),
                    format!("{name:?} is not an input (inputs: {})", inputs.join(", ")),
                ));
            };
            mask[j] = true;
        }
        Ok(mask)
    }

    /// Check the values; `place` names the config file.
    pub fn validate(&self, place: &str) -> crate::Result<()> {
        let bad =
            |f: &str, m: String| crate::Error::field(format!("{place}: field model.memory.{f}"), m);
        for (i, d) in self.delays_s.iter().enumerate() {
            if !(d.is_finite() && *d > 0.0 && *d <= 60.0) {
                return Err(bad(
                    &format!("delays_s[{i}]"),
                    format!("must lie in (0, 60] s, got {d}"),
                ));
            }
        }
        for (i, b) in self.laguerre.iter().enumerate() {
            if !(b.time_constant_s.is_finite()
                && b.time_constant_s > 0.0
                && b.time_constant_s <= 60.0)
            {
                return Err(bad(
                    &format!("laguerre[{i}].time_constant_s"),
                    format!("must lie in (0, 60] s, got {}", b.time_constant_s),
                ));
            }
            if b.order == 0 || b.order > 64 {
                return Err(bad(
                    &format!("laguerre[{i}].order"),
                    format!("must lie in 1..=64, got {}", b.order),
                ));
            }
        }
        Ok(())
    }

    /// Names of the channels the LSTM sees, in order: the inputs, then each delay's copies,
    /// then each bank's functions input by input (`name@delay0.1s`, `name@laguerre0.3s#2`).
    pub fn channel_names(&self, inputs: &[String]) -> Vec<String> {
        let mut names = inputs.to_vec();
        for d in &self.delays_s {
            names.extend(inputs.iter().map(|n| format!("{n}@delay{d}s")));
        }
        for b in &self.laguerre {
            for n in inputs {
                names.extend(
                    (0..b.order).map(|k| format!("{n}@laguerre{}s#{k}", b.time_constant_s)),
                );
            }
        }
        names
    }
}

/// The front-end's running state: one step per sample, allocation-free after `new`.
#[derive(Debug, Clone)]
pub struct FrontEnd {
    inputs: usize,
    /// Delays in samples.
    delays: Vec<usize>,
    /// Ring buffer of past inputs, `ring_len × inputs`.
    ring: Vec<f32>,
    ring_len: usize,
    /// Next write position in the ring (in rows).
    head: usize,
    /// (pole a, gain √(1 − a²), order) per bank.
    banks: Vec<(f64, f64, usize)>,
    /// Filter outputs at the previous sample, per bank, per input, per order.
    state: Vec<f64>,
    scratch: Vec<f64>,
    /// Per-channel affine map of the extra channels: (value − mean) / std.
    mean: Vec<f64>,
    std: Vec<f64>,
    /// Per input: start in the steady state of the first sample ([`FrontEnd::warm_started`]).
    warm: Vec<bool>,
    /// No sample taken since the last reset.
    fresh: bool,
}

impl FrontEnd {
    /// A front-end at rest (zero history) for `inputs` channels sampled at `sample_rate_hz`;
    /// the extra channels are standardised with `mean`/`std` (one value per extra channel;
    /// empty = unscaled).
    pub fn new(
        config: &MemoryConfig,
        inputs: usize,
        sample_rate_hz: f64,
        mean: &[f64],
        std: &[f64],
    ) -> FrontEnd {
        let dt = 1.0 / sample_rate_hz;
        let delays: Vec<usize> = config
            .delays_s
            .iter()
            .map(|d| ((d * sample_rate_hz).round() as usize).max(1))
            .collect();
        let ring_len = delays.iter().copied().max().unwrap_or(0) + 1;
        let banks: Vec<(f64, f64, usize)> = config
            .laguerre
            .iter()
            .map(|b| {
                let a = (-dt / b.time_constant_s).exp();
                (a, (1.0 - a * a).sqrt(), b.order)
            })
            .collect();
        let filter_channels: usize = banks.iter().map(|b| b.2).sum::<usize>() * inputs;
        let extra = (config.channels_per_input() - 1) * inputs;
        FrontEnd {
            inputs,
            delays,
            ring: vec![0.0; ring_len * inputs],
            ring_len,
            head: 0,
            banks,
            state: vec![0.0; filter_channels],
            scratch: vec![0.0; filter_channels],
            mean: if mean.is_empty() {
                vec![0.0; extra]
            } else {
                mean.to_vec()
            },
            std: if std.is_empty() {
                vec![1.0; extra]
            } else {
                std.to_vec()
            },
            warm: vec![false; inputs],
            fresh: true,
        }
    }

    /// Start the flagged inputs' delays and filters in the steady state of the first sample
    /// after each reset (`mask` from [`MemoryConfig::warm_mask`]; all false = at rest).
    pub fn warm_started(mut self, mask: Vec<bool>) -> FrontEnd {
        assert_eq!(mask.len(), self.inputs, "one warm-start flag per input");
        self.warm = mask;
        self
    }

    /// The flagged inputs' history as if `x` had been their value forever: every delayed
    /// copy is `x`, and every Laguerre function of a bank holds its DC gain times `x` —
    /// `L0(1) = √(1 − a²)/(1 − a)`, and each all-pass `(z⁻¹ − a)/(1 − a z⁻¹)` has gain 1 at z = 1.
    fn warm_up(&mut self, x: &[f32]) {
        let n = self.inputs;
        for (i, &xi) in x.iter().enumerate().filter(|(i, _)| self.warm[*i]) {
            for row in 0..self.ring_len {
                self.ring[row * n + i] = xi;
            }
            let mut s = 0;
            for &(a, g, order) in &self.banks {
                let level = g / (1.0 - a) * xi as f64;
                let at = s + i * order;
                self.state[at..at + order].fill(level);
                s += order * n;
            }
        }
    }

    /// Channels per step out of [`FrontEnd::step`].
    pub fn channels(&self) -> usize {
        self.inputs + self.mean.len()
    }

    /// Back to zero history.
    pub fn reset(&mut self) {
        self.ring.fill(0.0);
        self.state.fill(0.0);
        self.head = 0;
        self.fresh = true;
    }

    /// Take one sample `x` (`inputs` values) and write the channels into `out`.
    pub fn step(&mut self, x: &[f32], out: &mut [f32]) {
        let n = self.inputs;
        debug_assert_eq!(x.len(), n);
        debug_assert_eq!(out.len(), self.channels());
        if self.fresh {
            self.fresh = false;
            if self.warm.iter().any(|w| *w) {
                self.warm_up(x);
            }
        }
        out[..n].copy_from_slice(x);
        let row = self.head;
        self.ring[row * n..(row + 1) * n].copy_from_slice(x);
        let mut o = n;
        for &d in &self.delays {
            let past = (row + self.ring_len - d) % self.ring_len;
            out[o..o + n].copy_from_slice(&self.ring[past * n..(past + 1) * n]);
            o += n;
        }
        self.head = (row + 1) % self.ring_len;
        // Laguerre: y0[k] = a·y0[k−1] + g·x[k]; yj[k] = a·yj[k−1] + y(j−1)[k−1] − a·y(j−1)[k].
        let mut s = 0;
        for &(a, g, order) in &self.banks {
            for &xi in x {
                let prev = &self.state[s..s + order];
                let next = &mut self.scratch[s..s + order];
                next[0] = a * prev[0] + g * xi as f64;
                for j in 1..order {
                    next[j] = a * prev[j] + prev[j - 1] - a * next[j - 1];
                }
                s += order;
            }
        }
        std::mem::swap(&mut self.state, &mut self.scratch);
        let extra_delay = self.delays.len() * n;
        for (i, v) in out[n..n + extra_delay].iter_mut().enumerate() {
            *v = ((*v as f64 - self.mean[i]) / self.std[i]) as f32;
        }
        for (i, y) in self.state.iter().enumerate() {
            let c = extra_delay + i;
            out[o + i] = ((y - self.mean[c]) / self.std[c]) as f32;
        }
    }

    /// Every channel of a whole run: `x` is `samples × inputs` row-major, the result
    /// `samples × channels`. Starts from zero history.
    pub fn run(&mut self, x: &[f32]) -> Vec<f32> {
        self.reset();
        let c = self.channels();
        let samples = x.len() / self.inputs;
        let mut out = vec![0.0f32; samples * c];
        for k in 0..samples {
            let (xi, oi) = (
                &x[k * self.inputs..(k + 1) * self.inputs],
                &mut out[k * c..(k + 1) * c],
            );
            self.step(xi, oi);
        }
        out
    }
}

/// Every channel's impulse response to a unit impulse on each input, over `len` samples:
/// per input, `len × channels` row-major (the front-end's output for the impulse less its
/// output for zeros: the channels are affine in the inputs). From rest, also for
/// warm-started inputs: after the first sample they respond to a change as from rest.
pub fn impulse_responses(
    config: &MemoryConfig,
    inputs: usize,
    sample_rate_hz: f64,
    mean: &[f64],
    std: &[f64],
    len: usize,
) -> Vec<Vec<f64>> {
    let mut fe = FrontEnd::new(config, inputs, sample_rate_hz, mean, std);
    let rest = fe.run(&vec![0.0f32; len * inputs]);
    (0..inputs)
        .map(|c| {
            let mut x = vec![0.0f32; len * inputs];
            x[c] = 1.0;
            fe.run(&x)
                .iter()
                .zip(&rest)
                .map(|(a, b)| *a as f64 - *b as f64)
                .collect()
        })
        .collect()
}

/// Mean and standard deviation of the extra channels over runs (each `samples × inputs`,
/// normalised; `warm` flags the warm-started inputs, one per input), for [`FrontEnd::new`];
/// std floored at 1e-12.
pub fn extra_channel_stats(
    config: &MemoryConfig,
    warm: &[bool],
    sample_rate_hz: f64,
    runs: &[Vec<f32>],
) -> (Vec<f64>, Vec<f64>) {
    let inputs = warm.len();
    let mut fe =
        FrontEnd::new(config, inputs, sample_rate_hz, &[], &[]).warm_started(warm.to_vec());
    let c = fe.channels();
    let extra = c - inputs;
    let (mut sum, mut sq, mut count) = (vec![0.0f64; extra], vec![0.0f64; extra], 0usize);
    for x in runs {
        let out = fe.run(x);
        for row in out.chunks(c) {
            for (j, v) in row[inputs..].iter().enumerate() {
                sum[j] += *v as f64;
                sq[j] += (*v as f64) * (*v as f64);
            }
            count += 1;
        }
    }
    let n = count.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| (q / n - m * m).max(0.0).sqrt().max(1e-12))
        .collect();
    (mean, std)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> MemoryConfig {
        MemoryConfig {
            delays_s: vec![0.005],
            laguerre: vec![LaguerreBank {
                time_constant_s: 0.01,
                order: 4,
            }],
            warm_start: vec![],
        }
    }

    /// A delay of 5 ms at 1 kHz is the input five samples earlier (zero before the start).
    #[test]
    fn delay_channel_is_the_input_five_samples_back() {
        let x: Vec<f32> = (0..40).map(|k| (k as f32 * 0.3).sin()).collect();
        let out = FrontEnd::new(&config(), 1, 1000.0, &[], &[]).run(&x);
        let c = config().channels_per_input();
        for k in 0..40 {
            let want = if k >= 5 { x[k - 5] } else { 0.0 };
            assert_eq!(out[k * c + 1], want, "sample {k}");
        }
    }

    /// The Laguerre functions are orthonormal: the impulse responses of the bank have unit
    /// energy and are mutually orthogonal (Wahlberg 1991) — checked on 2000 samples.
    #[test]
    fn laguerre_impulse_responses_are_orthonormal() {
        let cfg = MemoryConfig {
            delays_s: vec![],
            laguerre: vec![LaguerreBank {
                time_constant_s: 0.02,
                order: 5,
            }],
            warm_start: vec![],
        };
        let mut x = vec![0.0f32; 2000];
        x[0] = 1.0;
        let out = FrontEnd::new(&cfg, 1, 1000.0, &[], &[]).run(&x);
        let c = cfg.channels_per_input();
        for i in 0..5 {
            for j in 0..5 {
                let dot: f64 = (0..2000)
                    .map(|k| out[k * c + 1 + i] as f64 * out[k * c + 1 + j] as f64)
                    .sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-4, "<L{i}, L{j}> = {dot}");
            }
        }
    }

    /// Standardisation maps the extra channels with (v − mean)/std and leaves the inputs.
    #[test]
    fn stats_standardise_the_extra_channels() {
        let cfg = config();
        let runs: Vec<Vec<f32>> = (0..3)
            .map(|r| {
                (0..500)
                    .map(|k| ((k + r * 7) as f32 * 0.05).cos() + 0.3)
                    .collect()
            })
            .collect();
        let (mean, std) = extra_channel_stats(&cfg, &[false], 1000.0, &runs);
        let mut fe = FrontEnd::new(&cfg, 1, 1000.0, &mean, &std);
        let c = fe.channels();
        let all: Vec<f32> = runs.iter().flat_map(|r| fe.run(r)).collect();
        let rows = all.len() / c;
        for j in 1..c {
            let m: f64 = (0..rows).map(|k| all[k * c + j] as f64).sum::<f64>() / rows as f64;
            let v: f64 = (0..rows)
                .map(|k| (all[k * c + j] as f64 - m).powi(2))
                .sum::<f64>()
                / rows as f64;
            assert!(
                m.abs() < 1e-4 && (v - 1.0).abs() < 1e-3,
                "channel {j}: mean {m}, var {v}"
            );
        }
        assert_eq!(all[0], runs[0][0]);
    }

    /// A warm-started input held constant gives, from its first sample, the outputs the
    /// front-end at rest settles to after 40 time constants of the same constant (the
    /// steady state computed by running the recursion, not by the DC-gain formula that
    /// `warm_up` uses); an input left at rest still starts from zero history.
    #[test]
    fn warm_start_begins_in_the_steady_state_of_the_first_sample() {
        let cfg = MemoryConfig {
            delays_s: vec![0.005],
            laguerre: vec![
                LaguerreBank {
                    time_constant_s: 0.01,
                    order: 4,
                },
                LaguerreBank {
                    time_constant_s: 0.003,
                    order: 2,
                },
            ],
            warm_start: vec!["v".into()],
        };
        let names = ["a".to_string(), "v".to_string()];
        let mask = cfg.warm_mask(&names, "x.json").unwrap();
        assert_eq!(mask, vec![false, true]);
        let x: Vec<f32> = (0..30)
            .flat_map(|k| [(k as f32 * 0.7).sin(), 2.5])
            .collect();
        let mut warm = FrontEnd::new(&cfg, 2, 1000.0, &[], &[]).warm_started(mask);
        let out = warm.run(&x);
        let settled = FrontEnd::new(&cfg, 2, 1000.0, &[], &[]).run(&[0.0f32, 2.5].repeat(400));
        let cold = FrontEnd::new(&cfg, 2, 1000.0, &[], &[]).run(&x);
        let c = warm.channels();
        let last = &settled[399 * c..];
        // Channel layout: a, v, a@delay, v@delay, then bank 1 (a × 4, v × 4), bank 2 (a × 2, v × 2).
        let v_channels = [1, 3, 8, 9, 10, 11, 14, 15];
        for k in 0..30 {
            for j in 0..c {
                let got = out[k * c + j];
                if v_channels.contains(&j) {
                    let want = last[j];
                    assert!(
                        (got - want).abs() < 1e-4 * want.abs().max(1.0),
                        "sample {k} channel {j}: {got} vs {want}"
                    );
                } else {
                    assert_eq!(got, cold[k * c + j], "sample {k} channel {j}");
                }
            }
        }
        // A reset starts warm again from the next run's first sample.
        assert_eq!(warm.run(&x), out);
        let e = cfg
            .warm_mask(&["a".to_string()], "x.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.json") && e.contains("model.memory.warm_start[0]") && e.contains("\"v\""),
            "{e}"
        );
    }

    #[test]
    fn bad_values_name_the_field() {
        let mut cfg = config();
        cfg.laguerre[0].order = 0;
        let e = cfg.validate("x.json").unwrap_err().to_string();
        assert!(e.contains("model.memory.laguerre[0].order"), "{e}");
        let mut cfg = config();
        cfg.delays_s[0] = -1.0;
        let e = cfg.validate("x.json").unwrap_err().to_string();
        assert!(e.contains("delays_s[0]"), "{e}");
    }
}
