//! Vehicle parameters (the paper's Table 2 car by default), read from a vehicle JSON.

use crate::error::{Error, Result};
use crate::wheel::{PerWheel, Wheel};
use serde::{Deserialize, Serialize};

/// Per-axle suspension and tyre parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxleParams {
    /// Unsprung mass of one wheel, kg (Table 2: 40).
    pub unsprung_mass_kg: f64,
    /// Suspension spring rate at one corner, N/m (Table 2: 30 000).
    pub spring_stiffness_npm: f64,
    /// Suspension damping at one corner, N·s/m (Table 2: 3000).
    pub damping_nspm: f64,
    /// Vertical tyre stiffness, N/m (Table 2: 240 000).
    pub tire_stiffness_npm: f64,
}

/// The whole car. Geometry follows CONVENTIONS.md: lf (+a1, +b1), rf (+a1, −b2),
/// lr (−a2, +b1), rr (−a2, −b2) from the sprung-mass centre of gravity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// A label for reports.
    #[serde(default)]
    pub name: String,
    /// Sprung mass, kg (Table 2: 1370).
    pub sprung_mass_kg: f64,
    /// Roll moment of inertia of the sprung mass, kg·m² (Table 2: 671.3).
    pub roll_inertia_kgm2: f64,
    /// Pitch moment of inertia of the sprung mass, kg·m² (Table 2: 1972.8).
    pub pitch_inertia_kgm2: f64,
    /// Distance from the centre of gravity to the front axle, m (Table 2: 1.11).
    pub a1_m: f64,
    /// Distance from the centre of gravity to the rear axle, m (Table 2: 1.67).
    pub a2_m: f64,
    /// Distance from the centre of gravity to the left wheels, m (Table 2: 0.775).
    pub b1_m: f64,
    /// Distance from the centre of gravity to the right wheels, m (Table 2: 0.775).
    pub b2_m: f64,
    /// Gravitational acceleration, m/s² (Table 2: 9.81).
    pub gravity_mps2: f64,
    /// Front axle.
    pub front: AxleParams,
    /// Rear axle.
    pub rear: AxleParams,
    /// What the nonlinear plant adds (required by `plant: nonlinear`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nonlinear: Option<NonlinearParams>,
}

fn yes() -> bool {
    true
}

/// Bump and rebound damping at one corner, N·s/m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DamperParams {
    /// Damping while the suspension compresses (wheel moves up relative to the body), N·s/m.
    pub bump_nspm: f64,
    /// Damping while it extends, N·s/m.
    pub rebound_nspm: f64,
}

/// Progressive bump and rebound stops: force `linear·d + cubic·d³` on a penetration `d`
/// beyond the clearance from the design ride height.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BumpStopParams {
    /// Travel in compression before the bump stop touches, m.
    pub bump_clearance_m: f64,
    /// Travel in extension before the rebound stop touches, m.
    pub rebound_clearance_m: f64,
    /// Initial stiffness of a stop, N/m.
    pub linear_npm: f64,
    /// Cubic (progressive) term of a stop, N/m³.
    pub cubic_npm3: f64,
}

/// Which wheels the speed controller drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DrivenAxle {
    Front,
    Rear,
}

/// Longitudinal dynamics: wheel spin through MF 5.2 Fx, a speed controller, load transfer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LongitudinalParams {
    /// Height of the centre of gravity above the ground, m.
    pub cg_height_m: f64,
    /// Spin inertia of one wheel with its tyre (and brake disc), kg·m².
    pub wheel_inertia_kgm2: f64,
    /// Drag coefficient times frontal area, m².
    pub drag_area_m2: f64,
    /// Air density, kg/m³.
    pub air_density_kgpm3: f64,
    /// Rolling-resistance coefficient (rolling-resistance torque / (Fz · loaded radius)).
    pub rolling_resistance_coefficient: f64,
    /// Driven axle.
    pub driven_axle: DrivenAxle,
    /// Share of the braking torque on the front axle (0–1).
    pub brake_front_share: f64,
    /// Proportional gain of the speed controller, N per m/s of speed error.
    pub speed_gain_nspm: f64,
    /// Integral gain of the speed controller, N per m of integrated speed error.
    pub speed_integral_gain_npm: f64,
}

