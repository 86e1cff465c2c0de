//! Datasets: generation, determinism, splits, windows as views, resume, import, bad input.

use roadsense::dataset::{DataConfig, Dataset, Split, generate, import};
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-ds-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn tiny(decimation: usize, split: &str) -> DataConfig {
    let text = format!(
        r#"{{
        "input_set": "body+wheels", "window": 20, "stride": 7, "decimation": {decimation},
        "scenarios": [
            {{"name": "c60", "runs": 4, "duration_s": 0.5, "speed_kmh": 60}},
            {{"name": "fast", "runs": 3, "duration_s": 0.4, "speed_range_kmh": [40, 90],
              "randomize": {{"sprung_mass_fraction": 0.15, "tire_stiffness_fraction": 0.1}}}}
        ],
        "validation_fraction": 0.15, "test_fraction": 0.3, "split": "{split}", "seed": 5
    }}"#
    );
    let c: DataConfig = serde_json::from_str(&text).unwrap();
    c.validate("tiny").unwrap();
    c
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<_> = std::fs::read_dir(dir.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    out.sort();
    out.push((
        "manifest.json".into(),
        std::fs::read(dir.join("manifest.json")).unwrap(),
    ));
    out
}

#[test]
fn generation_is_deterministic_split_by_run_and_normalised_on_training_runs() {
    let (a, b) = (scratch("a"), scratch("b"));
    let config = tiny(1, "by-run");
    generate::generate(&config, &a, &|_, _| {}).unwrap();
    generate::generate(&config, &b, &|_, _| {}).unwrap();
    assert_eq!(files(&a), files(&b), "same config and seed, same bytes");
    let ds = Dataset::load(&a).unwrap();
    assert_eq!(ds.runs.len(), 7);
    // By run: a run's windows are all in one split, and every split is used.
    let train = ds.windows(Split::Train);
    let test = ds.windows(Split::Test);
    let val = ds.windows(Split::Validation);
    assert!(!train.is_empty() && !test.is_empty() && !val.is_empty());
    for w in &test {
        assert!(
            train.iter().all(|t| t.run != w.run),
            "test run {} leaks into training",
            w.run
        );
    }
    // Window count: ends from (window−1)·decimation in steps of stride.
    let expected: usize = ds.runs.iter().map(|r| (r.samples - 19).div_ceil(7)).sum();
    assert_eq!(train.len() + val.len() + test.len(), expected);
    assert_eq!(ds.manifest.train_windows, train.len());
    // Normalisation from the training runs only, recomputed here independently.
    let train_runs: Vec<usize> = ds
        .manifest
        .runs
        .iter()
        .enumerate()
        .filter(|(_, e)| e.split == Split::Train)
        .map(|(i, _)| i)
        .collect();
    let mut values = Vec::new();
    for &i in &train_runs {
        for k in 0..ds.runs[i].samples {
            values.push(ds.runs[i].output(k)[0] as f64);
        }
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    assert!((ds.manifest.normalization.output_mean[0] - mean).abs() < 1e-6 * mean.abs());
    // Randomised runs differ in their parameter draws, recorded in the manifest.
    let scales: Vec<f64> = ds
        .manifest
        .runs
        .iter()
        .map(|r| r.parameter_scales[0])
        .collect();
    assert!(
        scales[..4].iter().all(|s| *s == 1.0)
            && scales[4..]
                .iter()
                .all(|s| (*s - 1.0).abs() <= 0.15 && *s != 1.0)
    );
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn windows_are_views_into_runs_with_decimation() {
    let dir = scratch("dec");
    let config = tiny(3, "by-run");
    generate::generate(&config, &dir, &|_, _| {}).unwrap();
    let ds = Dataset::load(&dir).unwrap();
    let w = ds.windows(Split::Train)[2];
    let mut x = Vec::new();
    ds.window_inputs(w, &mut x);
    assert_eq!(x.len(), 20 * 9);
    let n = &ds.manifest.normalization;
    let run = &ds.runs[w.run as usize];
    // Step 0 of the window is 19·3 samples before its end.
    let k = w.end as usize - 57;
    let expected = ((run.input(k)[4] as f64 - n.input_mean[4]) / n.input_std[4]) as f32;
    assert!((x[4] - expected).abs() < 1e-6);
    let mut y = Vec::new();
    ds.window_targets(w, &mut y);
    assert_eq!(y.len(), 8);
    // Memory: runs are stored once; windows are two integers each.
    assert_eq!(std::mem::size_of_val(&w), 8);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_leaky_shuffled_split_mixes_runs() {
    let dir = scratch("shuffled");
    generate::generate(&tiny(1, "shuffled-windows"), &dir, &|_, _| {}).unwrap();
    let ds = Dataset::load(&dir).unwrap();
    let (train, test) = (ds.windows(Split::Train), ds.windows(Split::Test));
    assert!(
        test.iter().any(|w| train.iter().any(|t| t.run == w.run)),
        "shuffled windows share runs"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_rerun_keeps_finished_runs_and_a_corrupted_file_is_refused() {
    let dir = scratch("resume");
    let config = tiny(1, "by-run");
    generate::generate(&config, &dir, &|_, _| {}).unwrap();
    let before = files(&dir);
    // Interrupted job: one run file missing, no manifest.
    std::fs::remove_file(dir.join("runs/run_00003.bin")).unwrap();
    std::fs::remove_file(dir.join("manifest.json")).unwrap();
    let kept = std::fs::metadata(dir.join("runs/run_00001.bin"))
        .unwrap()
        .modified()
        .unwrap();
    generate::generate(&config, &dir, &|_, _| {}).unwrap();
    assert_eq!(files(&dir), before, "the resumed dataset is the same");
    assert_eq!(
        std::fs::metadata(dir.join("runs/run_00001.bin"))
            .unwrap()
            .modified()
            .unwrap(),
        kept,
        "finished runs are not redone"
    );
    // Flip one byte of a run file: loading fails and names the file.
    let path = dir.join("runs/run_00002.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[100] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let err = Dataset::load(&dir).unwrap_err().to_string();
    assert!(
        err.contains("run_00002.bin") && err.contains("checksum"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_log_with_other_names_and_units_imports_to_the_same_data() {
    let dir = scratch("import");
    // A run as simulate writes it, then renamed and converted: rates in rad/s, heights in mm.
    let config: roadsense::sim::SimConfig =
        serde_json::from_str(r#"{"speed_kmh": 60, "duration_s": 1.0, "seed": 3}"#).unwrap();
    config.validate("t").unwrap();
    let road = roadsense::sim::road_for(&config, None).unwrap();
    let run = roadsense::sim::simulate(&config, &road).unwrap();
    let names = roadsense::dataset::input_names(roadsense::dataset::InputSet::Paper);
    let mut log = roadsense::io::Table::new();
    log.push("Time", run.get("t_s").unwrap().to_vec());
    let mut mapping = serde_json::json!({"input_set": "paper", "time": {"column": "Time"}, "columns": {}, "window": 20});
    for (i, name) in names
        .iter()
        .chain(roadsense::dataset::output_names().iter())
        .enumerate()
    {
        let (scale_to_log, back) = if name.ends_with("_dps") || name.ends_with("_dps2") {
            (std::f64::consts::PI / 180.0, 180.0 / std::f64::consts::PI)
        } else if name.ends_with("_m") {
            (1000.0, 0.001)
        } else {
            (1.0, 1.0)
        };
        let col = format!("Chan{i}");
        log.push(
            col.clone(),
            run.get(name)
                .unwrap()
                .iter()
                .map(|v| v * scale_to_log)
                .collect(),
        );
        mapping["columns"][name] = serde_json::json!({"column": col, "scale": back});
    }
    let csv = dir.join("log.csv");
    std::fs::write(&csv, log.to_csv_bytes()).unwrap();
    let map_path = dir.join("mapping.json");
    std::fs::write(&map_path, mapping.to_string()).unwrap();
    let out = dir.join("ds");
    import::import(&csv, &map_path, &out, Split::Train).unwrap();
    let imported = Dataset::load(&out).unwrap();
    let direct = roadsense::dataset::generate::run_data(&run, &names, 1, 1000.0, "run").unwrap();
    let worst = imported.runs[0]
        .inputs
        .iter()
        .chain(&imported.runs[0].outputs)
        .zip(direct.inputs.iter().chain(&direct.outputs))
        .map(|(a, b)| ((a - b) / b.abs().max(1e-3)).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "imported data differ by {worst}");
    // Bad logs and mappings.
    let mut bad_map = mapping.clone();
    bad_map["columns"]["fz_lf_n"]["column"] = serde_json::json!("NoSuchChannel");
    std::fs::write(&map_path, bad_map.to_string()).unwrap();
    let err = import::import(&csv, &map_path, &dir.join("x"), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("NoSuchChannel") && err.contains("mapping.json"),
        "{err}"
    );
    std::fs::write(&map_path, mapping.to_string()).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let with_nan = {
        let mut l = lines.clone();
        let mut cells: Vec<String> = l[50].split(',').map(String::from).collect();
        cells[3] = "NaN".into();
        l[50] = cells.join(",");
        l.join("\n")
    };
    std::fs::write(&csv, with_nan).unwrap();
    let err = import::import(&csv, &map_path, &dir.join("y"), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(err.contains("line 51"), "{err}");
    lines.remove(300); // a gap in time
    std::fs::write(&csv, lines.join("\n")).unwrap();
    let err = import::import(&csv, &map_path, &dir.join("z"), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(err.contains("gaps") && err.contains("line 301"), "{err}");
    assert!(!dir.join("y/manifest.json").exists() && !dir.join("z/manifest.json").exists());
    // stride 0 (it looped until memory ran out) is refused by field; so is a one-row log
    // with window 1 (it panicked on the missing second time sample).
    let mut zero = mapping.clone();
    zero["stride"] = serde_json::json!(0);
    std::fs::write(&map_path, zero.to_string()).unwrap();
    let err = import::import(&csv, &map_path, &dir.join("s"), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(err.contains("field stride"), "{err}");
    let mut one = mapping.clone();
    one["window"] = serde_json::json!(1);
    std::fs::write(&map_path, one.to_string()).unwrap();
    std::fs::write(&csv, lines[..2].join("\n")).unwrap();
    let err = import::import(&csv, &map_path, &dir.join("w"), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(err.contains("fewer than one window"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unknown_scenario_field_is_an_error() {
    let dir = scratch("bad");
    let path = dir.join("d.json");
    std::fs::write(&path, r#"{"input_set": "paper", "seed": 1, "scenarios": [{"name": "x", "duration_s": 1, "speed_kmh": 60, "sped": 3}]}"#).unwrap();
    let err = DataConfig::load(&path).unwrap_err().to_string();
    assert!(err.contains("d.json") && err.contains("sped"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
