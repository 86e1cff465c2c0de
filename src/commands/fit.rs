//! `roadsense fit`: fit a wheelbase read-out (`configs/readout/*.json`) on a dataset and
//! write its folder (`model.json`, `weights.bin`).

use crate::cli::FitArgs;
use indicatif::{ProgressBar, ProgressStyle};
use roadsense::estimators::wheelbase::{FitProgress, MODEL_FILE, WheelbaseConfig, WheelbaseModel};
use std::process::ExitCode;

pub fn run(args: FitArgs) -> anyhow::Result<ExitCode> {
    let config = WheelbaseConfig::load(&args.config)?;
    if args.checkpoint.join(MODEL_FILE).exists() && !args.force {
        anyhow::bail!(
            "--checkpoint {}: a fitted read-out is already there; choose another folder, or --force to replace it (nothing was changed)",
            args.checkpoint.display()
        );
    }
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg} {pos}/{len} [{bar:40}] {elapsed} (eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let model = WheelbaseModel::fit(&config, &args.config, &|p| match p {
        FitProgress::Stage(name, steps) => {
            bar.set_message(name);
            bar.set_length(steps as u64);
            bar.set_position(0);
        }
        FitProgress::Advance(n) => bar.inc(n as u64),
    })?;
    bar.finish_and_clear();
    model.save(&args.checkpoint)?;
    let worst = model
        .meta
        .validation_rmse
        .last()
        .map(|r| r.iter().cloned().fold(0.0, f64::max))
        .unwrap_or(0.0);
    eprintln!(
        "{}: {} features × {} read-outs; validation RMSE of the steady band (normalised, worst output) {worst:.4}",
        args.checkpoint.display(),
        model.meta.features,
        model.meta.readouts
    );
    Ok(ExitCode::SUCCESS)
}
