//! Plants that make the ground truth: the linear 7-DOF car and the nonlinear full car with
//! MF 5.2 tyres, both stepped by RK4 and sampled into a [`PlantSample`] at each output step.
//!
//! The nonlinear plant adds to the linear model everything that changes normal forces on a
//! real car driving straight over a rough road: a `.tir` spring-damper tyre that can lift
//! off, MF 5.2 longitudinal forces through wheel-spin dynamics with a speed controller and
//! the pitch moment they cause through the centre-of-gravity height, asymmetric dampers,
//! progressive bump and rebound stops, and anti-roll bars. Coordinates are the linear
//! model's (deviations from the design ride height on a flat road); springs carry the
//! preload of the design sprung mass and the run starts in a computed static equilibrium.

use super::integrate::rk4_step;
use super::linear::{LinearFullCar, NQ, NX, PITCH, ROLL, ZS, corner_height, zu_index};
use super::params::{DrivenAxle, LongitudinalParams, NonlinearParams, VehicleParams};
use super::speed::SpeedSchedule;
use super::tire::Mf52Tire;
use crate::error::{Error, Result};
use crate::road::{RoadProfile, Track};
use crate::wheel::{PerWheel, Wheel};
use nalgebra::{DMatrix, DVector, SVector};

/// Everything recorded at one output sample (SI units, radians).
#[derive(Debug, Clone, Copy, Default)]
pub struct PlantSample {
    pub x_m: f64,
    pub v_mps: f64,
    pub ax_mps2: f64,
    pub road_m: [f64; 4],
    pub fz_n: [f64; 4],
    /// Generalised coordinates, rates and accelerations (q, q̇, q̈ of the linear model).
    pub q: [f64; NQ],
    pub qd: [f64; NQ],
    pub qdd: [f64; NQ],
}

/// A plant stepped at a fixed output rate.
pub trait Plant {
    /// The signals at the current time.
    fn sample(&self) -> PlantSample;
    /// Advance by `dt_s`.
    fn advance(&mut self, dt_s: f64);
}

/// The road under the four wheels given the rear axle's position on the road.
#[derive(Debug, Clone)]
pub struct RoadInput<'a> {
    pub road: &'a RoadProfile,
    pub wheelbase_m: f64,
}

impl RoadInput<'_> {
    /// Heights and slopes (dz/dx) under each wheel when the rear axle has travelled
    /// `travelled_m` from the road's first sample.
    pub fn at(&self, travelled_m: f64) -> ([f64; 4], [f64; 4]) {
        let rear = self.road.x0_m + travelled_m;
        let mut z = [0.0; 4];
        let mut slope = [0.0; 4];
        for w in Wheel::ALL {
            let x = if w.is_front() {
                rear + self.wheelbase_m
            } else {
                rear
            };
            let track = if w.is_left() {
                Track::Left
            } else {
                Track::Right
            };
            (z[w.index()], slope[w.index()]) = self.road.height_and_slope(track, x);
        }
        (z, slope)
    }
}

/// The linear 7-DOF car as a [`Plant`] (speed from the schedule).
pub struct LinearPlant<'a> {
    car: LinearFullCar,
    road: RoadInput<'a>,
    schedule: SpeedSchedule,
    t_s: f64,
    x: SVector<f64, NX>,
}

impl<'a> LinearPlant<'a> {
    /// Start settled on the road heights at t = 0.
    pub fn new(params: &VehicleParams, road: RoadInput<'a>, schedule: SpeedSchedule) -> Self {
        let car = LinearFullCar::new(params);
        let r0 = SVector::<f64, 4>::from(road.at(0.0).0);
        let x = car.settled_state(&r0);
        LinearPlant {
            car,
            road,
            schedule,
            t_s: 0.0,
            x,
        }
    }

    fn heights(&self, t_s: f64) -> SVector<f64, 4> {
        SVector::from(self.road.at(self.schedule.distance_m(t_s)).0)
    }
}

impl Plant for LinearPlant<'_> {
    fn sample(&self) -> PlantSample {
        let r = self.heights(self.t_s);
        let qdd = self.car.accelerations(&self.x, &r);
        PlantSample {
            x_m: self.schedule.distance_m(self.t_s),
            v_mps: self.schedule.speed_mps(self.t_s),
            ax_mps2: self.schedule.accel_mps2(self.t_s),
            road_m: r.into(),
            fz_n: self.car.tire_forces_n(&self.x, &r).0,
            q: std::array::from_fn(|i| self.x[i]),
            qd: std::array::from_fn(|i| self.x[NQ + i]),
            qdd: qdd.into(),
        }
    }

    fn advance(&mut self, dt_s: f64) {
        let (car, t0) = (&self.car, self.t_s);
        let x = rk4_step(t0, &self.x, dt_s, |t, s| {
            car.derivative(s, &self.heights(t))
        });
        self.x = x;
        self.t_s += dt_s;
    }
}

