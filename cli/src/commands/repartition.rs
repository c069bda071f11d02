//! `sideslip repartition`: rewrites sample logs as a bucketed layout
//! (SPEC §7.6), so that each `sideslip batch --partition i/N` reads only its
//! share; see [`sideslip_batch::repartition`].

use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_batch::repartition::{repartition, RepartitionOptions, MAX_BUCKETS};

/// Options of `sideslip repartition`.
#[derive(ClapArgs, Debug)]
#[command(after_help = "\
Writes DIR/bucket=K/part-00000.parquet for K = 0 … B-1: bucket K holds the rows of the vehicles \
whose FNV-1a 64 hash of the id bytes, mod B, is K (the hash of --partition). `sideslip batch \
--input DIR --partition i/N` then reads only the buckets K with K mod gcd(B, N) = i mod gcd(B, N): \
the B/N buckets with K mod N = i when N divides B (choose B a multiple of every N you will use, \
e.g. 64); otherwise more, with a warning, and the same estimates. A batch run over the whole layout \
gives the same output as over the original logs.

Rows keep their order within a vehicle; rows that cannot be parsed are counted by reason and not \
written. Every bucket gets a part file (an empty bucket a file of no rows), and DIR appears only \
when complete. Needs a build with Parquet (--features parquet).")]
pub struct Args {
    /// Sample logs or directories of them (repeatable).
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// The layout's directory; must not exist.
    #[arg(long, short)]
    pub output: PathBuf,
    /// B, the number of buckets.
    #[arg(long, default_value_t = 64)]
    pub buckets: u64,
    /// Memory for the B writers' buffered row groups, MB (each buffers one
    /// row group of up to 65536 rows, at least 1024).
    #[arg(long, default_value_t = 512)]
    pub memory_budget: u64,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    if !(1..=MAX_BUCKETS).contains(&args.buckets) {
        return Err(format!("--buckets must be from 1 to {MAX_BUCKETS}"));
    }
    let options = RepartitionOptions {
        inputs: args.input.clone(),
        output: args.output.clone(),
        buckets: args.buckets,
        memory_budget: args.memory_budget.saturating_mul(1024 * 1024),
    };
    let summary = repartition(&options)?;
    eprint!("{}", summary.render());
    Ok(())
}
