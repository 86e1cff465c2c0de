//! One module per subcommand: read the config, call the library, write files.

mod bench;
mod dataset;
mod eval;
mod export;
mod fit;
mod infer;
mod road;
mod search;
mod simulate;
mod tire;
mod train;

use crate::cli::Command;
use std::process::ExitCode;

/// Run one subcommand.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Road(args) => road::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Tire(args) => tire::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Train(args) => train::run(args),
        Command::Export(args) => export::run(args),
        Command::Fit(args) => fit::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Infer(args) => infer::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Reproduce(args) => eval::reproduce(args),
        Command::Search(args) => search::run(args),
    }
}
