//! The wheelbase read-out on tiny data: the same fit from the same config, save and load,
//! causality, the noise levels, and bad input refused by name.

use roadsense::dataset::{DataConfig, generate};
use roadsense::estimators::Estimator;
use roadsense::estimators::wheelbase::{WheelbaseConfig, WheelbaseModel, WheelbaseReadout};
use roadsense::io::Table;
use roadsense::sensors::NoiseCase;
use roadsense::sim::{self, SimConfig};
use roadsense::wheel::Wheel;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("roadsense-wheelbase-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Ten 1.5 s runs of the paper's inputs and the measured speed, 40–80 km/h.
fn tiny_dataset(dir: &Path) -> PathBuf {
    let config: DataConfig = serde_json::from_value(serde_json::json!({
        "input_set": "paper+speed", "window": 16, "stride": 25,
        "scenarios": [{"name": "c", "runs": 10, "duration_s": 1.5, "speed_range_kmh": [40, 80]}],
        "validation_fraction": 0.2, "test_fraction": 0.1, "seed": 5
    }))
    .unwrap();
    let out = dir.join("ds");
    generate::generate(&config, &out, &|_, _| {}).unwrap();
    out
}

fn tiny_config(dir: &Path, ds: &Path, levels: &[f64]) -> PathBuf {
    let path = dir.join("readout.json");
    let config = serde_json::json!({
        "dataset": ds.display().to_string(),
        "wheelbase_m": 2.78, "shifts": 2,
        "taps": [{"every_samples": 5, "until_samples": 100}],
        "shifted_taps": [{"every_samples": 10, "until_samples": 50}],
        "blocks": {"length_samples": 50, "count": 4},
        "startup_edges_samples": [200],
        "fit_every_samples": 7, "startup_fit_every_samples": 3,
        "noise_levels": levels, "noise_runs_every": 2,
        "load_transfer": {"vehicle": Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/vehicle/paper_sedan.json").display().to_string()}
    });
    std::fs::write(&path, serde_json::to_vec_pretty(&config).unwrap()).unwrap();
    path
}

/// A 1.5 s run of the nonlinear plant at 55 km/h, optionally with noise case 2.
fn run(noise: NoiseCase) -> Table {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut c = SimConfig::load(&root.join("configs/sim/c60.json")).unwrap();
    c.duration_s = 1.5;
    c.speed_kmh = Some(55.0);
    c.noise = noise;
    c.seed = 77;
    sim::simulate(&c, &sim::road_for(&c, None).unwrap()).unwrap()
}

fn rms_force_error(est: &roadsense::estimators::Estimates, run: &Table) -> f64 {
    let mut s = 0.0;
    let mut n = 0;
    for w in Wheel::ALL {
        let truth = run
            .column(&roadsense::wheel::wheel_column("fz", w, "n"), "run")
            .unwrap();
        for (a, b) in est.fz_n[w].iter().zip(truth) {
            s += (a - b) * (a - b);
            n += 1;
        }
    }
    (s / n as f64).sqrt()
}

#[test]
fn the_same_config_fits_the_same_bytes_and_a_loaded_read_out_estimates_the_same() {
    let dir = scratch("persist");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0]);
    let config = WheelbaseConfig::load(&path).unwrap();
    let a = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    let b = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    assert_eq!(a.weights, b.weights, "the fit is deterministic");
    assert_eq!(a.meta.weights_sha256, b.meta.weights_sha256);
    a.save(&dir.join("model")).unwrap();
    let mut loaded = WheelbaseReadout::load(&dir.join("model")).unwrap();
    let r = run(NoiseCase::None);
    let direct = a.run(&r, "run").unwrap();
    let again = loaded.estimate(&r, "run").unwrap();
    for w in Wheel::ALL {
        assert_eq!(direct.fz_n[w], again.fz_n[w]);
        assert_eq!(direct.road_m[w], again.road_m[w]);
    }
    // A fit, not noise: the forces' RMS error is well below their spread about the static
    // load (the car's forces vary by several hundred newtons on class C at 55 km/h).
    let err = rms_force_error(&direct, &r);
    let mut spread = 0.0;
    let mut n = 0;
    for w in Wheel::ALL {
        let f = r
            .column(&roadsense::wheel::wheel_column("fz", w, "n"), "run")
            .unwrap();
        let mean = f.iter().sum::<f64>() / f.len() as f64;
        spread += f.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>();
        n += f.len();
    }
    let spread = (spread / n as f64).sqrt();
    eprintln!("error {err:.1} N, spread {spread:.1} N");
    assert!(err < 0.8 * spread, "error {err:.1} N, spread {spread:.1} N");
    // An edited weights file is refused by name.
    let weights = dir.join("model").join("weights.bin");
    let mut bytes = std::fs::read(&weights).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&weights, &bytes).unwrap();
    let e = WheelbaseReadout::load(&dir.join("model"))
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("weights.bin"), "{e}");
}

