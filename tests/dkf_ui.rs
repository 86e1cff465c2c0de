//! DKF-UI checked against its own model, a textbook Gillijns–De Moor implementation, a
//! hand computation, statistical consistency, and the linear car.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use roadsense::estimators::Estimator;
use roadsense::estimators::dkf_ui::{
    DkfUi, DkfUiConfig, ForceFormula, HoldName, InitialState, NoiseSpec, SquareRootGdm,
    UnknownInputSystem,
};
use roadsense::eval::metrics;
use roadsense::sensors::NoiseCase;
use roadsense::sim::{self, PlantKind, SimConfig};
use roadsense::vehicle::VehicleParams;
use roadsense::wheel::{PerWheel, Wheel, wheel_column};

const NX: usize = 14;

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

fn normal(r: &mut rand_chacha::ChaCha8Rng) -> f64 {
    StandardNormal.sample(r)
}

fn car_system(hold: HoldName, q: f64, r: f64) -> (UnknownInputSystem, SMatrix<f64, NX, 4>) {
    let f = DkfUi {
        config: DkfUiConfig {
            hold,
            q_displacement_si: q,
            q_rate_si: q,
            r_si: NoiseSpec::Scalar(r),
            ..DkfUiConfig::default()
        },
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    f.system(0.001)
        .expect("the Table 2 car needs no file")
        .heights()
        .expect("the Table 2 car has no tyre damping")
}

/// A road-like input: a random walk in each wheel's height.
fn inputs(n: usize, seed: u64) -> Vec<SVector<f64, 4>> {
    let mut r = rng(seed);
    let mut d = SVector::<f64, 4>::zeros();
    (0..n)
        .map(|_| {
            for i in 0..4 {
                d[i] += 2e-4 * normal(&mut r);
            }
            d
        })
        .collect()
}

#[test]
fn on_its_own_discrete_model_without_noise_the_estimates_are_exact() {
    let (sys, _) = car_system(HoldName::Zoh, 1e-14, 1e-28);
    let d = inputs(3000, 1);
    let mut x = SVector::<f64, NX>::zeros();
    let mut filter = SquareRootGdm::new(&sys, x, 1.0).unwrap();
    let (mut worst_d, mut scale_d, mut worst_x, mut scale_x) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for dk in &d {
        let y = &sys.c * DVector::from_column_slice(x.as_slice())
            + &sys.h * DVector::from_column_slice(dk.as_slice());
        let est = filter.step(&y);
        worst_d = worst_d.max((est.d - dk).amax());
        scale_d = scale_d.max(dk.amax());
        worst_x = worst_x.max((est.x - x).amax());
        scale_x = scale_x.max(x.amax());
        x = sys.a * x + sys.g * dk;
    }
    assert!(
        worst_d < 1e-6 * scale_d,
        "input error {worst_d} vs {scale_d}"
    );
    assert!(
        worst_x < 1e-6 * scale_x,
        "state error {worst_x} vs {scale_x}"
    );
}

/// The recursion exactly as printed by Gillijns & De Moor (Automatica 2007, Section 3),
/// with plain matrix inverses: the reference for well-conditioned tunings.
struct TextbookGdm {
    sys: UnknownInputSystem,
    x: DVector<f64>,
    d: DVector<f64>,
    p_joint: DMatrix<f64>,
}

impl TextbookGdm {
    fn step(&mut self, y: &DVector<f64>, first: bool) -> (DVector<f64>, DVector<f64>) {
        let a = DMatrix::from_fn(NX, NX, |i, j| self.sys.a[(i, j)]);
        let g = DMatrix::from_fn(NX, 4, |i, j| self.sys.g[(i, j)]);
        let (x_prior, p_prior) = if first {
            (
                self.x.clone(),
                self.p_joint.view((0, 0), (NX, NX)).into_owned(),
            )
        } else {
            let mut ag = DMatrix::zeros(NX, NX + 4);
            ag.view_mut((0, 0), (NX, NX)).copy_from(&a);
            ag.view_mut((0, NX), (NX, 4)).copy_from(&g);
            let q = DMatrix::from_diagonal(&DVector::from_column_slice(self.sys.q.as_slice()));
            (
                &a * &self.x + &g * &self.d,
                &ag * &self.p_joint * ag.transpose() + q,
            )
        };
        let (c, h) = (&self.sys.c, &self.sys.h);
        let r = DMatrix::from_diagonal(&self.sys.r);
        let r_tilde = c * &p_prior * c.transpose() + r;
        let r_inv = r_tilde.clone().try_inverse().unwrap();
        let p_d = (h.transpose() * &r_inv * h).try_inverse().unwrap();
        let m = &p_d * h.transpose() * &r_inv;
        let innovation = y - c * &x_prior;
        let d = &m * &innovation;
        let k = &p_prior * c.transpose() * &r_inv;
        let x = &x_prior + &k * (&innovation - h * &d);
        let p_x = &p_prior - &k * (&r_tilde - h * &p_d * h.transpose()) * k.transpose();
        let p_xd = -&k * h * &p_d;
        self.p_joint.view_mut((0, 0), (NX, NX)).copy_from(&p_x);
        self.p_joint.view_mut((0, NX), (NX, 4)).copy_from(&p_xd);
        self.p_joint
            .view_mut((NX, 0), (4, NX))
            .copy_from(&p_xd.transpose());
        self.p_joint.view_mut((NX, NX), (4, 4)).copy_from(&p_d);
        self.x = x.clone();
        self.d = d.clone();
        (x, d)
    }
}

/// While the textbook recursion is still accurate, the square-root form gives the same
/// estimates; later the textbook form loses positive definiteness in the directions the
/// measurements cannot see (the invariant zeros) and ends in NaN, while ours stays finite.
#[test]
fn matches_a_textbook_gillijns_de_moor_filter_when_well_conditioned() {
    let (q, r) = (1e-10, 1e-4);
    let (sys, _) = car_system(HoldName::Zoh, q, r);
    let mut filter = SquareRootGdm::new(&sys, SVector::zeros(), 1e-4).unwrap();
    let mut p0 = DMatrix::zeros(NX + 4, NX + 4);
    p0.view_mut((0, 0), (NX, NX)).fill_with_identity();
    p0 *= 1e-4;
    let mut reference = TextbookGdm {
        sys: sys.clone(),
        x: DVector::zeros(NX),
        d: DVector::zeros(4),
        p_joint: p0,
    };
    let d = inputs(2000, 2);
    let mut noise = rng(3);
    let mut x = SVector::<f64, NX>::zeros();
    let mut worst: f64 = 0.0;
    for (k, dk) in d.iter().enumerate() {
        let mut y = &sys.c * DVector::from_column_slice(x.as_slice())
            + &sys.h * DVector::from_column_slice(dk.as_slice());
        for v in y.iter_mut() {
            *v += r.sqrt() * normal(&mut noise);
        }
        let ours = filter.step(&y);
        let (x_ref, d_ref) = reference.step(&y, k == 0);
        let dx = (DVector::from_column_slice(ours.x.as_slice()) - &x_ref).amax()
            / x_ref.amax().max(1e-6);
        let dd = (DVector::from_column_slice(ours.d.as_slice()) - &d_ref).amax()
            / d_ref.amax().max(1e-6);
        if k < 100 {
            worst = worst.max(dx).max(dd);
        }
        assert!(
            ours.x.iter().chain(ours.d.iter()).all(|v| v.is_finite()),
            "ours stays finite at step {k}"
        );
        if k == d.len() - 1 {
            assert!(
                !(x_ref.iter().all(|v| v.is_finite()) && dx < 1e-3),
                "the textbook form was expected to break down"
            );
        }
        x = sys.a * x + sys.g * dk;
        for i in 0..NX {
            x[i] += q.sqrt() * normal(&mut noise);
        }
    }
    // The textbook form's explicit inverse of R̃ (condition ≈ 1e6 here) costs it ~1e-10 per
    // step; over 100 steps 1e-7 is its accuracy, not ours.
    assert!(
        worst < 1e-7,
        "largest relative difference from the textbook recursion: {worst:e}"
    );
}

#[test]
fn one_step_by_hand() {
    // A = 0.5·I, G = [I4; 0], y_i = x_i + d_i (i < 4), y_4 = x_0; P0 = I, R = I, Q = 0.01·I.
    let mut g = SMatrix::<f64, NX, 4>::zeros();
    let mut c = DMatrix::<f64>::zeros(5, NX);
    let mut h = DMatrix::<f64>::zeros(5, 4);
    for i in 0..4 {
        g[(i, i)] = 1.0;
        c[(i, i)] = 1.0;
        h[(i, i)] = 1.0;
    }
    c[(4, 0)] = 1.0;
    let sys = UnknownInputSystem {
        a: SMatrix::identity() * 0.5,
        g,
        c,
        h,
        q: SVector::repeat(0.01),
        r: DVector::repeat(5, 1.0),
    };
    let mut f = SquareRootGdm::new(&sys, SVector::zeros(), 1.0).unwrap();
    let step = f.step(&DVector::from_vec(vec![1.0, 2.0, 3.0, 4.0, 0.8]));
    // By hand: y_4 updates x_0 with gain 1/2 → x̂_0 = 0.4, P_00 = 1/2; d̂_0 = y_0 − x̂_0 = 0.6 with
    // variance 1/2 + 1; d̂_i = y_i (x_i unmeasured, prior 0) with variance 1 + 1.
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    assert!(close(step.x[0], 0.4) && step.x.rows(1, 13).amax() < 1e-12);
    assert!(close(step.p_x[(0, 0)], 0.5) && close(step.p_x[(1, 1)], 1.0));
    assert!(close(step.d[0], 0.6) && close(step.d[1], 2.0) && close(step.d[3], 4.0));
    assert!(close(step.p_d[(0, 0)], 1.5) && close(step.p_d[(2, 2)], 2.0));
    // Next prior: x⁻_0 = 0.5·0.4 + 0.6 = 0.8, x⁻_i = d̂_i; P⁻_00 = var(0.5 e_x0 − e_x0 − v_0) + Q
    // = 0.25·0.5 + 1 + 0.01 = 1.135; P⁻_11 = 0.25 + 1 + 0.01; other states 0.25 + 0.01.
    assert!(
        close(f.x[0], 0.8)
            && close(f.x[1], 2.0)
            && close(f.x[3], 4.0)
            && f.x.rows(4, 10).amax() < 1e-12
    );
    let p = f.s * f.s.transpose();
    assert!(
        close(p[(0, 0)], 1.135) && close(p[(1, 1)], 1.26) && close(p[(7, 7)], 0.26),
        "{}",
        p.diagonal()
    );
}

/// NEES averaged over an ensemble of independent runs (a time average would not do: the
/// directions the measurements cannot see are random walks, not ergodic).
#[test]
fn normalised_estimation_errors_average_to_their_dimensions() {
    let (q, r) = (1e-9, 1e-5);
    let (sys, _) = car_system(HoldName::Zoh, q, r);
    let mut noise = rng(9);
    let (runs, steps, skip) = (120, 300, 100);
    let (mut nees_x, mut nees_d, mut count) = (0.0, 0.0, 0);
    for run in 0..runs {
        let p0: f64 = 1e-6;
        let mut x = SVector::<f64, NX>::zeros();
        let mut x0 = SVector::<f64, NX>::zeros();
        for i in 0..NX {
            x[i] = 1e-3 * normal(&mut noise);
            x0[i] = x[i] + p0.sqrt() * normal(&mut noise);
        }
        let mut filter = SquareRootGdm::new(&sys, x0, p0).unwrap();
        for (k, dk) in inputs(steps, 100 + run).iter().enumerate() {
            let mut y = &sys.c * DVector::from_column_slice(x.as_slice())
                + &sys.h * DVector::from_column_slice(dk.as_slice());
            for v in y.iter_mut() {
                *v += r.sqrt() * normal(&mut noise);
            }
            let est = filter.step(&y);
            if k >= skip {
                let (ex, ed) = (x - est.x, dk - est.d);
                nees_x += (ex.transpose() * est.p_x.try_inverse().unwrap() * ex)[0];
                nees_d += (ed.transpose() * est.p_d.try_inverse().unwrap() * ed)[0];
                count += 1;
            }
            x = sys.a * x + sys.g * dk;
            for i in 0..NX {
                x[i] += q.sqrt() * normal(&mut noise);
            }
        }
    }
    let (mx, md) = (nees_x / count as f64, nees_d / count as f64);
    // 120 independent runs: the run-mean of a χ²₁₄ (χ²₄) has a relative σ of about
    // sqrt(2/14/120) ≈ 3.5 % (sqrt(2/4/120) ≈ 6.5 %); ±15 % is over 2σ for both.
    assert!(
        (mx / 14.0 - 1.0).abs() < 0.15,
        "state NEES {mx} (expected 14)"
    );
    assert!(
        (md / 4.0 - 1.0).abs() < 0.15,
        "input NEES {md} (expected 4)"
    );
}

fn linear_run(noise: &str) -> roadsense::io::Table {
    linear_run_of_seed(noise, 21)
}

/// A 60 km/h run of the linear plant on a class C road of `seed`.
fn linear_run_of_seed(noise: &str, seed: u64) -> roadsense::io::Table {
    let config: SimConfig = serde_json::from_str(&format!(
        "{{\"speed_kmh\": 60, \"plant\": \"linear\", \"seed\": {seed}, \"noise\": \"{noise}\"}}"
    ))
    .unwrap();
    config.validate("test").unwrap();
    let road = sim::road_for(&config, None).unwrap();
    sim::simulate(&config, &road).unwrap()
}

/// Force and band-limited road errors (worst wheel) of DKF-UI on a run, t ≥ 1 s.
fn errors(run: &roadsense::io::Table, config: DkfUiConfig) -> (f64, f64) {
    let mut f = DkfUi {
        config,
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    let est = f.estimate(run, "test run").unwrap();
    let t = run.get("t_s").unwrap();
    let (mut force, mut road) = (0.0f64, 0.0f64);
    for w in Wheel::ALL {
        let fz = run.get(&wheel_column("fz", w, "n")).unwrap();
        assert!(
            est.fz_n[w]
                .iter()
                .chain(&est.road_m[w])
                .all(|v| v.is_finite()),
            "NaN in the estimates"
        );
        force = force.max(metrics::mrmse(t, fz, &est.fz_n[w], 1.0));
        let truth = metrics::highpass_zero_phase(
            run.get(&wheel_column("road", w, "m")).unwrap(),
            0.5,
            1000.0,
        );
        let band = metrics::highpass_zero_phase(&est.road_m[w], 0.5, 1000.0);
        road = road.max(metrics::mrmse(t, &truth, &band, 1.0));
    }
    (force, road)
}

#[test]
fn the_paper_tuning_runs_a_full_run_without_nan_and_the_linear_car_is_reconstructed() {
    let run = linear_run("none");
    // Ideal sensors (the run's true signals): only the discretisation differs from the plant.
    let ideal: Vec<String> = roadsense::estimators::dkf_ui::paper_measurements()
        .iter()
        .map(|m| m.trim_start_matches("meas_").to_string())
        .collect();
    let paper = DkfUiConfig {
        x0: InitialState::FromRun,
        measurements: ideal,
        ..DkfUiConfig::default()
    };
    // Table 4 tuning (R = 1e-28·I) on a 9 s run.
    let (f_zoh, r_zoh) = errors(&run, paper.clone());
    let (f_foh, r_foh) = errors(
        &run,
        DkfUiConfig {
            hold: HoldName::Foh,
            ..paper.clone()
        },
    );
    // The IMU chain's roll/pitch accelerations are low-pass-filtered derivatives: a model error.
    let (f_imu, r_imu) = errors(
        &run,
        DkfUiConfig {
            x0: InitialState::FromRun,
            ..DkfUiConfig::default()
        },
    );
    eprintln!(
        "linear plant, no noise: ideal ZOH {f_zoh:.1} N / {:.2} mm, ideal FOH {f_foh:.3} N / {:.4} mm, IMU ZOH {f_imu:.1} N / {:.2} mm",
        r_zoh * 1e3,
        r_foh * 1e3,
        r_imu * 1e3
    );
    // Measured (seed 21): ideal ZOH 158 N / 6.6 mm, ideal FOH 17.9 N / 0.11 mm, IMU chain with
    // ZOH 199 N / 30.7 mm. ZOH holds the road at the step's first sample while the plant's road
    // moves within the step; FOH moves it linearly, as the plant's road did until 2026-12-24
    // (5.9 N then, the road linear between its 5 cm samples); the plant's road is now a cubic
    // between them (`road::catmull_rom`), which FOH follows to second order within a step.
    assert!(f_zoh < 250.0 && r_zoh < 10e-3, "ZOH: {f_zoh} N, {r_zoh} m");
    assert!(f_foh < 30.0 && r_foh < 0.3e-3, "FOH: {f_foh} N, {r_foh} m");
    assert!(
        f_foh < f_zoh / 5.0 && r_foh < r_zoh / 5.0,
        "FOH beats ZOH by far (9× and 59× measured)"
    );
    // The IMU chain (the filtered derivatives of the gyros, the integrated vertical speed)
    // is a model error the ideal sensors do not have: with the same hold it can only be worse.
    assert!(
        f_imu > f_zoh && r_imu > r_zoh,
        "IMU chain {f_imu} N / {r_imu} m against ideal ZOH {f_zoh} N / {r_zoh} m"
    );
    // With x0 = 0 the filter still runs; the printed force formula adds the suspension force.
    let (f_printed, _) = errors(
        &run,
        DkfUiConfig {
            force_formula: ForceFormula::PaperPrinted,
            ..DkfUiConfig::default()
        },
    );
    assert!(f_printed.is_finite() && f_printed > f_zoh);
}

#[test]
fn a_measurement_set_without_wheel_accelerometers_is_refused() {
    let run = linear_run("none");
    let config = DkfUiConfig {
        measurements: [
            "meas_zs_m",
            "meas_zs_ddot_mps2",
            "meas_roll_acc_dps2",
            "meas_pitch_acc_dps2",
            "meas_zs_dot_mps",
        ]
        .map(String::from)
        .to_vec(),
        ..DkfUiConfig::default()
    };
    let mut f = DkfUi {
        config,
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    let err = f.estimate(&run, "run.csv").unwrap_err().to_string();
    assert!(err.contains("rank"), "{err}");
}

/// The runs these tests reconstruct come from the linear plant: its response superposes
/// (twice the road gives twice every force's change from the static load, to rounding),
/// which the nonlinear plant's tyres and dampers do not.
#[test]
fn the_runs_these_tests_use_are_of_the_linear_plant() {
    let response = |plant: PlantKind, scale: f64| {
        let mut config: SimConfig =
            serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 2.0, "seed": 21}"#).unwrap();
        config.plant = plant;
        config.validate("test").unwrap();
        let mut road = sim::road_for(&config, None).unwrap();
        for h in road.left_m.iter_mut().chain(road.right_m.iter_mut()) {
            *h *= scale;
        }
        let run = sim::simulate(&config, &road).unwrap();
        let fz = run
            .get(&wheel_column("fz", Wheel::Lf, "n"))
            .unwrap()
            .to_vec();
        fz.iter().map(|f| f - fz[0]).collect::<Vec<f64>>()
    };
    let departure = |plant: PlantKind| {
        let (one, two) = (response(plant, 1.0), response(plant, 2.0));
        let peak = one.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        one.iter()
            .zip(&two)
            .fold(0.0f64, |m, (a, b)| m.max((2.0 * a - b).abs()))
            / peak
    };
    let linear = departure(PlantKind::Linear);
    assert!(linear < 1e-9, "linear plant: {linear:e} of the peak");
    assert_eq!(
        serde_json::from_str::<SimConfig>(
            r#"{"speed_kmh": 60, "plant": "linear", "seed": 21, "noise": "none"}"#
        )
        .unwrap()
        .plant,
        PlantKind::Linear,
        "linear_run's config selects the linear plant"
    );
    let nonlinear = departure(PlantKind::Nonlinear);
    assert!(
        nonlinear > 1e-3,
        "nonlinear plant: {nonlinear:e} of the peak"
    );
}

/// An r_si near the float range is refused by field (it panicked in the filter's set-up).
#[test]
fn an_extreme_measurement_noise_is_refused_by_field() {
    let config = DkfUiConfig {
        r_si: NoiseSpec::Scalar(1e300),
        ..DkfUiConfig::default()
    };
    let err = config.validate("x.json").unwrap_err().to_string();
    assert!(err.contains("x.json") && err.contains("r_si"), "{err}");
}

/// The sprung-mass estimate of `vehicle` × `scale` driven by the linear plant (no prior, so
/// nothing pulls it to the nominal mass): its value at the end of a 9 s run.
fn estimated_mass(scale: f64) -> (f64, f64) {
    let (m, truth) = mass_track(scale, false, true);
    (*m.last().unwrap(), truth)
}

/// The sprung-mass estimate after each sample of a linear-plant run (see [`estimated_mass`]),
/// the balance's damping linear or as a damper law with equal bump and rebound rates, the
/// filters' start-up transients fitted beside the mass or not.
fn mass_track(scale: f64, law: bool, initial_transients: bool) -> (Vec<f64>, f64) {
    mass_track_from(scale, law, initial_transients, 0)
}

/// [`mass_track`] on the run's signals from sample `start` on (a log that begins while the
/// car moves).
fn mass_track_from(
    scale: f64,
    law: bool,
    initial_transients: bool,
    start: usize,
) -> (Vec<f64>, f64) {
    use roadsense::estimators::payload::{HeaveBalance, HeaveSignals, Tracking, track_sprung_mass};
    use roadsense::sim::{self, PlantKind, SimConfig, VehicleSource};
    let mut sim = SimConfig::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/sim/c60.json"
    )))
    .unwrap();
    sim.plant = PlantKind::Linear;
    sim.seed = 77;
    let nominal = match &mut sim.vehicle {
        VehicleSource::Inline(p) => {
            let nominal = (**p).clone();
            p.sprung_mass_kg *= scale;
            nominal
        }
        VehicleSource::Path(_) => unreachable!("load resolves the vehicle"),
    };
    let road = sim::road_for(&sim, None).unwrap();
    let run = sim::simulate(&sim, &road).unwrap();
    let deg = std::f64::consts::PI / 180.0;
    let si = |name: &str, f: f64| -> Vec<f64> {
        run.get(name).unwrap()[start..]
            .iter()
            .map(|v| v * f)
            .collect()
    };
    let body = si("meas_zs_ddot_mps2", 1.0);
    let (roll, pitch) = (
        si("meas_roll_rate_dps", deg),
        si("meas_pitch_rate_dps", deg),
    );
    let wheels: Vec<Vec<f64>> = ["lf", "lr", "rf", "rr"]
        .iter()
        .map(|w| si(&format!("meas_zu_ddot_{w}_mps2"), 1.0))
        .collect();
    let car = HeaveBalance {
        stiffness_npm: [
            nominal.front.spring_stiffness_npm,
            nominal.rear.spring_stiffness_npm,
            nominal.front.spring_stiffness_npm,
            nominal.rear.spring_stiffness_npm,
        ],
        damping_nspm: [
            nominal.front.damping_nspm,
            nominal.rear.damping_nspm,
            nominal.front.damping_nspm,
            nominal.rear.damping_nspm,
        ],
        corner_x_m: [nominal.a1_m, -nominal.a2_m, nominal.a1_m, -nominal.a2_m],
        corner_y_m: [nominal.b1_m, nominal.b2_m, -nominal.b1_m, -nominal.b2_m],
        nominal_mass_kg: nominal.sprung_mass_kg,
        damper_law_nspm: law.then(|| {
            [&nominal.front, &nominal.rear, &nominal.front, &nominal.rear]
                .map(|a| [a.damping_nspm, a.damping_nspm])
        }),
    };
    let signals = HeaveSignals {
        body_acc: &body,
        roll_rate: &roll,
        pitch_rate: &pitch,
        wheel_acc: std::array::from_fn(|i| wheels[i].as_slice()),
        accel_mps2: None,
    };
    // No prior and no threshold: the balance alone.
    let tracking = Tracking {
        prior_s: 1e-9,
        initial_transients,
        threshold_kg: 0.0,
        ..Tracking::default()
    };
    let m = track_sprung_mass(&car, &signals, 1e-3, tracking);
    (m, nominal.sprung_mass_kg * scale)
}

