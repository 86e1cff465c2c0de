//! MF 5.2 against independent reference values (`../shared/tires/README.md`, computed with
//! an independent MF 5.2 implementation) and against the Magic Formula's properties.

use roadsense::vehicle::tire::Mf52Tire;
use std::path::Path;

fn tire(name: &str) -> Mf52Tire {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/tires")
        .join(name);
    Mf52Tire::from_file(&path).unwrap()
}

fn sedan() -> Mf52Tire {
    tire("sedan_245_40R18_pac2002.tir")
}

fn example() -> Mf52Tire {
    tire("mf52_235_85R16_example.tir")
}

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.4}, reference {want}"
    );
}

#[test]
fn sedan_pac2002_matches_the_reference_values() {
    let t = sedan();
    close(t.fz0_scaled_n(), 3928.5, 1e-9, "Fz0'");
    // Printed to 0.01 N: agree within half a unit of the last digit (plus float noise).
    let tol = 0.006;
    close(
        t.pure_forces(2000.0, 0.10, 0.0, 0.0).0,
        2343.07,
        tol,
        "Fz 2000 κ 0.10 Fx0",
    );
    close(
        t.pure_forces(2000.0, 0.0, 0.05, 0.0).1,
        -1599.14,
        tol,
        "Fz 2000 α 0.05 Fy0",
    );
    close(
        t.pure_forces(4850.0, 0.05, 0.0, 0.0).0,
        4311.91,
        tol,
        "Fz 4850 κ 0.05 Fx0",
    );
    close(
        t.pure_forces(4850.0, -0.10, 0.0, 0.0).0,
        -5358.81,
        tol,
        "Fz 4850 κ −0.10 Fx0",
    );
    close(
        t.pure_forces(4850.0, 0.0, 0.05, 0.0).1,
        -3161.30,
        tol,
        "Fz 4850 α 0.05 Fy0",
    );
    close(
        t.pure_forces(4850.0, 0.0, -0.10, 0.0).1,
        4590.55,
        tol,
        "Fz 4850 α −0.10 Fy0",
    );
    let (kx, ky) = t.slip_stiffness(4850.0);
    close(kx, 114283.5, 0.06, "Kx");
    close(ky, -76959.0, 0.6, "Ky");
    let (mux, muy) = t.peak_friction(4850.0);
    close(mux, 1.1354, 6e-5, "μx");
    close(muy, 1.0066, 6e-5, "μy");
}

#[test]
fn the_plants_fast_path_is_the_full_model_at_zero_slip_angle() {
    for t in [sedan(), example()] {
        for i in -50..=50 {
            let kappa = i as f64 * 0.01;
            for fz in [500.0, 3000.0, 7000.0] {
                let full = t.forces(fz, kappa, 0.0, 0.0).fx_n;
                assert!(
                    (t.longitudinal_force_n(fz, kappa) - full).abs() < 1e-9 * full.abs().max(1.0)
                );
            }
        }
    }
}

#[test]
fn mf52_example_matches_the_reference_values() {
    let t = example();
    let tol = 0.006;
    close(
        t.pure_forces(6000.0, 0.05, 0.0, 0.0).0,
        3731.43,
        tol,
        "κ 0.05 Fx0",
    );
    close(
        t.pure_forces(6000.0, -0.10, 0.0, 0.0).0,
        -4905.57,
        tol,
        "κ −0.10 Fx0",
    );
    close(
        t.pure_forces(6000.0, 0.0, 0.08, 0.0).1,
        -3291.41,
        tol,
        "α 0.08 Fy0",
    );
    close(
        t.pure_forces(6000.0, 0.0, -0.15, 0.0).1,
        4773.10,
        tol,
        "α −0.15 Fy0",
    );
}

/// Along a slip sweep, the force rises to one peak near μ·Fz and falls after it.
fn single_peak(values: &[f64]) -> (usize, f64) {
    let (i, peak) =
        values.iter().enumerate().fold(
            (0, f64::MIN),
            |acc, (i, v)| if *v > acc.1 { (i, *v) } else { acc },
        );
    for w in values[..=i].windows(2) {
        assert!(w[1] >= w[0] - 1e-9, "not rising before the peak");
    }
    for w in values[i..].windows(2) {
        assert!(w[1] <= w[0] + 1e-9, "not falling after the peak");
    }
    (i, peak)
}

