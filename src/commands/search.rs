//! `roadsense search`: random hyper-parameter search. One trial (`--trial-index K`, for a job
//! array), all trials on a local pool of single-threaded worker processes (`--jobs`), or
//! `--summarize DIR...` to merge any number of machines' results into a leaderboard.

use crate::cli::SearchArgs;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use roadsense::io::{to_json_bytes, write_atomic};
use roadsense::train::search::{self, Dimension, SearchConfig, TrialResult, TrialStatus};
use roadsense::train::{EpochLog, TrainObserver};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

struct Lines {
    k: usize,
    stop: Arc<AtomicBool>,
}

impl TrainObserver for Lines {
    fn epoch(&self, log: &EpochLog) {
        eprintln!(
            "trial {:>4} epoch {:>4}  lr {:.2e}  train {:.5}  validation {:.5}  ({:.1} s)",
            self.k, log.epoch, log.learning_rate, log.train_loss, log.validation_loss, log.seconds
        );
    }
    fn should_stop(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

fn ctrl_c() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    stop
}

pub fn run(args: SearchArgs) -> anyhow::Result<ExitCode> {
    if let Some(dirs) = &args.summarize {
        return summarize(dirs);
    }
    let (Some(config_path), Some(out)) = (&args.config, &args.out) else {
        anyhow::bail!("--config and --out are needed (or --summarize DIR)");
    };
    let search = SearchConfig::load(config_path)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&out.join("search.json"), &to_json_bytes(&search))?;
    if let Some(k) = args.trial_index {
        let stop = ctrl_c();
        let r = search::run_trial(&search, out, k, &Lines { k, stop })?;
        print_result(&r);
        return Ok(ExitCode::SUCCESS);
    }
    pool(&search, config_path, out, args.jobs)
}

fn print_result(r: &TrialResult) {
    let loss = r.validation_loss.map_or("–".into(), |v| format!("{v:.5}"));
    println!(
        "trial {:>4}: {:?}, validation loss {loss}, {} epochs, {:.0} s{}",
        r.trial,
        r.status,
        r.epochs,
        r.wall_s,
        r.reason
            .as_ref()
            .map(|m| format!(" ({m})"))
            .unwrap_or_default()
    );
}

/// All unfinished trials on `jobs` worker processes, each `--trial-index K` with one thread.
/// The pool's progress bar over `trials`, `done` of them finished before.
fn trials_bar(trials: usize, done: usize) -> ProgressBar {
    let bar = ProgressBar::new(trials as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{bar:30}] {pos}/{len} trials {elapsed} (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(done as u64);
    bar
}

/// Start trial `k` as its own process (one thread), its output appended to its `log.txt`.
fn spawn_trial(exe: &Path, config_path: &Path, out: &Path, k: usize) -> anyhow::Result<Child> {
    let dir = search::trial_dir(out, k);
    std::fs::create_dir_all(&dir)?;
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("log.txt"))?;
    Command::new(exe)
        .arg("search")
        .arg("--config")
        .arg(config_path)
        .arg("--out")
        .arg(out)
        .arg("--trial-index")
        .arg(k.to_string())
        .env("RAYON_NUM_THREADS", "1")
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .context("starting a trial process")
}

/// Trial `k`'s process ended with `status`: report its result, or record the failure of a
/// process that died without one (unless the pool was `stopped`). True when another
/// process claimed the trial (it runs elsewhere).
fn trial_ended(
    search: &SearchConfig,
    out: &Path,
    k: usize,
    status: std::process::ExitStatus,
    stopped: bool,
    bar: &ProgressBar,
) -> anyhow::Result<bool> {
    match search::read_result(out, k) {
        Some(r) => {
            bar.inc(1);
            bar.println(format!(
                "trial {k}: {:?}, validation loss {}",
                r.status,
                r.validation_loss.map_or("–".into(), |v| format!("{v:.5}"))
            ));
        }
        None if stopped => {}
        None if search::claimed_by_other(out, k).is_some() => {
            // Lost the race for the claim to another pool: not a failure.
            bar.inc(1);
            bar.println(format!("trial {k}: claimed by another process; skipped"));
            return Ok(true);
        }
        None => {
            // The process died without a result (crash, killed): record it.
            search::record_failure(
                search,
                out,
                k,
                format!(
                    "trial process ended with {status} without a result (see {})",
                    search::trial_dir(out, k).join("log.txt").display()
                ),
                0.0,
            )?;
            bar.inc(1);
            bar.println(format!("trial {k}: failed ({status})"));
        }
    }
    Ok(false)
}

