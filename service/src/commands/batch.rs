//! `sideslip batch`: re-estimates a fleet from stored sample logs into one
//! estimate log (SPEC §7), with bounded memory; see [`crate::batch`].

use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_estimator::TrackerConfig;

use crate::batch::output::OutputFormat;
use crate::batch::partition::Partition;
use crate::batch::{self, config};

/// Options of `sideslip batch`.
#[derive(ClapArgs, Debug)]
#[command(after_help = "\
Inputs are sample logs (SPEC §7): CSV, gzip'd CSV (*.csv.gz) or Parquet files, or directories \
searched recursively for *.csv, *.csv.gz and *.parquet. Rows may be in any order; they are \
grouped by vehicle and sorted by time through temporary files beside the output, so a log larger \
than memory works.

The output is grouped by vehicle, vehicles in ascending FNV-1a 64 hash of their id (then id), \
each vehicle's estimates in time order: the same bytes whatever --jobs, --memory-budget or the \
order of the input rows.

--partition i/N keeps the vehicles whose FNV-1a 64 hash of the id bytes, mod N, is i: N machines \
given the same inputs split a fleet with no coordination, and the union of their outputs is the \
output of one run. Rows that cannot be parsed belong to no vehicle and are reported by partition \
0 only.

Rows that cannot be parsed or that the tracker rejects are counted by reason, with their file and \
line, and never stop the run; an input that cannot be read at all does.")]
pub struct Args {
    /// Sample logs or directories of them (repeatable).
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// The estimate log to write (replaced when complete).
    #[arg(long, short)]
    pub output: PathBuf,
    /// Filter kind for every vehicle, overriding the config's: ckf, srckf,
    /// mcc-ckf, imcc-ckf, aickf, imcc-aickf, imcc-aickf-sqrt, ekf, ukf.
    #[arg(long)]
    pub filter: Option<String>,
    /// Vehicle config (TOML or JSON VehicleConfig; every field optional,
    /// merged onto the defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Estimate only partition i of N (0 ≤ i < N) of the fleet.
    #[arg(long, default_value = "0/1")]
    pub partition: Partition,
    /// Output format, csv or parquet (default: by the output's extension,
    /// .parquet for Parquet, otherwise CSV).
    #[arg(long)]
    pub format: Option<String>,
    /// Worker threads (default: the available cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Memory for sorting, MB, shared by the workers; a bucket that does
    /// not fit its worker's share is sorted by external merge.
    #[arg(long, default_value_t = 512)]
    pub memory_budget: u64,
    /// Number of spill buckets as a power of two (default: from the input
    /// size). For tests and experiments.
    #[arg(long, hide = true)]
    pub bucket_bits: Option<u32>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let mut tracker = match &args.config {
        Some(path) => config::load(path)?,
        None => TrackerConfig::default(),
    };
    if let Some(kind) = &args.filter {
        tracker.filter.kind = kind.parse().map_err(|e| format!("--filter: {e}"))?;
    }
    if args.memory_budget == 0 {
        return Err("--memory-budget must be at least 1 MB".into());
    }
    if args.bucket_bits.is_some_and(|b| b > 16) {
        return Err("--bucket-bits must be at most 16".into());
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let options = batch::Options {
        inputs: args.input.clone(),
        output: args.output.clone(),
        format: OutputFormat::choose(args.format.as_deref(), &args.output)?,
        tracker,
        partition: args.partition,
        jobs,
        memory_budget: args.memory_budget.saturating_mul(1024 * 1024),
        bucket_bits: args.bucket_bits,
        progress: !args.quiet,
    };
    let summary = batch::run(&options)?;
    eprint!("{}", summary.render());
    eprintln!("wrote {}", args.output.display());
    Ok(())
}
