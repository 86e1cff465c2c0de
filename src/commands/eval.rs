//! `roadsense eval` and `roadsense reproduce`.

use crate::cli::{EvalArgs, ReproduceArgs};
use indicatif::{ProgressBar, ProgressStyle};
use roadsense::eval::report::{self, EvalResult};
use roadsense::eval::run::{EvalConfig, evaluate};
use roadsense::io::{to_json_bytes, write_atomic};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn bar(total: usize, what: &str, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {what}: {unit} {{pos}}/{{len}} [{{bar:30}}] {{elapsed}} (eta {{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar
}

/// Evaluate one config into `out`; returns the result.
fn evaluate_into(
    config_path: &Path,
    checkpoint: Option<&Path>,
    out: &Path,
    title: &str,
    command: &str,
) -> anyhow::Result<EvalResult> {
    let config = EvalConfig::load(config_path)?;
    roadsense::io::remove_stale_temporaries(out);
    let pb = bar(
        config.cases.len() * config.seeds.len() * config.estimators.len(),
        title,
        "estimator runs",
    );
    let hidden = pb.is_hidden();
    if hidden {
        eprintln!("{title}: {}", config_path.display());
    }
    let result = evaluate(&config, config_path, checkpoint, &|d, total| {
        pb.set_position(d as u64);
        // Not a terminal (a log file): a line per tenth instead of the bar.
        if hidden && (10 * d / total) != (10 * (d - 1) / total) {
            eprintln!(
                "{title}: {d}/{total} estimator runs ({} s)",
                pb.elapsed().as_secs()
            );
        }
    })?;
    pb.finish_and_clear();
    let nominal = &result.cases[0];
    write_atomic(
        &out.join("table6.csv"),
        report::csv(&result, &[nominal], false).as_bytes(),
    )?;
    if result.cases.len() > 1 {
        let all: Vec<_> = result.cases.iter().collect();
        write_atomic(
            &out.join("cases.csv"),
            report::csv(&result, &all, true).as_bytes(),
        )?;
    }
    report::plots(&result, out)?;
    write_atomic(
        &out.join("table6.md"),
        report::markdown(&result, title, command).as_bytes(),
    )?;
    write_atomic(&out.join("result.json"), &to_json_bytes(&result))?;
    Ok(result)
}

pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let result = evaluate_into(
        &args.config,
        args.checkpoint.as_deref(),
        &args.out,
        "Evaluation",
        &command,
    )?;
    println!("{}", report::terminal(&result));
    Ok(ExitCode::SUCCESS)
}

pub fn reproduce(args: ReproduceArgs) -> anyhow::Result<ExitCode> {
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    if args.retrain {
        // The training data is the dataset configs/train/paper.json names, made from the data
        // config of the same name (datasets/X ← configs/data/X.json).
        let train_path = Path::new("configs/train/paper.json");
        let config = roadsense::train::TrainConfig::load(train_path)?;
        let dataset = PathBuf::from(&config.dataset);
        let name = dataset
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let data_path = PathBuf::from(format!("configs/data/{name}.json"));
        let data = roadsense::dataset::DataConfig::load(&data_path)?;
        let pb = bar(data.total_runs(), "training data", "runs");
        roadsense::dataset::generate::generate(&data, &dataset, &|d, _| pb.set_position(d as u64))?;
        pb.finish_and_clear();
        super::train::run_training(&config, train_path, true, None)?;
    }
    let studies = [
        (
            "table6",
            "Table 6: C-class road, 60 km/h, nonlinear plant, no noise",
        ),
        ("noise", "Robustness: sensor noise cases 1 and 2"),
        (
            "noise-sweep",
            "Robustness: a noise sweep, 0 … 2 × case 2 (variances × case 1's)",
        ),
        (
            "params",
            "Robustness: plant parameters ±15 % (estimators keep their nominal models)",
        ),
        (
            "nonstationary",
            "Extrapolation: C→D→C road and 60→70→60 km/h",
        ),
        (
            "speed-sweep",
            "Extrapolation: constant speeds off the training speed (50, 60, 65, 70, 40, 100 km/h)",
        ),
    ];
    let mut index = format!("# roadsense: the paper reproduced\n\nMade by `{command}`.\n\n");
    let (mut table6, mut sweep) = (None, None);
    for (name, title) in studies {
        let cfg = format!("configs/eval/{name}.json");
        let out = args.out.join(name);
        let result = evaluate_into(Path::new(&cfg), None, &out, title, &command)?;
        index.push_str(&format!("- [{title}]({name}/table6.md) — `{cfg}`\n"));
        if name == "table6" {
            table6 = Some(result);
        } else if name == "noise-sweep" {
            sweep = Some(result);
        }
    }
    index.push('\n');
    for (name, _) in studies {
        let text = std::fs::read_to_string(args.out.join(name).join("table6.md"))?;
        let text = report::relink_images(&text, name);
        index.push_str(&text.replacen("# ", "## ", 1).replace("\n## ", "\n### "));
        index.push('\n');
    }
    write_atomic(&args.out.join("index.md"), index.as_bytes())?;
    if let Some(r) = table6 {
        println!("{}", report::terminal(&r));
    }
    if let Some(r) = sweep {
        println!("{}", report::terminal_cases(&r));
    }
    println!("reports written to {}/index.md", args.out.display());
    Ok(ExitCode::SUCCESS)
}
