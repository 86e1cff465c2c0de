//! The linear model a model-based filter should use for a plant: the plant's own
//! configuration linearised about its static equilibrium on a flat road, with what a car's
//! data sheet gives beyond the paper's Table 2 (anti-roll bars, the tyre's vertical
//! stiffness and damping from its `.tir` file, effective damper rates).
//!
//! - **Anti-roll bars**: the plant's force `k_arb (δ_i − δ_j)` is linear: taken as is.
//! - **Tyre**: the plant's tyre force `k_t·deflection + c_t·rate` is linear while the
//!   tyre touches the road; `k_t` from the `.tir` file's VERTICAL_STIFFNESS when the plant
//!   takes it from there (`tire_stiffness_from_tir`), `c_t` its VERTICAL_DAMPING when the
//!   plant has tyre damping. Lift-off is not linear and is left out.
//! - **Dampers**: a bump/rebound damper `F = c_b v⁺ + c_r v⁻` has no derivative at v = 0;
//!   its statistical linearisation for a travel rate symmetric about zero (the gain that
//!   minimises `E[(F − c v)²]`, i.e. `E[F v]/E[v²]`) is `c = (c_b + c_r)/2`, whatever the
//!   rate's distribution.
//! - **Bump stops** do not act about the static equilibrium (within their clearance): left
//!   out. The longitudinal dynamics (drive-force pitch moment) are a slow input, also left
//!   out.

use super::linear::{LinearExtras, LinearFullCar};
use super::params::VehicleParams;
use super::tire::Mf52Tire;
use crate::error::Result;
use std::path::Path;

/// The parameters and extras of the linearised plant of `p` (Table 2's car when `p` has no
/// `nonlinear` section). Reads the tyre file when the plant's tyre needs it.
pub fn linearise(p: &VehicleParams) -> Result<(VehicleParams, LinearExtras)> {
    let Some(n) = &p.nonlinear else {
        return Ok((p.clone(), LinearExtras::default()));
    };
    let mut params = p.clone();
    let tire = if n.tire_stiffness_from_tir || n.tire_damping {
        Some(Mf52Tire::from_file(Path::new(&n.tire_file))?)
    } else {
        None
    };
    for (axle, damper) in [
        (&mut params.front, &n.front_damper),
        (&mut params.rear, &n.rear_damper),
    ] {
        if let Some(d) = damper {
            axle.damping_nspm = 0.5 * (d.bump_nspm + d.rebound_nspm);
        }
        if n.tire_stiffness_from_tir {
            axle.tire_stiffness_npm = tire.as_ref().expect("read above").vertical_stiffness_npm;
        }
    }
    let extras = LinearExtras {
        anti_roll_npm: [n.anti_roll_front_npm, n.anti_roll_rear_npm],
        tire_damping_nspm: match (&tire, n.tire_damping) {
            (Some(t), true) => t.vertical_damping_nspm,
            _ => 0.0,
        },
    };
    Ok((params, extras))
}

/// The linear full car of the plant `p` ([`linearise`]).
pub fn linearised_car(p: &VehicleParams) -> Result<LinearFullCar> {
    let (params, extras) = linearise(p)?;
    Ok(LinearFullCar::with_extras(&params, extras))
}
