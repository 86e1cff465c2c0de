//! Random search through the binary: trials are a pure function of (seed, k), a local pool
//! of worker processes finishes them, a re-run skips them, `--summarize` ranks them, and a
//! bad search config is refused with the field named.

use roadsense::dataset::{DataConfig, generate};
use roadsense::train::search::SearchConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roadsense-search-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn roadsense(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_roadsense"))
        .args(args)
        .output()
        .unwrap()
}

/// A tiny dataset, a base train config (with the shipped models' memory front-end and skip
/// path) and a 4-trial search over it.
fn setup(dir: &Path) -> PathBuf {
    let config: DataConfig = serde_json::from_str(
        r#"{"input_set": "paper", "window": 16, "stride": 25,
            "scenarios": [{"name": "c60", "runs": 5, "duration_s": 1.3, "speed_kmh": 60}],
            "validation_fraction": 0.2, "test_fraction": 0.2, "seed": 3}"#,
    )
    .unwrap();
    generate::generate(&config, &dir.join("ds"), &|_, _| {}).unwrap();
    std::fs::write(
        dir.join("base.json"),
        r#"{"dataset": "ds", "checkpoint": "unused", "model": {"inputs": 5, "layers": 1, "hidden": 4, "linear_skip": true,
              "memory": {"delays_s": [0.003], "laguerre": [{"time_constant_s": 0.01, "order": 2}]}},
            "max_epochs": 50, "initial_learning_rate": 0.01, "learning_rate_drop_period_epochs": 20,
            "learning_rate_drop_factor": 0.5, "mini_batch_size": 16, "seed": 1}"#,
    )
    .unwrap();
    let search = dir.join("search.json");
    std::fs::write(
        &search,
        r#"{"base": "base.json", "trials": 4, "seed": 9,
            "space": {"initial_learning_rate": {"type": "log-uniform", "min": 0.001, "max": 0.02},
                      "hidden": {"type": "choice", "values": [3, 5]},
                      "window": {"type": "int", "min": 8, "max": 20},
                      "max_epochs": {"type": "int", "min": 100, "max": 800}},
            "budget": {"max_epochs": 3},
            "halving": {"rungs_epochs": [1], "keep_fraction": 0.5, "min_trials": 2}}"#,
    )
    .unwrap();
    search
}

#[test]
fn trials_are_a_pure_function_of_seed_and_index() {
    let dir = scratch("pure");
    let path = setup(&dir);
    let a = SearchConfig::load(&path).unwrap();
    let b = SearchConfig::load(&path).unwrap();
    assert_eq!(a.trial(2), b.trial(2));
    assert_ne!(a.trial(2), a.trial(3));
    let (p, _) = a.trial(1);
    let lr = p["initial_learning_rate"].as_f64().unwrap();
    assert!((0.001..=0.02).contains(&lr));
    let w = p["window"].as_i64().unwrap();
    assert!((8..=20).contains(&w));
}

#[test]
fn pool_runs_all_trials_rerun_skips_and_summary_ranks() {
    let dir = scratch("pool");
    let search = setup(&dir);
    let out = dir.join("out");
    let (s, o) = (search.to_str().unwrap(), out.to_str().unwrap());
    let first = roadsense(&["search", "--config", s, "--out", o, "--jobs", "2"]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    for k in 0..4 {
        let r = roadsense::train::search::read_result(&out, k).expect("result written");
        assert_eq!(r.trial, k);
        assert!(r.epochs <= 3, "budget caps epochs");
        assert_eq!(
            r.config.window,
            Some(r.params["window"].as_u64().unwrap() as usize)
        );
        // Validation and test MRMSE per output (runs of 1.3 s, scored after 1 s).
        for scores in [&r.validation_mrmse, &r.test_mrmse] {
            assert_eq!(scores.len(), 8, "{r:?}");
            assert!(scores.values().all(|v| v.is_finite() && *v > 0.0), "{r:?}");
        }
        assert!(r.test_force_mrmse_n.unwrap() > 0.0);
    }
    let board = std::fs::read_to_string(out.join("leaderboard.csv")).unwrap();
    assert_eq!(board.lines().count(), 5, "{board}");
    assert!(out.join("best-train.json").exists());
    assert!(out.join("plots").join("initial_learning_rate.png").exists());
    let before = std::fs::read(out.join("trials/trial-0002/result.json")).unwrap();
    let again = roadsense(&["search", "--config", s, "--out", o]);
    assert!(again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("4 trials already finished"));
    assert_eq!(
        before,
        std::fs::read(out.join("trials/trial-0002/result.json")).unwrap()
    );
    let summary = roadsense(&["search", "--summarize", o]);
    assert!(summary.status.success());
}

#[test]
fn bad_search_configs_are_refused_naming_the_field() {
    let dir = scratch("bad");
    let search = setup(&dir);
    let text = std::fs::read_to_string(&search).unwrap();
    for (bad, field) in [
        (
            text.replace(r#""min": 8, "max": 20"#, r#""min": 20, "max": 8"#),
            "space.window",
        ),
        (text.replace(r#""hidden""#, r#""hiden""#), "space.hiden"),
        (
            text.replace(
                r#""min": 0.001, "max": 0.02"#,
                r#""min": 0.02, "max": 0.02"#,
            ),
            "space.initial_learning_rate",
        ),
    ] {
        std::fs::write(&search, bad).unwrap();
        let o = roadsense(&[
            "search",
            "--config",
            search.to_str().unwrap(),
            "--out",
            dir.join("o").to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(field), "{field}: {err}");
    }
}