/// Number of states of the nonlinear plant: q, q̇, travelled distance, speed, four wheel
/// spin rates, the speed controller's integral.
pub const NS: usize = NX + 7;
const X_POS: usize = NX;
const VX: usize = NX + 1;
const OMEGA: usize = NX + 2;
const XI: usize = NX + 6;

/// Forces and accelerations from one evaluation of the nonlinear equations.
#[derive(Debug, Clone, Copy)]
struct Evaluation {
    derivative: SVector<f64, NS>,
    fz_n: [f64; 4],
    road_m: [f64; 4],
    x_m: f64,
    v_mps: f64,
    ax_mps2: f64,
}

/// The nonlinear full car with MF 5.2 tyres.
pub struct NonlinearPlant<'a> {
    p: VehicleParams,
    n: NonlinearParams,
    tire: Mf52Tire,
    road: RoadInput<'a>,
    schedule: SpeedSchedule,
    corner_x: PerWheel<f64>,
    corner_y: PerWheel<f64>,
    spring_preload_n: PerWheel<f64>,
    tire_stiffness_npm: PerWheel<f64>,
    tire_damping_nspm: f64,
    tire_preload_m: PerWheel<f64>,
    substeps: usize,
    t_s: f64,
    s: SVector<f64, NS>,
}

impl<'a> NonlinearPlant<'a> {
    /// Build the plant and settle it: the static equilibrium on the road heights at t = 0
    /// (and the wheel spin that balances the speed controller's steady demand) is solved
    /// by Newton's method, not assumed.
    pub fn new(
        params: &VehicleParams,
        tire: Mf52Tire,
        road: RoadInput<'a>,
        schedule: SpeedSchedule,
        dt_s: f64,
    ) -> Result<Self> {
        let n = params.nonlinear.clone().ok_or_else(|| {
            Error::Invalid(
                "the nonlinear plant needs a `nonlinear` section in the vehicle file".into(),
            )
        })?;
        let g = params.gravity_mps2;
        let design_mass = n.design_sprung_mass_kg.unwrap_or(params.sprung_mass_kg);
        let design = VehicleParams {
            sprung_mass_kg: design_mass,
            ..params.clone()
        };
        let static_design = design.static_tire_force_n();
        let spring_preload_n =
            PerWheel::from_fn(|w| static_design[w] - params.axle(w).unsprung_mass_kg * g);
        let tire_stiffness_npm = PerWheel::from_fn(|w| {
            if n.tire_stiffness_from_tir {
                tire.vertical_stiffness_npm
            } else {
                params.axle(w).tire_stiffness_npm
            }
        });
        // The tyre is pre-compressed by the design load so that the design ride height is
        // the origin of the coordinates.
        let tire_preload_m = PerWheel::from_fn(|w| static_design[w] / tire_stiffness_npm[w]);
        let tire_damping_nspm = if n.tire_damping {
            tire.vertical_damping_nspm
        } else {
            0.0
        };
        let substeps = match &n.longitudinal {
            // The wheel-spin mode has λ = Kx·R²/(I_w·v); keep λ·h ≤ 1.5 for RK4 (stable to 2.78).
            Some(l) => {
                let (kx, _) = tire.slip_stiffness(2.0 * tire.fnomin_n);
                let v_min = schedule.min_speed_mps().max(1.0);
                let lambda = kx * tire.unloaded_radius_m.powi(2) / (l.wheel_inertia_kgm2 * v_min);
                ((lambda * dt_s / 1.5).ceil() as usize).max(1)
            }
            None => 1,
        };
        let mut plant = NonlinearPlant {
            corner_x: PerWheel::from_fn(|w| params.corner_x_m(w)),
            corner_y: PerWheel::from_fn(|w| params.corner_y_m(w)),
            p: params.clone(),
            n,
            tire,
            road,
            schedule,
            spring_preload_n,
            tire_stiffness_npm,
            tire_damping_nspm,
            tire_preload_m,
            substeps,
            t_s: 0.0,
            s: SVector::zeros(),
        };
        plant.settle()?;
        Ok(plant)
    }

