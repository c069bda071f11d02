//! Offline fleet re-estimation (`sideslip batch`): sample logs in, one
//! estimate log out, with memory that does not grow with the logs.
//!
//! 1. **Spill.** Every input is read once, row by row (gzip decompressed as
//!    it streams, Parquet by row groups), the input files in parallel. Rows
//!    of the vehicles of this `--partition` are appended as compact binary
//!    records to bucket files chosen by the top bits of the FNV-1a 64 hash
//!    of the vehicle id ([`spill`]), in a temporary directory beside the
//!    output. Rows that do not parse are counted by reason with their file
//!    and line ([`report`]).
//! 2. **Sort and estimate.** The buckets are processed in parallel
//!    (`--jobs`). Each is sorted by (id hash, id, time, file, line): in
//!    memory if its rows fit the worker's share of `--memory-budget`,
//!    otherwise by an external merge sort of sorted runs. Its rows then
//!    stream through one tracker per vehicle ([`estimate`]), and its
//!    estimates go to a part file ([`output`]).
//! 3. **Join.** The parts are joined in bucket order into the output, which
//!    is renamed into place when complete.
//!
//! The output is therefore grouped by vehicle, in ascending id hash (then
//! id), each vehicle's estimates in time order: the same bytes for any
//! number of jobs, buckets, memory budget or order of the input rows; and
//! the output of partition i/N is the subsequence of a whole run's output
//! of the vehicles with `hash mod N = i`.

pub mod config;
pub mod estimate;
pub mod input;
pub mod output;
pub mod partition;
pub mod report;
pub mod spill;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use sideslip_estimator::{Estimate, Sample, SampleError, TrackerConfig};
use sideslip_proto::csvlog::CsvErrorKind;

use estimate::{estimate_vehicles, EstimateSink};
use input::{InputFile, InputFormat, Rows};
use output::{OutputFormat, PartWriter};
use partition::{fnv1a64, Partition};
use report::{reason_of_parse_error, reason_of_sample_error, Rejections, Summary};
use spill::{sort_bucket, Buckets, Origin, SpilledBucket, SORT_BYTES_PER_ROW};

/// Everything a batch run needs.
#[derive(Debug, Clone)]
pub struct Options {
    /// Input files and directories.
    pub inputs: Vec<PathBuf>,
    /// The estimate log to write.
    pub output: PathBuf,
    /// Its format.
    pub format: OutputFormat,
    /// Every vehicle's tracker configuration.
    pub tracker: TrackerConfig,
    /// Which vehicles this run estimates.
    pub partition: Partition,
    /// Worker threads.
    pub jobs: usize,
    /// Memory the sorting may use in all, bytes.
    pub memory_budget: u64,
    /// The number of buckets as a power of two (`None`: from the input size).
    pub bucket_bits: Option<u32>,
    /// Draw progress bars on stderr (when it is a terminal).
    pub progress: bool,
}

/// The most buckets a run spills into (2^8).
const MAX_BUCKET_BITS: u32 = 8;
/// Estimated CSV bytes per row, used only to choose the number of buckets.
const CSV_BYTES_PER_ROW: u64 = 60;

