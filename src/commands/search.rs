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
        .filter(|&k| search::read_result(out, k).is_none())
        .collect();
    let done = search.trials - todo.len();
    let bar = ProgressBar::new(search.trials as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{bar:30}] {pos}/{len} trials {elapsed} (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(done as u64);
    if done > 0 {
        eprintln!(
            "{done} trials already finished in {}; skipping them",
            out.display()
        );
    }
    let stop = ctrl_c();
    let mut queue = todo.into_iter();
    let mut running: Vec<(usize, Child)> = Vec::new();
    loop {
        while running.len() < jobs && !stop.load(Ordering::SeqCst) {
            let Some(k) = queue.next() else { break };
            let dir = search::trial_dir(out, k);
            std::fs::create_dir_all(&dir)?;
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join("log.txt"))?;
            let child = Command::new(&exe)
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
                .context("starting a trial process")?;
            running.push((k, child));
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
                    match search::read_result(out, k) {
                        Some(r) => {
                            bar.inc(1);
                            bar.println(format!(
                                "trial {k}: {:?}, validation loss {}",
                                r.status,
                                r.validation_loss.map_or("–".into(), |v| format!("{v:.5}"))
                            ));
                        }
                        None if stop.load(Ordering::SeqCst) => {}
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
    summarize(&[out.to_path_buf()])
}

/// Leaderboard (CSV + markdown), the best trial as a ready train config, and plots of
/// validation loss against each hyper-parameter, written into the first folder.
fn summarize(dirs: &[PathBuf]) -> anyhow::Result<ExitCode> {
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
    let mut csv = String::from(
        "rank,trial,status,validation_loss,test_force_rmse_n,test_road_rmse_mm,test_force_mrmse_n,test_road_mrmse_mm,epochs,wall_s",
    );
    for n in &names {
        csv.push(',');
        csv.push_str(n);
    }
    csv.push_str(",reason\n");
    let mut md = format!(
        "# Search leaderboard\n\n{} trials from {}; ranked by best validation loss (normalised units).\n\n| rank | trial | status | validation loss | test force RMSE, N | test road RMSE, mm | test force MRMSE, N | test road MRMSE, mm | epochs |",
        results.len(),
        dirs.iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for n in &names {
        md.push_str(&format!(" {n} |"));
    }
    md.push_str("\n|---|---|---|---|---|---|---|---|---|");
    md.push_str(&"---|".repeat(names.len()));
    md.push('\n');
    let fmt = |v: Option<f64>, d: usize| v.map_or("".into(), |v| format!("{v:.d$}"));
    for (rank, r) in results.iter().enumerate() {
        let status = format!("{:?}", r.status).to_lowercase();
        let param = |n: &str| r.params.get(n).map_or("".into(), |v| v.to_string());
        csv.push_str(&format!(
            "{},{},{status},{},{},{},{},{},{},{:.1}",
            rank + 1,
            r.trial,
            fmt(r.validation_loss, 6),
            fmt(r.test_force_rmse_n, 2),
            fmt(r.test_road_rmse_mm, 3),
            fmt(r.test_force_mrmse_n, 2),
            fmt(r.test_road_mrmse_mm, 3),
            r.epochs,
            r.wall_s
        ));
        for n in &names {
            csv.push(',');
            csv.push_str(&param(n));
        }
        csv.push_str(&format!(
            ",\"{}\"\n",
            r.reason.clone().unwrap_or_default().replace('"', "'")
        ));
        md.push_str(&format!(
            "| {} | {} | {status} | {} | {} | {} | {} | {} | {} |",
            rank + 1,
            r.trial,
            fmt(r.validation_loss, 5),
            fmt(r.test_force_rmse_n, 1),
            fmt(r.test_road_rmse_mm, 2),
            fmt(r.test_force_mrmse_n, 1),
            fmt(r.test_road_mrmse_mm, 2),
            r.epochs
        ));
        for n in &names {
            md.push_str(&format!(" {} |", param(n)));
        }
        md.push('\n');
    }
    write_atomic(&out.join("leaderboard.csv"), csv.as_bytes())?;
    write_atomic(&out.join("leaderboard.md"), md.as_bytes())?;
    if let Some(best) = results.iter().find(|r| r.validation_loss.is_some()) {
        // The best trial's full (unbudgeted) config when the search config is at hand.
        let mut config = match &search_cfg {
            Some(s) => {
                search::trial_config(s, out, best.trial, false).unwrap_or(best.config.clone())
            }
            None => best.config.clone(),
        };
        config.checkpoint = format!("checkpoints/search-best-trial-{:04}", best.trial);
        write_atomic(&out.join("best-train.json"), &to_json_bytes(&config))?;
        println!(
            "best: trial {} (validation loss {:.5}); its train config: {}",
            best.trial,
            best.validation_loss.unwrap_or(f64::NAN),
            out.join("best-train.json").display()
        );
    }
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots)?;
    for n in &names {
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
            search_cfg.as_ref().and_then(|s| s.space.get(n)),
            Some(Dimension::LogUniform { .. })
        );
        roadsense::report::search_scatter(n, &points, log_x, &plots.join(format!("{n}.png")))?;
    }
    println!("leaderboard: {}", out.join("leaderboard.md").display());
    Ok(ExitCode::SUCCESS)
}
