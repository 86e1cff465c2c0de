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
//! While the car accelerates (the measured speed's derivative, `accel_mps2`) the fit holds,
//! and the prior's weight grows with the body accelerometer's measured noise ([`NoiseMeter`]).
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
    /// The car's longitudinal acceleration (m/s², from the measured speed) where the run has
    /// it: while it exceeds [`Tracking::hold_accel_mps2`] the fit takes no new data.
    pub accel_mps2: Option<&'a [f64]>,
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
    /// The threshold grows with the measured noise as the prior does, `τ·(1 + g·ρ)` (ρ as
    /// for `noise_prior_gain`): a departure is believed only beyond what the sensors' noise
    /// makes the estimate wander by — under case 2 the first second's wander reached
    /// 130 kg, and with a body accelerometer at 4 × case 1's variance the `wheels` fusion's
    /// force error was 159 N against 60 N at a constant threshold (seeds 1001–1020). 0: the
    /// same threshold at every noise level.
    pub threshold_noise_gain: f64,
    /// While the measured longitudinal acceleration exceeds this (m/s²), and for
    /// `hold_release_s` after, the fit takes no new data and the estimate holds: the pitch the
    /// load transfer causes moves each wheel's travel slowly (a ramp, then a step back), which
    /// the balance's high-passes turn into a transient the ratio reads as mass (60 → 70 km/h:
    /// −60 to −140 kg on some roads). The filters keep running.
    pub hold_accel_mps2: f64,
    /// How long the hold lasts after the acceleration falls below its threshold, s.
    pub hold_release_s: f64,
    /// The prior's weight grows with the measured sensor noise, `ε·(1 + κ·ρ)`: ρ the body
    /// accelerometer's noise floor over case 1's variance (the running mean of its squared
    /// second difference / 6, white noise's), κ this gain. The data's information about the
    /// mass falls as the noise's variance rises, the prior's does not: under noise the first
    /// tenths of a second wander by up to ±130 kg (case 2) with a prior sized for clean
    /// sensors. 0: the prior of clean sensors at every noise level.
    pub noise_prior_gain: f64,
}

/// The non-negative garrote of `m` toward `m0` with threshold `tau` (kg).
pub(crate) fn garrote(m: f64, m0: f64, tau: f64) -> f64 {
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
            // Above the measured speed's noise (its 2 Hz low-passed derivative peaks at
            // 0.17–0.28 m/s² under case 2, seeds 1001–1008; 0.3 m/s² held the fit on noisy
            // runs at constant speed), below the evaluation's speed changes (2–2.8 m/s²); the
            // release covers the balance's high-passes' transient after the pitch settles
            // (0.5 s and 1 s left dips of 60–110 kg after it on seeds 201–210 at 60 → 70 km/h,
            // 2 s at most 50 kg).
            hold_accel_mps2: 0.6,
            hold_release_s: 2.0,
            // Chosen on seeds 1001–1020 (2026-12-24) over 0, 1, 3 and 10: the smallest gain with
            // which the payload fusion's force under noise stays below the default DKF-UI's
            // (case 2: 78.5, 73.3, 68.2, 61.6 N against 76.4 N), its mean over nominal, the
            // noise cases and ±15 % with and without case 2 within 0.3 N of the best (0); a
            // larger gain buys the noise with the payload under noise (+15 % with case 2:
            // 179, 185, 197, 231 N).
            noise_prior_gain: 1.0,
            // Chosen on seeds 1001–1020 (2026-12-24) over 0, 0.5 and 1 with κ = 1: the lowest
            // mean worst-wheel force of the `wheels` fusion over nominal, case 1, case 2,
            // 2 × case 2, ±15 % with and without case 2 and a body accelerometer at 4 × case 1
            // (105.3, 91.9, 93.0 N; 98.6, 94.2, 97.2 N without the last case). It buys the
            // noise with the payload under noise (+15 % with case 2: 185, 207, 241 N).
            threshold_noise_gain: 0.5,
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
    let release = (tracking.hold_release_s / dt).round() as usize;
    let mut meter = NoiseMeter::default();
    let mut held_until = None;
    for k in 0..n {
        if let Some(a) = s.accel_mps2
            && a[k].abs() > tracking.hold_accel_mps2
        {
            held_until = Some(k + release);
        }
        let held = held_until.is_some_and(|until| k <= until) && !out.is_empty();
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
        let rho = meter.push(s.body_acc[k]);
        let eps = eps * (1.0 + tracking.noise_prior_gain * rho);
        let tau = tracking.threshold_kg * (1.0 + tracking.threshold_noise_gain * rho);
        let phi = transients.as_mut().map(|t| t.step(&f, &lp, k == 0));
        if held {
            let last = *out.last().expect("not held at the first sample");
            out.push(last);
            continue;
        }
        saf = forget * saf + a * force;
        saa = forget * saa + a * a;
        let m = match (transients.as_mut(), phi) {
            (Some(t), Some(phi)) => {
                t.fit(forget, [a, phi[0], phi[1]], force, eps, car.nominal_mass_kg)
            }
            _ => (saf + eps * car.nominal_mass_kg) / (saa + eps),
        };
        out.push(garrote(m, car.nominal_mass_kg, tau));
    }
    out
}