#[test]
fn an_estimate_uses_its_own_and_earlier_samples_only() {
    let dir = scratch("causal");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0, 1.0, 3.0]);
    let config = WheelbaseConfig::load(&path).unwrap();
    let model = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    assert_eq!(model.meta.readouts, 2 * 3);
    let full = run(NoiseCase::Case2);
    let whole = model.run(&full, "run").unwrap();
    // The same run cut at sample 900: every estimate before the cut is the same.
    let cut = 900;
    let mut short = Table::new();
    for name in full.names() {
        short.push(name, full.column(name, "run").unwrap()[..cut].to_vec());
    }
    let part = model.run(&short, "run").unwrap();
    for w in Wheel::ALL {
        assert_eq!(&whole.fz_n[w][..cut], &part.fz_n[w][..]);
        assert_eq!(&whole.road_m[w][..cut], &part.road_m[w][..]);
    }
    // Under noise case 2 the noise-adaptive read-out beats the clean one fitted alone.
    let clean_path = tiny_config(&dir, &ds, &[0.0]);
    let clean = WheelbaseModel::fit(
        &WheelbaseConfig::load(&clean_path).unwrap(),
        &clean_path,
        &|_| {},
    )
    .unwrap();
    let (adaptive, plain) = (
        rms_force_error(&whole, &full),
        rms_force_error(&clean.run(&full, "run").unwrap(), &full),
    );
    eprintln!("adaptive {adaptive:.0} N, clean fit {plain:.0} N");
    assert!(
        adaptive < plain,
        "noise case 2: adaptive {adaptive:.0} N, clean fit {plain:.0} N"
    );
}

#[test]
fn a_config_or_run_without_what_the_read_out_needs_is_refused_by_name() {
    let dir = scratch("refuse");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0]);
    let mut config = WheelbaseConfig::load(&path).unwrap();
    config.inputs.push("meas_zs_m".into());
    let e = WheelbaseModel::fit(&config, &path, &|_| {})
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("inputs") && e.contains("meas_zs_m"), "{e}");
    config.inputs.pop();
    config.shifts = 9;
    let e = config.validate("readout.json").unwrap_err().to_string();
    assert!(e.contains("shifts"), "{e}");
    config.shifts = 2;
    config.load_transfer.as_mut().unwrap().lowpass_hz = 0.0;
    let e = config.validate("readout.json").unwrap_err().to_string();
    assert!(e.contains("load_transfer.lowpass_hz"), "{e}");
    config.load_transfer.as_mut().unwrap().lowpass_hz = 2.0;
    // A log without the measured speed.
    let model = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    let full = run(NoiseCase::None);
    let mut no_speed = Table::new();
    for name in full.names() {
        if name != "meas_speed_mps" {
            no_speed.push(name, full.column(name, "run").unwrap().to_vec());
        }
    }
    let e = model
        .run(&no_speed, "log.csv")
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("meas_speed_mps") && e.contains("log.csv"), "{e}");
}

