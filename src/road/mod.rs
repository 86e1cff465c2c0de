//! Road profiles: ISO 8608 synthesis, non-stationary roads, road files.

pub mod iso8608;
pub mod profile;

pub use iso8608::{Band, IsoSpectrum, RoadClass, welch_psd};
pub use profile::{RoadConfig, RoadProfile, RoadSegment, Track};