/// The body accelerometer's noise floor in units of case 1's variance (0.06 m²/s⁴,
/// CONVENTIONS.md): the running mean of the squared second difference over 6, which for
/// white noise of variance σ² is σ² (`Var(x_k − 2x_{k−1} + x_{k−2}) = 6σ²`) and for the
/// body's motion, two decades below the sampling rate, almost nothing. (The wheel
/// accelerometers carry the road's short wavelengths up to the sampling rate: not a floor.)
#[derive(Debug, Clone, Copy, Default)]
pub struct NoiseMeter {
    last: [f64; 2],
    seen: usize,
    sum: f64,
}

impl NoiseMeter {
    /// Take one sample (m/s²); the level so far (0 before the third sample).
    pub fn push(&mut self, x: f64) -> f64 {
        let [a, b] = self.last;
        if self.seen >= 2 {
            let d = x - 2.0 * a + b;
            self.sum += d * d / 6.0;
        }
        self.last = [x, a];
        self.seen += 1;
        if self.seen <= 2 {
            return 0.0;
        }
        let case1 = crate::sensors::NoiseCase::Case1.variances().zs_ddot_m2ps4;
        self.sum / (self.seen - 2) as f64 / case1
    }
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
    use super::{HeaveBalance, HeaveSignals, NoiseMeter, Tracking, garrote, track_sprung_mass};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// The meter reads white noise of case 1's variance as 1 and case 2's as 4/3 (the second
    /// difference of white noise has variance 6σ²), and a body motion of 1 m/s² at 1.5 Hz
    /// sampled at 1 kHz as almost nothing ((2π·1.5/1000)⁴/12 of 1 m²/s⁴ over 0.06).
    #[test]
    fn the_noise_meter_reads_white_noise_in_units_of_case_1() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for (variance, want) in [(0.06, 1.0), (0.08, 4.0 / 3.0)] {
            let normal = Normal::new(0.0, f64::sqrt(variance)).unwrap();
            let mut meter = NoiseMeter::default();
            let mut level = 0.0;
            for _ in 0..40_000 {
                level = meter.push(normal.sample(&mut rng));
            }
            assert!((level / want - 1.0).abs() < 0.03, "{level} for {want}");
        }
        let mut meter = NoiseMeter::default();
        let mut level = 0.0;
        for k in 0..10_000 {
            level = meter.push((std::f64::consts::TAU * 1.5 * k as f64 * 1e-3).sin());
        }
        let want = (std::f64::consts::TAU * 1.5e-3).powi(4) / 2.0 / 6.0 / 0.06;
        assert!((level / want - 1.0).abs() < 0.01, "{level} against {want}");
        assert!(level < 1e-7, "a body motion is not noise");
    }

    /// While the measured acceleration exceeds the hold's threshold, and for the release time
    /// after, the estimate keeps its last value; before and after, it moves with the data.
    #[test]
    fn the_estimate_holds_while_the_car_accelerates() {
        let n = 3000;
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let mut draw = || {
            (0..n)
                .map(|_| normal.sample(&mut rng))
                .collect::<Vec<f64>>()
        };
        let (body, roll, pitch) = (draw(), draw(), draw());
        let wheels: Vec<Vec<f64>> = (0..4).map(|_| draw()).collect();
        let accel: Vec<f64> = (0..n)
            .map(|k| if (1000..1200).contains(&k) { 2.0 } else { 0.0 })
            .collect();
        let car = HeaveBalance {
            stiffness_npm: [2.0e4; 4],
            damping_nspm: [1.5e3; 4],
            corner_x_m: [1.2, -1.4, 1.2, -1.4],
            corner_y_m: [0.75, 0.75, -0.75, -0.75],
            nominal_mass_kg: 1370.0,
            damper_law_nspm: None,
        };
        let tracking = Tracking {
            threshold_kg: 0.0,
            hold_release_s: 0.5,
            ..Tracking::default()
        };
        let signals = |accel: Option<&[f64]>| {
            track_sprung_mass(
                &car,
                &HeaveSignals {
                    body_acc: &body,
                    roll_rate: &roll,
                    pitch_rate: &pitch,
                    wheel_acc: std::array::from_fn(|i| wheels[i].as_slice()),
                    accel_mps2: accel,
                },
                1e-3,
                tracking,
            )
        };
        let (free, held) = (signals(None), signals(Some(&accel)));
        assert_eq!(
            free[..1000],
            held[..1000],
            "no hold before the acceleration"
        );
        let last = 1199 + 500;
        assert!(
            held[1000..=last].iter().all(|&m| m == held[999]),
            "held from 1000 to {last}"
        );
        assert_ne!(free[last], held[last], "the free estimate moved meanwhile");
        assert_ne!(
            held[last + 1],
            held[last],
            "the fit takes data again after the release"
        );
    }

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
