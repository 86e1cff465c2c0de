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
    // The leaderboard ranks by validation loss and carries each trial's own figures.
    let mut rows = csv::Reader::from_path(out.join("leaderboard.csv")).unwrap();
    let header = rows.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let mut last = f64::NEG_INFINITY;
    for (rank, row) in rows.records().enumerate() {
        let row = row.unwrap();
        assert_eq!(row[col("rank")].parse::<usize>().unwrap(), rank + 1);
        let k: usize = row[col("trial")].parse().unwrap();
        let r = roadsense::train::search::read_result(&out, k).unwrap();
        let loss: f64 = row[col("validation_loss")].parse().unwrap();
        assert!(
            (loss - r.validation_loss.unwrap()).abs() < 1e-6,
            "trial {k}"
        );
        assert!(loss >= last, "ranked by validation loss");
        last = loss;
        assert_eq!(row[col("hidden")], r.params["hidden"].to_string());
    }
    // best-train.json is a train config read relative to its own folder.
    let best = roadsense::train::TrainConfig::load(&out.join("best-train.json")).unwrap();
    assert_eq!(
        Path::new(&best.dataset),
        roadsense::io::normalize(&dir.join("ds"))
    );
    // A folder that is not there is refused by name, and nothing is claimed.
    let missing = dir.join("no-such-search");
    let m = roadsense(&["search", "--summarize", o, missing.to_str().unwrap()]);
    assert_eq!(m.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&m.stderr).contains("no-such-search"));
}

/// Every trial failing (the dataset is missing) is an error, not a leaderboard; once the
/// cause is fixed a re-run retries the failed trials and finishes them.
#[test]
fn failed_trials_fail_the_search_and_are_retried() {
    let dir = scratch("failed");
    let search = setup(&dir);
    let base = std::fs::read_to_string(dir.join("base.json")).unwrap();
    std::fs::write(
        dir.join("base.json"),
        base.replace(r#""dataset": "ds""#, r#""dataset": "ds-later""#),
    )
    .unwrap();
    let out = dir.join("out");
    let (s, o) = (search.to_str().unwrap(), out.to_str().unwrap());
    let first = roadsense(&["search", "--config", s, "--out", o, "--jobs", "2"]);
    let err = String::from_utf8_lossy(&first.stderr);
    assert_eq!(first.status.code(), Some(1), "{err}");
    assert!(err.contains("no trial") && err.contains("failed"), "{err}");
    for k in 0..4 {
        let r = roadsense::train::search::read_result(&out, k).unwrap();
        assert_eq!(r.status, roadsense::train::search::TrialStatus::Failed);
    }
    std::fs::rename(dir.join("ds"), dir.join("ds-later")).unwrap();
    let again = roadsense(&["search", "--config", s, "--out", o, "--jobs", "2"]);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    for k in 0..4 {
        let r = roadsense::train::search::read_result(&out, k).unwrap();
        assert_ne!(
            r.status,
            roadsense::train::search::TrialStatus::Failed,
            "{r:?}"
        );
    }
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
        (text.replace("base.json", "no-such-base.json"), "field base"),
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
        assert!(!dir.join("o").exists(), "{field}: nothing written");
    }
}

/// A trial claimed by a live roadsense process (here a stand-in named so, as another pool on
/// the same folder would hold it) is not trained twice: `--trial-index` refuses it by name and a pool
/// skips it; a claim left by a dead process is stale and taken over; an interrupted trial
/// (stopped after its first epoch) resumes from its checkpoint and ends done.
#[test]
fn claimed_trials_are_not_run_twice_and_interrupted_ones_resume() {
    let dir = scratch("claim");
    let search = setup(&dir);
    let out = dir.join("out");
    let (s, o) = (search.to_str().unwrap(), out.to_str().unwrap());
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap();
    let claim = out.join("trials/trial-0001/claim");
    std::fs::create_dir_all(claim.parent().unwrap()).unwrap();
    let mut holder = Command::new("bash")
        .args(["-c", "exec -a roadsense-holder sleep 120"])
        .spawn()
        .unwrap();
    // Until bash has exec'd, the holder's name is still bash's: wait for it (a busy machine
    // may take a while), or the claim would rightly look stale.
    let cmdline = format!("/proc/{}/cmdline", holder.id());
    let named = (0..500).any(|_| {
        let is = std::fs::read(&cmdline).is_ok_and(|c| c.starts_with(b"roadsense-holder"));
        if !is {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        is
    });
    assert!(named, "the stand-in holder never took its name");
    std::fs::write(&claim, format!("{} {}\n", host.trim(), holder.id())).unwrap();
    let one = roadsense(&["search", "--config", s, "--out", o, "--trial-index", "1"]);
    assert_eq!(one.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&one.stderr).contains("being run by"));
    let pool = roadsense(&["search", "--config", s, "--out", o, "--jobs", "2"]);
    assert!(
        pool.status.success(),
        "{}",
        String::from_utf8_lossy(&pool.stderr)
    );
    assert!(roadsense::train::search::read_result(&out, 1).is_none());
    for k in [0, 2, 3] {
        assert!(
            roadsense::train::search::read_result(&out, k).is_some(),
            "trial {k}"
        );
        assert!(!out.join(format!("trials/trial-{k:04}/claim")).exists());
    }
    holder.kill().unwrap();
    holder.wait().unwrap();
    // A dead process's claim (PIDs above pid_max cannot be alive) is taken over.
    std::fs::write(&claim, format!("{} 99999999\n", host.trim())).unwrap();
    // Interrupted after one epoch (as Ctrl-C does): no result, a checkpoint to resume.
    struct StopAfterOne(std::sync::atomic::AtomicBool);
    impl roadsense::train::TrainObserver for StopAfterOne {
        fn epoch(&self, _: &roadsense::train::EpochLog) {
            self.0.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        fn should_stop(&self) -> bool {
            self.0.load(std::sync::atomic::Ordering::SeqCst)
        }
    }
    let config = SearchConfig::load(&search).unwrap();
    let stop = StopAfterOne(std::sync::atomic::AtomicBool::new(false));
    assert!(roadsense::train::search::run_trial(&config, &out, 1, &stop).is_err());
    assert!(roadsense::train::search::read_result(&out, 1).is_none());
    assert!(!claim.exists(), "the claim goes with the interrupted run");
    let again = roadsense(&["search", "--config", s, "--out", o, "--trial-index", "1"]);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let r = roadsense::train::search::read_result(&out, 1).unwrap();
    assert_ne!(
        r.status,
        roadsense::train::search::TrialStatus::Failed,
        "{r:?}"
    );
    assert!(r.epochs >= 2, "resumed past the interrupted epoch: {r:?}");
}