/// Runs the batch and returns its summary.
pub fn run(options: &Options) -> Result<Summary, String> {
    let started = Instant::now();
    if options.jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    // A cheap check that every tracker can be made, before any work.
    sideslip_estimator::Tracker::new(options.tracker).map_err(|e| format!("vehicle config: {e}"))?;
    let files = input::discover(&options.inputs)?;
    if files.is_empty() {
        return Err("no input files".into());
    }
    // Fail before any work if an input is not a sample log at all.
    for f in &files {
        Rows::open(f)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs)
        .build()
        .map_err(|e| format!("cannot start {} worker threads: {e}", options.jobs))?;
    let scratch = Scratch::create(&options.output)?;
    let per_worker = (options.memory_budget / options.jobs as u64).max(1);
    let max_rows = usize::try_from(per_worker * 3 / 4 / SORT_BYTES_PER_ROW as u64)
        .unwrap_or(usize::MAX)
        .max(1024);
    let bits = options
        .bucket_bits
        .unwrap_or_else(|| choose_bucket_bits(&files, max_rows, options.jobs));
    // Each reading thread holds one buffer per bucket: a quarter of its share.
    let flush_bytes = usize::try_from(per_worker / 4 / (1u64 << bits))
        .unwrap_or(usize::MAX)
        .clamp(1024, 64 * 1024);

    let buckets = Buckets::create(&scratch.dir, bits, flush_bytes)
        .map_err(|e| format!("cannot create spill files in {}: {e}", scratch.dir.display()))?;
    let reading = Instant::now();
    let read = pool.install(|| spill_inputs(&files, &buckets, options))?;
    let spilled = buckets
        .finish()
        .map_err(|e| format!("cannot write spill files in {}: {e}", scratch.dir.display()))?;

    let estimating = Instant::now();
    let estimated =
        pool.install(|| estimate_buckets(&spilled, &scratch.dir, max_rows, options, read.samples))?;
    let joining = Instant::now();

    let parts: Vec<PathBuf> = estimated.iter().map(|b| b.part.clone()).collect();
    let staged = scratch.dir.join("output");
    output::join(&parts, options.format, &staged)?;
    std::fs::rename(&staged, &options.output)
        .map_err(|e| format!("cannot move the output to {}: {e}", options.output.display()))?;
    let phases = [estimating - reading, joining - estimating, joining.elapsed()];

    let mut rejections = read.rejections;
    let mut vehicles = 0;
    let mut estimates = 0;
    let mut external_buckets = 0;
    let mut runs = 0;
    for b in estimated {
        vehicles += b.vehicles;
        estimates += b.estimates;
        external_buckets += usize::from(b.runs > 0);
        runs += b.runs;
        rejections.merge(b.rejections);
    }
    Ok(Summary {
        files: files.into_iter().map(|f| f.path).collect(),
        rows: read.rows,
        samples: read.samples,
        vehicles,
        estimates,
        rejections,
        buckets: spilled.len(),
        external_buckets,
        runs,
        wall: started.elapsed(),
        phases,
    })
}

/// Enough buckets that each is expected to sort in memory, and at least
/// four per worker (bounded by [`MAX_BUCKET_BITS`]).
fn choose_bucket_bits(files: &[InputFile], max_rows: usize, jobs: usize) -> u32 {
    let rows: u64 = files
        .iter()
        .map(|f| match f.format {
            InputFormat::Csv => f.len / CSV_BYTES_PER_ROW,
            // Sample logs compress about fivefold.
            InputFormat::CsvGz => f.len * 5 / CSV_BYTES_PER_ROW,
            InputFormat::Parquet => f.len / 16,
        })
        .sum();
    let for_memory = rows.div_ceil(max_rows as u64).max(1);
    let for_jobs = 4 * jobs as u64;
    let wanted = for_memory.max(for_jobs).next_power_of_two();
    wanted.trailing_zeros().min(MAX_BUCKET_BITS)
}

