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
}

impl VehicleParams {
    /// The paper's Table 2 car.
    pub fn paper_sedan() -> Self {
        let axle = AxleParams {
            unsprung_mass_kg: 40.0,
            spring_stiffness_npm: 30_000.0,
            damping_nspm: 3000.0,
            tire_stiffness_npm: 240_000.0,
        };
        VehicleParams {
            name: "paper_sedan".into(),
            sprung_mass_kg: 1370.0,
            roll_inertia_kgm2: 671.3,
            pitch_inertia_kgm2: 1972.8,
            a1_m: 1.11,
            a2_m: 1.67,
            b1_m: 0.775,
            b2_m: 0.775,
            gravity_mps2: 9.81,
            front: axle.clone(),
            rear: axle,
        }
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
        Ok(())
    }

    /// Wheelbase a1 + a2, m.
    pub fn wheelbase_m(&self) -> f64 {
        self.a1_m + self.a2_m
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
