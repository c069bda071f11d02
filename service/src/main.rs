//! The `sideslip` command: the service's offline tools.
//!
//! `sideslip compare` simulates a manoeuvre and runs every filter of the
//! family on it; `sideslip simulate` writes a simulated fleet's sample log
//! (SPEC §7); `sideslip experiments` reproduces the paper's tables and
//! figures (SPEC §6). Every command has `--help`.

mod batch;
mod commands;
mod convert;
mod experiments;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Vehicle-state estimation: sideslip, yaw rate and speed from cheap sensors.
#[derive(Parser)]
#[command(name = "sideslip", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a manoeuvre and compare every filter's RMSE against the truth.
    Compare(commands::compare::Args),
    /// Simulate a fleet and write its sample log (CSV, SPEC §7).
    Simulate(commands::simulate::Args),
    /// Reproduce and extend the paper's experiments into results/ (SPEC §6).
    Experiments(commands::experiments::Args),
    /// Re-estimate a fleet from sample logs into one estimate log (SPEC §7).
    Batch(commands::batch::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Compare(args) => commands::compare::run(&args),
        Command::Simulate(args) => commands::simulate::run(&args),
        Command::Experiments(args) => commands::experiments::run(&args),
        Command::Batch(args) => commands::batch::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