/// What the nonlinear plant adds to the linear 7-DOF car. Every feature can be switched
/// off; with all off (`NonlinearParams::linear_preset`) the plant is the linear model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NonlinearParams {
    /// MF 5.2 tyre property file (a path relative to the vehicle JSON).
    pub tire_file: String,
    /// Take the tyre's vertical stiffness from the `.tir` file (VERTICAL_STIFFNESS) instead
    /// of the axles' `tire_stiffness_npm`; default false (keeps Table 2's 240 kN/m).
    #[serde(default)]
    pub tire_stiffness_from_tir: bool,
    /// Use the `.tir` file's VERTICAL_DAMPING; default true.
    #[serde(default = "yes")]
    pub tire_damping: bool,
    /// A tyre can leave the road (fz ≥ 0); default true.
    #[serde(default = "yes")]
    pub lift_off: bool,
    /// Asymmetric dampers at the front corners; absent: symmetric `front.damping_nspm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front_damper: Option<DamperParams>,
    /// Asymmetric dampers at the rear corners; absent: symmetric `rear.damping_nspm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rear_damper: Option<DamperParams>,
    /// Bump and rebound stops (same front and rear); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bump_stops: Option<BumpStopParams>,
    /// Front anti-roll bar, N per m of left–right difference in suspension travel; default 0.
    #[serde(default)]
    pub anti_roll_front_npm: f64,
    /// Rear anti-roll bar, N/m; default 0.
    #[serde(default)]
    pub anti_roll_rear_npm: f64,
    /// Longitudinal dynamics; absent: the car follows the speed profile exactly.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub longitudinal: Option<LongitudinalParams>,
    /// Sprung mass the springs were designed for (sets the spring preload, i.e. the ride
    /// height), kg; absent: `sprung_mass_kg`. A heavier car then sits lower.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design_sprung_mass_kg: Option<f64>,
}

impl NonlinearParams {
    /// All nonlinear features off: the plant reproduces the linear 7-DOF model.
    pub fn linear_preset(tire_file: String) -> Self {
        NonlinearParams {
            tire_file,
            tire_stiffness_from_tir: false,
            tire_damping: false,
            lift_off: false,
            front_damper: None,
            rear_damper: None,
            bump_stops: None,
            anti_roll_front_npm: 0.0,
            anti_roll_rear_npm: 0.0,
            longitudinal: None,
            design_sprung_mass_kg: None,
        }
    }

    fn validate(&self, place: &str) -> Result<()> {
        let check = |name: &str, v: f64, allow_zero: bool| -> Result<()> {
            if v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0)) {
                Ok(())
            } else {
                Err(Error::field(
                    format!("{place}: field nonlinear.{name}"),
                    format!(
                        "must be {}, got {v}",
                        if allow_zero {
                            "zero or positive"
                        } else {
                            "positive"
                        }
                    ),
                ))
            }
        };
        check("anti_roll_front_npm", self.anti_roll_front_npm, true)?;
        check("anti_roll_rear_npm", self.anti_roll_rear_npm, true)?;
        for (name, d) in [
            ("front_damper", &self.front_damper),
            ("rear_damper", &self.rear_damper),
        ] {
            if let Some(d) = d {
                check(&format!("{name}.bump_nspm"), d.bump_nspm, true)?;
                check(&format!("{name}.rebound_nspm"), d.rebound_nspm, true)?;
            }
        }
        if let Some(b) = &self.bump_stops {
            check("bump_stops.bump_clearance_m", b.bump_clearance_m, false)?;
            check(
                "bump_stops.rebound_clearance_m",
                b.rebound_clearance_m,
                false,
            )?;
            check("bump_stops.linear_npm", b.linear_npm, true)?;
            check("bump_stops.cubic_npm3", b.cubic_npm3, true)?;
        }
        if let Some(l) = &self.longitudinal {
            check("longitudinal.cg_height_m", l.cg_height_m, false)?;
            check(
                "longitudinal.wheel_inertia_kgm2",
                l.wheel_inertia_kgm2,
                false,
            )?;
            check("longitudinal.drag_area_m2", l.drag_area_m2, true)?;
            check("longitudinal.air_density_kgpm3", l.air_density_kgpm3, true)?;
            check(
                "longitudinal.rolling_resistance_coefficient",
                l.rolling_resistance_coefficient,
                true,
            )?;
            check("longitudinal.speed_gain_nspm", l.speed_gain_nspm, true)?;
            check(
                "longitudinal.speed_integral_gain_npm",
                l.speed_integral_gain_npm,
                true,
            )?;
            if !(0.0..=1.0).contains(&l.brake_front_share) {
                return Err(Error::field(
                    format!("{place}: field nonlinear.longitudinal.brake_front_share"),
                    format!("must lie in [0, 1], got {}", l.brake_front_share),
                ));
            }
        }
        if let Some(m) = self.design_sprung_mass_kg {
            check("design_sprung_mass_kg", m, false)?;
        }
        Ok(())
    }
}

