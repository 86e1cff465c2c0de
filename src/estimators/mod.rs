//! Estimators of road heights and tyre normal forces from a run's measurements.

pub mod dkf_ui;
pub mod fusion;
pub mod lstm;
pub mod payload;
pub mod warp_preview;
pub mod wheelbase;

use crate::error::{Error, Result};
use crate::io::Table;
use crate::wheel::{PerWheel, wheel_column};

/// Per-sample estimates of the four normal forces and four road heights.
#[derive(Debug, Clone, Default)]
pub struct Estimates {
    /// Estimated total tyre normal force per wheel, N.
    pub fz_n: PerWheel<Vec<f64>>,
    /// Estimated road height under each wheel, m.
    pub road_m: PerWheel<Vec<f64>>,
    /// Further per-sample outputs an estimator reports (CONVENTIONS.md names, e.g.
    /// `est_sprung_mass_kg`, `est_static_fz_{w}_n`), written after the forces and roads.
    pub extra: Vec<(String, Vec<f64>)>,
}

impl Estimates {
    /// The `t_s` + `est_*` table `infer` writes.
    pub fn to_table(&self, t_s: &[f64]) -> Table {
        let mut t = Table::new();
        t.push("t_s", t_s.to_vec());
        for (w, fz) in self.fz_n.iter() {
            t.push(wheel_column("est_fz", w, "n"), fz.clone());
        }
        for (w, road) in self.road_m.iter() {
            t.push(wheel_column("est_road", w, "m"), road.clone());
        }
        for (name, column) in &self.extra {
            t.push(name.clone(), column.clone());
        }
        t
    }
}

/// Something that turns a run's measurement columns into estimates, sample by sample.
pub trait Estimator {
    /// A short label for reports.
    fn label(&self) -> String;
    /// Estimate over a whole run (the `meas_*` columns and `t_s` of a run table).
    fn estimate(&mut self, run: &Table, source: &str) -> Result<Estimates>;
}

/// The run's sample time, checked to be even, s.
pub fn sample_time_s(run: &Table, source: &str) -> Result<f64> {
    let t = run.column("t_s", source)?;
    if t.len() < 2 {
        return Err(Error::Invalid(format!(
            "{source}: a run needs at least two samples"
        )));
    }
    let dt = t[1] - t[0];
    for (i, w) in t.windows(2).enumerate() {
        if !(dt > 0.0 && ((w[1] - w[0]) - dt).abs() <= 1e-6 * dt) {
            return Err(Error::line(
                std::path::Path::new(source),
                i + 3,
                format!(
                    "t_s must be evenly spaced: step {} differs from {dt}",
                    w[1] - w[0]
                ),
            ));
        }
    }
    Ok(dt)
}

/// Largest magnitude a measurement sample may have, in its own unit (CONVENTIONS.md units:
/// m, m/s, m/s², deg/s, deg/s²). Real sensors stay orders of magnitude below it; a sample
/// beyond it is a logging fault, not a measurement.
pub const ABSURD_MEASUREMENT: f64 = 1e9;

/// The outlier policy of every estimator: a measurement sample that is not finite or beyond
/// [`ABSURD_MEASUREMENT`] stops the run with its column and CSV line (header = line 1),
/// instead of poisoning every later estimate.
pub fn check_measurement(column: &str, values: &[f64], source: &str) -> Result<()> {
    if let Some(k) = values
        .iter()
        .position(|v| !(v.is_finite() && v.abs() <= ABSURD_MEASUREMENT))
    {
        return Err(Error::line(
            std::path::Path::new(source),
            k + 2,
            format!(
                "column `{column}`: {} is not a measurement (|value| must be at most {ABSURD_MEASUREMENT:e}); fix or cut the log there",
                values[k]
            ),
        ));
    }
    Ok(())
}

/// The longitudinal acceleration from the measured speed by a Kalman filter of speed and
/// acceleration, the acceleration a random walk driven by white jerk of spectral density
/// `jerk_psd` ((m/s³)²/Hz): unlike a low-pass and a difference, it follows a change of
/// acceleration as fast as the speed signal's resolution allows. The speed's variance is its
/// quantisation `(0.05 km/h)²/12` plus noise case 1's, per bus sample; a run sampled faster
/// than the bus holds each value, so per sample it counts `f_s / f_bus` times as much.
/// Starts at the first speed at rest in acceleration.
#[derive(Debug, Clone)]
pub struct SpeedKalman {
    v: f64,
    a: f64,
    p: [[f64; 2]; 2],
    q: [[f64; 2]; 2],
    r: f64,
    dt: f64,
    started: bool,
}

