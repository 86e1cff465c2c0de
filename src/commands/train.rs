//! `roadsense train`: config-driven training with an indicatif bar, resumable, Ctrl-C safe.

use crate::cli::TrainArgs;
use indicatif::{ProgressBar, ProgressStyle};
use roadsense::train::{self, EpochLog, TrainConfig, TrainObserver};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

struct Bar {
    bar: ProgressBar,
    stop: Arc<AtomicBool>,
}

impl TrainObserver for Bar {
    fn batch(&self, epoch: usize, batch: usize, batches: usize) {
        self.bar
            .set_message(format!("epoch {} batch {batch}/{batches}", epoch + 1));
    }
    fn epoch(&self, log: &EpochLog) {
        self.bar.set_position(log.epoch as u64);
        let line = format!(
            "epoch {:>4}  lr {:.2e}  train {:.5}  validation {:.5}  ({:.1} s)",
            log.epoch, log.learning_rate, log.train_loss, log.validation_loss, log.seconds
        );
        if self.bar.is_hidden() {
            eprintln!("{line}"); // not a terminal (a log file): plain lines
        } else {
            self.bar.println(line);
        }
    }
    fn fit(&self, done: usize, total: usize) {
        let pct = |d: usize| (100 * d).checked_div(total).unwrap_or(100);
        let line = format!("fitting the read-out: {done}/{total} rows ({}%)", pct(done));
        if self.bar.is_hidden() {
            // A log file: a line per tenth.
            let before = done.saturating_sub(BLOCK_GROUP_ROWS);
            if pct(done) / 10 != pct(before) / 10 {
                eprintln!("{line}");
            }
        } else {
            self.bar.set_message(line);
        }
    }
    fn fit_done(&self, seconds: f64) {
        let line = format!("read-out fitted in {seconds:.1} s");
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
    fn should_stop(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

/// Rows the fit reports at a time, at most (its blocks of 2048 rows, four side by side).
const BLOCK_GROUP_ROWS: usize = 8192;

pub fn run(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let mut config = TrainConfig::load(&args.config)?;
    if let Some(b) = args.backend {
        config.backend = b.into();
    }
    if let Some(ck) = &args.checkpoint {
        config.checkpoint = roadsense::io::normalize(ck).display().to_string();
    }
    run_training(
        &config,
        &args.config,
        args.resume,
        args.init_from.as_deref(),
    )
}

/// Train with an indicatif bar (epochs, ETA) and Ctrl-C handling; used by `train` and
/// `reproduce --retrain`.
pub fn run_training(
    config: &TrainConfig,
    config_path: &std::path::Path,
    resume: bool,
    init_from: Option<&std::path::Path>,
) -> anyhow::Result<ExitCode> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        eprintln!("\nroadsense: stopping after this epoch's checkpoint (Ctrl-C again to abort)");
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    let bar = ProgressBar::new(config.max_epochs as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{bar:30}] {pos}/{len} epochs {elapsed} (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let observer = Bar {
        bar: bar.clone(),
        stop: stop.clone(),
    };
    let logs = train::train(config, config_path, resume, init_from, &observer)?;
    bar.finish_and_clear();
    if let Some(last) = logs.last() {
        eprintln!(
            "{}: {} epochs, last validation loss {:.5}",
            config.checkpoint, last.epoch, last.validation_loss
        );
    }
    if stop.load(Ordering::SeqCst) {
        // Interrupted by the user: non-zero, so `train && export` stops here.
        eprintln!("roadsense: stopped; continue with --resume");
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}
