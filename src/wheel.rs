//! Wheels by name, in the order lf, lr, rf, rr used everywhere (CONVENTIONS.md).

use std::ops::{Index, IndexMut};

/// One of the four wheels. The discriminant is the position in the order lf, lr, rf, rr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Wheel {
    Lf = 0,
    Lr = 1,
    Rf = 2,
    Rr = 3,
}

impl Wheel {
    /// All wheels in the conventional order lf, lr, rf, rr.
    pub const ALL: [Wheel; 4] = [Wheel::Lf, Wheel::Lr, Wheel::Rf, Wheel::Rr];

    /// The wheel's name as used in column names: `lf`, `lr`, `rf`, `rr`.
    pub fn name(self) -> &'static str {
        match self {
            Wheel::Lf => "lf",
            Wheel::Lr => "lr",
            Wheel::Rf => "rf",
            Wheel::Rr => "rr",
        }
    }

    /// True for the two front wheels.
    pub fn is_front(self) -> bool {
        matches!(self, Wheel::Lf | Wheel::Rf)
    }

    /// True for the two left wheels.
    pub fn is_left(self) -> bool {
        matches!(self, Wheel::Lf | Wheel::Lr)
    }

    /// Sign of this wheel in the warp pattern (lf − lr − rf + rr).
    pub fn warp_sign(self) -> f64 {
        match self {
            Wheel::Lf | Wheel::Rr => 1.0,
            Wheel::Lr | Wheel::Rf => -1.0,
        }
    }

    /// Position in the order lf, lr, rf, rr.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Position of this wheel's force among an estimator's eight outputs (`fz_{w}_n` in
    /// wheel order, then `road_{w}_m`; CONVENTIONS.md).
    pub fn force_output(self) -> usize {
        self.index()
    }

    /// Position of this wheel's road height among an estimator's eight outputs.
    pub fn road_output(self) -> usize {
        4 + self.index()
    }
}

/// A value for each wheel, indexed by [`Wheel`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PerWheel<T>(pub [T; 4]);

impl<T> PerWheel<T> {
    /// Build from a function of the wheel.
    pub fn from_fn(f: impl FnMut(Wheel) -> T) -> Self {
        PerWheel(Wheel::ALL.map(f))
    }

    /// Each wheel with its value, in the order lf, lr, rf, rr.
    pub fn iter(&self) -> impl Iterator<Item = (Wheel, &T)> {
        Wheel::ALL.into_iter().zip(self.0.iter())
    }

    /// The values in the order lf, lr, rf, rr.
    pub fn values(&self) -> std::slice::Iter<'_, T> {
        self.0.iter()
    }

    /// Each wheel with its value, mutable, in the order lf, lr, rf, rr.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = (Wheel, &mut T)> {
        Wheel::ALL.into_iter().zip(self.0.iter_mut())
    }
}

impl<T: Copy> PerWheel<T> {
    /// The same value on every wheel.
    pub fn splat(value: T) -> Self {
        PerWheel([value; 4])
    }

    /// Apply `f` to each value.
    pub fn map<U: Copy>(self, mut f: impl FnMut(Wheel, T) -> U) -> PerWheel<U> {
        PerWheel::from_fn(|w| f(w, self[w]))
    }
}

impl<T> Index<Wheel> for PerWheel<T> {
    type Output = T;
    fn index(&self, wheel: Wheel) -> &T {
        &self.0[wheel as usize]
    }
}

impl<T> IndexMut<Wheel> for PerWheel<T> {
    fn index_mut(&mut self, wheel: Wheel) -> &mut T {
        &mut self.0[wheel as usize]
    }
}

/// Column name of a per-wheel signal: `wheel_column("fz", Wheel::Lf, "n")` is `fz_lf_n`.
pub fn wheel_column(prefix: &str, wheel: Wheel, unit: &str) -> String {
    format!("{prefix}_{}_{unit}", wheel.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_and_names_follow_the_conventions() {
        let names: Vec<_> = Wheel::ALL.iter().map(|w| w.name()).collect();
        assert_eq!(names, ["lf", "lr", "rf", "rr"]);
        assert_eq!(wheel_column("fz", Wheel::Rf, "n"), "fz_rf_n");
        let warp: Vec<f64> = Wheel::ALL.iter().map(|w| w.warp_sign()).collect();
        assert_eq!(warp, [1.0, -1.0, -1.0, 1.0]);
    }
}
