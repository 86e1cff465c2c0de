//! The linear 7-DOF full car checked against physics, not against its own output.

use nalgebra::{DMatrix, SMatrix, SVector};
use roadsense::road::RoadProfile;
use roadsense::sim::{self, SimConfig, VehicleSource};
use roadsense::vehicle::integrate::rk4_step;
use roadsense::vehicle::linear::{Hold, NX, PITCH, ROLL, ZS, zu_index};
use roadsense::vehicle::{LinearFullCar, VehicleParams};
use roadsense::wheel::Wheel;

fn symmetric_car() -> VehicleParams {
    VehicleParams {
        a1_m: 1.39,
        a2_m: 1.39,
        ..VehicleParams::paper_sedan()
    }
}

/// The mass and stiffness matrices written out by hand from the paper's Eqs. 5–11 (with the
/// ISO sign conventions of CONVENTIONS.md), entry by entry.
fn hand_mass_stiffness(p: &VehicleParams) -> (DMatrix<f64>, DMatrix<f64>) {
    let (ks, kt) = (p.front.spring_stiffness_npm, p.front.tire_stiffness_npm);
    let (a1, a2, b1, b2) = (p.a1_m, p.a2_m, p.b1_m, p.b2_m);
    let m = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
        p.sprung_mass_kg,
        p.roll_inertia_kgm2,
        p.pitch_inertia_kgm2,
        40.0,
        40.0,
        40.0,
        40.0,
    ]));
    // corners lf, lr, rf, rr at (x, y)
    let xs = [a1, -a2, a1, -a2];
    let ys = [b1, b1, -b2, -b2];
    let mut k = DMatrix::<f64>::zeros(7, 7);
    k[(0, 0)] = 4.0 * ks;
    k[(0, 1)] = ks * (2.0 * b1 - 2.0 * b2);
    k[(0, 2)] = ks * (-2.0 * a1 + 2.0 * a2);
    k[(1, 1)] = ks * (2.0 * b1 * b1 + 2.0 * b2 * b2);
    k[(1, 2)] = ks * (-b1 * a1 + b1 * a2 + b2 * a1 - b2 * a2);
    k[(2, 2)] = ks * (2.0 * a1 * a1 + 2.0 * a2 * a2);
    for i in 0..4 {
        k[(0, 3 + i)] = -ks;
        k[(1, 3 + i)] = -ks * ys[i];
        k[(2, 3 + i)] = ks * xs[i];
        k[(3 + i, 3 + i)] = ks + kt;
    }
    for i in 0..7 {
        for j in 0..i {
            k[(i, j)] = k[(j, i)];
        }
    }
    (m, k)
}

#[test]
fn stiffness_matrix_matches_the_hand_derivation() {
    let p = VehicleParams::paper_sedan();
    let car = LinearFullCar::new(&p);
    let (_, k) = hand_mass_stiffness(&p);
    for i in 0..7 {
        for j in 0..7 {
            assert!(
                (car.stiffness[(i, j)] - k[(i, j)]).abs() < 1e-6,
                "K[{i},{j}]"
            );
        }
    }
}

#[test]
fn undamped_natural_frequencies_are_the_eigenvalues_of_m_and_k() {
    let mut p = VehicleParams::paper_sedan();
    p.front.damping_nspm = 0.0;
    p.rear.damping_nspm = 0.0;
    let car = LinearFullCar::new(&p);
    let (m, k) = hand_mass_stiffness(&p);
    // Generalised symmetric eigenproblem K v = ω² M v via M^-1/2 K M^-1/2.
    let m_inv_sqrt = DMatrix::from_diagonal(&m.diagonal().map(|v| 1.0 / v.sqrt()));
    let sym = &m_inv_sqrt * &k * &m_inv_sqrt;
    let mut omega: Vec<f64> = sym
        .symmetric_eigen()
        .eigenvalues
        .iter()
        .map(|l| l.sqrt())
        .collect();
    omega.sort_by(f64::total_cmp);
    // Eigenvalues of the model's A are ±jω.
    let a = DMatrix::from_fn(NX, NX, |i, j| car.a[(i, j)]);
    let mut from_a: Vec<f64> = a
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| l.im)
        .collect();
    from_a.sort_by(f64::total_cmp);
    assert_eq!(from_a.len(), 7);
    for (w1, w2) in omega.iter().zip(&from_a) {
        assert!((w1 - w2).abs() < 1e-6 * w1, "{w1} vs {w2}");
    }
    // Plausibility: body modes near 1–2 Hz, wheel hop near sqrt((ks+kt)/mu)/2π = 13.1 Hz.
    let hz: Vec<f64> = omega.iter().map(|w| w / std::f64::consts::TAU).collect();
    assert!(hz[0] > 0.8 && hz[2] < 2.5, "body modes {:?}", &hz[..3]);
    assert!(hz[3] > 12.0 && hz[6] < 14.5, "wheel hop {:?}", &hz[3..]);
}

