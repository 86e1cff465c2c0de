//! `roadsense dataset`: generate (or resume) a dataset from the plant, or import a log.

use crate::cli::DatasetArgs;
use indicatif::{ProgressBar, ProgressStyle};
use roadsense::dataset::{DataConfig, generate, import};
use std::process::ExitCode;

pub fn run(args: DatasetArgs) -> anyhow::Result<ExitCode> {
    let manifest = if let Some(csv) = &args.from_csv {
        let mapping = args.mapping.as_ref().expect("clap requires --mapping");
        let split = args.split.into();
        if !args.force && args.out.join("manifest.json").exists() {
            anyhow::bail!(
                "--out {}: a dataset is already there; choose another folder, or --force to replace it (nothing was changed)",
                args.out.display()
            );
        }
        import::import(csv, mapping, &args.out, split)?
    } else {
        let config = DataConfig::load(args.config.as_ref().expect("clap requires --config"))?;
        if !args.force {
            generate::check_target(&config, &args.out)?;
        }
        let bar = ProgressBar::new(config.total_runs() as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} runs {pos}/{len} [{bar:40}] {elapsed} (eta {eta})",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        let manifest =
            generate::generate(&config, &args.out, &|done, _| bar.set_position(done as u64))
                .map_err(|e| {
                    anyhow::anyhow!(
                        "{}: {e}",
                        args.config
                            .as_ref()
                            .expect("clap requires --config")
                            .display()
                    )
                })?;
        bar.finish_and_clear();
        manifest
    };
    eprintln!(
        "{}: {} runs, windows train {} / validation {} / test {}, inputs {}",
        args.out.display(),
        manifest.runs.len(),
        manifest.train_windows,
        manifest.validation_windows,
        manifest.test_windows,
        manifest.input_names.join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
