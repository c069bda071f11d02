//! `sideslip batch`: re-estimates a fleet from stored sample logs into one
//! estimate log (SPEC §7), with bounded memory; see [`crate::batch`].

use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_estimator::identify::IdentifyConfig;
use sideslip_estimator::smoother::SmootherMethod;
use sideslip_estimator::tune::TuneConfig;
use sideslip_estimator::TrackerConfig;

use sideslip_batch::output::OutputFormat;
use sideslip_batch::IdentifyOptions;
use sideslip_convert::config_file as config;
use sideslip_proto::partition::Partition;

/// Options of `sideslip batch`.
#[derive(ClapArgs, Debug)]
#[command(after_help = "\
Inputs are sample logs (docs/SPEC.md §7): CSV, gzip'd CSV (*.csv.gz) or Parquet files, or directories \
searched recursively for *.csv, *.csv.gz and *.parquet. Rows may be in any order; they are \
grouped by vehicle and sorted by time, through temporary files beside the output when they do not \
fit --memory-budget, so a log larger than memory works.

The output is grouped by vehicle, vehicles in ascending FNV-1a 64 hash of their id (then id), \
each vehicle's estimates in time order: the same bytes whatever --jobs, --memory-budget or the \
order of the input rows.

--partition i/N keeps the vehicles whose FNV-1a 64 hash of the id bytes, mod N, is i: N machines \
given the same inputs split a fleet with no coordination, and the union of their outputs is the \
output of one run. Rows that cannot be parsed belong to no vehicle and are reported by partition \
0 only.

Rows that cannot be parsed or that the tracker rejects are counted by reason, with their file and \
line, and never stop the run; an input that cannot be read at all does.

The covariance-form cubature filters (ckf, mcc-ckf, imcc-ckf, aickf, imcc-aickf) run in the \
estimator's lanes: up to 64 vehicles stepped together, each vehicle's results those of its own \
tracker; a vehicle with more than 65536 rows, the other kinds, and a vehicle with the Fiala tyre or \
a roll gradient (the lanes implement the linear single track only) run one tracker per vehicle.

--smooth replaces every vehicle's filtered estimates by smoothed ones that use its whole log, past \
and future: rts (the default) or gauss-newton. The output columns are the same, with no mark of \
smoothing: nis is empty (there is no innovation), low-speed samples keep the filter's estimate, and \
the summary says SMOOTHED. A worker holds one vehicle's log at a time, about 0.7 kB a sample for rts \
and 2.4 kB for gauss-newton: a vehicle with more than 524288 samples (rts) or 131072 samples \
(gauss-newton) is smoothed in consecutive pieces of that many, each from a fresh start.

--identify DIR fits each vehicle's cornering stiffnesses (and with --identify-yaw-inertia its yaw \
inertia) to its log, starting from the vehicle config, and writes DIR/<vehicle id>.json: the complete \
vehicle config (the wire's VehicleConfig JSON, every field set) with the fitted values, which \
`sideslip-client config set VEHICLE DIR/<vehicle id>.json` and `sideslip batch --config` accept; \
and DIR/identification.csv (identification-i-of-N.csv under --partition i/N), one row per vehicle \
with the fitted values, their 95 % intervals, or why there is no fit. A vehicle is identified from \
its first 524288 samples (about 0.7 kB a sample while it runs). Vehicles without a fit get \
no file; files of other names in DIR are left alone. The estimate log is still made with the \
configured parameters, not the fitted ones.

