//! `sideslip batch` without the rest of the command line tool: the same
//! [`sideslip_batch::run`] on the same options as the command's defaults
//! (default vehicle config, filter `imcc-aickf`, format by the output's
//! extension), so that the batch path can be built and timed in release
//! without the Zenoh stack the `sideslip` binary links (docs/PERFORMANCE.md).
//!
//! ```text
//! cargo run --release -p sideslip-batch --features parquet --example batch_run -- \
//!     INPUT... --output OUT [--jobs N] [--memory-budget MB]
//! cargo run --release -p sideslip-batch --features parquet --example batch_run -- \
//!     --to-parquet IN.csv OUT.parquet     # a CSV sample log as one Parquet file
//! cargo run --release -p sideslip-batch --features parquet --example batch_run -- \
//!     --estimates-to-csv IN.parquet OUT.csv   # a Parquet estimate log as CSV, to compare
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use sideslip_batch::output::OutputFormat;
use sideslip_estimator::TrackerConfig;
use sideslip_proto::partition::Partition;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--to-parquet") {
        return match &args[1..] {
            [input, output] => to_parquet(input, output),
            _ => Err("--to-parquet IN.csv OUT.parquet".into()),
        };
    }
    if args.first().map(String::as_str) == Some("--estimates-to-csv") {
        return match &args[1..] {
            [input, output] => estimates_to_csv(input, output),
            _ => Err("--estimates-to-csv IN.parquet OUT.csv".into()),
        };
    }
    let mut inputs = Vec::new();
    let mut output = None;
    let mut jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut budget_mb: u64 = 512;
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        let mut value = || rest.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--output" | "-o" => output = Some(PathBuf::from(value()?)),
            "--jobs" => jobs = value()?.parse().map_err(|e| format!("--jobs: {e}"))?,
            "--memory-budget" => budget_mb = value()?.parse().map_err(|e| format!("--memory-budget: {e}"))?,
            _ => inputs.push(PathBuf::from(arg)),
        }
    }
    let output = output.ok_or("--output OUT is required")?;
    let options = sideslip_batch::Options {
        inputs,
        format: OutputFormat::choose(None, &output)?,
        output,
        tracker: TrackerConfig::default(),
        smooth: None,
        identify: None,
        partition: Partition { index: 0, count: 1 },
        jobs,
        memory_budget: budget_mb.saturating_mul(1024 * 1024),
        bucket_bits: None,
        progress: false,
    };
    let summary = sideslip_batch::run(&options)?;
    eprint!("{}", summary.render());
    Ok(())
}

#[cfg(feature = "parquet")]
fn to_parquet(input: &str, output: &str) -> Result<(), String> {
    use sideslip_proto::csvlog::SampleLogReader;
    use sideslip_proto::parquetlog::SampleParquetWriter;
    let file = std::fs::File::open(input).map_err(|e| format!("{input}: {e}"))?;
    let reader = SampleLogReader::new(std::io::BufReader::new(file)).map_err(|e| e.to_string())?;
    let with_truth = reader.has_truth();
    let out = std::fs::File::create(output).map_err(|e| format!("{output}: {e}"))?;
    let mut writer =
        SampleParquetWriter::new(std::io::BufWriter::new(out), with_truth).map_err(|e| e.to_string())?;
    for record in reader {
        writer
            .write(&record.map_err(|e| e.to_string())?)
            .map_err(|e| e.to_string())?;
    }
    writer.finish().map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(feature = "parquet")]
fn estimates_to_csv(input: &str, output: &str) -> Result<(), String> {
    use sideslip_proto::csvlog::EstimateLogWriter;
    use sideslip_proto::parquetlog::EstimateParquetReader;
    let file = std::fs::File::open(input).map_err(|e| format!("{input}: {e}"))?;
    let reader = EstimateParquetReader::new(file).map_err(|e| e.to_string())?;
    let out = std::fs::File::create(output).map_err(|e| format!("{output}: {e}"))?;
    let mut writer = EstimateLogWriter::new(std::io::BufWriter::new(out)).map_err(|e| e.to_string())?;
    for record in reader {
        writer
            .write_record(&record.map_err(|e| e.to_string())?)
            .map_err(|e| e.to_string())?;
    }
    std::io::Write::flush(&mut writer.into_inner().map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(not(feature = "parquet"))]
fn to_parquet(_: &str, _: &str) -> Result<(), String> {
    Err(sideslip_batch::output::NO_PARQUET.into())
}

#[cfg(not(feature = "parquet"))]
fn estimates_to_csv(_: &str, _: &str) -> Result<(), String> {
    Err(sideslip_batch::output::NO_PARQUET.into())
}
