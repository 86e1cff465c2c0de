//! `roadsense bench`: measure what roadsense has and write it into BENCHMARKS.md between
//! generated markers (the hand-written notes around them are kept), plus a JSON beside it.

use crate::cli::BenchArgs;
use anyhow::Context;
use roadsense::bench::{self, Machine, Timing};
use roadsense::io::{to_json_bytes, write_atomic};
use roadsense::road::{RoadClass, RoadConfig};
use roadsense::sim::{self, SimConfig};
use serde::Serialize;
use std::process::ExitCode;

const BEGIN: &str = "<!-- roadsense bench: begin (generated, do not edit) -->";
const END: &str = "<!-- roadsense bench: end -->";

#[derive(Serialize)]
struct Report {
    roadsense_version: &'static str,
    git_revision: &'static str,
    date: String,
    machine: Machine,
    command: String,
    /// The PyTorch figures' file, when given.
    reference: Option<String>,
    timings: Vec<Timing>,
}

pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let reps = Repeats::of(args.quick);
    // A group runs when `--only` is absent or names it or a part of it (`lstm`,
    // `lstm-train`, `lstm-train-fused-flex-h64`, ...).
    let wanted = |group: &str| {
        args.only
            .as_deref()
            .is_none_or(|o| group.contains(o) || o.starts_with(group))
    };
    let reference = match &args.pytorch {
        Some(path) => Some(read_reference(path)?),
        None => None,
    };
    let (mut timings, config, table) = simulation_timings(&wanted, reps)?;
    if wanted("dkf-ui") {
        timings.extend(dkf_ui_timings(&config, &table, reps)?);
    }
    if wanted("wheelbase") {
        timings.extend(wheelbase_timings(&table, reps)?);
    }
    if wanted("csv") {
        timings.push(bench::time(
            "run CSV: format the 9 s run (9001 rows, all columns)",
            reps.warmup,
            reps.count.min(11),
            None,
            || table.to_csv_bytes(),
        ));
    }
    if wanted("lstm") {
        timings.extend(lstm::timings(args.quick, &table, args.only.as_deref())?);
    }
    if wanted("dataset") {
        timings.push(dataset_timing(args.quick)?);
    }
    if let Some(reference) = &reference {
        for t in &mut timings {
            if let Some(key) = &t.key {
                t.reference_s = reference.get(key).copied();
            }
        }
    }
    let report = Report {
        roadsense_version: roadsense::VERSION,
        git_revision: roadsense::GIT_REVISION,
        date: bench::utc_date(),
        machine: Machine::current(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        reference: args.pytorch.as_ref().map(|p| p.display().to_string()),
        timings,
    };
    write_report(&args.out, &report)?;
    print_timings(&report.timings);
    Ok(ExitCode::SUCCESS)
}

/// Warm-up runs and timed repeats of the benchmarks (fewer with `--quick`).
#[derive(Debug, Clone, Copy)]
struct Repeats {
    warmup: usize,
    count: usize,
}

impl Repeats {
    fn of(quick: bool) -> Self {
        let (warmup, count) = if quick { (1, 3) } else { (5, 51) };
        Repeats { warmup, count }
    }
}

/// The road, the two plants and the tyre, as wanted; and the 9 s nonlinear-plant run (with
/// its scenario) the estimators' benchmarks run on.
fn simulation_timings(
    wanted: &dyn Fn(&str) -> bool,
    reps: Repeats,
) -> anyhow::Result<(Vec<Timing>, SimConfig, roadsense::io::Table)> {
    let (warmup, repeats) = (reps.warmup, reps.count);
    let mut timings = Vec::new();
    if wanted("road") {
        let road_config = RoadConfig::stationary(RoadClass::C);
        timings.push(bench::time(
            "road: 1 km of class C at 5 cm, two tracks",
            warmup,
            repeats,
            Some(0.010),
            || road_config.synthesize(1000.0, 7).expect("valid road"),
        ));
    }
    let mut config: SimConfig =
        serde_json::from_str("{\"speed_kmh\": 60, \"seed\": 1, \"plant\": \"linear\"}")?;
    config.validate("built-in c60 scenario")?;
    let road = sim::road_for(&config, None)?;
    if wanted("plant") {
        timings.push(bench::time(
            "linear plant: 9 s at 1 kHz (RK4), sensors included",
            warmup,
            repeats,
            Some(0.009),
            || sim::simulate(&config, &road).expect("valid run"),
        ));
    }
    config.plant = sim::PlantKind::Nonlinear;
    if wanted("plant") {
        timings.push(bench::time(
            "nonlinear plant (MF 5.2): 9 s at 1 kHz (RK4), sensors included",
            warmup,
            repeats.min(21),
            Some(0.050),
            || sim::simulate(&config, &road).expect("valid run"),
        ));
    }
    if wanted("tire") {
        timings.push(tire_timing(&config, reps)?);
    }
    let table = sim::simulate(&config, &road)?;
    Ok((timings, config, table))
}

