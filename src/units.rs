//! Unit conversions with names that carry their units.

/// Standard gravity used when a vehicle file gives none, m/s².
pub const STANDARD_GRAVITY_MPS2: f64 = 9.81;

/// Degrees from radians.
pub fn deg_from_rad(rad: f64) -> f64 {
    rad.to_degrees()
}

/// Radians from degrees.
pub fn rad_from_deg(deg: f64) -> f64 {
    deg.to_radians()
}

/// Metres per second from kilometres per hour.
pub fn mps_from_kmh(kmh: f64) -> f64 {
    kmh / 3.6
}

/// Kilometres per hour from metres per second.
pub fn kmh_from_mps(mps: f64) -> f64 {
    mps * 3.6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixty_kmh_is_16_67_mps() {
        assert!((mps_from_kmh(60.0) - 16.666_666_666_666_668).abs() < 1e-12);
        assert!((kmh_from_mps(mps_from_kmh(73.0)) - 73.0).abs() < 1e-12);
        assert!((deg_from_rad(std::f64::consts::PI) - 180.0).abs() < 1e-12);
        assert!((rad_from_deg(90.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }
}