--tune (with --identify DIR) also fits each vehicle's noise to its log, without truth (SPEC §4.8): \
the diagonals of the process noise Q (r, β, u) and measurement noise R (r, a_y, u) that maximise a \
Huber-robust likelihood of the CKF's innovations over the samples at 5 m/s or faster, by \
Nelder-Mead on their logarithms (at most 4 decades from the configured values, at most 250 passes \
of the filter over the log). It runs after the stiffness fit, with the fitted stiffnesses (or the \
configured ones when there is no fit), and the fitted noise goes into the same DIR/<vehicle id>.json, \
with the adaptation's bounds moved with it so that the adaptive filters start from it; a vehicle \
gets a file when either fit succeeded. DIR/tuning.csv (tuning-i-of-N.csv) has one row per vehicle: \
the fitted values, the objective before and after, the passes, or why there is no fit.")]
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
    /// Replace the filtered estimates by smoothed ones, using each
    /// vehicle's whole log: rts (cubature Rauch–Tung–Striebel behind the
    /// filter; the default when METHOD is left out) or gauss-newton
    /// (correntropy-weighted MAP trajectory, about 8× slower).
    #[arg(long, value_name = "METHOD", num_args = 0..=1, default_missing_value = "rts")]
    pub smooth: Option<String>,
    /// Re-identify each vehicle's cornering stiffnesses from its log and
    /// write a vehicle config file per vehicle (DIR/<vehicle id>.json) and
    /// the table DIR/identification.csv; DIR is created if needed.
    #[arg(long, value_name = "DIR")]
    pub identify: Option<PathBuf>,
    /// With --identify: fit the yaw inertia I_z as well.
    #[arg(long, requires = "identify")]
    pub identify_yaw_inertia: bool,
    /// With --identify: fit each vehicle's noise Q and R to its log as
    /// well, into the same config files, and write DIR/tuning.csv.
    #[arg(long, requires = "identify")]
    pub tune: bool,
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
    /// Memory for the spilled rows, sorting and estimates, MB, shared by
    /// the workers; a log whose rows fit half of it is not spilled to disk,
    /// and a bucket that does not fit its worker's share is sorted by
    /// external merge.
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
    let smooth = args.smooth.as_deref().map(smoother_method).transpose()?;
    let identify = args.identify.as_ref().map(|dir| IdentifyOptions {
        dir: dir.clone(),
        config: IdentifyConfig {
            fit_yaw_inertia: args.identify_yaw_inertia,
            ..IdentifyConfig::default()
        },
        tune: args.tune.then(TuneConfig::default),
    });
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let options = sideslip_batch::Options {
        inputs: args.input.clone(),
        output: args.output.clone(),
        format: OutputFormat::choose(args.format.as_deref(), &args.output)?,
        tracker,
        smooth,
        identify,
        partition: args.partition,
        jobs,
        memory_budget: args.memory_budget.saturating_mul(1024 * 1024),
        bucket_bits: args.bucket_bits,
        progress: !args.quiet,
    };
    let summary = sideslip_batch::run(&options)?;
    eprint!("{}", summary.render());
    eprintln!("wrote {}", args.output.display());
    Ok(())
}

/// The smoother `--smooth NAME` asks for.
fn smoother_method(name: &str) -> Result<SmootherMethod, String> {
    match name {
        "rts" => Ok(SmootherMethod::Rts),
        "gauss-newton" => Ok(SmootherMethod::gauss_newton()),
        other => Err(format!("--smooth {other}: use rts or gauss-newton")),
    }
}

#[cfg(test)]
mod tests {
    use clap::Args as _;

    use super::*;
    use sideslip_batch::estimate::{MAX_GAUSS_NEWTON_SAMPLES, MAX_LANE_ROWS, MAX_LOG_SAMPLES};

    #[test]
    fn the_help_states_the_engine_s_limits() {
        let help = Args::augment_args(clap::Command::new("batch"))
            .render_long_help()
            .to_string();
        for limit in [MAX_LANE_ROWS, MAX_LOG_SAMPLES, MAX_GAUSS_NEWTON_SAMPLES] {
            assert!(
                help.contains(&limit.to_string()),
                "{limit} is not in the help:\n{help}"
            );
        }
        assert!(help.contains("--smooth [<METHOD>]"), "{help}");
    }

    #[test]
    fn smoother_names() {
        assert_eq!(smoother_method("rts"), Ok(SmootherMethod::Rts));
        assert_eq!(
            smoother_method("gauss-newton"),
            Ok(SmootherMethod::gauss_newton())
        );
        assert!(smoother_method("kalman")
            .unwrap_err()
            .contains("use rts or gauss-newton"));
    }
}
