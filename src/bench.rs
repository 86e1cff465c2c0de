//! Benchmarks: medians over repeats with the spread, warm-up excluded, and the machine
//! they ran on. `roadsense bench` turns these into BENCHMARKS.md.

use serde::Serialize;
use std::time::Instant;

/// Timing of one benchmark, seconds.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    /// What was measured.
    pub name: String,
    /// Median over the repeats, s.
    pub median_s: f64,
    /// Fastest repeat, s.
    pub min_s: f64,
    /// Slowest repeat, s.
    pub max_s: f64,
    /// Number of timed repeats (after warm-up).
    pub repeats: usize,
    /// A target from the issues, s, if there is one.
    pub target_s: Option<f64>,
    /// Identifier shared with `scripts/bench_pytorch.py` for the side-by-side figures.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
    /// The same figure measured by the reference implementation (PyTorch), s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_s: Option<f64>,
}

impl Timing {
    /// Divide the times by `n` (a figure per item of a batch).
    pub fn per(mut self, n: f64) -> Timing {
        for v in [&mut self.median_s, &mut self.min_s, &mut self.max_s] {
            *v /= n;
        }
        self
    }

    /// Tag with the key the reference implementation reports the same figure under.
    pub fn keyed(mut self, key: &str) -> Timing {
        self.key = Some(key.into());
        self
    }
}

/// Run `f` `warmup` times untimed, then `repeats` times timed.
pub fn time<T>(
    name: &str,
    warmup: usize,
    repeats: usize,
    target_s: Option<f64>,
    mut f: impl FnMut() -> T,
) -> Timing {
    for _ in 0..warmup {
        std::hint::black_box(f());
    }
    let mut samples: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(f());
            start.elapsed().as_secs_f64()
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    Timing {
        name: name.into(),
        median_s: samples[samples.len() / 2],
        min_s: samples[0],
        max_s: samples[samples.len() - 1],
        repeats: samples.len(),
        target_s,
        key: None,
        reference_s: None,
    }
}

/// The machine a benchmark ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpu_model: String,
    pub cores: usize,
    pub os: String,
}

impl Machine {
    /// Read the CPU model from /proc/cpuinfo where there is one.
    pub fn current() -> Machine {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|text| {
                text.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        Machine {
            cpu_model,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            os: std::env::consts::OS.into(),
        }
    }
}

/// Today's date (UTC) as YYYY-MM-DD, from the system clock.
pub fn utc_date() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    // Civil-from-days (H. Hinnant's algorithm).
    let z = secs.div_euclid(86_400) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

/// Format seconds with a unit that reads well.
pub fn human(seconds: f64) -> String {
    if seconds < 1e-6 {
        format!("{:.1} ns", seconds * 1e9)
    } else if seconds < 1e-3 {
        format!("{:.2} µs", seconds * 1e6)
    } else if seconds < 1.0 {
        format!("{:.3} ms", seconds * 1e3)
    } else {
        format!("{seconds:.3} s")
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn date_has_the_iso_shape() {
        let d = super::utc_date();
        assert_eq!(d.len(), 10);
        assert!(d.starts_with("20"));
    }
}
