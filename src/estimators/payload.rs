//! The sprung mass (payload) online, from the heave balance of the body: the suspension
//! pushes the body with `Σ_w (k_w δ_w + c_w δ̇_w) = m_s z̈_s` (the anti-roll bars cancel in the
//! sum), and with wheel accelerometers every term is measured up to two integrations — the
//! travel's acceleration is `δ̈_w = z̈_u,w − z̈_c,w`, `z̈_c,w = z̈_s + y_w φ̈ − x_w θ̈`.
//!
//! Multiplying the balance by the second-order high-pass `s²/(s + ω)²` leaves only proper,
//! stable filters of measured signals: `m_s·HP²[z̈_s] = Σ_w (k_w + c_w s)·L²[δ̈_w]` with
//! `L = 1/(s + ω)` a leaky integrator and `s·L²[x] = L[x] − ω L²[x]`. Both sides are
//! discretised by the bilinear transform, under which `HP = s·L` holds exactly. The mass is
//! the running least-squares ratio with exponential forgetting, `m̂ = (Σ a f + ε m₀)/(Σ a² + ε)`,
//! a = HP²[z̈_s], f the right-hand side; ε a prior of `prior_s` seconds at the nominal mass m₀;
//! the departure from m₀ then shrunk by a garrote of `threshold_kg` (the wander at nominal load).
//! With `initial_transients` the fit is `f ≈ m a + α φ₁ + β φ₂`, φ the filter chain's own modes
//! from the first sample (the integrals of the travel start from rest while the car moves).
//! Roll and pitch accelerations are the gyro rates' backward differences (their noise is
//! integrated twice by L², i.e. once). With the dampers' own law (bump and rebound rates,
//! [`HeaveBalance::damper_law_nspm`]) the damping term is `HP[Σ_w c_w(r_w)·r_w]` with the
//! travel rate `r_w = L[δ̈_w] = HP[δ̇_w]`: for `c_w(r) = c_w` the same as the linear form,
//! since `c·s·L²[x] = HP[c·L[x]]`.

/// Bilinear first-order sections at corner ω: leaky integrator `1/(s + ω)` and high-pass
/// `s/(s + ω)`.
#[derive(Debug, Clone, Copy)]
struct FirstOrder {
    a: f64,
    gain_integrate: f64,
    gain_highpass: f64,
}

impl FirstOrder {
    fn new(omega: f64, dt: f64) -> Self {
        let k = 2.0 / dt;
        FirstOrder {
            a: (k - omega) / (k + omega),
            gain_integrate: 1.0 / (k + omega),
            gain_highpass: k / (k + omega),
        }
    }
}

/// One causal section's state.
#[derive(Debug, Clone, Copy, Default)]
struct Section {
    x1: f64,
    y1: f64,
}

impl Section {
    fn integrate(&mut self, f: &FirstOrder, x: f64) -> f64 {
        let y = f.a * self.y1 + f.gain_integrate * (x + self.x1);
        (self.x1, self.y1) = (x, y);
        y
    }
    fn highpass(&mut self, f: &FirstOrder, x: f64) -> f64 {
        let y = f.a * self.y1 + f.gain_highpass * (x - self.x1);
        (self.x1, self.y1) = (x, y);
        y
    }
}

/// What the estimator needs of the car: per wheel (lf, lr, rf, rr) the suspension's
/// stiffness and damping (N/m, N·s/m) and the corner position (m), and the nominal mass.
#[derive(Debug, Clone)]
pub struct HeaveBalance {
    pub stiffness_npm: [f64; 4],
    pub damping_nspm: [f64; 4],
    pub corner_x_m: [f64; 4],
    pub corner_y_m: [f64; 4],
    pub nominal_mass_kg: f64,
    /// The dampers' own law per wheel, `[bump, rebound]` N·s/m, in place of `damping_nspm`
    /// (the travel rate's sign from its leaky integral); none: the linear rate.
    pub damper_law_nspm: Option<[[f64; 2]; 4]>,
}

/// Measured signals in SI: body heave acceleration (m/s²), roll and pitch rates (rad/s),
/// the four wheel accelerations (m/s²).
pub struct HeaveSignals<'a> {
    pub body_acc: &'a [f64],
    pub roll_rate: &'a [f64],
    pub pitch_rate: &'a [f64],
    pub wheel_acc: [&'a [f64]; 4],
}