#[test]
fn heave_of_a_symmetric_car_has_the_quarter_car_frequencies() {
    // With a1 = a2 and b1 = b2, heave decouples into a 2-DOF quarter car with m_s/4.
    // Its frequencies solve ω⁴ − ω²(ks/ms' + (ks+kt)/mu) + ks·kt/(ms'·mu) = 0.
    let mut p = symmetric_car();
    p.front.damping_nspm = 0.0;
    p.rear.damping_nspm = 0.0;
    let car = LinearFullCar::new(&p);
    let (ms, mu, ks, kt): (f64, f64, f64, f64) = (1370.0 / 4.0, 40.0, 30_000.0, 240_000.0);
    let b = ks / ms + (ks + kt) / mu;
    let c = ks * kt / (ms * mu);
    let disc = (b * b - 4.0 * c).sqrt();
    let expected = [((b - disc) / 2.0).sqrt(), ((b + disc) / 2.0).sqrt()];
    let a = DMatrix::from_fn(NX, NX, |i, j| car.a[(i, j)]);
    let from_a: Vec<f64> = a
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| l.im)
        .collect();
    for w in expected {
        assert!(
            from_a.iter().any(|v| (v - w).abs() < 1e-6 * w),
            "{w} not in {from_a:?}"
        );
    }
}

#[test]
fn static_equilibrium_carries_the_weight() {
    let p = VehicleParams::paper_sedan();
    let car = LinearFullCar::new(&p);
    let flat = SVector::<f64, 4>::zeros();
    let x = car.settled_state(&flat);
    assert!(x.norm() < 1e-15);
    let fz = car.tire_forces_n(&x, &flat);
    let total: f64 = fz.0.iter().sum();
    assert!((total - p.total_mass_kg() * 9.81).abs() < 1e-6);
    // Front/rear split by the lever rule: front axle carries m_s·g·a2/L + 2 m_u g.
    let front = fz[Wheel::Lf] + fz[Wheel::Rf];
    assert!((front - (1370.0 * 9.81 * 1.67 / 2.78 + 2.0 * 40.0 * 9.81)).abs() < 1e-6);
    // A uniform raised road lifts everything by the same height without changing forces.
    let raised = SVector::<f64, 4>::repeat(0.05);
    let x = car.settled_state(&raised);
    assert!((x[ZS] - 0.05).abs() < 1e-12 && (x[zu_index(Wheel::Rr)] - 0.05).abs() < 1e-12);
    assert!(x[ROLL].abs() < 1e-12 && x[PITCH].abs() < 1e-12);
    let fz2 = car.tire_forces_n(&x, &raised);
    for w in Wheel::ALL {
        assert!((fz2[w] - fz[w]).abs() < 1e-6);
    }
    // The derivative at the settled state is zero: it is an equilibrium.
    assert!(car.derivative(&x, &raised).norm() < 1e-9);
}

/// Simulate `p` over explicit left/right tracks with the library's run pipeline.
fn run_over(
    p: VehicleParams,
    left: Vec<f64>,
    right: Vec<f64>,
    dx: f64,
    duration_s: f64,
) -> roadsense::io::Table {
    let config = SimConfig {
        duration_s,
        speed_kmh: Some(60.0),
        vehicle: VehicleSource::Inline(Box::new(p)),
        plant: sim::PlantKind::Linear,
        ..serde_json::from_str("{\"speed_kmh\": 60}").unwrap()
    };
    let road = RoadProfile {
        x0_m: 0.0,
        dx_m: dx,
        left_m: left,
        right_m: right,
    };
    sim::simulate(&config, &road).unwrap()
}

