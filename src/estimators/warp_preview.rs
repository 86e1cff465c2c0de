//! The wheelbase preview of the road's warp, for the DKF-UI's warp prior.
//!
//! The warp of the road under the four wheels, `W = r_lf − r_lr − r_rf + r_rr`, is invisible
//! to body sensors at low frequency (CONVENTIONS.md, "What body sensors cannot see"): the
//! DKF-UI's warp prior pins the wheels' warp to zero, and the force warp below ≈ 1 Hz is lost.
//! But the rear wheels meet, `l = a1 + a2` later in distance, the road the front wheels met:
//! `r_lr(x) − r_rr(x) = r_lf(x − l) − r_rf(x − l)`, so
//!
//! `W(x) = Δ_f(x) − Δ_f(x − l)`, with `Δ_f = r_lf − r_rf` the front axle's cross-level.
//!
//! The filter's own Δ_f drifts at low frequency (the road's roll offset is invisible too),
//! but the drift over the time it takes to drive one wheelbase is small, and it cancels in
//! the difference. [`WarpPreview`] keeps the filter's past front-axle estimates against the
//! distance travelled (integrated from the measured speed), and gives the warp prior the
//! value the previewed `W` implies for the wheels: the linear car's static response,
//! `Σ ± (z_u − z_c)` per unit road warp.

use crate::vehicle::linear::{LinearFullCar, NQ};
use crate::wheel::Wheel;
use nalgebra::SVector;
use std::collections::VecDeque;

/// Signs of the warp combination in wheel order (lf, lr, rf, rr): `lf − lr − rf + rr`.
pub fn warp_signs() -> [f64; 4] {
    Wheel::ALL.map(|w| {
        if w.is_front() == w.is_left() {
            1.0
        } else {
            -1.0
        }
    })
}

/// The preview's state over one run.
#[derive(Debug, Clone)]
pub struct WarpPreview {
    /// Wheels' warp `Σ ± (z_u − z_c)` of the car at rest per unit road warp `W`.
    static_gain: f64,
    wheelbase_m: f64,
    /// Distance travelled at the last sample, m.
    distance_m: f64,
    last_speed_mps: Option<f64>,
    /// `(distance, Δ_f)` of past samples, oldest first; entries more than a wheelbase behind
    /// are dropped but the last of them (the interpolation's left end).
    history: VecDeque<(f64, f64)>,
}

impl WarpPreview {
    /// For `car` (its static response) with wheelbase `wheelbase_m`; `warp_row` is the warp
    /// prior's row over the car's displacements `q`.
    pub fn new(car: &LinearFullCar, warp_row: &SVector<f64, NQ>, wheelbase_m: f64) -> Self {
        let signs = warp_signs();
        // Static equilibrium K q = R r on the road pattern ±1/4 (unit warp).
        let road = SVector::<f64, 4>::from_fn(|i, _| signs[i] / 4.0);
        let q = car
            .stiffness
            .lu()
            .solve(&(car.road_stiffness * road))
            .expect("a car on its tyres has a regular stiffness matrix");
        WarpPreview {
            static_gain: warp_row.dot(&q),
            wheelbase_m,
            distance_m: 0.0,
            last_speed_mps: None,
            history: VecDeque::new(),
        }
    }

    /// The wheels' warp per unit road warp at rest (the prior's scale of the previewed `W`).
    pub fn static_gain(&self) -> f64 {
        self.static_gain
    }

    /// Advance by one sample of `dt_s` at the measured speed and give the warp prior's value
    /// for this sample from the filter's road estimate of the previous one (`None` until the
    /// car has driven one wheelbase: the prior's plain zero then).
    pub fn target(&mut self, speed_mps: f64, dt_s: f64, previous_road: &[f64; 4]) -> Option<f64> {
        let v = speed_mps.max(0.0);
        if let Some(last) = self.last_speed_mps {
            self.distance_m += 0.5 * (last + v) * dt_s;
        }
        self.last_speed_mps = Some(v);
        let front = |r: &[f64; 4]| r[Wheel::Lf.index()] - r[Wheel::Rf.index()];
        let now = front(previous_road);
        self.history.push_back((self.distance_m, now));
        let behind = self.distance_m - self.wheelbase_m;
        while self.history.len() > 2 && self.history[1].0 <= behind {
            self.history.pop_front();
        }
        let (x0, d0) = *self.history.front()?;
        if x0 > behind {
            return None;
        }
        let (x1, d1) = self.history[1];
        let past = if x1 > x0 {
            d0 + (d1 - d0) * ((behind - x0) / (x1 - x0)).clamp(0.0, 1.0)
        } else {
            d1
        };
        Some(self.static_gain * (now - past))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleParams;

    fn preview() -> WarpPreview {
        let vehicle = VehicleParams::paper_sedan();
        let car = LinearFullCar::new(&vehicle);
        let row = crate::estimators::dkf_ui::warp_travel_row(&vehicle);
        WarpPreview::new(&car, &row, vehicle.wheelbase_m())
    }

    #[test]
    fn the_static_gain_is_the_tyres_share_of_a_warp_in_series_with_the_springs() {
        // Independent reference: the Table 2 car has no anti-roll bars, so under a road warp
        // the body stays level (a plane has no warp) and each corner is a spring k_s in series
        // with a tyre k_t; the wheel moves by k_t/(k_s + k_t) of the road's ±W/4 at its corner
        // and Σ ± z_u = Σ k_t/(k_s + k_t)·W/4 over the four corners.
        let vehicle = VehicleParams::paper_sedan();
        let expected: f64 = Wheel::ALL
            .iter()
            .map(|w| {
                let a = vehicle.axle(*w);
                a.tire_stiffness_npm / (a.spring_stiffness_npm + a.tire_stiffness_npm) / 4.0
            })
            .sum();
        let got = preview().static_gain();
        assert!(
            (got - expected).abs() < 1e-9 * expected,
            "{got} vs {expected}"
        );
    }

    #[test]
    fn the_preview_is_the_front_cross_level_one_wheelbase_back() {
        // A road whose front cross-level grows linearly with distance, Δ_f = s·x: the rear
        // axle's is s·(x − l), so W = s·l once the car has driven a wheelbase, and nothing
        // (the plain prior) before.
        let mut p = preview();
        let (v, dt, slope) = (15.0, 1e-3, 0.01);
        let l = VehicleParams::paper_sedan().wheelbase_m();
        let mut last = None;
        for k in 0..1000 {
            let x = v * dt * k as f64;
            let road = [slope * x, 0.0, 0.0, 0.0];
            let t = p.target(v, dt, &road);
            if x < l - 1e-9 {
                assert!(t.is_none(), "a preview at {x} m before one wheelbase");
            }
            last = t;
        }
        let t = last.expect("a preview after 15 m");
        let expected = p.static_gain() * slope * l;
        assert!((t - expected).abs() < 1e-9, "{t} vs {expected}");
    }
}
