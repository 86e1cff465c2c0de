//! The `roadsense` binary: parse arguments, run the command, map errors to exit codes
//! (0 success, 1 user error, 2 usage error or a command not built yet).

mod cli;
mod commands;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match commands::run(cli.command) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("roadsense: error: {err:#}");
            ExitCode::from(1)
        }
    }
}