#[test]
fn a_road_equal_on_both_tracks_gives_no_roll() {
    let road = roadsense::road::RoadConfig::default()
        .synthesize(200.0, 4)
        .unwrap();
    let t = run_over(
        VehicleParams::paper_sedan(),
        road.left_m.clone(),
        road.left_m.clone(),
        road.dx_m,
        9.0,
    );
    let roll = t.get("roll_rad").unwrap();
    let pitch = t.get("pitch_rad").unwrap();
    assert!(
        roll.iter().all(|r| r.abs() < 1e-14),
        "roll {}",
        roll.iter().fold(0.0f64, |m, r| m.max(r.abs()))
    );
    assert!(
        pitch.iter().any(|r| r.abs() > 1e-4),
        "the road must excite pitch"
    );
    // Left and right forces are identical.
    let (lf, rf) = (t.get("fz_lf_n").unwrap(), t.get("fz_rf_n").unwrap());
    assert!(lf.iter().zip(rf).all(|(a, b)| (a - b).abs() < 1e-9));
}

#[test]
fn pure_heave_input_gives_no_pitch_when_a1_equals_a2() {
    // A road that is the same under all four wheels at every instant: a function of time
    // only. Use a long-wavelength swell (a 100 m wave) so rear and front see nearly the same
    // height, then the residual pitch is only from the delay; with a constant-height bump
    // shared by all wheels we remove even that by giving the run a uniform road input.
    let p = symmetric_car();
    let car = LinearFullCar::new(&p);
    let dt = 0.001;
    let mut x = car.settled_state(&SVector::zeros());
    let mut max_pitch: f64 = 0.0;
    let mut max_zs: f64 = 0.0;
    for k in 0..5000 {
        let r = |t: f64| SVector::<f64, 4>::repeat(0.01 * (std::f64::consts::TAU * 1.3 * t).sin());
        x = rk4_step(k as f64 * dt, &x, dt, |t, s| car.derivative(s, &r(t)));
        max_pitch = max_pitch.max(x[PITCH].abs()).max(x[ROLL].abs());
        max_zs = max_zs.max(x[ZS].abs());
    }
    assert!(max_zs > 5e-3, "heave must be excited");
    assert!(max_pitch < 1e-14, "pitch/roll {max_pitch}");
}

#[test]
fn heave_transfer_function_matches_the_quarter_car_closed_form() {
    // Symmetric car, uniform road input z_r = A sin ωt: the body follows
    // Zs/Zr = kt(ks + jcω) / [(ks − ms'ω² + jcω)(ks + kt − mu ω² + jcω) − (ks + jcω)²].
    let p = symmetric_car();
    let car = LinearFullCar::new(&p);
    let (ms, mu, ks, kt, c) = (1370.0 / 4.0, 40.0, 30_000.0, 240_000.0, 3000.0);
    for f_hz in [0.2, 1.2, 5.0, 12.0] {
        let w = std::f64::consts::TAU * f_hz;
        let jc = nalgebra::Complex::new(0.0, c * w);
        let num = (jc + ks) * kt;
        let d1 = jc + (ks - ms * w * w);
        let d2 = jc + (ks + kt - mu * w * w);
        let den = d1 * d2 - (jc + ks) * (jc + ks);
        let gain = (num / den).norm();
        let dt = 0.0005;
        let mut x = car.settled_state(&SVector::zeros());
        let settle = 12.0;
        let steps = ((settle + 3.0 / f_hz.min(1.0)) / dt) as usize;
        let mut amp: f64 = 0.0;
        for k in 0..steps {
            let r = |t: f64| SVector::<f64, 4>::repeat((w * t).sin());
            x = rk4_step(k as f64 * dt, &x, dt, |t, s| car.derivative(s, &r(t)));
            if k as f64 * dt > settle {
                amp = amp.max(x[ZS].abs());
            }
        }
        assert!(
            (amp / gain - 1.0).abs() < 0.01,
            "{f_hz} Hz: simulated {amp}, closed form {gain}"
        );
    }
}