/// 1000 combined-slip evaluations of the scenario's MF 5.2 tyre.
fn tire_timing(config: &SimConfig, reps: Repeats) -> anyhow::Result<Timing> {
    let tire = sim::tire_of(config.vehicle_params()?)?;
    Ok(bench::time(
        "MF 5.2: 1000 combined-slip evaluations (Fx, Fy, Mz)",
        reps.warmup,
        reps.count,
        Some(0.001),
        || {
            let mut sum = 0.0;
            for i in 0..1000 {
                let s = i as f64 * 1e-4;
                let f = tire.forces(std::hint::black_box(4000.0 + s), s, 0.5 * s, 0.0);
                sum += f.fx_n + f.fy_n + f.mz_nm;
            }
            sum
        },
    ))
}

/// The DKF-UI presets over the 9 s run. Targets: 20 ms for the presets (the paper's 6.32 s
/// on its machine, with margin); 10 ms for the default (#20).
fn dkf_ui_timings(
    config: &SimConfig,
    table: &roadsense::io::Table,
    reps: Repeats,
) -> anyhow::Result<Vec<Timing>> {
    let mut timings = Vec::new();
    for (label, file, target_s) in [
        ("paper (Table 4)", "configs/dkfui/paper.json", 0.020),
        ("tuned", "configs/dkfui/tuned.json", 0.020),
        (
            "default (linearised, FOH, steady state)",
            "configs/dkfui/default.json",
            0.010,
        ),
    ] {
        let (dkf_config, vehicle) =
            roadsense::estimators::dkf_ui::DkfUiConfig::load(std::path::Path::new(file))?;
        let mut filter = roadsense::estimators::dkf_ui::DkfUi {
            config: dkf_config,
            vehicle,
            noise: config.noise,
            plant_is_linear: false,
        };
        timings.push(bench::time(
            &format!("DKF-UI {label}: a 9 s run at 1 kHz"),
            reps.warmup,
            reps.count.min(21),
            Some(target_s),
            || {
                use roadsense::estimators::Estimator;
                filter.estimate(table, "bench run").expect("valid run")
            },
        ));
    }
    Ok(timings)
}

/// The shipped wheelbase read-out (`checkpoints/paper-speed`) on the 9 s run: at once, and
/// step by step as a car runs it (per step).
fn wheelbase_timings(table: &roadsense::io::Table, reps: Repeats) -> anyhow::Result<Vec<Timing>> {
    let mut readout = roadsense::estimators::wheelbase::WheelbaseReadout::load(
        std::path::Path::new("checkpoints/paper-speed"),
    )?;
    let at_once = bench::time(
        "wheelbase read-out (checkpoints/paper-speed): a 9 s run at 1 kHz at once",
        reps.warmup,
        reps.count.min(11),
        None,
        || {
            use roadsense::estimators::Estimator;
            readout.estimate(table, "bench run").expect("valid run")
        },
    );
    let model = &readout.model;
    let columns: Vec<&[f64]> = model
        .meta
        .input_names
        .iter()
        .map(|n| table.column(n, "bench run"))
        .collect::<roadsense::Result<_>>()?;
    let speed = table.column("meas_speed_mps", "bench run")?;
    let per_step = bench::time(
        "wheelbase read-out (checkpoints/paper-speed): one streaming step",
        1,
        reps.count.min(5),
        None,
        || {
            let mut stream = model.stream();
            let mut x = vec![0.0; columns.len()];
            let mut last = [0.0; 8];
            for k in 0..speed.len() {
                for (v, c) in x.iter_mut().zip(&columns) {
                    *v = c[k];
                }
                last = stream.step(&x, speed[k]);
            }
            last
        },
    )
    .per(speed.len() as f64);
    Ok(vec![at_once, per_step])
}

