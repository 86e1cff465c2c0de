//! `roadsense export`: the best weights of a checkpoint as safetensors in PyTorch's layout.

use crate::cli::ExportArgs;
use roadsense::io::{to_json_bytes, write_atomic};
use roadsense::train::checkpoint::Checkpoint;
use std::process::ExitCode;

pub fn run(args: ExportArgs) -> anyhow::Result<ExitCode> {
    let (bytes, meta) = roadsense::train::export::export(&args.checkpoint)?;
    write_atomic(&args.out, &bytes)?;
    write_atomic(&args.out.with_extension("json"), &to_json_bytes(&meta))?;
    let ck = Checkpoint::read(&args.checkpoint)?;
    eprintln!(
        "{}: {} LSTM layers × {} hidden, inputs {}",
        args.out.display(),
        ck.model.layers,
        ck.model.hidden,
        ck.meta.input_names.join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