#[test]
fn rk4_agrees_with_the_exact_first_order_hold_discretisation() {
    // A road input linear between 1 kHz samples: FOH is exact for it, RK4 is O(h⁴).
    let car = LinearFullCar::new(&VehicleParams::paper_sedan());
    let dt = 0.001;
    let road = roadsense::road::RoadConfig::default()
        .synthesize(400.0, 2)
        .unwrap();
    let v = 60.0 / 3.6;
    let samples: Vec<SVector<f64, 4>> = (0..9001)
        .map(|k| {
            let x = k as f64 * dt * v;
            SVector::<f64, 4>::new(
                road.height_m(roadsense::road::Track::Left, x + 2.78),
                road.height_m(roadsense::road::Track::Left, x),
                road.height_m(roadsense::road::Track::Right, x + 2.78),
                road.height_m(roadsense::road::Track::Right, x),
            )
        })
        .collect();
    let input = |t: f64| {
        let u = t / dt;
        let k = (u.floor() as usize).min(samples.len() - 2);
        let f = u - k as f64;
        samples[k] * (1.0 - f) + samples[k + 1] * f
    };
    let d = car.discretize(dt, Hold::Foh);
    let mut x_rk = car.settled_state(&samples[0]);
    let mut x_ex = x_rk;
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 0.0;
    for k in 0..9000 {
        x_rk = rk4_step(k as f64 * dt, &x_rk, dt, |t, s| {
            car.derivative(s, &input(t))
        });
        x_ex = d.phi * x_ex + d.gamma0 * samples[k] + d.gamma1 * samples[k + 1];
        for w in Wheel::ALL {
            let i = zu_index(w);
            worst = worst.max((x_rk[i] - x_ex[i]).abs());
            scale = scale.max(x_ex[i].abs());
        }
    }
    assert!(
        worst < 1e-6 * scale,
        "RK4 vs FOH: {worst} m against {scale} m"
    );
    // ZOH is a different (delayed) input model: it differs visibly, as it should.
    let z = car.discretize(dt, Hold::Zoh);
    let mut x_z = car.settled_state(&samples[0]);
    let mut diff: f64 = 0.0;
    let mut x_f = x_z;
    for k in 0..2000 {
        x_z = z.phi * x_z + z.gamma0 * samples[k];
        x_f = d.phi * x_f + d.gamma0 * samples[k] + d.gamma1 * samples[k + 1];
        diff = diff.max((x_z[zu_index(Wheel::Lf)] - x_f[zu_index(Wheel::Lf)]).abs());
    }
    assert!(diff > 1e-5, "ZOH and FOH should differ, max {diff}");
    let _: SMatrix<f64, NX, NX> = d.phi;
}

#[test]
fn rear_wheels_see_the_front_profile_delayed_by_the_wheelbase() {
    let road = roadsense::road::RoadConfig::default()
        .synthesize(200.0, 6)
        .unwrap();
    let t = run_over(
        VehicleParams::paper_sedan(),
        road.left_m.clone(),
        road.right_m.clone(),
        road.dx_m,
        9.0,
    );
    let (lf, lr) = (t.get("road_lf_m").unwrap(), t.get("road_lr_m").unwrap());
    // Delay 2.78 m / 16.667 m/s = 166.8 ms; at 1 kHz compare at 1 ms resolution with
    // linear interpolation between samples.
    let delay_samples: f64 = 2.78 / (60.0 / 3.6) / 0.001;
    let k0 = delay_samples.floor() as usize;
    let f = delay_samples - k0 as f64;
    let mut worst: f64 = 0.0;
    for k in (k0 + 1)..lf.len() {
        let front_delayed = lf[k - k0] * (1.0 - f) + lf[k - k0 - 1] * f;
        worst = worst.max((lr[k] - front_delayed).abs());
    }
    // Linear interpolation of a 5 cm grid sampled at 1.67 cm: sub-millimetre agreement.
    assert!(worst < 5e-4, "worst {worst}");
}

#[test]
fn low_frequency_road_moves_the_car_without_dynamic_force() {
    // A 0.1 Hz uniform swell: the car rides it rigidly, tyre force stays near static.
    let p = symmetric_car();
    let car = LinearFullCar::new(&p);
    let dt = 0.001;
    let mut x = car.settled_state(&SVector::zeros());
    let fz0 = car.tire_forces_n(&x, &SVector::zeros());
    let mut worst_f: f64 = 0.0;
    let mut worst_follow: f64 = 0.0;
    for k in 0..20_000 {
        let r = |t: f64| SVector::<f64, 4>::repeat(0.02 * (std::f64::consts::TAU * 0.1 * t).sin());
        x = rk4_step(k as f64 * dt, &x, dt, |t, s| car.derivative(s, &r(t)));
        let rr = r((k + 1) as f64 * dt);
        if k < 5000 {
            continue; // let the start-up transient (road speed jumps from 0 at t = 0) decay
        }
        let fz = car.tire_forces_n(&x, &rr);
        worst_f = worst_f.max((fz[Wheel::Lf] - fz0[Wheel::Lf]).abs());
        worst_follow = worst_follow.max((x[ZS] - rr[0]).abs());
    }
    // Inertial force m·A·ω² = 1530 kg/4 × 0.02 × 0.395 ≈ 3 N per wheel.
    assert!(worst_f < 10.0, "dynamic force {worst_f} N");
    assert!(
        worst_follow < 1e-3,
        "body lags the swell by {worst_follow} m"
    );
}
