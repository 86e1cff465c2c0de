//! The nonlinear plant (the ground truth) checked against physics.

use roadsense::io::Table;
use roadsense::road::{RoadConfig, RoadProfile};
use roadsense::sim::{self, PlantKind, SimConfig, SpeedPoint, VehicleSource};
use roadsense::vehicle::VehicleParams;
use roadsense::vehicle::params::NonlinearParams;

fn config(
    vehicle: VehicleParams,
    plant: PlantKind,
    duration_s: f64,
    speed: Vec<(f64, f64)>,
) -> SimConfig {
    let mut c: SimConfig = serde_json::from_str("{\"speed_kmh\": 60}").unwrap();
    c.duration_s = duration_s;
    c.plant = plant;
    c.vehicle = VehicleSource::Inline(Box::new(vehicle));
    if speed.len() > 1 || speed[0].0 != 0.0 {
        c.speed_kmh = None;
        c.speed_profile = Some(
            speed
                .into_iter()
                .map(|(t_s, speed_kmh)| SpeedPoint { t_s, speed_kmh })
                .collect(),
        );
    } else {
        c.speed_kmh = Some(speed[0].1);
    }
    c.validate("test").unwrap();
    c
}

fn flat(length_m: f64) -> RoadProfile {
    let n = (length_m / 0.05) as usize + 1;
    RoadProfile {
        x0_m: 0.0,
        dx_m: 0.05,
        left_m: vec![0.0; n],
        right_m: vec![0.0; n],
    }
}

fn col<'a>(t: &'a Table, name: &str) -> &'a [f64] {
    t.get(name).unwrap()
}

fn linear_preset() -> VehicleParams {
    let mut p = VehicleParams::paper_sedan();
    let tire = p.nonlinear.as_ref().unwrap().tire_file.clone();
    p.nonlinear = Some(NonlinearParams::linear_preset(tire));
    p
}

#[test]
fn the_linear_preset_reproduces_the_linear_model() {
    let road = RoadConfig::default().synthesize(200.0, 3).unwrap();
    let lin = sim::simulate(
        &config(linear_preset(), PlantKind::Linear, 9.0, vec![(0.0, 60.0)]),
        &road,
    )
    .unwrap();
    let non = sim::simulate(
        &config(
            linear_preset(),
            PlantKind::Nonlinear,
            9.0,
            vec![(0.0, 60.0)],
        ),
        &road,
    )
    .unwrap();
    assert_eq!(lin.names(), non.names());
    for name in lin.names() {
        let (a, b) = (col(&lin, name), col(&non, name));
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "{name}: max difference {worst}");
    }
}

#[test]
fn a_settled_car_on_a_flat_road_carries_its_weight() {
    // Longitudinal dynamics off: pure statics.
    let mut p = VehicleParams::paper_sedan();
    p.nonlinear.as_mut().unwrap().longitudinal = None;
    let t = sim::simulate(
        &config(p.clone(), PlantKind::Nonlinear, 1.0, vec![(0.0, 60.0)]),
        &flat(30.0),
    )
    .unwrap();
    let static_fz = p.static_tire_force_n();
    for (i, w) in ["lf", "lr", "rf", "rr"].iter().enumerate() {
        let fz = col(&t, &format!("fz_{w}_n"));
        assert!(
            fz.iter().all(|f| (f - static_fz.0[i]).abs() < 1e-6),
            "{w} at rest"
        );
    }
    assert!(col(&t, "zs_m").iter().all(|z| z.abs() < 1e-9));
    // A heavier car (+15 % sprung mass, springs designed for the nominal one) sits lower and
    // its tyres carry the new weight: the equilibrium is computed, not assumed.
    let mut heavy = p.clone();
    heavy.sprung_mass_kg *= 1.15;
    heavy.nonlinear.as_mut().unwrap().design_sprung_mass_kg = Some(p.sprung_mass_kg);
    let t = sim::simulate(
        &config(heavy.clone(), PlantKind::Nonlinear, 1.0, vec![(0.0, 60.0)]),
        &flat(30.0),
    )
    .unwrap();
    let total: f64 = ["lf", "lr", "rf", "rr"]
        .iter()
        .map(|w| col(&t, &format!("fz_{w}_n"))[500])
        .sum();
    assert!(
        (total - heavy.total_mass_kg() * 9.81).abs() < 1e-6,
        "total {total}"
    );
    // Linear springs in series with the tyres (k = ks·kt/(ks+kt) per corner): each corner
    // sinks by its share of the extra weight over k (lever rule), and the centre of gravity
    // by the lever-weighted mean of front and rear: zs = −(a2·d_f + a1·d_r)/L.
    let k = 30_000.0 * 240_000.0 / 270_000.0;
    let extra = 0.15 * 1370.0 * 9.81;
    let (d_f, d_r) = (extra * 1.67 / 2.78 / 2.0 / k, extra * 1.11 / 2.78 / 2.0 / k);
    let drop = (1.67 * d_f + 1.11 * d_r) / 2.78;
    assert!(
        (col(&t, "zs_m")[500] + drop).abs() < 1e-6,
        "zs {} vs −{drop}",
        col(&t, "zs_m")[500]
    );
}

