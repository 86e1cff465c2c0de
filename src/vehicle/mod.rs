//! The car: parameters, the linear 7-DOF full-car model and the RK4 integrator.

pub mod integrate;
pub mod linear;
pub mod params;
pub mod plant;
pub mod speed;
pub mod tire;

pub use linear::{LinearFullCar, NQ, NX};
pub use params::{AxleParams, VehicleParams};