/// A noise-adaptive read-out carries the level of least expected error in its `model.json`
/// (one signal floor per input, then 3 + 3 per input for each pair of adjacent levels); a
/// file whose table has lost a value is refused by its field name on loading.
#[test]
fn a_read_out_with_a_broken_noise_criterion_is_refused_by_name() {
    let dir = scratch("criterion");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0, 1.0, 3.0]);
    let config = WheelbaseConfig::load(&path).unwrap();
    let model = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    let n = model.meta.noise_reference.len();
    assert_eq!(model.meta.noise_criterion.len(), n + 2 * (3 + 3 * n));
    let folder = dir.join("readout");
    model.save(&folder).unwrap();
    assert!(WheelbaseModel::load(&folder).is_ok());
    let file = folder.join("model.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    json["noise_criterion"].as_array_mut().unwrap().pop();
    std::fs::write(&file, json.to_string()).unwrap();
    let e = WheelbaseModel::load(&folder)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("noise_criterion") && e.contains("model.json"),
        "{e}"
    );
}

/// The per-sample step a car runs gives the whole-run estimate, also after the stream has
/// dropped samples its taps no longer reach (a 0.5 s history: dropped after 1.2 s).
#[test]
fn the_stream_step_is_the_whole_run_estimate() {
    let dir = scratch("stream");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0, 1.0, 3.0]);
    let mut config = WheelbaseConfig::load(&path).unwrap();
    config.max_history_s = 0.5;
    let model = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    let run = run(NoiseCase::Case1);
    let whole = model.run(&run, "run").unwrap();
    let columns: Vec<&[f64]> = model
        .meta
        .input_names
        .iter()
        .map(|n| run.column(n, "run").unwrap())
        .collect();
    let speed = run.column("meas_speed_mps", "run").unwrap();
    let mut stream = model.stream();
    let mut worst: f64 = 0.0;
    for k in 0..run.rows() {
        let x: Vec<f64> = columns.iter().map(|c| c[k]).collect();
        let y = stream.step(&x, speed[k]);
        for w in Wheel::ALL {
            worst = worst.max((y[w.index()] - whole.fz_n[w][k]).abs());
            worst = worst.max(1e4 * (y[4 + w.index()] - whole.road_m[w][k]).abs());
        }
    }
    assert!(worst < 1e-6, "largest difference {worst:e} (N, or 0.1 mm)");
}

/// The read-out checked by an independent NumPy implementation of its definition
/// (scripts/check_wheelbase.py: features, start-up bands, the noise meter and blend, the load
/// transfer) on a noisy run, where python3 with NumPy is installed (CI installs it); the
/// check fails on an estimate moved by 1 mN.
#[test]
fn an_independent_numpy_implementation_gives_the_same_estimates() {
    let numpy = std::process::Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !numpy {
        eprintln!("skipped: python3 with NumPy is not installed");
        return;
    }
    let dir = scratch("numpy");
    let ds = tiny_dataset(&dir);
    let path = tiny_config(&dir, &ds, &[0.0, 1.0, 3.0]);
    let config = WheelbaseConfig::load(&path).unwrap();
    let model = WheelbaseModel::fit(&config, &path, &|_| {}).unwrap();
    let folder = dir.join("readout");
    model.save(&folder).unwrap();
    let run = run(NoiseCase::Case1);
    let mut est = model.run(&run, "run").unwrap();
    let (run_csv, est_csv) = (dir.join("run.csv"), dir.join("est.csv"));
    std::fs::write(&run_csv, run.to_csv_bytes()).unwrap();
    let t = run.column("t_s", "run").unwrap();
    std::fs::write(&est_csv, est.to_table(t).to_csv_bytes()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_wheelbase.py");
    let check = || {
        std::process::Command::new("python3")
            .arg(&script)
            .arg(&folder)
            .arg(&run_csv)
            .arg(&est_csv)
            .output()
            .expect("python3 runs")
    };
    let o = check();
    assert!(
        o.status.success(),
        "NumPy disagrees: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    est.fz_n[Wheel::Rr][700] += 1e-3;
    std::fs::write(&est_csv, est.to_table(t).to_csv_bytes()).unwrap();
    assert!(!check().status.success(), "a 1 mN change went unnoticed");
}