impl VehicleParams {
    /// The paper's Table 2 car with its nonlinear extras: `configs/vehicle/paper_sedan.json`
    /// as compiled in (its tyre file found in this source tree).
    pub fn paper_sedan() -> Self {
        let mut p: VehicleParams =
            serde_json::from_str(include_str!("../../configs/vehicle/paper_sedan.json"))
                .expect("the shipped vehicle file parses");
        if let Some(n) = &mut p.nonlinear {
            n.tire_file = format!(
                "{}/configs/tires/{}",
                env!("CARGO_MANIFEST_DIR"),
                n.tire_file.trim_start_matches("../tires/")
            );
        }
        p
    }

    /// Check every field once; `place` names the file for messages.
    pub fn validate(&self, place: &str) -> Result<()> {
        let positive = |name: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::field(
                    format!("{place}: field {name}"),
                    format!("must be positive, got {v}"),
                ))
            }
        };
        positive("sprung_mass_kg", self.sprung_mass_kg)?;
        positive("roll_inertia_kgm2", self.roll_inertia_kgm2)?;
        positive("pitch_inertia_kgm2", self.pitch_inertia_kgm2)?;
        positive("a1_m", self.a1_m)?;
        positive("a2_m", self.a2_m)?;
        positive("b1_m", self.b1_m)?;
        positive("b2_m", self.b2_m)?;
        positive("gravity_mps2", self.gravity_mps2)?;
        for (axle_name, axle) in [("front", &self.front), ("rear", &self.rear)] {
            positive(
                &format!("{axle_name}.unsprung_mass_kg"),
                axle.unsprung_mass_kg,
            )?;
            positive(
                &format!("{axle_name}.spring_stiffness_npm"),
                axle.spring_stiffness_npm,
            )?;
            positive(
                &format!("{axle_name}.tire_stiffness_npm"),
                axle.tire_stiffness_npm,
            )?;
            if !(axle.damping_nspm.is_finite() && axle.damping_nspm >= 0.0) {
                return Err(Error::field(
                    format!("{place}: field {axle_name}.damping_nspm"),
                    format!("must be zero or positive, got {}", axle.damping_nspm),
                ));
            }
        }
        if let Some(n) = &self.nonlinear {
            n.validate(place)?;
        }
        Ok(())
    }

    /// Wheelbase a1 + a2, m.
    pub fn wheelbase_m(&self) -> f64 {
        self.a1_m + self.a2_m
    }

    /// Height of the centre of gravity (`nonlinear.longitudinal.cg_height_m`), m; None for a
    /// car without the longitudinal model.
    pub fn cg_height_m(&self) -> Option<f64> {
        self.nonlinear
            .as_ref()
            .and_then(|n| n.longitudinal.as_ref())
            .map(|l| l.cg_height_m)
    }

    /// Parameters of the axle carrying `wheel`.
    pub fn axle(&self, wheel: Wheel) -> &AxleParams {
        if wheel.is_front() {
            &self.front
        } else {
            &self.rear
        }
    }

    /// Longitudinal position of the wheel's corner from the centre of gravity (+ forward), m.
    pub fn corner_x_m(&self, wheel: Wheel) -> f64 {
        if wheel.is_front() {
            self.a1_m
        } else {
            -self.a2_m
        }
    }

    /// Lateral position of the wheel's corner from the centre of gravity (+ left), m.
    pub fn corner_y_m(&self, wheel: Wheel) -> f64 {
        if wheel.is_left() {
            self.b1_m
        } else {
            -self.b2_m
        }
    }

    /// Static total tyre force on a flat road at rest, N: the sprung weight split by the
    /// lever rule front/rear and left/right, plus the wheel's own weight.
    pub fn static_tire_force_n(&self) -> PerWheel<f64> {
        let g = self.gravity_mps2;
        let l = self.wheelbase_m();
        let track = self.b1_m + self.b2_m;
        PerWheel::from_fn(|w| {
            let long = if w.is_front() {
                self.a2_m / l
            } else {
                self.a1_m / l
            };
            let lat = if w.is_left() {
                self.b2_m / track
            } else {
                self.b1_m / track
            };
            self.sprung_mass_kg * g * long * lat + self.axle(w).unsprung_mass_kg * g
        })
    }

    /// Total mass of the car, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.sprung_mass_kg + 2.0 * (self.front.unsprung_mass_kg + self.rear.unsprung_mass_kg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_car_is_table_2() {
        // Paper Table 2.
        let p = VehicleParams::paper_sedan();
        assert_eq!(
            (p.sprung_mass_kg, p.roll_inertia_kgm2, p.pitch_inertia_kgm2),
            (1370.0, 671.3, 1972.8)
        );
        assert_eq!(
            (p.a1_m, p.a2_m, p.b1_m, p.b2_m, p.gravity_mps2),
            (1.11, 1.67, 0.775, 0.775, 9.81)
        );
        for axle in [&p.front, &p.rear] {
            assert_eq!(axle.unsprung_mass_kg, 40.0);
            assert_eq!(axle.spring_stiffness_npm, 30_000.0);
            assert_eq!(axle.damping_nspm, 3000.0);
            assert_eq!(axle.tire_stiffness_npm, 240_000.0);
        }
        assert!(std::path::Path::new(&p.nonlinear.unwrap().tire_file).exists());
    }

    #[test]
    fn static_forces_follow_the_conventions_formula() {
        // CONVENTIONS.md: front m_s·g·a2/(2(a1+a2)) + m_u·g, rear m_s·g·a1/(2(a1+a2)) + m_u·g.
        let p = VehicleParams::paper_sedan();
        let fz = p.static_tire_force_n();
        let front = 1370.0 * 9.81 * 1.67 / (2.0 * 2.78) + 40.0 * 9.81;
        let rear = 1370.0 * 9.81 * 1.11 / (2.0 * 2.78) + 40.0 * 9.81;
        assert!((fz[Wheel::Lf] - front).abs() < 1e-9 && (fz[Wheel::Rf] - front).abs() < 1e-9);
        assert!((fz[Wheel::Lr] - rear).abs() < 1e-9 && (fz[Wheel::Rr] - rear).abs() < 1e-9);
        let sum: f64 = fz.0.iter().sum();
        assert!((sum - p.total_mass_kg() * 9.81).abs() < 1e-9);
    }

    #[test]
    fn negative_stiffness_names_the_field() {
        let mut p = VehicleParams::paper_sedan();
        p.rear.spring_stiffness_npm = -1.0;
        let err = p.validate("car.json").unwrap_err().to_string();
        assert!(
            err.contains("rear.spring_stiffness_npm") && err.contains("car.json"),
            "{err}"
        );
    }
}
