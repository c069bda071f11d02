//! The `sideslip` command: the Zenoh service and the offline tools.
//!
//! `sideslip serve` runs the estimation service (the library's
//! `sideslip_service::serve::Server`) until SIGINT or SIGTERM; `sideslip demo`
//! runs it with a simulated fleet publishing over Zenoh; `sideslip bench` is
//! its load benchmark; `sideslip router` runs a bare Zenoh router for the
//! service and its clients to meet at; `sideslip compare` simulates a manoeuvre and runs
//! every filter of the family on it; `sideslip simulate` writes a simulated fleet's sample log
//! (SPEC §7); `sideslip experiments` reproduces the paper's tables and
//! figures (SPEC §6); `sideslip batch` re-estimates stored logs, which `sideslip
//! repartition` rewrites as a bucketed layout for partitioned runs; `sideslip evaluate`
//! scores filters on a log with truth columns (SPEC §6.3); `sideslip acl` writes
//! the Zenoh access-control rules of a fleet. Every command has `--help`.

mod commands;
mod figures;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Vehicle-state estimation: sideslip, yaw rate and speed from cheap sensors.
#[derive(Parser)]
#[command(name = "sideslip", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start and moved into its command: the size of the largest
// variant (`serve`'s options) costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Run the estimation service on Zenoh until SIGINT or SIGTERM.
    Serve(commands::serve::Args),
    /// Run a bare Zenoh router (multicast scouting off) until SIGINT or SIGTERM.
    Router(commands::router::Args),
    /// Start the service and a simulated fleet that publishes over Zenoh; show live figures.
    Demo(commands::demo::Args),
    /// Load benchmark of the service: throughput, latency, and their references.
    Bench(commands::bench::Args),
    /// Simulate a manoeuvre and compare every filter's RMSE against the truth.
    Compare(commands::compare::Args),
    /// Simulate a fleet and write its sample log (CSV, docs/SPEC.md §7).
    Simulate(commands::simulate::Args),
    /// Reproduce and extend the paper's experiments into results/ (docs/SPEC.md §6).
    Experiments(commands::experiments::Args),
    /// Re-estimate a fleet from sample logs into one estimate log (docs/SPEC.md §7).
    Batch(commands::batch::Args),
    /// Rewrite sample logs as a bucketed layout, so that each batch partition reads only its share (SPEC §7.6).
    Repartition(commands::repartition::Args),
    /// Score filters on a sample log with truth columns: RMSE beside β = 0 and the CKF (SPEC §6.3).
    Evaluate(commands::evaluate::Args),
    /// Write the Zenoh access-control rules of a fleet: each gateway puts only its vehicles' samples.
    Acl(commands::acl::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => commands::serve::run(&args),
        Command::Router(args) => commands::router::run(&args),
        Command::Demo(args) => commands::demo::run(&args),
        Command::Bench(args) => commands::bench::run(&args),
        Command::Compare(args) => commands::compare::run(&args),
        Command::Simulate(args) => commands::simulate::run(&args),
        Command::Experiments(args) => commands::experiments::run(&args),
        Command::Batch(args) => commands::batch::run(&args),
        Command::Repartition(args) => commands::repartition::run(&args),
        Command::Evaluate(args) => commands::evaluate::run(&args),
        Command::Acl(args) => commands::acl::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
