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
    timings: Vec<Timing>,
}

pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let (warmup, repeats) = if args.quick { (1, 3) } else { (5, 51) };
    let mut timings = Vec::new();
    let road_config = RoadConfig::stationary(RoadClass::C);
    timings.push(bench::time(
        "road: 1 km of class C at 5 cm, two tracks",
        warmup,
        repeats,
        Some(0.010),
        || road_config.synthesize(1000.0, 7).expect("valid road"),
    ));
    let mut config: SimConfig =
        serde_json::from_str("{\"speed_kmh\": 60, \"seed\": 1, \"plant\": \"linear\"}")?;
    config.validate("built-in c60 scenario")?;
    let road = sim::road_for(&config, None)?;
    timings.push(bench::time(
        "linear plant: 9 s at 1 kHz (RK4), sensors included",
        warmup,
        repeats,
        Some(0.009),
        || sim::simulate(&config, &road).expect("valid run"),
    ));
    config.plant = sim::PlantKind::Nonlinear;
    timings.push(bench::time(
        "nonlinear plant (MF 5.2): 9 s at 1 kHz (RK4), sensors included",
        warmup,
        repeats.min(21),
        Some(0.050),
        || sim::simulate(&config, &road).expect("valid run"),
    ));
    let tire = sim::tire_of(config.vehicle_params()?)?;
    timings.push(bench::time(
        "MF 5.2: 1000 combined-slip evaluations (Fx, Fy, Mz)",
        warmup,
        repeats,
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
    ));
    let table = sim::simulate(&config, &road)?;
    for (label, file) in [
        ("paper (Table 4)", "configs/dkfui/paper.json"),
        ("tuned", "configs/dkfui/tuned.json"),
    ] {
        let (dkf_config, vehicle) =
            roadsense::estimators::dkf_ui::DkfUiConfig::load(std::path::Path::new(file))?;
        let mut filter = roadsense::estimators::dkf_ui::DkfUi {
            config: dkf_config,
            vehicle,
            noise: config.noise,
        };
        timings.push(bench::time(
            &format!("DKF-UI {label}: a 9 s run at 1 kHz"),
            warmup,
            repeats.min(21),
            Some(0.020),
            || {
                use roadsense::estimators::Estimator;
                filter.estimate(&table, "bench run").expect("valid run")
            },
        ));
    }
    timings.push(bench::time(
        "run CSV: format the 9 s run (9001 rows, all columns)",
        warmup,
        repeats.min(11),
        None,
        || table.to_csv_bytes(),
    ));
    timings.extend(lstm_timings(args.quick));
    let report = Report {
        roadsense_version: roadsense::VERSION,
        git_revision: roadsense::GIT_REVISION,
        date: bench::utc_date(),
        machine: Machine::current(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        timings,
    };
    let section = render(&report);
    let existing = std::fs::read_to_string(&args.out).unwrap_or_default();
    let text = match (existing.find(BEGIN), existing.find(END)) {
        (Some(b), Some(e)) if e > b => {
            format!("{}{section}{}", &existing[..b], &existing[e + END.len()..])
        }
        _ if existing.is_empty() => format!("# roadsense benchmarks\n\n{section}\n"),
        _ => format!("{existing}\n{section}\n"),
    };
    write_atomic(&args.out, text.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    write_atomic(&args.out.with_extension("json"), &to_json_bytes(&report))?;
    for t in &report.timings {
        println!(
            "{:<55} median {:>10}  (min {}, max {})",
            t.name,
            bench::human(t.median_s),
            bench::human(t.min_s),
            bench::human(t.max_s)
        );
    }
    Ok(ExitCode::SUCCESS)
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
    s.push_str(
        "| benchmark | median | min | max | repeats | target |\n|---|---|---|---|---|---|\n",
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
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            t.name,
            bench::human(t.median_s),
            bench::human(t.min_s),
            bench::human(t.max_s),
            t.repeats,
            target
        ));
    }
    s.push_str(END);
    s
}

/// LSTM figures with randomly initialised models of the paper's size (5 inputs, window 120,
/// mini-batch 100) and 2 × 128, on burn's built-in LSTM and the Flex backend.
fn lstm_timings(quick: bool) -> Vec<Timing> {
    use burn::Tensor;
    use burn::module::Module;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::prelude::Device;
    use burn::tensor::Distribution;
    use roadsense::model::ModelConfig;
    let (warmup, repeats) = if quick { (1, 2) } else { (2, 7) };
    let mut out = Vec::new();
    for hidden in [64usize, 128] {
        let device = Device::flex().autodiff();
        device.seed(1);
        let config = ModelConfig {
            inputs: 5,
            layers: 2,
            hidden,
            dropout: 0.2,
            outputs: 8,
            kernel: Default::default(),
        };
        let mut model = config.init(&device);
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
        let x = Tensor::<3>::random([100, 120, 5], Distribution::Normal(0.0, 1.0), &device);
        let y = Tensor::<2>::random([100, 8], Distribution::Normal(0.0, 1.0), &device);
        let mut t = bench::time(
            &format!("LSTM 2×{hidden} training: one mini-batch of 100 windows of 120 (per window)"),
            warmup,
            repeats,
            None,
            || {
                let diff = model.forward(x.clone()) - y.clone();
                let loss = (diff.clone() * diff).mean();
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(0.001, model.clone(), grads);
            },
        );
        for v in [&mut t.median_s, &mut t.min_s, &mut t.max_s] {
            *v /= 100.0;
        }
        t.name = format!("{} → {:.0} windows/s", t.name, 1.0 / t.median_s);
        out.push(t);
    }
    let device = Device::flex();
    let model = ModelConfig {
        inputs: 5,
        layers: 2,
        hidden: 64,
        dropout: 0.2,
        outputs: 8,
        kernel: Default::default(),
    }
    .init(&device)
    .valid();
    let batch = Tensor::<3>::random([1000, 120, 5], Distribution::Normal(0.0, 1.0), &device);
    let mut t = bench::time(
        "LSTM 2×64 batched inference, b = 1000 windows (per window)",
        1,
        repeats.min(3),
        None,
        || model.forward(batch.clone()).into_data(),
    );
    for v in [&mut t.median_s, &mut t.min_s, &mut t.max_s] {
        *v /= 1000.0;
    }
    t.name = format!("{} → {:.0} windows/s", t.name, 1.0 / t.median_s);
    out.push(t);
    let one = Tensor::<3>::random([1, 120, 5], Distribution::Normal(0.0, 1.0), &device);
    out.push(bench::time(
        "LSTM 2×64 one window, batch 1",
        warmup,
        repeats * 3,
        Some(0.0015),
        || model.forward(one.clone()).into_data(),
    ));
    let step = Tensor::<2>::random([1, 5], Distribution::Normal(0.0, 1.0), &device);
    let (_, state) = model.step(step.clone(), None);
    out.push(bench::time(
        "LSTM 2×64 one streaming step (state carried)",
        warmup * 10,
        repeats * 30,
        Some(20e-6),
        || model.step(step.clone(), Some(state.clone())).0.into_data(),
    ));
    out
}
