//! Issue 18's cases through the binary, as an adversarial user meets them: nothing saved is
//! lost (datasets, checkpoints, logged runs), bad values are refused by name, an interrupted
//! `train` exits 130, a config with a byte-order mark reads.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn roadsense(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A data config of `runs` short runs (validation fraction as given) written to `path`.
fn data_config(path: &Path, runs: usize, validation_fraction: f64) {
    std::fs::write(
        path,
        format!(
            r#"{{"input_set": "paper", "window": 16, "stride": 25,
                "scenarios": [{{"name": "c60", "runs": {runs}, "duration_s": 0.6, "speed_kmh": 60}}],
                "validation_fraction": {validation_fraction}, "test_fraction": 0.2, "seed": 3}}"#
        ),
    )
    .unwrap();
}

/// A dataset of `runs` short runs made by the binary in `dir/name` (its config beside it).
fn dataset(dir: &Path, name: &str, runs: usize, validation_fraction: f64) -> PathBuf {
    let (config, out) = (dir.join(format!("{name}.json")), dir.join(name));
    data_config(&config, runs, validation_fraction);
    let o = roadsense(&["dataset", "--config", s(&config), "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    out
}

fn train_config(path: &Path, dataset: &Path, checkpoint: &Path, epochs: usize) {
    std::fs::write(
        path,
        format!(
            r#"{{"dataset": "{}", "checkpoint": "{}",
                "model": {{"inputs": 5, "layers": 1, "hidden": 4, "dropout": 0.0}},
                "max_epochs": {epochs}, "initial_learning_rate": 0.01,
                "learning_rate_drop_period_epochs": 2, "learning_rate_drop_factor": 0.5,
                "mini_batch_size": 8, "seed": 1}}"#,
            dataset.display(),
            checkpoint.display()
        ),
    )
    .unwrap();
}