/// Settings: the filters' corner (Hz), the memory and the prior's weight (s).
#[derive(Debug, Clone, Copy)]
pub struct Tracking {
    pub corner_hz: f64,
    /// Both sides low-passed here (Butterworth, 2nd order) before the fit: keeps the body
    /// modes, removes the accelerometer noise that would bias the ratio low.
    pub lowpass_hz: f64,
    pub memory_s: f64,
    pub prior_s: f64,
    /// Fit the filters' start-up transients beside the mass: the travel's integrals start
    /// from rest while the car is already moving, so the force side carries
    /// `[s·Σ(kδ₀ + cδ̇₀) + Σkδ̇₀]/(s + ω)²` (the initial travel δ₀ and its rate), two unknown
    /// amplitudes of the chain's own modes, which the ratio alone reads as mass for the
    /// first second.
    pub initial_transients: bool,
    /// The payload's threshold τ, kg: the estimate's departure Δ from the nominal mass is
    /// shrunk by the non-negative garrote, Δ·max(0, 1 − τ²/Δ²) — departures within the
    /// estimator's own wander at the nominal load (a few kg) are read as none, a real payload
    /// (hundreds of kg) loses τ²/Δ of it.
    pub threshold_kg: f64,
}

/// The non-negative garrote of `m` toward `m0` with threshold `tau` (kg).
fn garrote(m: f64, m0: f64, tau: f64) -> f64 {
    let d = m - m0;
    if tau <= 0.0 {
        m
    } else if d.abs() <= tau {
        m0
    } else {
        m0 + d * (1.0 - tau * tau / (d * d))
    }
}

impl Default for Tracking {
    fn default() -> Self {
        // Chosen on road seeds 1001–1005 (configs/dkfui/README.md), with the dampers' own law
        // in the balance (2026-12-21; before it: corner 0.2 Hz, low-pass 15 Hz, prior 3 s): a
        // heavier prior or a lower low-pass trades the payload's correction for the nominal
        // and noisy accuracy. The start-up transients and the prior (0.1 → 0.05 s) on seeds
        // 1001–1020 (2026-12-21, late night). The threshold 0 → 30 kg on seeds 1001–1020
        // (2026-12-22), by the same rule (lowest mean worst-wheel force over nominal, case 2
        // and ±15 %) over 0, 5, 10, 15, 20, 30, 40, 60, 80 and 120 kg.
        Tracking {
            corner_hz: 0.5,
            lowpass_hz: 40.0,
            memory_s: 30.0,
            prior_s: 0.05,
            initial_transients: true,
            threshold_kg: 30.0,
        }
    }
}

/// The sprung-mass estimate after each sample, kg (causal).
pub fn track_sprung_mass(
    car: &HeaveBalance,
    s: &HeaveSignals,
    dt: f64,
    tracking: Tracking,
) -> Vec<f64> {
    let omega = std::f64::consts::TAU * tracking.corner_hz;
    let f = FirstOrder::new(omega, dt);
    let forget = (-dt / tracking.memory_s).exp();
    let n = s.body_acc.len();
    let (mut hp1, mut hp2) = (Section::default(), Section::default());
    let (mut lk1, mut lk2, mut lc1, mut lc2) = (
        Section::default(),
        Section::default(),
        Section::default(),
        Section::default(),
    );
    let (mut saf, mut saa) = (0.0, 0.0);
    // The prior: ε in units of Σa², worth `prior_s` of a 0.3 m/s² band-passed heave.
    let eps = tracking.prior_s / dt * 0.3 * 0.3;
    let lp =
        crate::signal::Biquad::butterworth(crate::signal::Pass::Low, tracking.lowpass_hz, 1.0 / dt);
    let (mut lpa, mut lpf) = (BiquadState::default(), BiquadState::default());
    let mut out = Vec::with_capacity(n);
    // With the dampers' law: each wheel's travel rate HP[δ̇] = L[δ̈], the law's force, and one
    // more high-pass (in the linear case c·s·L²[δ̈] = HP[c·L[δ̈]] exactly).
    let mut rates = [Section::default(); 4];
    let mut law_hp = Section::default();
    let mut transients = tracking.initial_transients.then(Transients::default);
    for k in 0..n {
        let (roll_acc, pitch_acc) = if k == 0 {
            (0.0, 0.0)
        } else {
            (
                (s.roll_rate[k] - s.roll_rate[k - 1]) / dt,
                (s.pitch_rate[k] - s.pitch_rate[k - 1]) / dt,
            )
        };
        let (mut gk, mut gc) = (0.0, 0.0);
        for w in 0..4 {
            let corner =
                s.body_acc[k] + car.corner_y_m[w] * roll_acc - car.corner_x_m[w] * pitch_acc;
            let travel = s.wheel_acc[w][k] - corner;
            gk += car.stiffness_npm[w] * travel;
            match &car.damper_law_nspm {
                Some(law) => {
                    let rate = rates[w].integrate(&f, travel);
                    let c = if rate > 0.0 { law[w][0] } else { law[w][1] };
                    gc += c * rate;
                }
                None => gc += car.damping_nspm[w] * travel,
            }
        }
        let a = hp2.highpass(&f, hp1.highpass(&f, s.body_acc[k]));
        let u = lk2.integrate(&f, lk1.integrate(&f, gk));
        let damping = if car.damper_law_nspm.is_some() {
            law_hp.highpass(&f, gc)
        } else {
            let v_c = lc1.integrate(&f, gc);
            let u_c = lc2.integrate(&f, v_c);
            v_c - omega * u_c
        };
        let force = lpf.step(&lp, u + damping);
        let a = lpa.step(&lp, a);
        saf = forget * saf + a * force;
        saa = forget * saa + a * a;
        let m = if let Some(t) = transients.as_mut() {
            let phi = t.step(&f, &lp, k == 0);
            t.fit(forget, [a, phi[0], phi[1]], force, eps, car.nominal_mass_kg)
        } else {
            (saf + eps * car.nominal_mass_kg) / (saa + eps)
        };
        out.push(garrote(m, car.nominal_mass_kg, tracking.threshold_kg));
    }
    out
}

