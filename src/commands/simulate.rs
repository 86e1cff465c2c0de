//! `roadsense simulate`: one run over a road, written as CSV plus its JSON sidecar.

use crate::cli::SimulateArgs;
use anyhow::Context;
use roadsense::io::{to_json_bytes, write_atomic};
use roadsense::sim::{self, RunSidecar, SimConfig};
use std::path::PathBuf;
use std::process::ExitCode;

pub fn run(args: SimulateArgs) -> anyhow::Result<ExitCode> {
    let mut config = SimConfig::load(&args.config)?;
    // A sidecar remembers the road file its run drove over.
    let mut road_file = args.road.clone();
    if road_file.is_none()
        && let Ok(sidecar) = roadsense::io::read_json::<RunSidecar>(&args.config)
    {
        road_file = sidecar.road_file.map(PathBuf::from);
    }
    if let Some(plant) = args.plant {
        config.plant = plant.into();
    }
    if let Some(noise) = args.noise {
        config.noise = noise.into();
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    let road = sim::road_for(&config, road_file.as_deref())?;
    let table = sim::simulate(&config, &road).with_context(|| {
        format!(
            "{}: simulating (seed {}, plant {:?}) failed",
            args.config.display(),
            config.seed,
            config.plant
        )
    })?;
    let sidecar = RunSidecar {
        roadsense_version: roadsense::VERSION.into(),
        git_revision: roadsense::GIT_REVISION.into(),
        seed: config.seed,
        road_file: road_file.map(|p| p.display().to_string()),
        samples: table.rows(),
        config,
    };
    write_atomic(&args.out, &table.to_csv_bytes())
        .with_context(|| format!("writing run {}", args.out.display()))?;
    write_atomic(&sim::sidecar_path(&args.out), &to_json_bytes(&sidecar))?;
    Ok(ExitCode::SUCCESS)
}
