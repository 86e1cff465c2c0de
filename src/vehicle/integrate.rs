//! Classical fourth-order Runge–Kutta (MATLAB's ode4), the paper's fixed-step solver.

use nalgebra::SVector;

/// One RK4 step of `x' = f(t, x)` from `t` with step `h`.
pub fn rk4_step<const N: usize>(
    t: f64,
    x: &SVector<f64, N>,
    h: f64,
    mut f: impl FnMut(f64, &SVector<f64, N>) -> SVector<f64, N>,
) -> SVector<f64, N> {
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &(x + k1 * (0.5 * h)));
    let k3 = f(t + 0.5 * h, &(x + k2 * (0.5 * h)));
    let k4 = f(t + h, &(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_is_fourth_order_on_a_harmonic_oscillator() {
        // x'' = −x from (1, 0): exact x(t) = cos t. Halving h must cut the error ≈ 16×.
        let error = |h: f64| {
            let mut x = SVector::<f64, 2>::new(1.0, 0.0);
            let steps = (1.0 / h).round() as usize;
            for i in 0..steps {
                x = rk4_step(i as f64 * h, &x, h, |_, s| {
                    SVector::<f64, 2>::new(s[1], -s[0])
                });
            }
            (x[0] - 1f64.cos()).abs()
        };
        let ratio = error(0.02) / error(0.01);
        assert!((ratio - 16.0).abs() < 1.0, "ratio {ratio}");
    }
}