#[test]
fn fx_and_fy_pass_through_their_peak_once() {
    for t in [sedan(), example()] {
        for fz in [2000.0, 4850.0, 8000.0] {
            let (mux, muy) = t.peak_friction(fz);
            let fx: Vec<f64> = (0..=400)
                .map(|i| t.forces(fz, i as f64 * 0.0025, 0.0, 0.0).fx_n)
                .collect();
            let (i, peak) = single_peak(&fx);
            assert!(i > 0 && i < 400, "peak inside the sweep");
            // Peak = Dx + SVx: within 2 % of μx·Fz (the vertical shift is small).
            assert!(
                (peak / (mux * fz) - 1.0).abs() < 0.02,
                "{}: Fx peak {peak} vs μx·Fz {}",
                t.source,
                mux * fz
            );
            let fy: Vec<f64> = (0..=400)
                .map(|i| -t.forces(fz, 0.0, i as f64 * 0.0025, 0.0).fy_n)
                .collect();
            let (j, peak_y) = single_peak(&fy);
            assert!(j > 0 && j < 400);
            assert!(
                (peak_y / (muy * fz) - 1.0).abs() < 0.05,
                "{}: Fy peak {peak_y} vs μy·Fz {}",
                t.source,
                muy * fz
            );
        }
    }
}

#[test]
fn force_is_near_zero_at_zero_slip_and_signs_are_iso_w() {
    for t in [sedan(), example()] {
        let f = t.forces(4000.0, 0.0, 0.0, 0.0);
        // Only the fitted shifts remain (SVx, SHx: ≈ 2.8 % of Fz for the example file;
        // conicity/ply-steer SVy, SHy).
        assert!(f.fx_n.abs() < 0.05 * 4000.0, "Fx(0) = {}", f.fx_n);
        assert!(f.fy_n.abs() < 0.05 * 4000.0, "Fy(0) = {}", f.fy_n);
        assert!(t.forces(4000.0, 0.05, 0.0, 0.0).fx_n > 0.0, "κ > 0 drives");
        assert!(t.forces(4000.0, -0.05, 0.0, 0.0).fx_n < 0.0, "κ < 0 brakes");
        let f = t.forces(4000.0, 0.0, 0.03, 0.0);
        assert!(f.fy_n < 0.0, "α > 0 gives Fy < 0 (ISO-W)");
        assert!(
            f.mz_nm > 0.0,
            "self-aligning: Mz opposes the slip angle, got {}",
            f.mz_nm
        );
        assert_eq!(
            t.forces(0.0, 0.1, 0.1, 0.0).fx_n,
            0.0,
            "no force in the air"
        );
    }
}

/// MF 5.2's combined-slip weighting functions are empirical fits, not a hard friction
/// limit: with the full example coefficient set the resultant stays within 10 % of the
/// pure-slip peak near the file's nominal load (measured: ≤ 1.09 at 6 kN, ≤ 1.04 at 9 kN),
/// while without weighting (sum of the pure forces) it would reach ≈ 1.35.
#[test]
fn combined_slip_respects_the_friction_circle() {
    let t = example();
    for fz in [6000.0, 9000.0] {
        let mut pure_peak: f64 = 0.0;
        for i in -40..=40 {
            let s = i as f64 * 0.0125;
            pure_peak = pure_peak
                .max(t.pure_forces(fz, s, 0.0, 0.0).0.abs())
                .max(t.pure_forces(fz, 0.0, s, 0.0).1.abs());
        }
        let mut worst_unweighted: f64 = 0.0;
        for i in -40..=40 {
            for j in -40..=40 {
                let (kappa, alpha) = (i as f64 * 0.0125, j as f64 * 0.0125);
                let f = t.forces(fz, kappa, alpha, 0.0);
                let resultant = f.fx_n.hypot(f.fy_n);
                assert!(
                    resultant <= 1.10 * pure_peak,
                    "Fz {fz} κ {kappa} α {alpha}: |F| {resultant} vs pure peak {pure_peak}"
                );
                let (fx0, fy0) = t.pure_forces(fz, kappa, alpha, 0.0);
                worst_unweighted = worst_unweighted.max(fx0.hypot(fy0) / pure_peak);
                if alpha.abs() >= 0.1 && kappa.abs() >= 0.1 {
                    assert!(
                        f.fx_n.abs() < fx0.abs(),
                        "side slip reduces Fx at κ {kappa} α {alpha}"
                    );
                    assert!(
                        f.fy_n.abs() < fy0.abs(),
                        "longitudinal slip reduces Fy at κ {kappa} α {alpha}"
                    );
                }
            }
        }
        assert!(
            worst_unweighted > 1.25,
            "without weighting the circle would be exceeded: {worst_unweighted}"
        );
    }
    // The sedan file has no combined-slip coefficients: weighting functions are 1.
    let s = sedan();
    let (fx0, _) = s.pure_forces(4000.0, 0.05, 0.1, 0.0);
    assert!((s.forces(4000.0, 0.05, 0.1, 0.0).fx_n - fx0).abs() < 1e-9);
}