#[test]
fn left_right_symmetric_road_gives_a_symmetric_response() {
    let road = RoadConfig::default().synthesize(200.0, 8).unwrap();
    let same = RoadProfile {
        right_m: road.left_m.clone(),
        ..road
    };
    let t = sim::simulate(
        &config(
            VehicleParams::paper_sedan(),
            PlantKind::Nonlinear,
            9.0,
            vec![(0.0, 60.0)],
        ),
        &same,
    )
    .unwrap();
    assert!(col(&t, "roll_rad").iter().all(|r| r.abs() < 1e-12));
    for (l, r) in [("lf", "rf"), ("lr", "rr")] {
        let (a, b) = (col(&t, &format!("fz_{l}_n")), col(&t, &format!("fz_{r}_n")));
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6));
    }
}

#[test]
fn a_large_bump_lifts_a_wheel_off_and_it_lands_again() {
    // A 12 cm, 1 m long ridge under the left track at 60 km/h.
    let mut road = flat(200.0);
    for (i, z) in road.left_m.iter_mut().enumerate() {
        let x = i as f64 * 0.05;
        if (20.0..21.0).contains(&x) {
            *z = 0.06 * (1.0 - (std::f64::consts::TAU * (x - 20.0)).cos());
        }
    }
    let t = sim::simulate(
        &config(
            VehicleParams::paper_sedan(),
            PlantKind::Nonlinear,
            3.0,
            vec![(0.0, 60.0)],
        ),
        &road,
    )
    .unwrap();
    let fz = col(&t, "fz_lf_n");
    assert!(fz.iter().all(|f| *f >= 0.0), "fz never negative");
    let airborne = fz.iter().filter(|f| **f == 0.0).count();
    assert!(
        airborne > 5,
        "the wheel leaves the road ({airborne} samples at fz = 0)"
    );
    assert!(fz[2900] > 1000.0, "and lands again");
    // The linear model over the same bump would ask for negative (pulling) tyre force.
    let lin = sim::simulate(
        &config(
            VehicleParams::paper_sedan(),
            PlantKind::Linear,
            3.0,
            vec![(0.0, 60.0)],
        ),
        &road,
    )
    .unwrap();
    assert!(col(&lin, "fz_lf_n").iter().any(|f| *f < 0.0));
}

#[test]
fn the_speed_controller_tracks_60_70_60() {
    let profile = vec![
        (0.0, 60.0),
        (1.0, 60.0),
        (2.0, 70.0),
        (7.0, 70.0),
        (8.0, 60.0),
    ];
    let road = RoadConfig::default().synthesize(250.0, 1).unwrap();
    let t = sim::simulate(
        &config(
            VehicleParams::paper_sedan(),
            PlantKind::Nonlinear,
            9.0,
            profile.clone(),
        ),
        &road,
    )
    .unwrap();
    let schedule = sim::SpeedSchedule::new(
        &profile
            .iter()
            .map(|&(t_s, speed_kmh)| SpeedPoint { t_s, speed_kmh })
            .collect::<Vec<_>>(),
    );
    let v = col(&t, "v_mps");
    let worst = (0..v.len())
        .map(|k| (v[k] - schedule.speed_mps(k as f64 * 0.001)).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.15, "worst speed error {worst} m/s");
    assert!((v[9000] - 60.0 / 3.6).abs() < 0.02);
}

#[test]
fn steady_acceleration_transfers_m_a_h_over_l_to_the_rear() {
    // Flat road, constant 1.39 m/s² (40 → 80 km/h in 8 s).
    let p = VehicleParams::paper_sedan();
    let t = sim::simulate(
        &config(
            p.clone(),
            PlantKind::Nonlinear,
            7.0,
            vec![(0.0, 40.0), (1.0, 40.0), (9.0, 80.0)],
        ),
        &flat(300.0),
    )
    .unwrap();
    let h = p
        .nonlinear
        .as_ref()
        .unwrap()
        .longitudinal
        .as_ref()
        .unwrap()
        .cg_height_m;
    let static_fz = p.static_tire_force_n();
    let k = 6000; // 5 s into the ramp: transients have decayed
    let a = col(&t, "ax_mps2")[k];
    assert!((a - 40.0 / 3.6 / 8.0).abs() < 0.02, "a = {a}");
    let front = col(&t, "fz_lf_n")[k] + col(&t, "fz_rf_n")[k];
    let transfer = static_fz.0[0] + static_fz.0[2] - front;
    let expected = p.total_mass_kg() * a * h / p.wheelbase_m();
    assert!(
        (transfer / expected - 1.0).abs() < 0.02,
        "transfer {transfer} N vs m·a·h/L {expected} N"
    );
    // Squat: the nose rises (pitch negative) under acceleration.
    assert!(col(&t, "pitch_rad")[k] < 0.0);
}