#[test]
fn a_damper_law_with_equal_rates_is_the_linear_heave_balance() {
    // Independent reference: the linear form c·s·L²[δ̈] and the law's form HP[c·L[δ̈]] are the
    // same filter (bilinear transform: HP = 1 − ω·L), so the two estimates agree to rounding.
    let ((linear, _), (law, _)) = (mass_track(1.15, false, true), mass_track(1.15, true, true));
    for (k, (a, b)) in linear.iter().zip(&law).enumerate().step_by(11) {
        assert!((a - b).abs() < 1e-9 * a.abs(), "sample {k}: {a} vs {b}");
    }
}

#[test]
fn the_start_up_transients_fitted_beside_the_mass_take_out_a_moving_start() {
    // Independent reference: the linear plant obeys the heave balance exactly. A log that
    // begins while the car moves (here the run from 2 s on) starts the filters' integrals of
    // the travel from rest with the travel and its rate nonzero; what that adds to the force
    // side is `[s·Σ(kδ₀ + cδ̇₀) + Σkδ̇₀]/(s + ω)²` (the Laplace transform of the truncated
    // signals), in the span of the chain's two modes. Fitted beside the mass, the estimate is
    // the true mass once the modes are told apart; the ratio alone reads them as mass until
    // they decay (at writing: 0.04 % against 3.0 % from 0.2 to 1.5 s, 19 % at 0.05–0.1 s).
    // From rest (sample 0) both are exact.
    let start = 2000;
    let ((with, truth), (without, _)) = (
        mass_track_from(1.15, false, true, start),
        mass_track_from(1.15, false, false, start),
    );
    let error = |m: &[f64], from_s: f64, to_s: f64| {
        m[(from_s * 1e3) as usize..(to_s * 1e3) as usize]
            .iter()
            .map(|v| (v - truth).abs() / truth)
            .fold(0.0, f64::max)
    };
    let (early_with, early_without) = (error(&with, 0.2, 1.5), error(&without, 0.2, 1.5));
    assert!(
        early_with < 0.01,
        "with the transients: {:.2} % from 0.2 to 1.5 s",
        100.0 * early_with
    );
    assert!(
        early_with < 0.5 * early_without,
        "with {:.2} %, without {:.2} %",
        100.0 * early_with,
        100.0 * early_without
    );
}

