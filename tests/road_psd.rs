//! ISO 8608 road synthesis checked against the standard's formula (CONVENTIONS.md).

use roadsense::road::{IsoSpectrum, RoadClass, RoadConfig, welch_psd};

fn class_c_spectrum() -> IsoSpectrum {
    IsoSpectrum {
        gd_n0_m3: RoadClass::C.gd_n0_m3(),
        waviness: 2.0,
    }
}

/// The Welch PSD of a 20 km class-C profile lies on Gd(n) = Gd(n0)(n/n0)^-2 inside the band.
///
/// Tolerance: Welch with K ≈ 97 Hann segments of 8192 samples has a per-bin relative standard
/// error of about 1/sqrt(K) ≈ 10 %; each octave band below (from 0.03 cycle/m) averages ≥ 12
/// bins, so its error is ≤ 3 % (1σ). Hann leakage on a −2 slope adds a few per cent at the
/// lowest band. A 12 % bound is over 3σ and still catches the factor-2 intensity trap.
#[test]
fn welch_psd_follows_the_iso_formula() {
    let config = RoadConfig::stationary(RoadClass::C);
    let road = config.synthesize(20_000.0, 11).unwrap();
    let spectrum = class_c_spectrum();
    for track in [&road.left_m, &road.right_m] {
        let (freqs, psd) = welch_psd(track, road.dx_m, 8192);
        let mut lo = 0.03;
        while lo * 2.0 < 2.5 {
            let hi = lo * 2.0;
            let (mut est, mut theory, mut bins) = (0.0, 0.0, 0);
            for (f, p) in freqs.iter().zip(&psd) {
                if *f >= lo && *f < hi {
                    est += p;
                    theory += spectrum.gd_m3(*f);
                    bins += 1;
                }
            }
            let ratio = est / theory;
            eprintln!("band {lo:.3}–{hi:.3}: {bins} bins, ratio {ratio:.4}");
            assert!(bins >= 12, "band {lo:.3}–{hi:.3} has {bins} bins");
            assert!(
                (ratio - 1.0).abs() < 0.12,
                "band {lo:.3}–{hi:.3} cycle/m: PSD ratio {ratio:.3}"
            );
            lo = hi;
        }
        // Above the band the profile carries no power.
        let above: f64 = freqs
            .iter()
            .zip(&psd)
            .filter(|(f, _)| **f > 3.5)
            .map(|(_, p)| p)
            .sum();
        let inside: f64 = freqs
            .iter()
            .zip(&psd)
            .filter(|(f, _)| **f > 0.5 && **f < 2.5)
            .map(|(_, p)| p)
            .sum();
        assert!(
            above < 1e-3 * inside,
            "power above the band: {above} vs {inside}"
        );
    }
}

/// RMS of a long profile matches the closed form sqrt(∫ Gd dn): class C 15.2 mm, D 30.5 mm.
#[test]
fn rms_matches_the_closed_form() {
    for (class, expected_mm) in [(RoadClass::C, 15.2), (RoadClass::D, 30.5)] {
        let road = RoadConfig::stationary(class)
            .synthesize(30_000.0, 5)
            .unwrap();
        let closed = IsoSpectrum {
            gd_n0_m3: class.gd_n0_m3(),
            waviness: 2.0,
        }
        .rms_m(0.011, 2.83);
        assert!((closed * 1e3 - expected_mm).abs() < 0.05);
        for z in [&road.left_m, &road.right_m] {
            let mean = z.iter().sum::<f64>() / z.len() as f64;
            let rms = (z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / z.len() as f64).sqrt();
            // Deterministic amplitudes: the mean square is the discrete sum of Gd·Δn over the
            // band (within 1 % of the integral at Δn = 0.0006 cycle/m); the finite record
            // (not a whole FFT period) and removing its mean leave a few per cent.
            assert!(
                (rms / closed - 1.0).abs() < 0.05,
                "{class:?}: rms {rms} vs {closed}"
            );
        }
    }
}

#[test]
fn same_seed_same_road_other_seed_other_road() {
    let config = RoadConfig::stationary(RoadClass::C);
    let a = config.synthesize(500.0, 7).unwrap();
    let b = config.synthesize(500.0, 7).unwrap();
    let c = config.synthesize(500.0, 8).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.left_m, c.left_m);
    // Left and right are independent by default: correlation near zero.
    let corr = correlation(&a.left_m, &a.right_m);
    assert!(corr.abs() < 0.3, "left/right correlation {corr}");
}

#[test]
fn track_coherence_sets_the_left_right_correlation() {
    let config = RoadConfig {
        track_coherence: 0.8,
        ..RoadConfig::stationary(RoadClass::C)
    };
    let road = config.synthesize(20_000.0, 3).unwrap();
    let corr = correlation(&road.left_m, &road.right_m);
    assert!((corr - 0.8).abs() < 0.1, "correlation {corr}");
}

#[test]
fn a_class_d_stretch_is_rougher_and_joins_without_a_step() {
    use roadsense::road::RoadSegment;
    let config = RoadConfig {
        segments: vec![
            RoadSegment {
                class: RoadClass::C,
                length_m: Some(400.0),
            },
            RoadSegment {
                class: RoadClass::D,
                length_m: Some(400.0),
            },
            RoadSegment {
                class: RoadClass::C,
                length_m: None,
            },
        ],
        ..RoadConfig::default()
    };
    let road = config.synthesize(1200.0, 9).unwrap();
    let rms = |a: usize, b: usize| {
        let z = &road.left_m[a..b];
        (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt()
    };
    let per_m = (1.0 / road.dx_m) as usize;
    let (c1, d, c2) = (
        rms(0, 390 * per_m),
        rms(410 * per_m, 790 * per_m),
        rms(810 * per_m, 1200 * per_m),
    );
    // D has twice the amplitude of C (Gd ×4).
    assert!(d / c1 > 1.5 && d / c2 > 1.5, "C {c1} D {d} C {c2}");
    let max_step = road
        .left_m
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    assert!(
        max_step < 0.01,
        "largest sample-to-sample step {max_step} m"
    );
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// The band-limiting filter of the metrics against scipy.signal.filtfilt
/// (golden values from `scripts/golden_filtfilt.py`, SciPy 1.17).
#[test]
fn zero_phase_highpass_matches_scipy_filtfilt() {
    let t = roadsense::io::Table::read_csv(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/filtfilt_scipy.csv"
    )))
    .unwrap();
    let (x, y) = (t.get("x").unwrap(), t.get("y").unwrap());
    let ours = roadsense::eval::metrics::highpass_zero_phase(x, 0.5, 1000.0);
    let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = ours
        .iter()
        .zip(y)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6 * scale, "worst {worst} vs scale {scale}");
}
