//! The car: parameters, the linear 7-DOF full-car model and the RK4 integrator.

pub mod integrate;
pub mod linear;
pub mod linearise;
pub mod params;
pub mod plant;
pub mod speed;
pub mod tire;

pub use linear::{LinearExtras, LinearFullCar, NQ, NX};
pub use linearise::{linearise, linearised_car};
pub use params::{AxleParams, VehicleParams};