/// `dataset` over a dataset another config made is refused and leaves it as it was; the
/// same config resumes; `--force` replaces it.
#[test]
fn a_dataset_of_another_config_is_not_overwritten() {
    let dir = scratch("dataset");
    let (a, b, out) = (dir.join("a.json"), dir.join("b.json"), dir.join("ds"));
    data_config(&a, 5, 0.2);
    data_config(&b, 6, 0.2);
    assert!(
        roadsense(&["dataset", "--config", s(&a), "--out", s(&out)])
            .status
            .success()
    );
    let manifest = std::fs::read(out.join("manifest.json")).unwrap();
    let again = roadsense(&["dataset", "--config", s(&a), "--out", s(&out)]);
    assert!(again.status.success(), "{}", stderr(&again));
    let other = roadsense(&["dataset", "--config", s(&b), "--out", s(&out)]);
    assert_eq!(other.status.code(), Some(1));
    assert!(stderr(&other).contains("--force"), "{}", stderr(&other));
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), manifest);
    // An unfinished dataset of another config (its manifest not yet written) is refused too.
    std::fs::remove_file(out.join("manifest.json")).unwrap();
    let unfinished = roadsense(&["dataset", "--config", s(&b), "--out", s(&out)]);
    assert_eq!(unfinished.status.code(), Some(1), "{}", stderr(&unfinished));
    let forced = roadsense(&["dataset", "--config", s(&b), "--out", s(&out), "--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["runs"].as_array().unwrap().len(), 6);
}

/// `train --resume` with state.json gone is refused (it retrained and overwrote best.bpk);
/// so is a fresh training into that folder. A dataset without validation runs is refused
/// before anything is written.
#[test]
fn an_incomplete_checkpoint_is_not_overwritten_and_validation_runs_are_required() {
    let dir = scratch("resume");
    let ds = dataset(&dir, "ds", 5, 0.2);
    let (cfg, ck) = (dir.join("train.json"), dir.join("ck"));
    train_config(&cfg, &ds, &ck, 2);
    let first = roadsense(&["train", "--config", s(&cfg)]);
    assert!(first.status.success(), "{}", stderr(&first));
    let best = std::fs::read(ck.join("best.bpk")).unwrap();
    std::fs::remove_file(ck.join("state.json")).unwrap();
    for args in [
        vec!["train", "--config", s(&cfg), "--resume"],
        vec!["train", "--config", s(&cfg)],
    ] {
        let o = roadsense(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("incomplete checkpoint"),
            "{}",
            stderr(&o)
        );
        assert_eq!(std::fs::read(ck.join("best.bpk")).unwrap(), best);
    }
    // No validation runs: refused by name, no checkpoint made.
    let ds0 = dataset(&dir, "ds0", 5, 0.0);
    let (cfg0, ck0) = (dir.join("train0.json"), dir.join("ck0"));
    train_config(&cfg0, &ds0, &ck0, 2);
    let o = roadsense(&["train", "--config", s(&cfg0)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("no validation windows"),
        "{}",
        stderr(&o)
    );
    assert!(!ck0.join("best.bpk").exists());
}

/// Ctrl-C (SIGINT) during `train` keeps the last epoch's checkpoint and exits 130, so
/// `train && export` stops there.
#[test]
fn an_interrupted_train_exits_130_and_resumes() {
    let dir = scratch("sigint");
    let ds = dataset(&dir, "ds", 5, 0.2);
    let (cfg, ck) = (dir.join("train.json"), dir.join("ck"));
    train_config(&cfg, &ds, &ck, 100_000);
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args(["train", "--config", s(&cfg)])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the first epoch's checkpoint, then interrupt.
    let start = std::time::Instant::now();
    while !ck.join("state.json").exists() {
        assert!(start.elapsed().as_secs() < 120, "no checkpoint after 120 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // SAFETY: kill(2) on our own child's pid with SIGINT has no memory effects here.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ck.join("state.json")).unwrap()).unwrap();
    assert!(state["next_epoch"].as_u64().unwrap() >= 1);
}

/// `infer --out` naming the input run (however spelled) or its sidecar is refused and the
/// logged run is left as it was.
#[test]
fn infer_refuses_to_write_over_its_input() {
    let dir = scratch("infer");
    let run = dir.join("run.csv");
    let sim = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--out",
        s(&run),
    ]);
    assert!(sim.status.success(), "{}", stderr(&sim));
    let before = std::fs::read(&run).unwrap();
    let spelled = dir.join(".").join("run.csv");
    for out in [run.clone(), spelled, dir.join("run.json")] {
        let o = roadsense(&[
            "infer",
            "--estimator",
            "dkf-ui",
            "--input",
            s(&run),
            "--out",
            s(&out),
        ]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains("that is the input"), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read(&run).unwrap(), before);
}

/// A config saved with a UTF-8 byte-order mark reads as the same config.
#[test]
fn a_config_with_a_byte_order_mark_reads() {
    let dir = scratch("bom");
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sim/c60.json"))
            .unwrap();
    let cfg = dir.join("c60.json");
    // The sim config names its vehicle relative to itself: point it at the repo's.
    let text = text.replace(
        "../vehicle/",
        &format!("{}/configs/vehicle/", env!("CARGO_MANIFEST_DIR")),
    );
    std::fs::write(&cfg, format!("\u{feff}{text}")).unwrap();
    let o = roadsense(&[
        "simulate",
        "--config",
        s(&cfg),
        "--out",
        s(&dir.join("r.csv")),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A negative load is read as a number (not as a flag) and refused by name.
#[test]
fn tire_refuses_a_negative_load_by_name() {
    let o = roadsense(&[
        "tire",
        "--tir",
        "configs/tires/sedan_245_40R18_pac2002.tir",
        "--fz-n",
        "-5",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("--fz-n"), "{}", stderr(&o));
}

/// One absurd sample (1e300) in a logged run stops DKF-UI and the LSTM with its column and
/// line (it turned every later DKF-UI row into NaN, exit 0), and nothing is written.
#[test]
fn an_absurd_measurement_stops_the_estimators_with_its_line() {
    let dir = scratch("outlier");
    let run = dir.join("run.csv");
    let sim = roadsense(&[
        "simulate",
        "--config",
        "configs/sim/c60.json",
        "--out",
        s(&run),
    ]);
    assert!(sim.status.success(), "{}", stderr(&sim));
    let original = roadsense::io::Table::read_csv(&run).unwrap();
    let mut table = roadsense::io::Table::new();
    for name in original.names() {
        let mut col = original.get(name).unwrap().to_vec();
        if name == "meas_zs_ddot_mps2" {
            col[500] = 1e300; // row 500: line 502 of the CSV
        }
        table.push(name.clone(), col);
    }
    std::fs::write(&run, table.to_csv_bytes()).unwrap();
    for args in [
        vec!["infer", "--estimator", "dkf-ui"],
        vec![
            "infer",
            "--estimator",
            "lstm",
            "--checkpoint",
            "checkpoints/paper",
        ],
    ] {
        let out = dir.join("est.csv");
        let mut all = args.clone();
        all.extend(["--input", s(&run), "--out", s(&out)]);
        let o = roadsense(&all);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(
            err.contains("meas_zs_ddot_mps2") && err.contains("502"),
            "{args:?}: {err}"
        );
        assert!(!out.exists());
    }
}

/// A flipped byte in a checkpoint's weights, or an edited checkpoint.json, is caught on load
/// by the SHA-256 sums state.json records, naming the file; a checkpoint without sums (written
/// before them) with a std of 0 in its normalisation is refused by field; a dataset whose
/// manifest was edited is refused naming manifest.json. Stale temporaries of killed writers
/// go when training resumes there.
#[test]
fn corrupted_or_edited_artefacts_are_refused_naming_the_file() {
    let dir = scratch("integrity");
    let ds = dataset(&dir, "ds", 5, 0.2);
    let (cfg, ck) = (dir.join("train.json"), dir.join("ck"));
    train_config(&cfg, &ds, &ck, 2);
    assert!(roadsense(&["train", "--config", s(&cfg)]).status.success());
    let run = dir.join("run.csv");
    assert!(
        roadsense(&[
            "simulate",
            "--config",
            "configs/sim/c60.json",
            "--out",
            s(&run)
        ])
        .status
        .success()
    );
    let infer = |ck: &Path| {
        roadsense(&[
            "infer",
            "--estimator",
            "lstm",
            "--checkpoint",
            s(ck),
            "--input",
            s(&run),
            "--out",
            s(&dir.join("est.csv")),
        ])
    };
    assert!(infer(&ck).status.success());
    let flip = |path: &Path| {
        let mut b = std::fs::read(path).unwrap();
        let k = b.len() - 10;
        b[k] ^= 1;
        std::fs::write(path, b).unwrap();
    };
    // A flipped byte in best.bpk.
    let bad = dir.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    for e in std::fs::read_dir(&ck).unwrap().flatten() {
        std::fs::copy(e.path(), bad.join(e.file_name())).unwrap();
    }
    let good_best = std::fs::read(bad.join("best.bpk")).unwrap();
    flip(&bad.join("best.bpk"));
    let o = infer(&bad);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("best.bpk") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    std::fs::write(bad.join("best.bpk"), good_best).unwrap();
    // An edited normalisation (std 0): the sum of checkpoint.json catches it ...
    let meta_path = bad.join("checkpoint.json");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
    meta["normalization"]["input_std"][0] = serde_json::json!(0.0);
    std::fs::write(&meta_path, serde_json::to_vec_pretty(&meta).unwrap()).unwrap();
    let o = infer(&bad);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("checkpoint.json") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    // ... and without sums (an old checkpoint) the std itself is refused by field.
    let state_path = bad.join("state.json");
    let mut state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&state_path).unwrap()).unwrap();
    state.as_object_mut().unwrap().remove("checksums");
    std::fs::write(&state_path, serde_json::to_vec_pretty(&state).unwrap()).unwrap();
    let o = infer(&bad);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("normalization.input_std"),
        "{}",
        stderr(&o)
    );
    // An edited dataset manifest.
    let mut manifest = std::fs::read_to_string(ds.join("manifest.json")).unwrap();
    manifest = manifest.replacen("\"train_windows\": ", "\"train_windows\": 1", 1);
    std::fs::write(ds.join("manifest.json"), manifest).unwrap();
    let stale = ck.join(".best.bpk.tmp-99999999");
    std::fs::write(&stale, b"half").unwrap();
    train_config(&cfg, &ds, &ck, 3);
    let o = roadsense(&["train", "--config", s(&cfg), "--resume"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("manifest.json") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    // The stale temporary goes on the next training there (the dataset is fixed first).
    assert!(
        roadsense(&[
            "dataset",
            "--config",
            s(&dir.join("ds.json")),
            "--out",
            s(&ds),
            "--force"
        ])
        .status
        .success()
    );
    let o = roadsense(&["train", "--config", s(&cfg), "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stale.exists());
}

/// Numeric fields outside their documented ranges are refused by name before anything is
/// computed (they were accepted, or aborted on allocation).
#[test]
fn out_of_range_fields_are_refused_by_name() {
    let dir = scratch("ranges");
    let ds = dataset(&dir, "ds", 5, 0.2);
    let (cfg, ck) = (dir.join("train.json"), dir.join("ck"));
    train_config(&cfg, &ds, &ck, 2);
    let base: serde_json::Value = serde_json::from_slice(&std::fs::read(&cfg).unwrap()).unwrap();
    for (field, value) in [
        ("gradient_clip_norm", serde_json::json!(-1.0)),
        ("weight_decay", serde_json::json!(-0.1)),
        ("adam_epsilon", serde_json::json!(0.0)),
        ("force_loss_weight", serde_json::json!(-1.0)),
        ("max_epochs", serde_json::json!(0)),
    ] {
        let mut c = base.clone();
        c[field] = value;
        std::fs::write(&cfg, c.to_string()).unwrap();
        let o = roadsense(&["train", "--config", s(&cfg)]);
        assert_eq!(o.status.code(), Some(1), "{field}");
        assert!(stderr(&o).contains(field), "{field}: {}", stderr(&o));
    }
    let mut c = base.clone();
    c["model"]["hidden"] = serde_json::json!(100_000_000usize);
    std::fs::write(&cfg, c.to_string()).unwrap();
    let o = roadsense(&["train", "--config", s(&cfg)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("model.hidden") || stderr(&o).contains("hidden"),
        "{}",
        stderr(&o)
    );
    assert!(!ck.exists(), "nothing written");
    // Data and simulation sizes that would not fit in memory.
    let data = dir.join("huge.json");
    std::fs::write(
        &data,
        r#"{"input_set": "paper", "seed": 1, "scenarios": [{"name": "x", "runs": 100000, "duration_s": 3600, "speed_kmh": 60}]}"#,
    )
    .unwrap();
    let o = roadsense(&[
        "dataset",
        "--config",
        s(&data),
        "--out",
        s(&dir.join("huge")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("scenarios"), "{}", stderr(&o));
    let short = dir.join("short.json");
    std::fs::write(
        &short,
        r#"{"input_set": "paper", "seed": 1, "window": 2000, "scenarios": [{"name": "x", "runs": 2, "duration_s": 1, "speed_kmh": 60}]}"#,
    )
    .unwrap();
    let o = roadsense(&[
        "dataset",
        "--config",
        s(&short),
        "--out",
        s(&dir.join("short")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("field window"), "{}", stderr(&o));
    let sim = dir.join("long.json");
    std::fs::write(&sim, r#"{"duration_s": 1e12, "speed_kmh": 60}"#).unwrap();
    let o = roadsense(&[
        "simulate",
        "--config",
        s(&sim),
        "--out",
        s(&dir.join("r.csv")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("duration_s"), "{}", stderr(&o));
    // An eval whose settling time outlasts its runs, or whose band limit is above Nyquist.
    let root = env!("CARGO_MANIFEST_DIR");
    std::fs::write(
        dir.join("s.json"),
        format!(r#"{{"duration_s": 2.0, "speed_kmh": 60, "vehicle": "{root}/configs/vehicle/paper_sedan.json"}}"#),
    )
    .unwrap();
    for (extra, field) in [
        (r#""settle_s": 5.0"#, "settle_s"),
        (r#""road_cutoff_hz": 600.0"#, "road_cutoff_hz"),
    ] {
        let eval = dir.join("eval.json");
        std::fs::write(
            &eval,
            format!(
                r#"{{"scenario": "s.json", "seeds": [1, 2, 3, 4, 5], {extra},
                   "estimators": [{{"label": "d", "kind": "dkf-ui"}}]}}"#
            ),
        )
        .unwrap();
        let o = roadsense(&["eval", "--config", s(&eval), "--out", s(&dir.join("ev"))]);
        assert_eq!(o.status.code(), Some(1), "{field}");
        assert!(stderr(&o).contains(field), "{field}: {}", stderr(&o));
    }
}

/// A run whose column names hold a comma or a quote (an imported log's) writes a CSV that
/// reads back with the same names (the header was joined with commas, unquoted).
#[test]
fn odd_column_names_survive_a_csv_round_trip() {
    let dir = scratch("csvnames");
    let mut t = roadsense::io::Table::new();
    t.push("t_s", vec![0.0, 0.001]);
    t.push("force, \"lf\"", vec![1.0, 2.0]);
    let path = dir.join("t.csv");
    roadsense::io::write_atomic(&path, &t.to_csv_bytes()).unwrap();
    let back = roadsense::io::Table::read_csv(&path).unwrap();
    assert_eq!(back.names(), t.names());
    assert_eq!(back.get("force, \"lf\"").unwrap(), &[1.0, 2.0]);
}

/// An eval config's estimator kind is one of dkf-ui and lstm; anything else is refused with
/// the file and the value (it once loaded as an LSTM).
#[test]
fn an_unknown_estimator_kind_is_refused() {
    let dir = scratch("kind");
    let eval = dir.join("eval.json");
    std::fs::write(
        &eval,
        r#"{"scenario": "s.json", "seeds": [1, 2, 3, 4, 5], "estimators": [{"label": "k", "kind": "kalman"}]}"#,
    )
    .unwrap();
    let o = roadsense(&["eval", "--config", s(&eval), "--out", s(&dir.join("ev"))]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("eval.json") && err.contains("kalman") && err.contains("dkf-ui"),
        "{err}"
    );
}