#[test]
fn the_heave_balance_finds_the_sprung_mass_of_the_linear_car() {
    // The linear plant obeys m_s z̈_s = Σ k δ + c δ̇ exactly (CONVENTIONS.md: y positive to
    // the left, x forward), so the estimate must land on the true mass, not the nominal one.
    for scale in [0.85, 1.0, 1.15] {
        let (estimate, truth) = estimated_mass(scale);
        let error = (estimate - truth).abs() / truth;
        assert!(
            error < 0.02,
            "m_s × {scale}: estimate {estimate:.1} kg, truth {truth:.1} kg"
        );
    }
}

#[test]
fn the_default_filter_is_exact_on_the_linear_plant_and_reports_the_payload() {
    // The plant's own linearisation of a linear-plant run is the Table 2 car; FOH is exact
    // there up to the discretisation. Issue #20's goal in its own metric (Eq. 34 from the
    // evaluation's settle time, the road band-limited as `eval` reports it, mean over road
    // seeds, every wheel): ≤ 5 N, ≤ 0.05 mm. The warp prior is a regulariser for a plant the
    // model does not match, so the filter leaves it out on a run of the linear plant (with
    // it: 21 N / 0.62 mm at writing). Without it the warp is a double integrator the sensors
    // cannot see, the steady-state covariance spans 17 orders of magnitude, and the
    // doubling's rounding gave gains that drove the warp off: 1386 N on seed 38 and 332 N on
    // seed 42 at writing, before the Riccati residual was checked (`RICCATI_RESIDUAL`; now
    // 2.6 N and 0.4 N). What is left is the discretisation's error integrated by the unseen
    // warp: a ramp of ≈ 2 N/s on some seeds.
    let config = DkfUiConfig::strongest();
    assert!(config.warp_prior_m.is_some(), "the default has the prior");
    let mut f = DkfUi {
        config: config.clone(),
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: true,
    };
    let settle = metrics::DEFAULT_SETTLE_S;
    let seeds = 36..=42;
    let (mut force, mut road) = (PerWheel::splat(0.0), PerWheel::splat(0.0));
    for seed in seeds.clone() {
        let run = linear_run_of_seed("none", seed);
        let est = f.estimate(&run, "test run").unwrap();
        let t = run.get("t_s").unwrap();
        let band = |v: &[f64]| metrics::highpass_zero_phase(v, 0.5, 1000.0);
        for w in Wheel::ALL {
            let truth = run.get(&wheel_column("fz", w, "n")).unwrap();
            force[w] +=
                metrics::mrmse(t, truth, &est.fz_n[w], settle) / seeds.clone().count() as f64;
            let truth = band(run.get(&wheel_column("road", w, "m")).unwrap());
            road[w] += metrics::mrmse(t, &truth, &band(&est.road_m[w]), settle)
                / seeds.clone().count() as f64;
        }
    }
    for w in Wheel::ALL {
        assert!(
            force[w] <= 5.0 && road[w] <= 0.05e-3,
            "{w:?}: {:.2} N, {:.4} mm over seeds {seeds:?}",
            force[w],
            road[w] * 1e3
        );
    }
    let run = linear_run("none");
    // The payload option reports its estimate in CONVENTIONS.md's columns, one per sample.
    f.config.estimate_payload = true;
    let est = f.estimate(&run, "test run").unwrap();
    let names: Vec<&str> = est.extra.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "est_static_fz_lf_n",
            "est_static_fz_lr_n",
            "est_static_fz_rf_n",
            "est_static_fz_rr_n",
            "est_sprung_mass_kg"
        ]
    );
    let mass = &est.extra[4].1;
    assert_eq!(mass.len(), run.rows());
    // The nominal car: the estimate stays within 2 % of its 1370 kg.
    assert!(
        (mass[mass.len() - 1] / 1370.0 - 1.0).abs() < 0.02,
        "{}",
        mass[mass.len() - 1]
    );
}