#[test]
fn vertical_force_lifts_off_and_rolling_radius_shrinks_with_load() {
    let t = sedan();
    assert_eq!(t.vertical_force_n(-0.001, 0.0), 0.0, "in the air");
    assert_eq!(
        t.vertical_force_n(0.001, -10.0),
        0.0,
        "never negative while unloading fast"
    );
    close(
        t.vertical_force_n(0.01, 0.1),
        280835.2941 * 0.01 + 2000.0 * 0.1,
        1e-6,
        "k·δ + c·δ'",
    );
    let (r_light, r_heavy) = (
        t.effective_rolling_radius_m(1000.0),
        t.effective_rolling_radius_m(6000.0),
    );
    assert!(r_light < t.unloaded_radius_m && r_heavy < r_light);
    // Near nominal load Re lies between the loaded radius R0 − Fz/Cz and R0.
    let fz = t.fnomin_n;
    let re = t.effective_rolling_radius_m(fz);
    assert!(re > t.unloaded_radius_m - fz / t.vertical_stiffness_npm && re < t.unloaded_radius_m);
}

/// Aligning moment and camber against MFPy, an independent MF 5.2 implementation
/// (github.com/jmcavalcante/MFPy, `mfpy/equations.py`, Pacejka 2006 eqs. 4.E9–4.E78),
/// evaluated with `scripts/mfpy_reference.py` at κ = 0 (its combined-slip Mz, which
/// carries cos α once in both the trail and Mzr, as roadsense does). Printed to 1e-4.
#[test]
fn mz_and_camber_match_the_mfpy_reference_values() {
    // (file, Fz N, α rad, γ rad, Fy N, Mz N·m)
    let cases = [
        ("sedan", 4850.0, 0.05, 0.0, -3161.3007, 84.1553),
        ("sedan", 4850.0, -0.10, 0.0, 4590.5504, -88.9673),
        ("sedan", 2000.0, 0.05, 0.0, -1599.1420, 13.6091),
        ("sedan", 4850.0, 0.05, 0.03, -3322.3675, 76.0655),
        ("sedan", 4850.0, -0.05, -0.03, 3386.7466, -107.2381),
        ("sedan", 4850.0, 0.0, 0.05, -278.2067, -13.1769),
        ("example", 6000.0, 0.08, 0.0, -3291.4114, 41.2921),
        ("example", 6000.0, -0.15, 0.0, 4773.1037, -40.2972),
        ("example", 9416.6, 0.03, 0.0, -2320.3430, 58.9262),
        ("example", 6000.0, 0.08, 0.04, -3282.2535, 36.1121),
        ("example", 6000.0, -0.08, 0.04, 2987.8367, -64.6542),
        ("example", 6000.0, 0.0, 0.05, -224.9826, -3.7004),
    ];
    let (s, e) = (sedan(), example());
    for (file, fz, alpha, gamma, fy, mz) in cases {
        let t = if file == "sedan" { &s } else { &e };
        let f = t.forces(fz, 0.0, alpha, gamma);
        let what = format!("{file} Fz {fz} α {alpha} γ {gamma}");
        close(f.fy_n, fy, 6e-4, &format!("{what} Fy"));
        close(f.mz_nm, mz, 6e-4, &format!("{what} Mz"));
    }
}