#[test]
fn without_damping_the_energy_of_free_vibration_is_conserved() {
    // A small bump, then a flat road; no dampers, no tyre damping, no longitudinal
    // dynamics (no drive losses), no bump stops: springs, ARBs and masses only.
    let mut p = VehicleParams::paper_sedan();
    p.front.damping_nspm = 0.0;
    p.rear.damping_nspm = 0.0;
    {
        let n = p.nonlinear.as_mut().unwrap();
        n.front_damper = None;
        n.rear_damper = None;
        n.tire_damping = false;
        n.longitudinal = None;
        n.bump_stops = None; // undamped, the body resonates: keep the stops out of play
    }
    let mut road = flat(100.0);
    for (i, z) in road.left_m.iter_mut().enumerate() {
        let x = i as f64 * 0.05;
        if (5.0..6.0).contains(&x) {
            *z = 0.005 * (1.0 - (std::f64::consts::TAU * (x - 5.0)).cos());
        }
    }
    let t = sim::simulate(
        &config(p.clone(), PlantKind::Nonlinear, 4.0, vec![(0.0, 60.0)]),
        &road,
    )
    .unwrap();
    let n = p.nonlinear.as_ref().unwrap();
    let (ks, kt) = (30_000.0, 240_000.0);
    let energy = |k: usize| {
        let g = |name: &str| col(&t, name)[k];
        let (zs, roll, pitch) = (g("zs_m"), g("roll_rad"), g("pitch_rad"));
        let rate = |name: &str| {
            // central difference of the recorded positions at 1 kHz
            (col(&t, name)[k + 1] - col(&t, name)[k - 1]) / 0.002
        };
        let mut e = 0.5 * 1370.0 * rate("zs_m").powi(2)
            + 0.5 * 671.3 * rate("roll_rad").powi(2)
            + 0.5 * 1972.8 * rate("pitch_rad").powi(2);
        let mut travel = [0.0; 4];
        for (i, (w, x, y)) in [
            ("lf", 1.11, 0.775),
            ("lr", -1.67, 0.775),
            ("rf", 1.11, -0.775),
            ("rr", -1.67, -0.775),
        ]
        .iter()
        .enumerate()
        {
            let zu = g(&format!("zu_{w}_m"));
            e += 0.5 * 40.0 * rate(&format!("zu_{w}_m")).powi(2);
            travel[i] = zu - (zs + y * roll - x * pitch);
            e += 0.5 * ks * travel[i].powi(2) + 0.5 * kt * (g(&format!("road_{w}_m")) - zu).powi(2);
        }
        e + 0.5 * n.anti_roll_front_npm * (travel[0] - travel[2]).powi(2)
            + 0.5 * n.anti_roll_rear_npm * (travel[1] - travel[3]).powi(2)
    };
    // Both axles are past the bump after (6 + 2.78) m / 16.67 m/s = 0.53 s.
    let e0 = energy(700);
    assert!(e0 > 1.0, "the bump must put energy in: {e0} J");
    for k in (800..3900).step_by(100) {
        // Central differences of a 13 Hz wheel hop at 1 kHz under-read kinetic energy by
        // ≈ (ωh)²/3 ≈ 0.2 %; allow 1 %.
        assert!(
            (energy(k) / e0 - 1.0).abs() < 0.01,
            "t = {} s: energy {} vs {e0}",
            k as f64 / 1000.0,
            energy(k)
        );
    }
}