/// The report into `out` between its generated markers (the rest of the file kept), and as
/// JSON beside it.
fn write_report(out: &std::path::Path, report: &Report) -> anyhow::Result<()> {
    let section = render(report);
    let existing = std::fs::read_to_string(out).unwrap_or_default();
    let text = match (existing.find(BEGIN), existing.find(END)) {
        (Some(b), Some(e)) if e > b => {
            format!("{}{section}{}", &existing[..b], &existing[e + END.len()..])
        }
        _ if existing.is_empty() => format!("# roadsense benchmarks\n\n{section}\n"),
        _ => format!("{existing}\n{section}\n"),
    };
    write_atomic(out, text.as_bytes()).with_context(|| format!("writing {}", out.display()))?;
    write_atomic(&out.with_extension("json"), &to_json_bytes(report))?;
    Ok(())
}

/// One line per timing on stdout, with PyTorch's figure where there is one.
fn print_timings(timings: &[Timing]) {
    for t in timings {
        let reference = t
            .reference_s
            .map(|r| {
                format!(
                    "  PyTorch {} ({:.2}× PyTorch speed)",
                    bench::human(r),
                    r / t.median_s
                )
            })
            .unwrap_or_default();
        println!(
            "{:<72} median {:>10}  (min {}, max {}){reference}",
            t.name,
            bench::human(t.median_s),
            bench::human(t.min_s),
            bench::human(t.max_s)
        );
    }
}

/// The PyTorch figures: `{"timings": [{"key": ..., "median_s": ...}, ...]}`.
fn read_reference(
    path: &std::path::Path,
) -> anyhow::Result<std::collections::BTreeMap<String, f64>> {
    #[derive(serde::Deserialize)]
    struct Entry {
        key: String,
        median_s: f64,
    }
    #[derive(serde::Deserialize)]
    struct File {
        timings: Vec<Entry>,
    }
    let file: File = roadsense::io::read_json(path)?;
    Ok(file
        .timings
        .into_iter()
        .map(|e| (e.key, e.median_s))
        .collect())
}

/// Dataset generation: runs simulated on the nonlinear plant, windows written to disk.
fn dataset_timing(quick: bool) -> anyhow::Result<Timing> {
    let runs = if quick { 2 } else { 8 };
    let config: roadsense::dataset::DataConfig = serde_json::from_str(&format!(
        r#"{{"input_set": "paper", "window": 120, "stride": 1,
            "scenarios": [{{"name": "c60", "runs": {runs}, "duration_s": 9, "speed_kmh": 60}}],
            "validation_fraction": 0.25, "test_fraction": 0.0, "seed": 1}}"#
    ))?;
    let dir = std::env::temp_dir().join(format!("roadsense-bench-ds-{}", std::process::id()));
    let t = bench::time(
        &format!("dataset: {runs} runs × 9 s, nonlinear plant, generated and written (per run)"),
        0,
        if quick { 1 } else { 3 },
        None,
        || {
            let _ = std::fs::remove_dir_all(&dir);
            roadsense::dataset::generate::generate(&config, &dir, &|_, _| {}).expect("dataset")
        },
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(t.per(runs as f64))
}

fn render(r: &Report) -> String {
    let mut s = String::new();
    s.push_str(BEGIN);
    s.push('\n');
    s.push_str(&format!(
        "Measured {} on {} ({} cores, {}), roadsense {} at {}, with `{}`.\n\n",
        r.date,
        r.machine.cpu_model,
        r.machine.cores,
        r.machine.os,
        r.roadsense_version,
        r.git_revision,
        r.command
    ));
    if let Some(reference) = &r.reference {
        s.push_str(&format!(
            "PyTorch figures from `{reference}` (scripts/bench_pytorch.py, run just before on \
             this machine); ratio = PyTorch time / roadsense time, > 1 means roadsense is faster.\n\n"
        ));
    }
    s.push_str(
        "| benchmark | median | min | max | repeats | target | PyTorch | ratio |\n|---|---|---|---|---|---|---|---|\n",
    );
    for t in &r.timings {
        let target = match t.target_s {
            Some(target) => format!(
                "≤ {} ({})",
                bench::human(target),
                if t.median_s <= target {
                    "met"
                } else {
                    "missed"
                }
            ),
            None => "–".into(),
        };
        let (pytorch, ratio) = match t.reference_s {
            Some(p) => (bench::human(p), format!("{:.2}×", p / t.median_s)),
            None => ("–".into(), "–".into()),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            t.name,
            bench::human(t.median_s),
            bench::human(t.min_s),
            bench::human(t.max_s),
            t.repeats,
            target,
            pytorch,
            ratio
        ));
    }
    s.push_str(END);
    s
}

mod lstm;
