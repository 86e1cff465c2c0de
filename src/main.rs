//! The `roadsense` binary: parse arguments, run the command, map errors to exit codes
//! (0 success, 1 user error, 2 usage error, 130 stopped by Ctrl-C).

mod cli;
mod commands;

use clap::Parser;
use std::process::ExitCode;

/// Keep freed buffers of up to 32 MiB in the heap instead of returning them to the kernel:
/// training allocates and frees the same few-MiB LSTM buffers every mini-batch, and with
/// glibc's defaults each one was a fresh `mmap` whose page faults and zeroing cost a
/// fifth of a training step (measured with perf; see BENCHMARKS.md).
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; called before any other thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

fn main() -> ExitCode {
    tune_allocator();
    let cli = cli::Cli::parse();
    match commands::run(cli.command) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("roadsense: error: {err:#}");
            ExitCode::from(1)
        }
    }
}