impl SpeedKalman {
    /// A filter for a run sampled every `dt` s.
    pub fn new(jerk_psd: f64, dt: f64) -> SpeedKalman {
        let quantisation = crate::sensors::SPEED_RESOLUTION_MPS.powi(2) / 12.0;
        let held = (1.0 / (dt * crate::sensors::SPEED_BUS_RATE_HZ)).max(1.0);
        let r = (quantisation + crate::sensors::SPEED_CASE1_VARIANCE_M2PS2) * held;
        SpeedKalman {
            v: 0.0,
            a: 0.0,
            p: [[r, 0.0], [0.0, 1.0]],
            q: [
                [jerk_psd * dt.powi(3) / 3.0, jerk_psd * dt.powi(2) / 2.0],
                [jerk_psd * dt.powi(2) / 2.0, jerk_psd * dt],
            ],
            r,
            dt,
            started: false,
        }
    }

    /// The next speed sample, m/s → the acceleration estimate after it, m/s².
    pub fn step(&mut self, speed_mps: f64) -> f64 {
        if !self.started {
            self.started = true;
            self.v = speed_mps;
            return self.a;
        }
        let (dt, p, q) = (self.dt, self.p, self.q);
        // Predict with F = [[1, dt], [0, 1]].
        self.v += self.a * dt;
        let p00 = p[0][0] + 2.0 * dt * p[0][1] + dt * dt * p[1][1] + q[0][0];
        let p01 = p[0][1] + dt * p[1][1] + q[0][1];
        let p11 = p[1][1] + q[1][1];
        // Update with the speed.
        let s = p00 + self.r;
        let (k0, k1) = (p00 / s, p01 / s);
        let innovation = speed_mps - self.v;
        self.v += k0 * innovation;
        self.a += k1 * innovation;
        self.p = [
            [p00 - k0 * p00, p01 - k0 * p01],
            [p01 - k0 * p01, p11 - k1 * p01],
        ];
        self.a
    }
}

/// The run's `meas_speed_mps` column, checked, and its sample time; `missing` is the error
/// when the column is absent.
fn measured_speed<'a>(
    run: &'a Table,
    source: &str,
    missing: impl FnOnce() -> String,
) -> Result<(&'a [f64], f64)> {
    let dt = sample_time_s(run, source)?;
    let speed = run
        .get("meas_speed_mps")
        .ok_or_else(|| Error::Invalid(missing()))?;
    check_measurement("meas_speed_mps", speed, source)?;
    Ok((speed, dt))
}

/// The run's longitudinal acceleration from `meas_speed_mps` by [`SpeedKalman`], per sample;
/// `missing` is the error when the column is absent.
pub fn kalman_acceleration(
    run: &Table,
    source: &str,
    jerk_psd: f64,
    missing: impl FnOnce() -> String,
) -> Result<Vec<f64>> {
    let (speed, dt) = measured_speed(run, source, missing)?;
    let mut filter = SpeedKalman::new(jerk_psd, dt);
    Ok(speed.iter().map(|&v| filter.step(v)).collect())
}

/// The longitudinal acceleration from the measured speed, one sample at a time: the speed
/// low-passed (2nd-order Butterworth, settled at the first sample) and its backward
/// difference (0 at the first sample). [`smoothed_speed`] over a run, the wheelbase
/// read-out's acceleration taps in a stream.
#[derive(Debug, Clone)]
pub struct AccelerationMeter {
    filter: crate::signal::Biquad,
    state: Option<crate::signal::BiquadState>,
    last: f64,
    dt: f64,
}

impl AccelerationMeter {
    /// At the start of a run sampled every `dt` s, the speed low-passed at `lowpass_hz`.
    pub fn new(lowpass_hz: f64, dt: f64) -> AccelerationMeter {
        AccelerationMeter {
            filter: crate::signal::Biquad::butterworth(
                crate::signal::Pass::Low,
                lowpass_hz,
                1.0 / dt,
            ),
            state: None,
            last: 0.0,
            dt,
        }
    }

    /// The next speed sample, m/s → (the low-passed speed, m/s; the acceleration, m/s²).
    pub fn step(&mut self, speed_mps: f64) -> (f64, f64) {
        let (smooth, ax) = match &mut self.state {
            None => {
                let mut s = self.filter.settled_at(speed_mps);
                let y = s.step(speed_mps);
                self.state = Some(s);
                (y, 0.0)
            }
            Some(s) => {
                let y = s.step(speed_mps);
                (y, (y - self.last) / self.dt)
            }
        };
        self.last = smooth;
        (smooth, ax)
    }
}

/// The run's measured speed `meas_speed_mps` low-passed (2nd-order Butterworth at
/// `lowpass_hz`) and its backward difference, the longitudinal acceleration (0 at the first
/// sample), per sample; `missing` is the error when the column is absent.
pub fn smoothed_speed(
    run: &Table,
    source: &str,
    lowpass_hz: f64,
    missing: impl FnOnce() -> String,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let (speed, dt) = measured_speed(run, source, missing)?;
    let mut meter = AccelerationMeter::new(lowpass_hz, dt);
    let (smooth, ax) = speed.iter().map(|&v| meter.step(v)).unzip();
    Ok((smooth, ax))
}
