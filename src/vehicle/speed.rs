//! The car's forward speed over time: a piecewise-linear profile (km/h points) and the
//! speed, acceleration and distance it gives — what the plant drives by and the simulation
//! configs describe.

use crate::units;
use serde::{Deserialize, Serialize};

/// One point of a piecewise-linear speed profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedPoint {
    /// Time of the point, s.
    pub t_s: f64,
    /// Forward speed at that time, km/h.
    pub speed_kmh: f64,
}

/// Speed, acceleration and travelled distance over time of a piecewise-linear profile.
#[derive(Debug, Clone)]
pub struct SpeedSchedule {
    points: Vec<(f64, f64)>,
}

impl SpeedSchedule {
    /// From points in km/h.
    pub fn new(points: &[SpeedPoint]) -> Self {
        SpeedSchedule {
            points: points
                .iter()
                .map(|p| (p.t_s, units::mps_from_kmh(p.speed_kmh)))
                .collect(),
        }
    }

    /// Speed at `t_s`, m/s (held after the last point).
    pub fn speed_mps(&self, t_s: f64) -> f64 {
        let last = self.points[self.points.len() - 1];
        for pair in self.points.windows(2) {
            let ((t0, v0), (t1, v1)) = (pair[0], pair[1]);
            if t_s < t1 {
                return v0 + (v1 - v0) * (t_s - t0).max(0.0) / (t1 - t0);
            }
        }
        last.1
    }

    /// Lowest speed of the profile, m/s.
    pub fn min_speed_mps(&self) -> f64 {
        self.points
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
    }

    /// Forward acceleration at `t_s`, m/s².
    pub fn accel_mps2(&self, t_s: f64) -> f64 {
        for pair in self.points.windows(2) {
            let ((t0, v0), (t1, v1)) = (pair[0], pair[1]);
            if t_s < t1 {
                return (v1 - v0) / (t1 - t0);
            }
        }
        0.0
    }

    /// Distance travelled from t = 0 to `t_s`, m (exact for the piecewise-linear speed).
    pub fn distance_m(&self, t_s: f64) -> f64 {
        let mut x = 0.0;
        for pair in self.points.windows(2) {
            let ((t0, v0), (t1, _)) = (pair[0], pair[1]);
            if t_s <= t0 {
                return x;
            }
            let end = t_s.min(t1);
            let v_end = self.speed_mps(end);
            x += 0.5 * (v0 + v_end) * (end - t0);
            if t_s <= t1 {
                return x;
            }
        }
        let last = self.points[self.points.len() - 1];
        x + last.1 * (t_s - last.0).max(0.0)
    }
}