fn pool(
    search: &SearchConfig,
    config_path: &Path,
    out: &Path,
    jobs: Option<usize>,
) -> anyhow::Result<ExitCode> {
    let jobs = jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let exe = std::env::current_exe().context("locating the roadsense binary")?;
    let todo: Vec<usize> = (0..search.trials)
        .filter(|&k| search::needs_run(out, k))
        .collect();
    let done = search.trials - todo.len();
    let bar = trials_bar(search.trials, done);
    if done > 0 {
        eprintln!(
            "{done} trials already finished in {}; skipping them (failed trials run again)",
            out.display()
        );
    }
    let stop = ctrl_c();
    let mut queue = todo.into_iter();
    let mut running: Vec<(usize, Child)> = Vec::new();
    let mut elsewhere = 0;
    loop {
        while running.len() < jobs && !stop.load(Ordering::SeqCst) {
            let Some(k) = queue.next() else { break };
            if let Some(holder) = search::claimed_by_other(out, k) {
                // Another pool or array task on this folder runs it.
                bar.println(format!("trial {k}: being run by {holder}; skipped"));
                bar.inc(1);
                elsewhere += 1;
                continue;
            }
            running.push((k, spawn_trial(&exe, config_path, out, k)?));
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait()? {
                None => i += 1,
                Some(status) => {
                    let (k, _) = running.remove(i);
                    let stopped = stop.load(Ordering::SeqCst);
                    if trial_ended(search, out, k, status, stopped, &bar)? {
                        elsewhere += 1;
                    }
                }
            }
        }
        bar.set_message(format!("{} running", running.len()));
    }
    bar.finish_and_clear();
    if stop.load(Ordering::SeqCst) {
        eprintln!("roadsense: search stopped; finished trials are kept, run it again to resume");
        return Ok(ExitCode::from(130));
    }
    if elsewhere > 0 {
        eprintln!(
            "roadsense: {elsewhere} trials are run by other processes on {}; `roadsense search --summarize {}` once they finish",
            out.display(),
            out.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    summarize(&[out.to_path_buf()])
}

/// Leaderboard (CSV + markdown), the best trial as a ready train config, and plots of
/// validation loss against each hyper-parameter, written into the first folder. Every folder
/// must exist; a search where no trial finished is an error (exit 1) after the leaderboard
/// is written, so `search && train` stops there.
fn summarize(dirs: &[PathBuf]) -> anyhow::Result<ExitCode> {
    for d in dirs {
        if !d.join("trials").is_dir() {
            anyhow::bail!(
                "{}: not a search folder (no trials/ inside); nothing was written",
                d.display()
            );
        }
    }
    let results = search::leaderboard(search::collect(dirs));
    let out = &dirs[0];
    if results.is_empty() {
        anyhow::bail!(
            "{}: no trial results under trials/*/result.json",
            dirs.iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let search_cfg: Option<SearchConfig> = roadsense::io::read_json(&out.join("search.json")).ok();
    let names: Vec<String> = results
        .iter()
        .flat_map(|r| r.params.keys().cloned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    write_atomic(
        &out.join("leaderboard.csv"),
        &leaderboard_csv(&results, &names)?,
    )?;
    write_atomic(
        &out.join("leaderboard.md"),
        leaderboard_markdown(&results, &names, dirs).as_bytes(),
    )?;
    let failed = results
        .iter()
        .filter(|r| r.status == TrialStatus::Failed)
        .count();
    let Some(best) = results.iter().find(|r| r.validation_loss.is_some()) else {
        anyhow::bail!(
            "no trial of {} finished: all {failed} failed (reasons in {}); fix the cause and run the search again, failed trials are retried",
            out.display(),
            out.join("leaderboard.md").display()
        );
    };
    let config = best_train_config(out, search_cfg.as_ref(), best)?;
    write_atomic(&out.join("best-train.json"), &to_json_bytes(&config))?;
    println!(
        "best: trial {} (validation loss {:.5}); its train config: {}",
        best.trial,
        best.validation_loss.unwrap_or(f64::NAN),
        out.join("best-train.json").display()
    );
    if failed > 0 {
        eprintln!(
            "roadsense: {failed} of {} trials failed (reasons in the leaderboard); a re-run retries them",
            results.len()
        );
    }
    write_plots(&out.join("plots"), &results, &names, search_cfg.as_ref())?;
    println!("leaderboard: {}", out.join("leaderboard.md").display());
    Ok(ExitCode::SUCCESS)
}

/// The best trial's config as a ready train config: its full (unbudgeted) config when the
/// search config is at hand, the dataset and a checkpoint folder of its own given relative to
/// `out` (best-train.json is read relative to its own folder, like every train config).
fn best_train_config(
    out: &Path,
    search_cfg: Option<&SearchConfig>,
    best: &TrialResult,
) -> anyhow::Result<roadsense::train::TrainConfig> {
    let mut config = match search_cfg {
        Some(s) => search::trial_config(s, out, best.trial, false).unwrap_or(best.config.clone()),
        None => best.config.clone(),
    };
    let here = roadsense::io::absolute(out)?;
    config.dataset =
        roadsense::io::relative_to(&roadsense::io::absolute(Path::new(&config.dataset))?, &here)
            .display()
            .to_string();
    let checkpoint = roadsense::io::absolute(Path::new(&format!(
        "checkpoints/search-best-trial-{:04}",
        best.trial
    )))?;
    config.checkpoint = roadsense::io::relative_to(&checkpoint, &here)
        .display()
        .to_string();
    Ok(config)
}

/// Validation loss against each hyper-parameter (`plots/<name>.png`; pruned trials marked,
/// a log axis for log-uniform dimensions).
fn write_plots(
    plots: &Path,
    results: &[TrialResult],
    names: &[String],
    search_cfg: Option<&SearchConfig>,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(plots)?;
    for n in names {
        let points: Vec<(f64, f64, bool)> = results
            .iter()
            .filter_map(|r| {
                Some((
                    r.params.get(n)?.as_f64()?,
                    r.validation_loss?,
                    r.status == TrialStatus::Pruned,
                ))
            })
            .collect();
        if points.is_empty() {
            continue;
        }
        let log_x = matches!(
            search_cfg.and_then(|s| s.space.get(n)),
            Some(Dimension::LogUniform { .. })
        );
        roadsense::report::search_scatter(n, &points, log_x, &plots.join(format!("{n}.png")))?;
    }
    Ok(())
}

fn status_name(r: &TrialResult) -> String {
    format!("{:?}", r.status).to_lowercase()
}

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or(String::new(), |v| format!("{v:.digits$}"))
}

/// A parameter's value as a cell: numbers and strings plain, anything else as JSON.
fn param_cell(r: &TrialResult, name: &str) -> String {
    match r.params.get(name) {
        None => String::new(),
        Some(serde_json::Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    }
}

/// `leaderboard.csv`, written by the `csv` crate (RFC 4180 quoting of every field).
fn leaderboard_csv(results: &[TrialResult], names: &[String]) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = [
        "rank",
        "trial",
        "status",
        "validation_loss",
        "test_force_rmse_n",
        "test_road_rmse_mm",
        "test_force_mrmse_n",
        "test_road_mrmse_mm",
        "epochs",
        "wall_s",
    ]
    .map(String::from)
    .to_vec();
    header.extend(names.iter().cloned());
    header.push("reason".into());
    w.write_record(&header)?;
    for (rank, r) in results.iter().enumerate() {
        let mut row = vec![
            (rank + 1).to_string(),
            r.trial.to_string(),
            status_name(r),
            fmt(r.validation_loss, 6),
            fmt(r.test_force_rmse_n, 2),
            fmt(r.test_road_rmse_mm, 3),
            fmt(r.test_force_mrmse_n, 2),
            fmt(r.test_road_mrmse_mm, 3),
            r.epochs.to_string(),
            format!("{:.1}", r.wall_s),
        ];
        row.extend(names.iter().map(|n| param_cell(r, n)));
        row.push(r.reason.clone().unwrap_or_default());
        w.write_record(&row)?;
    }
    Ok(w.into_inner()?)
}

/// `leaderboard.md`: the same ranking as a markdown table.
fn leaderboard_markdown(results: &[TrialResult], names: &[String], dirs: &[PathBuf]) -> String {
    let mut md = format!(
        "# Search leaderboard\n\n{} trials from {}; ranked by best validation loss (normalised units).\n\n| rank | trial | status | validation loss | test force RMSE, N | test road RMSE, mm | test force MRMSE, N | test road MRMSE, mm | epochs |",
        results.len(),
        dirs.iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for n in names {
        md.push_str(&format!(" {n} |"));
    }
    md.push_str(" reason |\n|---|---|---|---|---|---|---|---|---|");
    md.push_str(&"---|".repeat(names.len() + 1));
    md.push('\n');
    for (rank, r) in results.iter().enumerate() {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            rank + 1,
            r.trial,
            status_name(r),
            fmt(r.validation_loss, 5),
            fmt(r.test_force_rmse_n, 1),
            fmt(r.test_road_rmse_mm, 2),
            fmt(r.test_force_mrmse_n, 1),
            fmt(r.test_road_mrmse_mm, 2),
            r.epochs
        ));
        for n in names {
            md.push_str(&format!(" {} |", param_cell(r, n)));
        }
        let reason = r.reason.clone().unwrap_or_default().replace('|', "\\|");
        md.push_str(&format!(" {} |\n", reason.replace('\n', " ")));
    }
    md
}
