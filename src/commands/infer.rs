//! `roadsense infer`: run an estimator over a run CSV and write `t_s` + `est_*`.

use crate::cli::{EstimatorArg, InferArgs};
use anyhow::Context;
use roadsense::estimators::Estimator;
use roadsense::estimators::dkf_ui::{DkfUi, DkfUiConfig, LoadTransfer};
use roadsense::estimators::lstm::{LstmMode, LstmRunner};
use roadsense::io::{Table, write_atomic};
use roadsense::sensors::NoiseCase;
use roadsense::sim::{PlantKind, RunSidecar, sidecar_path};
use roadsense::train::Backend;
use roadsense::vehicle::VehicleParams;
use std::process::ExitCode;

pub fn run(args: InferArgs) -> anyhow::Result<ExitCode> {
    roadsense::io::refuse_overwriting_input(&args.out, &args.input, "--out")?;
    if args.estimator == EstimatorArg::Lstm {
        let Some(dir) = &args.checkpoint else {
            anyhow::bail!("--checkpoint: `infer --estimator lstm` needs a checkpoint folder");
        };
        let (mode, backend): (LstmMode, Backend) = (args.mode.into(), args.backend.into());
        let mut runner = LstmRunner::load(dir, backend, mode)?;
        if args.payload {
            runner.enable_payload(VehicleParams::paper_sedan())?;
        }
        if args.load_transfer {
            runner.load_transfer = Some(LoadTransfer::with_default_lowpass(
                VehicleParams::paper_sedan(),
            ));
        }
        return estimate_and_write(&mut runner, &args);
    }
    if args.estimator == EstimatorArg::Wheelbase {
        let Some(dir) = &args.checkpoint else {
            anyhow::bail!(
                "--checkpoint: `infer --estimator wheelbase` needs a read-out folder (checkpoints/paper-speed)"
            );
        };
        if args.config.is_some() || args.payload || args.load_transfer {
            anyhow::bail!(
                "--config/--payload/--load-transfer: a wheelbase read-out takes none of them"
            );
        }
        let mut readout = roadsense::estimators::wheelbase::WheelbaseReadout::load(dir)?;
        return estimate_and_write(&mut readout, &args);
    }
    if args.estimator == EstimatorArg::Fusion {
        let Some(path) = &args.config else {
            anyhow::bail!(
                "--config: `infer --estimator fusion` needs a fusion config (configs/fusion/wheels.json)"
            );
        };
        if args.checkpoint.is_some() || args.payload || args.load_transfer {
            anyhow::bail!(
                "--checkpoint/--payload/--load-transfer: a fusion takes its members and options from its config ({})",
                path.display()
            );
        }
        let mut fusion = roadsense::estimators::fusion::Fusion::load(path)?;
        (fusion.dkf.noise, fusion.dkf.plant_is_linear) = run_conditions(&args.input);
        return estimate_and_write(&mut fusion, &args);
    }
    if args.load_transfer {
        anyhow::bail!(
            "--load-transfer: for dkf-ui, set \"load_transfer\": true in its config (the default has it)"
        );
    }
    if args.payload {
        anyhow::bail!(
            "--payload: for dkf-ui, use a config with \"estimate_payload\": true (--config configs/dkfui/payload.json)"
        );
    }
    let (config, vehicle) = match &args.config {
        Some(path) => DkfUiConfig::load(path)?,
        None => (DkfUiConfig::strongest(), VehicleParams::paper_sedan()),
    };
    let (noise, plant_is_linear) = run_conditions(&args.input);
    let mut filter = DkfUi {
        config,
        vehicle,
        noise,
        plant_is_linear,
    };
    estimate_and_write(&mut filter, &args)
}

/// Read `--input`, estimate, write `t_s` and the `est_*` columns to `--out` atomically.
fn estimate_and_write(estimator: &mut dyn Estimator, args: &InferArgs) -> anyhow::Result<ExitCode> {
    let source = args.input.display().to_string();
    let run = Table::read_csv(&args.input)?;
    let estimates = estimator.estimate(&run, &source)?;
    let table = estimates.to_table(run.column("t_s", &source)?);
    write_atomic(&args.out, &table.to_csv_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    Ok(ExitCode::SUCCESS)
}

/// The run's noise case (for a DKF-UI's R from the sensor noise) and whether the linear
/// plant made it: from its sidecar when there is one.
fn run_conditions(input: &std::path::Path) -> (NoiseCase, bool) {
    let sidecar = sidecar_path(input);
    if sidecar.exists() {
        roadsense::io::read_json::<RunSidecar>(&sidecar)
            .map(|s| (s.config.noise, s.config.plant == PlantKind::Linear))
            .unwrap_or((NoiseCase::None, false))
    } else {
        (NoiseCase::None, false)
    }
}