/// A 9 s run of the nonlinear plant at 60 km/h on a class C road of `seed`.
fn nonlinear_run(seed: u64) -> roadsense::io::Table {
    let config: SimConfig = serde_json::from_str(&format!(
        r#"{{"speed_kmh": 60, "plant": "nonlinear", "seed": {seed}, "duration_s": 9}}"#
    ))
    .unwrap();
    config.validate("test").unwrap();
    let road = sim::road_for(&config, None).unwrap();
    sim::simulate(&config, &road).unwrap()
}

/// The default DKF-UI with `change` made to its config, on `run`.
fn default_dkf_ui(
    run: &roadsense::io::Table,
    change: impl FnOnce(&mut DkfUiConfig),
) -> roadsense::estimators::Estimates {
    let mut config = DkfUiConfig::strongest();
    change(&mut config);
    let mut f = DkfUi {
        config,
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    f.estimate(run, "test run").unwrap()
}

#[test]
fn the_wheelbase_preview_recovers_the_force_warp_the_zero_prior_loses() {
    // Reference: the nonlinear plant's own tyre forces. Their warp component
    // (fz_lf − fz_lr − fz_rf + fz_rr)/4 is invisible to body sensors below ≈ 1 Hz
    // (CONVENTIONS.md); a zero prior on the wheels' warp loses it, the preview from the
    // front wheels' road (src/estimators/warp_preview.rs) brings most of it back.
    let run = nonlinear_run(31);
    let warp = |fz: &dyn Fn(Wheel) -> Vec<f64>| -> Vec<f64> {
        let [lf, lr, rf, rr] = Wheel::ALL.map(fz);
        (0..lf.len())
            .map(|k| (lf[k] - lr[k] - rf[k] + rr[k]) / 4.0)
            .collect()
    };
    let truth = warp(&|w| run.get(&wheel_column("fz", w, "n")).unwrap().to_vec());
    let warp_error = |preview: bool| {
        let est = default_dkf_ui(&run, |c| c.warp_preview = preview);
        let e = warp(&|w| est.fz_n[w].clone());
        let from = 1000;
        (e[from..]
            .iter()
            .zip(&truth[from..])
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / (e.len() - from) as f64)
            .sqrt()
    };
    let rms = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    let (with, without) = (warp_error(true), warp_error(false));
    // Measured at writing: 126 N of the true warp's 380 N RMS lost without, 54 N with.
    assert!(
        without > 0.2 * rms(&truth),
        "zero prior: warp error {without:.0} N of {:.0} N",
        rms(&truth)
    );
    assert!(
        with < 0.6 * without,
        "preview {with:.0} N, zero prior {without:.0} N"
    );
}

#[test]
fn the_dampers_own_law_lowers_the_force_error_without_biasing_it() {
    // Reference: the nonlinear plant's tyre forces (its dampers: bump 2100, rebound
    // 3900 N·s/m; the linear model's effective rate 3000). The law at the estimated travel
    // rate carries the asymmetry; its rectified mean, which the plant balances by settling on
    // its springs, would bias the force by ≈ −110 N without the high-pass and the heave
    // projection.
    let run = nonlinear_run(32);
    let from = 1000;
    let estimate = |hz: Option<f64>| default_dkf_ui(&run, |c| c.asymmetric_dampers_hz = hz);
    let stats = |est: &roadsense::estimators::Estimates| {
        let (mut rms, mut mean) = (0.0f64, 0.0f64);
        for w in Wheel::ALL {
            let truth = run.get(&wheel_column("fz", w, "n")).unwrap();
            let e: Vec<f64> = est.fz_n[w][from..]
                .iter()
                .zip(&truth[from..])
                .map(|(a, b)| a - b)
                .collect();
            let n = e.len() as f64;
            rms = rms.max((e.iter().map(|v| v * v).sum::<f64>() / n).sqrt());
            mean = mean.max((e.iter().sum::<f64>() / n).abs());
        }
        (rms, mean)
    };
    let (plain, with_law) = (estimate(None), estimate(Some(1.0)));
    // Measured at writing: 83 N with the effective rate, 42 N with the law, mean 0.7 N.
    let ((effective, _), (law, bias)) = (stats(&plain), stats(&with_law));
    assert!(
        law < 0.7 * effective,
        "worst-wheel RMS: the law {law:.0} N, the effective rate {effective:.0} N"
    );
    assert!(bias < 15.0, "mean force error {bias:.1} N");
    // The body's heave balance is measured: the law moves force between the wheels and
    // leaves the four wheels' sum as it was, sample by sample.
    for k in (0..run.rows()).step_by(7) {
        let sum = |e: &roadsense::estimators::Estimates| -> f64 {
            Wheel::ALL.iter().map(|w| e.fz_n[*w][k]).sum()
        };
        assert!(
            (sum(&with_law) - sum(&plain)).abs() < 1e-6 * sum(&plain),
            "sample {k}: {} vs {}",
            sum(&with_law),
            sum(&plain)
        );
    }
    // The option is refused where it has no meaning, by field.
    let bad = DkfUiConfig {
        force_formula: roadsense::estimators::dkf_ui::ForceFormula::Consistent,
        ..DkfUiConfig::strongest()
    };
    let e = bad.validate("x.json").unwrap_err().to_string();
    assert!(
        e.contains("asymmetric_dampers_hz") && e.contains("wheel-balance"),
        "{e}"
    );
}

#[test]
fn the_second_order_road_rate_lowers_the_force_error() {
    // Reference: the nonlinear plant's tyre forces. Its road is C¹ between the 5 cm samples
    // (Catmull-Rom), so within a 1 ms step the road's rate is not the constant FOH assumes,
    // and the accelerometers see the tyres' damping of the rate at the sample. The
    // first-order backward difference is that rate half a step back; the second-order one
    // is the rate at the sample to O(T²).
    let run = nonlinear_run(33);
    let from = 1000;
    let worst = |order: u8| {
        let est = default_dkf_ui(&run, |c| c.road_rate_order = order);
        Wheel::ALL
            .iter()
            .map(|&w| {
                let truth = run.get(&wheel_column("fz", w, "n")).unwrap();
                let n = (truth.len() - from) as f64;
                (est.fz_n[w][from..]
                    .iter()
                    .zip(&truth[from..])
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
                    / n)
                    .sqrt()
            })
            .fold(0.0, f64::max)
    };
    let (first, second) = (worst(1), worst(2));
    // Measured at writing: 31.4 N first order, 21.6 N second order (seed 33, from 1 s on).
    assert!(
        second < 0.9 * first,
        "worst-wheel RMS: second order {second:.1} N, first order {first:.1} N"
    );
    // Orders other than 1 and 2 are refused by field.
    let bad = DkfUiConfig {
        road_rate_order: 3,
        ..DkfUiConfig::strongest()
    };
    let e = bad.validate("x.json").unwrap_err().to_string();
    assert!(e.contains("x.json") && e.contains("road_rate_order"), "{e}");
}

#[test]
fn a_logged_run_without_truth_needs_the_log_preset_and_runs_with_it() {
    // A test car's log has the measurements and no truth: the default's "x0": "from-run"
    // refuses it by name and points to configs/dkfui/log.json, which runs on it.
    let run = nonlinear_run(33);
    let mut log = roadsense::io::Table::new();
    for name in run.names() {
        if name == "t_s" || name.starts_with("meas_") {
            log.push(name.clone(), run.get(name).unwrap().to_vec());
        }
    }
    let mut f = DkfUi {
        config: DkfUiConfig::strongest(),
        vehicle: VehicleParams::paper_sedan(),
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    let e = f.estimate(&log, "log.csv").unwrap_err().to_string();
    assert!(
        e.contains("log.csv") && e.contains("zs_m") && e.contains("configs/dkfui/log.json"),
        "{e}"
    );
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/dkfui/log.json");
    let (config, vehicle) = DkfUiConfig::load(&path).unwrap();
    let mut f = DkfUi {
        config,
        vehicle,
        noise: NoiseCase::None,
        plant_is_linear: false,
    };
    let est = f.estimate(&log, "log.csv").unwrap();
    for w in Wheel::ALL {
        assert_eq!(est.fz_n[w].len(), log.rows());
        assert!(est.fz_n[w].iter().all(|v| v.is_finite()));
    }
}

/// The payload's second threshold (`payload_sag_threshold_kg`) takes the sag of
/// `garrote(m̂)` instead of `m̂` off the measured body height. A constant offset of the
/// measured body height, with every acceleration unchanged, is explained by the filter as a
/// heave of the whole car, road included (the suspension's and tyres' deflections unchanged):
/// so on a run with a +15 % payload the roads with the threshold sit below those without it
/// by the static sag of the mass the threshold withholds, `(m̂ − garrote(m̂)) · sag/kg`, the
/// same on every wheel. The sensors cannot see a roll or pitch offset of body and road
/// together (`SquareRootGdm::riccati_solution`), so what is checked is the heave of the
/// shift, its lever-rule mean over the axles `(a2·front + a1·rear)/l` (the second-order road
/// rate's start-up transient leaves a 1.4 mm pitch offset here, the first-order one none).
/// The sag per kg from the car's statics (springs and tyres in series, the weight shared
/// between the axles by the lever rule), not from the filter's matrices.
#[test]
fn the_payload_sag_threshold_lowers_the_road_by_the_sag_it_withholds() {
    use roadsense::sim::VehicleSource;
    let mut sim = SimConfig::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/sim/c60.json"
    )))
    .unwrap();
    sim.plant = PlantKind::Linear;
    sim.seed = 78;
    if let VehicleSource::Inline(p) = &mut sim.vehicle {
        p.sprung_mass_kg *= 1.15;
    }
    let run = sim::simulate(&sim, &sim::road_for(&sim, None).unwrap()).unwrap();
    let vehicle = VehicleParams::paper_sedan();
    let estimate = |threshold: Option<f64>| {
        let mut config = DkfUiConfig::strongest();
        config.estimate_payload = true;
        config.payload_sag_threshold_kg = threshold;
        config.validate("test config").unwrap();
        let mut f = DkfUi {
            config,
            vehicle: vehicle.clone(),
            noise: NoiseCase::None,
            plant_is_linear: false,
        };
        f.estimate(&run, "test run").unwrap()
    };
    let (without, with) = (estimate(None), estimate(Some(100.0)));
    let mass = &without
        .extra
        .iter()
        .find(|(n, _)| n == "est_sprung_mass_kg")
        .unwrap()
        .1;
    let m0 = vehicle.sprung_mass_kg;
    let (a1, a2, l, g) = (
        vehicle.a1_m,
        vehicle.a2_m,
        vehicle.wheelbase_m(),
        vehicle.gravity_mps2,
    );
    let series = |k: f64, kt: f64| k * kt / (k + kt);
    let front = (a2 / l) * g
        / (2.0
            * series(
                vehicle.front.spring_stiffness_npm,
                vehicle.front.tire_stiffness_npm,
            ));
    let rear = (a1 / l) * g
        / (2.0
            * series(
                vehicle.rear.spring_stiffness_npm,
                vehicle.rear.tire_stiffness_npm,
            ));
    let sag_per_kg = (a2 * front + a1 * rear) / l;
    // The last 2 s: the mass estimate has converged and the filter's heave with it.
    let late = run.rows() - 2000..run.rows();
    let mean = |v: &[f64]| v[late.clone()].iter().sum::<f64>() / late.len() as f64;
    let withheld: Vec<f64> = mass
        .iter()
        .map(|&m| {
            // The non-negative garrote of threshold τ withholds all of a departure d within
            // τ and τ²/d beyond it (d − d(1 − τ²/d²)).
            let d = m - m0;
            if d.abs() <= 100.0 {
                d
            } else {
                100.0 * 100.0 / d
            }
        })
        .collect();
    let want = -mean(&withheld) * sag_per_kg;
    assert!(
        mean(mass) > m0 + 150.0,
        "the payload is seen: {} kg",
        mean(mass)
    );
    let shift = |w: Wheel| {
        let s: Vec<f64> = with.road_m[w]
            .iter()
            .zip(&without.road_m[w])
            .map(|(a, b)| a - b)
            .collect();
        mean(&s)
    };
    let front = (shift(Wheel::Lf) + shift(Wheel::Rf)) / 2.0;
    let rear = (shift(Wheel::Lr) + shift(Wheel::Rr)) / 2.0;
    let got = (a2 * front + a1 * rear) / l;
    assert!(
        (got / want - 1.0).abs() < 1e-3,
        "the road's heave moved {:.3} mm (front {:.3}, rear {:.3}), the withheld sag is {:.3} mm",
        got * 1e3,
        front * 1e3,
        rear * 1e3,
        want * 1e3
    );
    // The forces keep the estimate itself: the static load moves with m̂, not with its sag.
    let force_shift = Wheel::ALL
        .iter()
        .map(|&w| (mean(&with.fz_n[w]) - mean(&without.fz_n[w])).abs())
        .fold(0.0, f64::max);
    assert!(force_shift < 5.0, "forces moved {force_shift:.2} N");
}