/// The temporary directory of a run, beside the output; removed on drop.
struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    fn create(output: &Path) -> Result<Scratch, String> {
        let parent = match output.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        let name = output
            .file_name()
            .ok_or_else(|| format!("--output {} is not a file name", output.display()))?
            .to_string_lossy();
        let dir = parent.join(format!(".{name}.batch-{}", std::process::id()));
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create the temporary directory {}: {e}", dir.display()))?;
        Ok(Scratch { dir })
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// What the spilling pass saw.
#[derive(Default)]
struct ReadTotals {
    rows: u64,
    samples: u64,
    rejections: Rejections,
}

fn estimator_sample(s: &sideslip_proto::Sample) -> Sample {
    Sample {
        t_us: s.t_us,
        steer: s.steer,
        ax: s.ax,
        yaw_rate: s.yaw_rate,
        ay: s.ay,
        speed: s.speed,
    }
}

fn bar(options: &Options, len: Option<u64>, template: &str) -> ProgressBar {
    if !options.progress {
        return ProgressBar::hidden();
    }
    let bar = match len {
        Some(n) => ProgressBar::new(n),
        None => ProgressBar::new_spinner(),
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

/// Pass 1: reads every input and spills the rows of this partition.
fn spill_inputs(files: &[InputFile], buckets: &Buckets, options: &Options) -> Result<ReadTotals, String> {
    let progress = bar(
        options,
        None,
        "{spinner} reading: {pos} rows, {per_sec}, {elapsed} elapsed",
    );
    let totals = files
        .par_iter()
        .enumerate()
        .map(|(index, file)| spill_file(index as u32, file, buckets, options.partition, &progress))
        .try_reduce(ReadTotals::default, |mut a, b| {
            a.rows += b.rows;
            a.samples += b.samples;
            a.rejections.merge(b.rejections);
            Ok(a)
        });
    progress.finish_and_clear();
    totals
}

fn spill_file(
    index: u32,
    file: &InputFile,
    buckets: &Buckets,
    partition: Partition,
    progress: &ProgressBar,
) -> Result<ReadTotals, String> {
    let path = &file.path;
    let spill_error = |e: std::io::Error| format!("cannot write spill files: {e}");
    let mut totals = ReadTotals::default();
    let mut spiller = buckets.spiller();
    let mut unreported = 0;
    let mut rows = Rows::open(file)?;
    while let Some(row) = rows.next() {
        totals.rows += 1;
        unreported += 1;
        if unreported == 4096 {
            progress.inc(unreported);
            unreported = 0;
        }
        match row {
            Ok(record) => {
                let id = record.vehicle_id.as_str();
                let hash = fnv1a64(id.as_bytes());
                if partition.contains(hash) {
                    let origin = Origin {
                        file: index,
                        line: rows.line(),
                    };
                    spiller
                        .push(id, hash, origin, &estimator_sample(&record.sample))
                        .map_err(spill_error)?;
                    totals.samples += 1;
                }
            }
            Err(e) if matches!(e.kind, CsvErrorKind::Io(_)) => {
                return Err(format!("{}: {e}", path.display()));
            }
            Err(e) => {
                if partition.is_first() {
                    let origin = Origin {
                        file: index,
                        line: e.line,
                    };
                    let column = e.column.clone();
                    totals
                        .rejections
                        .add(reason_of_parse_error(&e), origin, || match column {
                            Some(c) => format!("column `{c}`: {}", e.kind),
                            None => e.kind.to_string(),
                        });
                }
            }
        }
    }
    progress.inc(unreported);
    spiller.flush().map_err(spill_error)?;
    Ok(totals)
}

/// One bucket after estimation.
struct EstimatedBucket {
    part: PathBuf,
    vehicles: u64,
    estimates: u64,
    runs: u64,
    rejections: Rejections,
}

/// The sink of one bucket: its part file, counts and progress.
struct BucketSink<'a> {
    part: PartWriter,
    estimates: u64,
    rejections: Rejections,
    progress: &'a ProgressBar,
    vehicles_done: &'a AtomicU64,
}

impl EstimateSink for BucketSink<'_> {
    fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> std::io::Result<()> {
        self.estimates += 1;
        self.part.write(vehicle, estimate)
    }

    fn rejected(&mut self, origin: Origin, error: SampleError) {
        self.rejections
            .add(reason_of_sample_error(&error), origin, || error.to_string());
    }

    fn vehicle_done(&mut self, rows: u64) {
        let done = self.vehicles_done.fetch_add(1, Ordering::Relaxed) + 1;
        self.progress.inc(rows);
        self.progress.set_message(done.to_string());
    }
}

/// Pass 2: sorts every bucket and runs its vehicles' trackers.
fn estimate_buckets(
    buckets: &[SpilledBucket],
    dir: &Path,
    max_rows: usize,
    options: &Options,
    samples: u64,
) -> Result<Vec<EstimatedBucket>, String> {
    let progress = bar(
        options,
        Some(samples),
        "estimating [{bar:40}] {pos}/{len} samples, {msg} vehicles done, {elapsed} elapsed, ETA {eta}",
    );
    let vehicles_done = AtomicU64::new(0);
    let results = buckets
        .par_iter()
        .filter(|b| b.rows > 0)
        .map(|bucket| {
            let part = dir.join(format!("part-{:05}", bucket.index));
            let fail =
                |e: std::io::Error| format!("bucket {} ({}): {e}", bucket.index, bucket.path.display());
            let mut sink = BucketSink {
                part: PartWriter::create(&part, options.format).map_err(fail)?,
                estimates: 0,
                rejections: Rejections::default(),
                progress: &progress,
                vehicles_done: &vehicles_done,
            };
            let mut vehicles = 0;
            let stats = sort_bucket(bucket, max_rows, &mut |rows| {
                vehicles += estimate_vehicles(&options.tracker, rows, &mut sink)?;
                Ok(())
            })
            .map_err(fail)?;
            let BucketSink {
                part: writer,
                estimates,
                rejections,
                ..
            } = sink;
            writer.finish().map_err(fail)?;
            Ok(EstimatedBucket {
                part,
                vehicles,
                estimates,
                runs: stats.runs,
                rejections,
            })
        })
        .collect::<Result<Vec<_>, String>>();
    progress.finish_and_clear();
    results
}
