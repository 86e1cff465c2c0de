//! `roadsense road`: synthesise an ISO 8608 road and write it with its sidecar.

use crate::cli::RoadArgs;
use anyhow::{Context, bail};
use roadsense::io::{to_json_bytes, write_atomic};
use roadsense::road::{RoadClass, RoadConfig};
use serde::Serialize;
use std::process::ExitCode;

#[derive(Serialize)]
struct RoadSidecar<'a> {
    roadsense_version: &'a str,
    git_revision: &'a str,
    seed: u64,
    length_m: f64,
    config: &'a RoadConfig,
}

pub fn run(args: RoadArgs) -> anyhow::Result<ExitCode> {
    let Some(class) = RoadClass::parse(&args.class) else {
        bail!(
            "--class: `{}` is not an ISO 8608 class (A to H)",
            args.class
        );
    };
    if !(args.length_m.is_finite() && args.length_m > 0.0) {
        bail!(
            "--length-m: must be a positive length, got {}",
            args.length_m
        );
    }
    let config = RoadConfig {
        dx_m: args.dx_m,
        waviness: args.waviness,
        track_coherence: args.track_coherence,
        ..RoadConfig::stationary(class)
    };
    config.validate("road options")?;
    let road = config.synthesize(args.length_m, args.seed)?;
    let sidecar = RoadSidecar {
        roadsense_version: roadsense::VERSION,
        git_revision: roadsense::GIT_REVISION,
        seed: args.seed,
        length_m: args.length_m,
        config: &config,
    };
    write_atomic(&args.out, &road.to_table().to_csv_bytes())
        .with_context(|| format!("writing road file {}", args.out.display()))?;
    write_atomic(
        &roadsense::sim::sidecar_path(&args.out),
        &to_json_bytes(&sidecar),
    )?;
    Ok(ExitCode::SUCCESS)
}