/// Tyre-force deviations from the mean of the linear car `car` driven over `road` at
/// constant `v_mps` (RK4 at 1 kHz, the road's heights and rates `slope·v` as inputs).
fn linear_forces(
    car: &roadsense::vehicle::LinearFullCar,
    p: &VehicleParams,
    road: &RoadProfile,
    v_mps: f64,
    n: usize,
) -> Vec<[f64; 4]> {
    use nalgebra::SVector;
    use roadsense::vehicle::integrate::rk4_step;
    use roadsense::vehicle::plant::RoadInput;
    let input = RoadInput {
        road,
        wheelbase_m: p.wheelbase_m(),
    };
    let at = |t: f64| {
        let (z, slope) = input.at(v_mps * t);
        (
            SVector::<f64, 4>::from(z),
            SVector::<f64, 4>::from(slope) * v_mps,
        )
    };
    let dt = 1e-3;
    let mut x = car.settled_state(&at(0.0).0);
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * dt;
        let (r, rd) = at(t);
        out.push(car.tire_forces_with_rate_n(&x, &r, &rd).0);
        x = rk4_step(t, &x, dt, |t, s| {
            let (r, rd) = at(t);
            car.derivative_with_rate(s, &r, &rd)
        });
    }
    out
}

/// Relative RMS difference of the dynamic tyre forces (each series less its mean) after
/// the first second (the plant settles with the tyre damper's force of the road's rate at
/// t = 0, the linear model without: a start-up transient), worst wheel.
fn relative_force_error(plant: &Table, model: &[[f64; 4]]) -> f64 {
    let names = ["fz_lf_n", "fz_lr_n", "fz_rf_n", "fz_rr_n"];
    (0..4)
        .map(|i| {
            let a = &col(plant, names[i])[3000..];
            let b: Vec<f64> = model[3000..].iter().map(|f| f[i]).collect();
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let (ma, mb) = (mean(a), mean(&b));
            let (mut e, mut s) = (0.0, 0.0);
            for (x, y) in a.iter().zip(&b) {
                e += ((x - ma) - (y - mb)).powi(2);
                s += (x - ma).powi(2);
            }
            (e / s).sqrt()
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_linearisation_reproduces_the_nonlinear_plant_on_a_small_road() {
    use roadsense::vehicle::{LinearFullCar, linearised_car};
    // A class A road at a fifth of its height: no tyre leaves the road, no stop is reached,
    // so what remains of the plant's nonlinearity is the asymmetric damper.
    let mut road = RoadConfig::stationary(roadsense::road::RoadClass::A)
        .synthesize(200.0, 11)
        .unwrap();
    for z in road.left_m.iter_mut().chain(road.right_m.iter_mut()) {
        *z *= 0.2;
    }
    // 61 km/h: at 60 km/h the rear axle crosses the road's 5 cm grid exactly on samples,
    // where the slope (the tyre damper's input) is decided by the last bit of the position.
    let v = 61.0 / 3.6;
    let n = 6000;
    // Relative force errors of the linearisation and of the Table 2 car against the plant.
    let errors = |p: &VehicleParams| {
        let plant = sim::simulate(
            &config(p.clone(), PlantKind::Nonlinear, 6.0, vec![(0.0, 61.0)]),
            &road,
        )
        .unwrap();
        let model = linear_forces(&linearised_car(p).unwrap(), p, &road, v, n);
        let table2 = linear_forces(&LinearFullCar::new(p), p, &road, v, n);
        (
            relative_force_error(&plant, &model),
            relative_force_error(&plant, &table2),
        )
    };
    // Symmetric dampers at the linearisation's rate: everything else in the plant is linear
    // about the static equilibrium, so the model must match it closely.
    let mut symmetric = VehicleParams::paper_sedan();
    let n_params = symmetric.nonlinear.as_mut().unwrap();
    n_params.front_damper = None;
    n_params.rear_damper = None;
    // The longitudinal dynamics (speed controller, drive-force pitch moment) are left out
    // of the linearisation too; without them the plant is linear about its equilibrium.
    n_params.longitudinal = None;
    let (e_lin, e_t2) = errors(&symmetric);
    eprintln!("symmetric dampers: linearised {e_lin:.4}, Table 2 {e_t2:.4}");
    // measured 0.026
    assert!(
        e_lin < 0.05,
        "linearised model {e_lin:.4} of the dynamic force"
    );
    assert!(
        e_t2 > 5.0 * e_lin,
        "Table 2 car {e_t2:.4} vs linearised {e_lin:.4}"
    );
    // The shipped car (bump 2100, rebound 3900 N·s/m): the statistical linearisation
    // (3000 N·s/m) leaves the damper's asymmetry as the difference.
    let (e_lin, e_t2) = errors(&VehicleParams::paper_sedan());
    eprintln!("asymmetric dampers: linearised {e_lin:.4}, Table 2 {e_t2:.4}");
    assert!(
        e_lin < 0.15,
        "linearised model {e_lin:.4} of the dynamic force"
    ); // measured 0.117
    assert!(
        e_t2 > 1.5 * e_lin,
        "Table 2 car {e_t2:.4} vs linearised {e_lin:.4}"
    );
}

#[test]
fn noise_scale_multiplies_the_variances_of_noise_case_1() {
    // The noise of a delivered signal is what it adds to the truth; its variance must be
    // scale × case 1's (sensors::NoiseCase), whatever the `noise` case says.
    use roadsense::sensors::NoiseCase;
    let road = RoadConfig::default().synthesize(200.0, 5).unwrap();
    let mut c = config(linear_preset(), PlantKind::Linear, 9.0, vec![(0.0, 60.0)]);
    c.noise = NoiseCase::Case2;
    c.noise_scale = Some(2.0);
    c.validate("test").unwrap();
    let run = sim::simulate(&c, &road).unwrap();
    let (meas, truth) = (col(&run, "meas_zs_ddot_mps2"), col(&run, "zs_ddot_mps2"));
    let n = meas.len() as f64;
    let var = meas
        .iter()
        .zip(truth)
        .map(|(m, t)| (m - t).powi(2))
        .sum::<f64>()
        / n;
    let want = 2.0 * NoiseCase::Case1.variances().zs_ddot_m2ps4;
    // 9000 samples: the sample variance is within ±5 % (4.5 standard errors).
    assert!(
        (var / want - 1.0).abs() < 0.05,
        "variance {var}, want {want}"
    );
    c.noise_scale = Some(-1.0);
    let e = c.validate("s.json").unwrap_err().to_string();
    assert!(e.contains("noise_scale"), "{e}");
    // One sensor noisier than the others (`noise_channel_scale`): the body accelerometer at
    // 4 × the scaled case's variance, the others as they were.
    c.noise_scale = Some(2.0);
    c.noise_channel_scale = [("meas_zs_ddot_mps2".to_string(), 4.0)].into();
    c.validate("test").unwrap();
    let noisy = sim::simulate(&c, &road).unwrap();
    let var_of = |t: &roadsense::io::Table, m: &str, truth: &str| {
        let (meas, truth) = (col(t, m), col(t, truth));
        meas.iter()
            .zip(truth)
            .map(|(m, t)| (m - t).powi(2))
            .sum::<f64>()
            / meas.len() as f64
    };
    let var = var_of(&noisy, "meas_zs_ddot_mps2", "zs_ddot_mps2");
    assert!(
        (var / (4.0 * want) - 1.0).abs() < 0.05,
        "variance {var}, want {}",
        4.0 * want
    );
    let rate = |t: &roadsense::io::Table| var_of(t, "meas_pitch_rate_dps", "pitch_rate_dps");
    assert!(
        (rate(&noisy) / rate(&run) - 1.0).abs() < 0.05,
        "the pitch gyro unchanged"
    );
    // Each wheel accelerometer has its own variance: the right-front one at 4 ×, the other
    // three as they were (until 2026-12-24 the four shared one, so naming each of them
    // multiplied all four by the product of the factors).
    c.noise_channel_scale = [("meas_zu_ddot_rf_mps2".to_string(), 4.0)].into();
    let one_wheel = sim::simulate(&c, &road).unwrap();
    let wheel = |t: &roadsense::io::Table, w: &str| {
        var_of(
            t,
            &format!("meas_zu_ddot_{w}_mps2"),
            &format!("zu_ddot_{w}_mps2"),
        )
    };
    let wheel_want = 2.0 * NoiseCase::Case1.variances().zu_ddot_m2ps4[2];
    for w in ["lf", "lr", "rf", "rr"] {
        let factor = if w == "rf" { 4.0 } else { 1.0 };
        let var = wheel(&one_wheel, w);
        assert!(
            (var / (factor * wheel_want) - 1.0).abs() < 0.05,
            "{w}: variance {var}, want {}",
            factor * wheel_want
        );
    }
    c.noise_channel_scale = ["lf", "lr", "rf", "rr"]
        .map(|w| (format!("meas_zu_ddot_{w}_mps2"), 4.0))
        .into();
    let all_wheels = sim::simulate(&c, &road).unwrap();
    for w in ["lf", "lr", "rf", "rr"] {
        let var = wheel(&all_wheels, w);
        assert!(
            (var / (4.0 * wheel_want) - 1.0).abs() < 0.05,
            "{w}: variance {var}, want {}",
            4.0 * wheel_want
        );
    }
    c.noise_channel_scale = [("meas_zs_ddot".to_string(), 4.0)].into();
    let e = c.validate("s.json").unwrap_err().to_string();
    assert!(
        e.contains("s.json: field noise_channel_scale.meas_zs_ddot") && e.contains("delivers"),
        "{e}"
    );
}

#[test]
fn the_default_dkf_ui_carries_the_longitudinal_load_transfer() {
    // Steady acceleration on a flat road: the plant moves m·a·h/l from the front to the rear
    // axle (the test above); the body sensors see a pitch offset they cannot tell from the
    // road's, so without the measured speed's a_x the filter misses it.
    let run = accelerating_on_a_flat_road();
    let error = |load_transfer: bool| {
        let est = default_dkf_ui(&run, "flat run", |c| c.load_transfer = load_transfer).unwrap();
        // Mean front-axle force error over 3 … 6 s (steady acceleration).
        let truth = col(&run, "fz_lf_n");
        (3000..6000)
            .map(|k| est.fz_n[roadsense::wheel::Wheel::Lf][k] - truth[k])
            .sum::<f64>()
            / 3000.0
    };
    let (with, without) = (error(true), error(false));
    // a = 2.22 m/s², m = 1530 kg, h = 0.55 m, l = 2.78 m: 336 N per front wheel.
    assert!(
        without.abs() > 150.0,
        "without the load transfer {without:.0} N"
    );
    assert!(
        with.abs() < 0.3 * without.abs(),
        "with {with:.0} N, without {without:.0} N"
    );
    // A run without the speed signal is refused by name, not estimated.
    let mut bare = Table::new();
    for name in run
        .names()
        .iter()
        .filter(|n| n.as_str() != "meas_speed_mps")
    {
        bare.push(name.clone(), col(&run, name).to_vec());
    }
    // Both options that read it name it and themselves (the warp preview is read first).
    for (preview, option) in [(false, "load_transfer"), (true, "warp_preview")] {
        let e = default_dkf_ui(&bare, "log.csv", |c| c.warp_preview = preview)
            .unwrap_err()
            .to_string();
        assert!(e.contains("meas_speed_mps") && e.contains(option), "{e}");
    }
}

/// The plant settles where solving every coordinate and the wheel spins at once stalled
/// (road seed 18229309501368589413 of class C at 110 km/h: the iterate reached the rear
/// wheels in the air and stopped at residual 6.2 m/s²): the run starts in equilibrium — the
/// body's heave acceleration at t = 0 is zero (the independent check: Newton's second law at
/// rest on the road).
#[test]
fn the_plant_settles_on_a_road_where_one_newton_stage_stalled() {
    let mut c = config(
        VehicleParams::paper_sedan(),
        PlantKind::Nonlinear,
        0.05,
        vec![(0.0, 110.0)],
    );
    c.seed = 18229309501368589413;
    c.road = serde_json::from_str(r#"{"segments": [{"class": "C"}], "dx_m": 0.05}"#).unwrap();
    let road = sim::road_for(&c, None).unwrap();
    let t = sim::simulate(&c, &road).unwrap();
    let acc = col(&t, "zs_ddot_mps2")[0];
    assert!(acc.abs() < 1e-6, "heave acceleration at rest {acc}");
}

#[test]
fn the_load_transfer_lowpass_trades_lag_for_noise_and_is_checked() {
    // Reference: the quasi-static transfer m·a_x·h/(2l) per wheel from the plant's own
    // longitudinal acceleration `ax_mps2` (the truth, not a measurement). A speed step
    // (60 → 70 km/h in 1 s, flat road) makes a_x jump; the estimate from the measured speed
    // lags it by about the low-pass's group delay, so a higher corner follows it more closely.
    use roadsense::estimators::dkf_ui::{DkfUiConfig, LoadTransfer};
    use roadsense::wheel::Wheel;
    let run = speed_step_on_a_flat_road();
    let car = VehicleParams::paper_sedan();
    let h = car.cg_height_m().unwrap();
    let gain = car.total_mass_kg() * h / (2.0 * car.wheelbase_m());
    let ax = col(&run, "ax_mps2");
    let error = |lowpass_hz: f64| {
        let mut out = zero_estimates(run.rows());
        LoadTransfer::quasi_static(car.clone(), lowpass_hz)
            .add(&run, "step run", &mut out)
            .unwrap();
        // The front wheels lose what the rear ones gain.
        let k = run.rows() - 1;
        assert!((out.fz_n[Wheel::Lf][k] + out.fz_n[Wheel::Lr][k]).abs() < 1e-9);
        let sq: f64 = (900..2600)
            .map(|k| (out.fz_n[Wheel::Lr][k] - gain * ax[k]).powi(2))
            .sum();
        (sq / 1700.0).sqrt()
    };
    let (slow, fast) = (error(1.0), error(2.0));
    assert!(
        slow > 20.0,
        "1 Hz: {slow:.1} N off the quasi-static transfer"
    );
    assert!(
        fast < 0.8 * slow,
        "2 Hz {fast:.1} N against 1 Hz {slow:.1} N"
    );
    let mut bad = DkfUiConfig::strongest();
    bad.load_transfer_lowpass_hz = 0.0;
    let e = bad.validate("d.json").unwrap_err().to_string();
    assert!(e.contains("load_transfer_lowpass_hz"), "{e}");
}

#[test]
fn the_pitch_moment_response_settles_at_the_statics_transfer() {
    // Reference: statics. Under a steady acceleration a the car's inertial force m·a acts at
    // the centre of gravity, h above the ground, and the tyres' normal forces balance its
    // moment: each front wheel loses, each rear wheel gains m·a·h/(2l).
    use roadsense::estimators::dkf_ui::{DkfUi, PitchMomentResponse};
    let vehicle = VehicleParams::paper_sedan();
    let car = DkfUi::default_for(&vehicle).car().unwrap();
    let mut response = PitchMomentResponse::new(&car, &vehicle, 1e-3).unwrap();
    let a = 1.5;
    let mut x = response.step(a);
    for _ in 0..20_000 {
        x = response.step(a);
    }
    let change = PitchMomentResponse::tyre_forces_n(&car, &x);
    let want = vehicle.total_mass_kg() * a * vehicle.cg_height_m().unwrap()
        / (2.0 * vehicle.wheelbase_m());
    for w in roadsense::wheel::Wheel::ALL {
        let sign = if w.is_front() { -1.0 } else { 1.0 };
        let got = change[w.index()];
        assert!(
            (got - sign * want).abs() < 2e-3 * want,
            "{w:?}: {got:.2} N, statics {:.2} N",
            sign * want
        );
    }
}

#[test]
fn the_kalman_acceleration_follows_a_speed_step_closer_than_the_lowpass() {
    // Reference: the plant's own longitudinal acceleration `ax_mps2` on a speed step
    // (60 → 70 km/h in 1 s, flat road). The Kalman filter of the measured speed
    // (`load_transfer_model: "pitch-moment"`) against the low-pass and difference of the
    // quasi-static form at the default's 2 Hz.
    use roadsense::estimators::{kalman_acceleration, smoothed_speed};
    let run = speed_step_on_a_flat_road();
    let ax = col(&run, "ax_mps2");
    let rms =
        |est: &[f64]| ((900..2600).map(|k| (est[k] - ax[k]).powi(2)).sum::<f64>() / 1700.0).sqrt();
    let kalman = kalman_acceleration(&run, "step run", 30.0, || "speed".into()).unwrap();
    let (_, lowpass) = smoothed_speed(&run, "step run", 2.0, || "speed".into()).unwrap();
    let (k, l) = (rms(&kalman), rms(&lowpass));
    assert!(
        k < 0.7 * l,
        "Kalman {k:.3} m/s^2, low-pass {l:.3} m/s^2 RMS off a_x"
    );
    // Settled on the steady acceleration of 1.5 … 2 s (2.78 m/s² demanded).
    let mean = |x: &[f64]| x[1500..2000].iter().sum::<f64>() / 500.0;
    assert!(
        (mean(&kalman) - mean(ax)).abs() < 0.1,
        "mean {:.3} against {:.3} m/s^2",
        mean(&kalman),
        mean(ax)
    );
}

#[test]
fn the_pitch_moment_keeps_the_load_transfer_out_of_the_road() {
    // Reference: a flat road (every road height zero) under a steady acceleration from 40 to
    // 80 km/h. The quasi-static form leaves the filter to explain the body's pitch by the
    // road; the pitch moment as a known input of its model explains it by the acceleration,
    // and the forces still carry the transfer (the plant's own tyre forces).
    use roadsense::estimators::dkf_ui::{DkfUiConfig, LoadTransferModel};
    use roadsense::wheel::Wheel;
    let run = accelerating_on_a_flat_road();
    let errors = |model: LoadTransferModel| {
        let est = default_dkf_ui(&run, "flat run", |c| c.load_transfer_model = model).unwrap();
        let road = (2000..6000)
            .map(|k| est.road_m[Wheel::Lf][k].powi(2) + est.road_m[Wheel::Lr][k].powi(2))
            .sum::<f64>()
            / 8000.0;
        let truth = col(&run, "fz_lf_n");
        let force = (3000..6000)
            .map(|k| est.fz_n[Wheel::Lf][k] - truth[k])
            .sum::<f64>()
            / 3000.0;
        (road.sqrt(), force)
    };
    let (road_qs, force_qs) = errors(LoadTransferModel::QuasiStatic);
    let (road_pm, force_pm) = errors(LoadTransferModel::PitchMoment);
    assert!(
        road_pm < 0.5 * road_qs,
        "road RMS: pitch moment {:.2} mm, quasi-static {:.2} mm",
        road_pm * 1e3,
        road_qs * 1e3
    );
    // 336 N per front wheel are transferred (the test above); both carry it.
    assert!(
        force_pm.abs() < 60.0 && force_qs.abs() < 100.0,
        "mean LF force error: pitch moment {force_pm:.0} N, quasi-static {force_qs:.0} N"
    );
    let mut bad = DkfUiConfig::strongest();
    bad.load_transfer = false;
    bad.load_transfer_model = LoadTransferModel::PitchMoment;
    let e = bad.validate("d.json").unwrap_err().to_string();
    assert!(e.contains("load_transfer_model"), "{e}");
    bad.load_transfer = true;
    bad.load_transfer_jerk_psd = -1.0;
    let e = bad.validate("d.json").unwrap_err().to_string();
    assert!(e.contains("load_transfer_jerk_psd"), "{e}");
}

/// A speed step on a flat road, nonlinear plant: 60 km/h, then 60 → 70 km/h over 1 … 2 s.
fn speed_step_on_a_flat_road() -> Table {
    let c = config(
        VehicleParams::paper_sedan(),
        PlantKind::Nonlinear,
        4.0,
        vec![(0.0, 60.0), (1.0, 60.0), (2.0, 70.0)],
    );
    sim::simulate(&c, &flat(100.0)).unwrap()
}

/// Estimates of zero force and road at every one of `rows` samples (for an add-on alone).
fn zero_estimates(rows: usize) -> roadsense::estimators::Estimates {
    use roadsense::wheel::PerWheel;
    roadsense::estimators::Estimates {
        fz_n: PerWheel::from_fn(|_| vec![0.0; rows]),
        road_m: PerWheel::from_fn(|_| vec![0.0; rows]),
        extra: Vec::new(),
    }
}

/// A steady acceleration from 40 to 80 km/h over 1 … 6 s on a flat road, nonlinear plant.
fn accelerating_on_a_flat_road() -> Table {
    let c = config(
        VehicleParams::paper_sedan(),
        PlantKind::Nonlinear,
        6.0,
        vec![(0.0, 40.0), (1.0, 40.0), (6.0, 80.0)],
    );
    sim::simulate(&c, &flat(200.0)).unwrap()
}

/// The default DKF-UI with `change` made to its config, on `run` (named `source`).
fn default_dkf_ui(
    run: &Table,
    source: &str,
    change: impl FnOnce(&mut roadsense::estimators::dkf_ui::DkfUiConfig),
) -> roadsense::error::Result<roadsense::estimators::Estimates> {
    use roadsense::estimators::Estimator;
    let mut config = roadsense::estimators::dkf_ui::DkfUiConfig::strongest();
    change(&mut config);
    let mut f = roadsense::estimators::dkf_ui::DkfUi {
        config,
        vehicle: VehicleParams::paper_sedan(),
        noise: roadsense::sensors::NoiseCase::None,
        plant_is_linear: false,
    };
    f.estimate(run, source)
}

#[test]
fn the_dynamic_load_transfer_settles_at_the_statics_of_the_measured_acceleration() {
    // Reference: statics, m·a·h/(2l) per wheel for the plant's own steady acceleration
    // `ax_mps2` (3 … 6 s of a steady 40 → 80 km/h). The pitch-moment form added to an
    // estimator's forces (`LoadTransfer` of a `"load_transfer_model": "pitch-moment"` config):
    // the linear car's tyre-force response to the moment from the measured speed's Kalman
    // acceleration, which must settle there.
    use roadsense::estimators::dkf_ui::{DkfUiConfig, LoadTransfer, LoadTransferModel};
    use roadsense::wheel::Wheel;
    let run = accelerating_on_a_flat_road();
    let car = VehicleParams::paper_sedan();
    let mut config = DkfUiConfig::strongest();
    config.load_transfer_model = LoadTransferModel::PitchMoment;
    let mut out = zero_estimates(run.rows());
    LoadTransfer::of_config(car.clone(), &config)
        .add(&run, "flat run", &mut out)
        .unwrap();
    let ax = col(&run, "ax_mps2");
    let mean = |x: &[f64]| x[3000..6000].iter().sum::<f64>() / 3000.0;
    let want =
        car.total_mass_kg() * mean(ax) * car.cg_height_m().unwrap() / (2.0 * car.wheelbase_m());
    for w in Wheel::ALL {
        let sign = if w.is_front() { -1.0 } else { 1.0 };
        let got = mean(&out.fz_n[w]);
        assert!(
            (got - sign * want).abs() < 0.05 * want,
            "{w:?}: {got:.1} N, statics {:.1} N",
            sign * want
        );
    }
}