    /// RK4 substeps per output step.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    fn total_mass_kg(&self) -> f64 {
        self.p.total_mass_kg()
    }

    fn damper_force_n(&self, w: Wheel, rate_mps: f64) -> f64 {
        let asym = if w.is_front() {
            &self.n.front_damper
        } else {
            &self.n.rear_damper
        };
        match asym {
            Some(d) => {
                rate_mps
                    * if rate_mps > 0.0 {
                        d.bump_nspm
                    } else {
                        d.rebound_nspm
                    }
            }
            None => rate_mps * self.p.axle(w).damping_nspm,
        }
    }

    fn bump_stop_force_n(&self, travel_m: f64) -> f64 {
        let Some(b) = &self.n.bump_stops else {
            return 0.0;
        };
        let stop = |d: f64| b.linear_npm * d + b.cubic_npm3 * d * d * d;
        if travel_m > b.bump_clearance_m {
            stop(travel_m - b.bump_clearance_m)
        } else if travel_m < -b.rebound_clearance_m {
            -stop(-b.rebound_clearance_m - travel_m)
        } else {
            0.0
        }
    }

    /// Suspension forces on the body (spring preload and rate, damper, bump stop, anti-roll
    /// bar) and tyre normal forces, N, per wheel, at state `s` on road heights `road_m` of
    /// slopes `slope` at speed `v_mps`.
    #[inline(always)]
    fn corner_forces(
        &self,
        s: &SVector<f64, NS>,
        road_m: &[f64; 4],
        slope: &[f64; 4],
        v_mps: f64,
    ) -> ([f64; 4], [f64; 4]) {
        let p = &self.p;
        let mut travel = [0.0; 4];
        let mut travel_rate = [0.0; 4];
        for w in Wheel::ALL {
            let (x, y, i) = (self.corner_x[w], self.corner_y[w], w.index());
            let zc = corner_height(&s.as_slice()[..NQ], x, y);
            let zcd = corner_height(&s.as_slice()[NQ..], x, y);
            travel[i] = s[zu_index(w)] - zc;
            travel_rate[i] = s[NQ + zu_index(w)] - zcd;
        }
        let mut suspension = [0.0; 4];
        let mut fz = [0.0; 4];
        for w in Wheel::ALL {
            let i = w.index();
            let (k_arb, other) = match w {
                Wheel::Lf => (self.n.anti_roll_front_npm, Wheel::Rf),
                Wheel::Rf => (self.n.anti_roll_front_npm, Wheel::Lf),
                Wheel::Lr => (self.n.anti_roll_rear_npm, Wheel::Rr),
                Wheel::Rr => (self.n.anti_roll_rear_npm, Wheel::Lr),
            };
            suspension[i] = self.spring_preload_n[w]
                + p.axle(w).spring_stiffness_npm * travel[i]
                + self.damper_force_n(w, travel_rate[i])
                + self.bump_stop_force_n(travel[i])
                + k_arb * (travel[i] - travel[other.index()]);
            let deflection = self.tire_preload_m[w] + road_m[i] - s[zu_index(w)];
            let deflection_rate = slope[i] * v_mps - s[NQ + zu_index(w)];
            let force =
                self.tire_stiffness_npm[w] * deflection + self.tire_damping_nspm * deflection_rate;
            fz[i] = if self.n.lift_off {
                if deflection > 0.0 {
                    force.max(0.0)
                } else {
                    0.0
                }
            } else {
                force
            };
        }
        (suspension, fz)
    }

    /// The longitudinal dynamics' derivatives (wheel spins, position, speed, the speed
    /// controller's integral) written into `d`; the car's acceleration and the pitch moment
    /// of the longitudinal forces at the ground.
    #[inline(always)]
    fn longitudinal(
        &self,
        l: &LongitudinalParams,
        t_s: f64,
        s: &SVector<f64, NS>,
        v_mps: f64,
        fz: &[f64; 4],
        d: &mut SVector<f64, NS>,
    ) -> (f64, f64) {
        let drag = 0.5 * l.air_density_kgpm3 * l.drag_area_m2 * v_mps * v_mps.abs();
        let fz_sum: f64 = fz.iter().sum();
        let error = self.schedule.speed_mps(t_s) - v_mps;
        let demand = self.total_mass_kg() * self.schedule.accel_mps2(t_s)
            + drag
            + l.rolling_resistance_coefficient * fz_sum
            + l.speed_gain_nspm * error
            + l.speed_integral_gain_npm * s[XI];
        let mut fx_sum = 0.0;
        for w in Wheel::ALL {
            let i = w.index();
            let re = self.tire.effective_rolling_radius_m(fz[i]);
            let loaded = (self.tire.unloaded_radius_m - (fz[i] / self.tire_stiffness_npm[w]))
                .max(0.5 * self.tire.unloaded_radius_m);
            let omega = s[OMEGA + i];
            let kappa = (omega * re - v_mps) / v_mps.abs().max(1.0);
            let fx = self.tire.longitudinal_force_n(fz[i], kappa);
            let driven = match l.driven_axle {
                DrivenAxle::Front => w.is_front(),
                DrivenAxle::Rear => !w.is_front(),
            };
            let torque = if demand >= 0.0 {
                if driven { 0.5 * demand * re } else { 0.0 }
            } else {
                let share = if w.is_front() {
                    l.brake_front_share
                } else {
                    1.0 - l.brake_front_share
                };
                0.5 * share * demand * re
            };
            let rolling = l.rolling_resistance_coefficient * fz[i] * loaded * omega.signum();
            d[OMEGA + i] = (torque - fx * loaded - rolling) / l.wheel_inertia_kgm2;
            fx_sum += fx;
        }
        let ax = (fx_sum - drag) / self.total_mass_kg();
        d[X_POS] = v_mps;
        d[VX] = ax;
        d[XI] = error;
        // Longitudinal forces at the ground, h below the centre of gravity: the whole
        // car's inertial force m·a acts at h, pitching the body nose-up under drive.
        (ax, -l.cg_height_m * (fx_sum - drag))
    }

    fn evaluate(&self, t_s: f64, s: &SVector<f64, NS>) -> Evaluation {
        let p = &self.p;
        let g = p.gravity_mps2;
        let long = self.n.longitudinal.as_ref();
        let (x_m, v_mps) = match long {
            Some(_) => (s[X_POS], s[VX]),
            None => (self.schedule.distance_m(t_s), self.schedule.speed_mps(t_s)),
        };
        let (road_m, slope) = self.road.at(x_m);
        let (suspension, fz) = self.corner_forces(s, &road_m, &slope, v_mps);
        let mut d = SVector::<f64, NS>::zeros();
        for i in 0..NQ {
            d[i] = s[NQ + i];
        }
        let mut pitch_moment = 0.0;
        let mut ax = self.schedule.accel_mps2(t_s);
        if let Some(l) = long {
            (ax, pitch_moment) = self.longitudinal(l, t_s, s, v_mps, &fz, &mut d);
        }
        let sum_s: f64 = suspension.iter().sum();
        let roll_m: f64 = Wheel::ALL
            .iter()
            .map(|&w| self.corner_y[w] * suspension[w.index()])
            .sum();
        let pitch_m: f64 = Wheel::ALL
            .iter()
            .map(|&w| -self.corner_x[w] * suspension[w.index()])
            .sum();
        d[NQ + ZS] = (sum_s - p.sprung_mass_kg * g) / p.sprung_mass_kg;
        d[NQ + ROLL] = roll_m / p.roll_inertia_kgm2;
        d[NQ + PITCH] = (pitch_m + pitch_moment) / p.pitch_inertia_kgm2;
        for w in Wheel::ALL {
            let mu = p.axle(w).unsprung_mass_kg;
            d[NQ + zu_index(w)] = (fz[w.index()] - suspension[w.index()] - mu * g) / mu;
        }
        Evaluation {
            derivative: d,
            fz_n: fz,
            road_m,
            x_m,
            v_mps,
            ax_mps2: ax,
        }
    }

    /// Newton's method on q̈ = 0 (and ω̇ = 0 with longitudinal dynamics) at t = 0.
    fn settle(&mut self) -> Result<()> {
        let long = self.n.longitudinal.is_some();
        let v0 = self.schedule.speed_mps(0.0);
        let r0 = SVector::<f64, 4>::from(self.road.at(0.0).0);
        let mut s = SVector::<f64, NS>::zeros();
        let guess = LinearFullCar::new(&self.p).settled_state(&r0);
        for i in 0..NQ {
            s[i] = guess[i];
        }
        if long {
            s[VX] = v0;
            for w in Wheel::ALL {
                let fz = self.p.static_tire_force_n()[w];
                s[OMEGA + w.index()] = v0 / self.tire.effective_rolling_radius_m(fz);
            }
        }
        let all: Vec<usize> = (0..NQ)
            .chain(if long { OMEGA..OMEGA + 4 } else { 0..0 })
            .collect();
        let start = s;
        let mut residual = self.newton(&all, &mut s)?;
        if residual.amax() > 1e-6 && long {
            // Solving both at once from the linear model's guess can walk, at high speed,
            // into an iterate with the rear wheels in the air (a singular Jacobian) and stall
            // there (a class C road at 100 km/h did): then the body and wheels first with the
            // wheel spins held, and everything from there. (Only then: every run that settled
            // before keeps its bits.)
            s = start;
            self.newton(&(0..NQ).collect::<Vec<_>>(), &mut s)?;
            residual = self.newton(&all, &mut s)?;
        }
        if residual.amax() > 1e-6 {
            return Err(Error::Invalid(format!(
                "static equilibrium not found (residual {:.3e}); check the vehicle parameters",
                residual.amax()
            )));
        }
        self.s = s;
        Ok(())
    }

    /// Newton's method (damped, Levenberg–Marquardt where the Jacobian is singular) on the
    /// accelerations of `unknowns` (q̈ for a coordinate below NQ, ω̇ for a wheel spin) at
    /// t = 0, from `s`; returns the final residual.
    fn newton(&self, unknowns: &[usize], s: &mut SVector<f64, NS>) -> Result<DVector<f64>> {
        let residual_of = |plant: &Self, s: &SVector<f64, NS>| -> DVector<f64> {
            let d = plant.evaluate(0.0, s).derivative;
            DVector::from_iterator(
                unknowns.len(),
                unknowns
                    .iter()
                    .map(|&u| if u < NQ { d[NQ + u] } else { d[u] }),
            )
        };
        let mut residual = residual_of(self, s);
        for _ in 0..60 {
            if residual.amax() < 1e-11 {
                break;
            }
            let mut jacobian = DMatrix::<f64>::zeros(unknowns.len(), unknowns.len());
            for (j, &u) in unknowns.iter().enumerate() {
                let h = if u < NQ { 1e-7 } else { 1e-4 };
                let mut plus = *s;
                plus[u] += h;
                let mut minus = *s;
                minus[u] -= h;
                let column = (residual_of(self, &plus) - residual_of(self, &minus)) / (2.0 * h);
                jacobian.set_column(j, &column);
            }
            // A lifted wheel (zero tyre force) makes the Jacobian singular at that iterate:
            // then a Levenberg–Marquardt step, (JᵀJ + μ·I)·step = Jᵀ·r, which is defined.
            let step = match jacobian.clone().lu().solve(&residual) {
                Some(step) if step.iter().all(|v| v.is_finite()) => step,
                _ => {
                    let jtj = jacobian.transpose() * &jacobian;
                    let mu = 1e-6 * jtj.diagonal().amax().max(1e-12);
                    let damped = &jtj + DMatrix::<f64>::identity(jtj.nrows(), jtj.ncols()) * mu;
                    damped
                        .cholesky()
                        .map(|c| c.solve(&(jacobian.transpose() * &residual)))
                        .ok_or_else(|| {
                            Error::Invalid(
                                "static equilibrium: singular Jacobian (is a wheel in the air at rest?)"
                                    .into(),
                            )
                        })?
                }
            };
            // Damped: halve the step until the residual falls, so an iterate never
            // overshoots into a lifted wheel (zero tyre force, a singular Jacobian) — a
            // class D road under a heavier car did that with full steps.
            let norm = residual.norm();
            let mut alpha = 1.0;
            loop {
                let mut trial = *s;
                for (j, &u) in unknowns.iter().enumerate() {
                    trial[u] -= alpha * step[j];
                }
                let r = residual_of(self, &trial);
                if r.norm() < norm || alpha < 1e-3 {
                    *s = trial;
                    residual = r;
                    break;
                }
                alpha *= 0.5;
            }
        }
        Ok(residual)
    }
}

impl Plant for NonlinearPlant<'_> {
    fn sample(&self) -> PlantSample {
        let e = self.evaluate(self.t_s, &self.s);
        PlantSample {
            x_m: e.x_m,
            v_mps: e.v_mps,
            ax_mps2: e.ax_mps2,
            road_m: e.road_m,
            fz_n: e.fz_n,
            q: std::array::from_fn(|i| self.s[i]),
            qd: std::array::from_fn(|i| self.s[NQ + i]),
            qdd: std::array::from_fn(|i| e.derivative[NQ + i]),
        }
    }

    fn advance(&mut self, dt_s: f64) {
        let h = dt_s / self.substeps as f64;
        for k in 0..self.substeps {
            let t0 = self.t_s + k as f64 * h;
            self.s = rk4_step(t0, &self.s, h, |t, s| self.evaluate(t, s).derivative);
        }
        self.t_s += dt_s;
    }
}