/// The start-up transients' regressors and the least squares of the mass beside them.
#[derive(Default)]
struct Transients {
    /// The chain's two modes: `1/(s + ω)²` and `s/(s + ω)²` of an impulse at the start,
    /// low-passed as the force is.
    double: [Section; 2],
    single: [Section; 2],
    lp: [BiquadState; 2],
    /// Σ x xᵀ and Σ x f with forgetting, x = [a, φ₁, φ₂].
    xx: [[f64; 3]; 3],
    xf: [f64; 3],
}

impl Transients {
    fn step(&mut self, f: &FirstOrder, lp: &crate::signal::Biquad, start: bool) -> [f64; 2] {
        let impulse = if start { 1.0 } else { 0.0 };
        let once = self.double[0].integrate(f, impulse);
        let t_mode = self.double[1].integrate(f, once);
        let once = self.single[0].integrate(f, impulse);
        let e_mode = self.single[1].highpass(f, once);
        [self.lp[0].step(lp, t_mode), self.lp[1].step(lp, e_mode)]
    }

    /// The mass of the least squares `f ≈ m a + α φ₁ + β φ₂` so far, with the prior `eps` at
    /// `m0` on the mass alone (α and β scale-free: the solution does not depend on φ's units).
    fn fit(&mut self, forget: f64, x: [f64; 3], force: f64, eps: f64, m0: f64) -> f64 {
        for i in 0..3 {
            for j in 0..3 {
                self.xx[i][j] = forget * self.xx[i][j] + x[i] * x[j];
            }
            self.xf[i] = forget * self.xf[i] + x[i] * force;
        }
        let mut a = nalgebra::Matrix3::from_fn(|i, j| self.xx[i][j]);
        a[(0, 0)] += eps;
        let mut b = nalgebra::Vector3::from_fn(|i, _| self.xf[i]);
        b[0] += eps * m0;
        // φ's Gram stays positive once it has started; a tiny ridge relative to it keeps the
        // first samples (where φ₂ ≈ φ₁ · const) solvable.
        for i in 1..3 {
            a[(i, i)] += 1e-9 * self.xx[i][i] + f64::MIN_POSITIVE;
        }
        match a.cholesky() {
            Some(c) => c.solve(&b)[0],
            None => (self.xf[0] + eps * m0) / (self.xx[0][0] + eps),
        }
    }
}

/// A biquad's state, stepped one sample at a time from rest.
#[derive(Debug, Clone, Copy, Default)]
struct BiquadState {
    x1: f64,
    x2: f64,
    y1: f64,
    y2: f64,
}

impl BiquadState {
    fn step(&mut self, q: &crate::signal::Biquad, x: f64) -> f64 {
        let c = &q.coefficients;
        let y = c[0] * x + c[1] * self.x1 + c[2] * self.x2 - c[3] * self.y1 - c[4] * self.y2;
        (self.x2, self.x1, self.y2, self.y1) = (self.x1, x, self.y1, y);
        y
    }
}

#[cfg(test)]
mod tests {
    use super::garrote;

    /// The non-negative garrote (Breiman 1995) in one variable: zero within the threshold,
    /// continuous at it, the departure less τ²/Δ outside, the identity at τ = 0.
    #[test]
    fn the_garrote_keeps_a_payload_and_drops_the_wander() {
        let (m0, tau) = (1370.0, 30.0);
        assert_eq!(garrote(m0 + 29.0, m0, tau), m0);
        assert_eq!(garrote(m0 - 30.0, m0, tau), m0);
        assert!((garrote(m0 + 30.0 + 1e-9, m0, tau) - m0).abs() < 1e-6);
        // +15 % of the Table 2 car: 205.5 kg, of which 900/205.5 = 4.38 kg are lost.
        let m = m0 * 1.15;
        assert!((garrote(m, m0, tau) - (m - 900.0 / 205.5)).abs() < 1e-9);
        assert!((garrote(m0 * 0.85, m0, tau) - (m0 * 0.85 + 900.0 / 205.5)).abs() < 1e-9);
        assert_eq!(garrote(m, m0, 0.0), m);
    }
}
