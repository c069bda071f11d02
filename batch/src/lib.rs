//! Offline fleet re-estimation (`sideslip batch`): sample logs in, one
//! estimate log out, with memory that does not grow with the logs.
//!
//! 1. **Spill.** Every input is read once (gzip decompressed as it streams,
//!    Parquet batch by batch from its columns, CSV in pieces cut at line
//!    ends that the workers parse in parallel), the input files in
//!    parallel, and a Parquet file's row groups in parallel; of a
//!    bucketed layout ([`repartition`], SPEC §7.6) only the buckets that can
//!    hold the partition's vehicles, and the bytes read are counted. Rows
//!    of the vehicles of this `--partition` are appended as compact binary
//!    records to buckets chosen by the top bits of the FNV-1a 64 hash of
//!    the vehicle id ([`spill`]): kept in memory when the log's records are
//!    expected to fit half of `--memory-budget` (and as long as they do),
//!    else written to bucket files in a temporary directory beside the
//!    output. Rows that do not parse are counted by reason with their file
//!    and line ([`report`]).
//! 2. **Sort, estimate and join.** The workers take the buckets in index
//!    order (`--jobs` at a time). Each is sorted by (id hash, id, time,
//!    file, line): in memory if its rows fit the worker's share of the
//!    budget, otherwise by an external merge sort of sorted runs. Its rows
//!    then stream through the filters ([`estimate`]): groups of vehicles
//!    stepped together in the estimator's lanes, or one tracker per
//!    vehicle, or with `--smooth` the smoother over each vehicle's log; and
//!    with `--identify` each vehicle's log through the re-identification of
//!    its cornering stiffnesses ([`identify`]), and with `--tune` of its
//!    noise ([`tune`]). Its estimates ([`output`]: in memory, or in a part
//!    file for a bucket too large to sort in memory or with no room to
//!    wait) are joined into the output in bucket order as soon as the
//!    buckets before it are ([`join`]), a Parquet output's row groups
//!    encoded by the workers while others estimate; the output is renamed
//!    into place when complete (and the identification table likewise).
//!
//! The output is therefore grouped by vehicle, in ascending id hash (then
//! id), each vehicle's estimates in time order: the same bytes for any
//! number of jobs, buckets, memory budget or order of the input rows; and
//! the output of partition i/N is the subsequence of a whole run's output
//! of the vehicles with `hash mod N = i`.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(feature = "parquet")]
pub mod arrow;
pub mod estimate;
pub mod identify;
pub mod input;
pub mod join;
pub mod output;
pub mod repartition;
pub mod report;
pub mod spill;
pub mod tune;

use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use sideslip_convert::sample_from_wire;
use sideslip_estimator::identify::IdentifyConfig;
use sideslip_estimator::smoother::{SmootherError, SmootherMethod};
use sideslip_estimator::tune::TuneConfig;
use sideslip_estimator::{Estimate, SampleError, TrackerConfig};
use sideslip_proto::csvlog::CsvErrorKind;
use sideslip_proto::partition::{fnv1a64, Partition};

use estimate::{Engine, EngineStats, EstimateSink, Identified, Worker, GROUP_BYTES_PER_ROW};
use identify::{failure_status, TablePart};
use input::{CsvPieces, InputFile, InputFormat, ReadCounter, Rows};
use join::OrderedJoin;
use output::{BucketOutput, OutputFormat, PartWriter};
use report::{reason_of_parse_error, reason_of_sample_error, IdentifyReport, InputRead, Rejections, Summary};
use spill::{
    sort_bucket, Buckets, Origin, SortStats, SpilledBucket, SORT_BYTES_PER_ROW, SPILL_BYTES_PER_ROW,
};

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
    /// Replace each vehicle's filtered estimates by its smoothed ones.
    pub smooth: Option<SmootherMethod>,
    /// Re-identify each vehicle's parameters, and where to write them.
    pub identify: Option<IdentifyOptions>,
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

/// What `--identify` asks for.
#[derive(Debug, Clone)]
pub struct IdentifyOptions {
    /// The directory of the vehicle config files and the table.
    pub dir: PathBuf,
    /// The identification's options.
    pub config: IdentifyConfig,
    /// With `--tune`: fit each vehicle's noise too, into the same files.
    pub tune: Option<TuneConfig>,
}

/// The most buckets a run spills into (2^8).
const MAX_BUCKET_BITS: u32 = 8;
/// Estimated CSV bytes per row, used only to choose the number of buckets
/// (low, so that buckets are rather too many than too large).
const CSV_BYTES_PER_ROW: u64 = 60;
/// CSV bytes of a typical row (a sample log without truth columns is about
/// 110, with them about 185), used only to choose whether the spilled
/// records are kept in memory: should there be more, the memory they are
/// given still bounds them.
const CSV_BYTES_PER_ROW_TYPICAL: u64 = 110;

/// Runs the batch and returns its summary.
pub fn run(options: &Options) -> Result<Summary, String> {
    let started = Instant::now();
    if options.jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    // Every tracker (and smoother) can be made: checked before any work.
    let engine = Engine::new(
        options.tracker,
        options.smooth,
        options.identify.as_ref().map(|i| i.config),
        0,
    )?
    .with_tuning(options.identify.as_ref().and_then(|i| i.tune))?;
    if options.smooth.is_some() || options.identify.is_some() {
        // rayon already spreads the buckets over the cores.
        sideslip_estimator::smoother::use_sequential_linear_algebra();
    }
    let discovery = input::discover_partition(&options.inputs, options.partition)?;
    let files = &discovery.files;
    if files.is_empty() && discovery.layouts.is_empty() {
        return Err("no input files".into());
    }
    let read_bytes = ReadCounter::default();
    // Fail before any work if an input is not a sample log at all.
    let mut expected_rows = 0;
    for f in files {
        expected_rows += expected_rows_of(f, &Rows::open_counted(f, &read_bytes)?);
    }
    let budget = Budget::of(options, expected_rows);
    let engine = engine.with_group_rows(budget.group_rows);
    if let Some(identify) = &options.identify {
        identify::prepare_dir(&identify.dir)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs)
        .build()
        .map_err(|e| format!("cannot start {} worker threads: {e}", options.jobs))?;
    let scratch = Scratch::create(&options.output)?;
    let max_rows = budget.max_rows;
    let bits = options
        .bucket_bits
        .unwrap_or_else(|| choose_bucket_bits(files, max_rows, options.jobs));
    // Each reading thread holds one buffer per bucket: a quarter of its share.
    let flush_bytes = usize::try_from(budget.per_worker / 4 / (1u64 << bits))
        .unwrap_or(usize::MAX)
        .clamp(1024, 64 * 1024);

    let buckets = Buckets::create(&scratch.dir, bits, flush_bytes)
        .map_err(|e| format!("cannot create spill files in {}: {e}", scratch.dir.display()))?
        .hold_in_memory(budget.held_records);
    let reading = Instant::now();
    let read = pool.install(|| spill_inputs(files, &buckets, options, &read_bytes))?;
    let spilled = buckets
        .finish()
        .map_err(|e| format!("cannot write spill files in {}: {e}", scratch.dir.display()))?;

    let estimating = Instant::now();
    let staged = scratch.dir.join("output");
    // The buckets are joined into the output as they are done.
    let join = OrderedJoin::create(&staged, options.format, budget.waiting)?;
    let estimated = pool.install(|| {
        let bucket = BucketPass {
            dir: &scratch.dir,
            max_rows,
            max_output_rows: budget.max_output_rows,
            engine: &engine,
            options,
            join: &join,
        };
        estimate_buckets(&spilled, &bucket, read.samples)
    })?;
    let joining = Instant::now();
    pool.install(|| join.finish(spilled.len()))?;
    std::fs::rename(&staged, &options.output)
        .map_err(|e| format!("cannot move the output to {}: {e}", options.output.display()))?;
    let identified = match &options.identify {
        Some(identify) => {
            let table = identify.dir.join(identify::table_name(options.partition));
            let parts: Vec<PathBuf> = estimated.iter().filter_map(|b| b.table.clone()).collect();
            identify::join_table(&parts, &table, identify::TABLE_HEADER)?;
            let tuning = match identify.tune {
                Some(_) => {
                    let tuning = identify.dir.join(tune::table_name(options.partition));
                    let parts: Vec<PathBuf> = estimated.iter().filter_map(|b| b.tuning.clone()).collect();
                    identify::join_table(&parts, &tuning, tune::TABLE_HEADER)?;
                    Some(tuning)
                }
                None => None,
            };
            Some((identify.dir.clone(), table, tuning))
        }
        None => None,
    };
    let phases = [estimating - reading, joining - estimating, joining.elapsed()];

    let mut rejections = read.rejections;
    let mut stats = EngineStats::default();
    let mut estimates = 0;
    let mut external_buckets = 0;
    let mut sort = SortStats::default();
    let mut identify_report = identified.map(|(dir, table, tuning_table)| IdentifyReport {
        dir,
        table,
        tuning_table,
        ..IdentifyReport::default()
    });
    for b in estimated {
        stats += b.stats;
        estimates += b.estimates;
        external_buckets += usize::from(b.sort.runs > 0);
        sort += b.sort;
        rejections.merge(b.rejections);
        if let (Some(report), Some(bucket)) = (identify_report.as_mut(), b.identify) {
            report.merge(bucket);
        }
    }
    if let Some(report) = identify_report.as_mut() {
        report.identified = stats.identified;
        report.tuned = stats.tuned;
        report.not_tuned = stats.not_tuned;
    }
    let warnings = discovery
        .layouts
        .iter()
        .filter_map(|l| l.warning(options.partition))
        .collect();
    Ok(Summary {
        input: InputRead {
            read_bytes: read_bytes.load(Ordering::Relaxed),
            total_bytes: discovery.total_bytes,
            skipped_files: discovery.skipped_files,
            layouts: discovery.layouts,
            warnings,
        },
        files: discovery.files.into_iter().map(|f| f.path).collect(),
        rows: read.rows,
        samples: read.samples,
        vehicles: stats.vehicles,
        estimates,
        rejections,
        buckets: spilled.len(),
        external_buckets,
        sort,
        wall: started.elapsed(),
        phases,
        filter: options.tracker.filter.kind,
        method: engine.method(),
        engine: stats,
        identify: identify_report,
    })
}

/// Below this share of the budget a worker holds no estimates in memory
/// ([`Budget`]).
const SMALL_SHARE: u64 = 128 << 20;

/// How a run shares `--memory-budget` out.
///
/// When the records of the expected rows fit half the budget, they are
/// kept in memory from the reading pass to the sorting (and never written
/// to disk), and each worker's share of the other half holds, at once, a
/// bucket's sorted rows (a half), its estimates (a quarter; a bucket with
/// more goes through its part file), a lanes group (an eighth) and
/// estimates waiting for the join (an eighth). Otherwise no records are
/// held and the shares are of the whole budget; a share below
/// [`SMALL_SHARE`] goes to the sorted rows (three quarters) and the lanes
/// group (a quarter) alone, the estimates through part files. The reading
/// threads' buffers (a quarter of each share of the whole budget) are gone
/// by the time the buckets are sorted.
struct Budget {
    /// A worker's share of the budget (the whole budget over the jobs).
    per_worker: u64,
    /// Most bytes of spilled records kept in memory.
    held_records: u64,
    /// Most rows a bucket sorts in memory.
    max_rows: usize,
    /// Most rows of a bucket whose estimates are held in memory.
    max_output_rows: usize,
    /// Most rows of a lanes group.
    group_rows: usize,
    /// Most bytes of estimates waiting for the join, all workers together.
    waiting: u64,
}

impl Budget {
    fn of(options: &Options, expected_rows: u64) -> Budget {
        let budget = options.memory_budget;
        let jobs = options.jobs.max(1) as u64;
        let per_worker = (budget / jobs).max(1);
        let records = expected_rows.saturating_mul(SPILL_BYTES_PER_ROW as u64);
        let held_records = if records <= budget / 2 { budget / 2 } else { 0 };
        let working = budget - held_records;
        let share = (working / jobs).max(1);
        let rows = |bytes: u64, per_row: usize| usize::try_from(bytes / per_row as u64).unwrap_or(usize::MAX);
        if held_records == 0 && share < SMALL_SHARE {
            // A small share goes to the sort and the lanes as before the
            // join held estimates (three quarters and a quarter), and the
            // estimates through part files: the fixed buffers weigh more
            // here than the page cache.
            return Budget {
                per_worker,
                held_records,
                max_rows: rows(share * 3 / 4, SORT_BYTES_PER_ROW).max(1024),
                max_output_rows: 0,
                group_rows: rows(share / 4, GROUP_BYTES_PER_ROW),
                waiting: 0,
            };
        }
        Budget {
            per_worker,
            held_records,
            max_rows: rows(share / 2, SORT_BYTES_PER_ROW).max(1024),
            max_output_rows: rows(share / 4, output::memory_bytes_per_row(options.format)),
            group_rows: rows(share / 8, GROUP_BYTES_PER_ROW),
            waiting: working / 8,
        }
    }
}

/// The rows an input is expected to hold: a Parquet file's from its footer,
/// a CSV file's from its size (at [`CSV_BYTES_PER_ROW_TYPICAL`]).
fn expected_rows_of(file: &InputFile, rows: &Rows) -> u64 {
    match rows {
        #[cfg(feature = "parquet")]
        Rows::Parquet(reader) => reader.num_rows(),
        Rows::Csv(_) => match file.format {
            InputFormat::CsvGz => file.len * 5 / CSV_BYTES_PER_ROW_TYPICAL,
            _ => file.len / CSV_BYTES_PER_ROW_TYPICAL,
        },
    }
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

impl ReadTotals {
    fn merge(mut self, other: ReadTotals) -> ReadTotals {
        self.rows += other.rows;
        self.samples += other.samples;
        self.rejections.merge(other.rejections);
        self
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
fn spill_inputs(
    files: &[InputFile],
    buckets: &Buckets,
    options: &Options,
    read_bytes: &ReadCounter,
) -> Result<ReadTotals, String> {
    let progress = bar(
        options,
        None,
        "{spinner} reading: {pos} rows, {per_sec}, {elapsed} elapsed",
    );
    let totals = files
        .par_iter()
        .enumerate()
        .map(|(index, file)| {
            let source = Source {
                index: index as u32,
                file,
                read_bytes,
            };
            spill_file(&source, buckets, options.partition, &progress)
        })
        .try_reduce(ReadTotals::default, |a, b| Ok(a.merge(b)));
    progress.finish_and_clear();
    totals
}

/// An input file being spilled: its index, and where its bytes are counted.
struct Source<'a> {
    index: u32,
    file: &'a InputFile,
    read_bytes: &'a ReadCounter,
}

/// Spills one input: a Parquet file's row groups, or a CSV file's pieces,
/// decoded and parsed by the workers in parallel.
fn spill_file(
    source: &Source<'_>,
    buckets: &Buckets,
    partition: Partition,
    progress: &ProgressBar,
) -> Result<ReadTotals, String> {
    if source.file.format == InputFormat::Parquet {
        return spill_parquet(source, buckets, partition, progress);
    }
    let (first, pieces) = CsvPieces::open(source.file, source.read_bytes)?;
    let first = spill_rows(source, first, buckets, partition, progress)?;
    let path = &source.file.path;
    let parser = pieces.parser();
    let rest = pieces
        .par_bridge()
        .map(|piece| {
            let piece = piece.map_err(|e| format!("{}: {e}", path.display()))?;
            spill_rows(source, parser.rows(piece), buckets, partition, progress)
        })
        .try_reduce(ReadTotals::default, |a, b| Ok(a.merge(b)))?;
    Ok(first.merge(rest))
}

/// Spills one Parquet input, its row groups read in parallel.
#[cfg(feature = "parquet")]
fn spill_parquet(
    source: &Source<'_>,
    buckets: &Buckets,
    partition: Partition,
    progress: &ProgressBar,
) -> Result<ReadTotals, String> {
    use sideslip_proto::parquetlog::SampleParquetFile;
    let path = &source.file.path;
    let file = SampleParquetFile::open(input::CountedFile::open(source.file, source.read_bytes)?)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    (0..file.row_groups())
        .into_par_iter()
        .map(|group| {
            let reader = file
                .row_group(group)
                .map_err(|e| format!("{}: row group {group}: {e}", path.display()))?;
            spill_rows(
                source,
                Rows::Parquet(Box::new(reader)),
                buckets,
                partition,
                progress,
            )
        })
        .try_reduce(ReadTotals::default, |a, b| Ok(a.merge(b)))
}

#[cfg(not(feature = "parquet"))]
fn spill_parquet(
    source: &Source<'_>,
    _buckets: &Buckets,
    _partition: Partition,
    _progress: &ProgressBar,
) -> Result<ReadTotals, String> {
    Err(format!("{}: {}", source.file.path.display(), output::NO_PARQUET))
}

/// Spills the rows of one input (or of one piece of it).
fn spill_rows(
    source: &Source<'_>,
    rows: Rows,
    buckets: &Buckets,
    partition: Partition,
    progress: &ProgressBar,
) -> Result<ReadTotals, String> {
    let spill_error = |e: std::io::Error| format!("cannot write spill files: {e}");
    let mut spiller = buckets.spiller();
    let totals = read_rows(
        source,
        rows,
        partition,
        progress,
        &mut |id, hash, origin, sample| spiller.push(id, hash, origin, sample).map_err(spill_error),
    )?;
    spiller.flush().map_err(spill_error)?;
    Ok(totals)
}

/// Where [`read_rows`] puts a sample: its vehicle id, id hash, origin.
type KeepRow<'a> = dyn FnMut(&str, u64, Origin, &sideslip_estimator::Sample) -> Result<(), String> + 'a;

/// Reads the rows of one input (or of one piece of it): each sample of a
/// vehicle of `partition` goes to `keep` with its id, id hash and origin;
/// rows that do not parse are counted by reason (by the first partition).
fn read_rows(
    source: &Source<'_>,
    mut rows: Rows,
    partition: Partition,
    progress: &ProgressBar,
    keep: &mut KeepRow<'_>,
) -> Result<ReadTotals, String> {
    let (index, file) = (source.index, source.file);
    let path = &file.path;
    let mut totals = ReadTotals::default();
    let mut unreported = 0;
    rows.for_each_sample(|line, row| {
        totals.rows += 1;
        unreported += 1;
        if unreported == 4096 {
            progress.inc(unreported);
            unreported = 0;
        }
        match row {
            Ok((id, sample)) => {
                let hash = fnv1a64(id.as_bytes());
                if let Some(bucket) = file.bucket.filter(|b| !b.holds(hash)) {
                    return Err(format!(
                        "{}: row {line}: vehicle {id} belongs in bucket={} of a layout of {} buckets \
                         (fnv1a64 of its id mod {}), not in bucket={}: this is not a layout `sideslip repartition` wrote",
                        path.display(),
                        hash % bucket.count,
                        bucket.count,
                        bucket.count,
                        bucket.index
                    ));
                }
                if partition.contains(hash) {
                    let origin = Origin { file: index, line };
                    keep(id, hash, origin, &sample_from_wire(sample))?;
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
        Ok(())
    })?;
    progress.inc(unreported);
    Ok(totals)
}

/// One bucket after estimation.
struct EstimatedBucket {
    /// Its index.
    index: usize,
    estimates: u64,
    sort: SortStats,
    stats: EngineStats,
    rejections: Rejections,
    /// The bucket's part of the identification table.
    table: Option<PathBuf>,
    /// The bucket's part of the tuning table.
    tuning: Option<PathBuf>,
    /// The bucket's vehicles that were not identified.
    identify: Option<IdentifyReport>,
}

/// A bucket's share of `--identify`: where configs go, its table part,
/// and its failures.
struct BucketIdentify<'a> {
    /// Where the config files go; `None`: kept in `configs` (the Arrow
    /// path).
    dir: Option<&'a Path>,
    /// The config files kept: vehicle id and JSON text.
    configs: Vec<(String, String)>,
    config: &'a TrackerConfig,
    table: TablePart,
    /// The tuning table's part, with `--tune`.
    tuning: Option<TablePart>,
    report: IdentifyReport,
}

/// The sink of one bucket: its part file, counts and progress.
struct BucketSink<'a> {
    part: PartWriter,
    estimates: u64,
    rejections: Rejections,
    identify: Option<BucketIdentify<'a>>,
    progress: &'a ProgressBar,
    vehicles_done: &'a AtomicU64,
}

impl EstimateSink for BucketSink<'_> {
    fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> io::Result<()> {
        self.estimates += 1;
        self.part.write(vehicle, estimate)
    }

    fn rejected(&mut self, origin: Origin, error: SampleError) {
        self.rejections
            .add(reason_of_sample_error(&error), origin, || error.to_string());
    }

    fn not_smoothed(&mut self, vehicle: &Arc<str>, origins: &[Origin], error: &SmootherError) {
        for origin in origins {
            self.rejections.add("smoothing_failed", *origin, || {
                format!(
                    "vehicle {vehicle}: {error}; none of the {} rows of this piece of its log has an estimate",
                    origins.len()
                )
            });
        }
    }

    fn identified(&mut self, vehicle: &Arc<str>, identified: &Identified) -> io::Result<()> {
        let Some(id) = self.identify.as_mut() else {
            return Ok(());
        };
        if let Err(error) = &identified.result {
            id.report
                .add_failure(failure_status(error), vehicle, || error.to_string());
        }
        let file = match (tune::fitted_config(id.config, identified), id.dir) {
            (Some(config), Some(dir)) => {
                let name = identify::write_config(dir, vehicle, &config).map_err(|e| {
                    io::Error::new(
                        e.kind(),
                        format!("cannot write the config of {vehicle} in {}: {e}", dir.display()),
                    )
                })?;
                Some(name)
            }
            (Some(config), None) => {
                let (name, text) = identify::config_file(vehicle, &config)?;
                id.configs.push((vehicle.to_string(), text));
                Some(name)
            }
            (None, _) => None,
        };
        if let (Some(table), Some(row)) = (
            id.tuning.as_mut(),
            tune::table_row(vehicle, identified, file.as_deref()),
        ) {
            table.write(&row)?;
        }
        id.table
            .write(&identify::table_row(vehicle, identified, file.as_deref()))
    }

    fn vehicle_done(&mut self, rows: u64) {
        let done = self.vehicles_done.fetch_add(1, Ordering::Relaxed) + 1;
        self.progress.inc(rows);
        self.progress.set_message(done.to_string());
    }
}

/// What pass 2 needs for every bucket.
struct BucketPass<'a> {
    /// The run's temporary directory.
    dir: &'a Path,
    /// Most rows a bucket sorts in memory.
    max_rows: usize,
    /// Most rows of a bucket whose estimates are held in memory.
    max_output_rows: usize,
    engine: &'a Engine,
    options: &'a Options,
    join: &'a OrderedJoin,
}

/// Pass 2: sorts every bucket, runs its vehicles through the engine and
/// hands its estimates to the join. The workers take the buckets in index
/// order, so that the join (in the same order) has few to hold while it
/// waits for an earlier one.
fn estimate_buckets(
    buckets: &[SpilledBucket],
    pass: &BucketPass<'_>,
    samples: u64,
) -> Result<Vec<EstimatedBucket>, String> {
    let progress = bar(
        pass.options,
        Some(samples),
        "estimating [{bar:40}] {pos}/{len} samples, {msg} vehicles done, {elapsed} elapsed, ETA {eta}",
    );
    let vehicles_done = AtomicU64::new(0);
    // One set of buffers (and smoother) per worker thread, reused by its
    // buckets.
    let workers = pass.engine.thread_workers();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let threads = rayon::current_num_threads().min(buckets.len()).max(1);
    let done = (0..threads)
        .into_par_iter()
        .with_max_len(1)
        .map(|_| {
            let mut done = Vec::new();
            while !failed.load(Ordering::Relaxed) {
                let Some(bucket) = buckets.get(next.fetch_add(1, Ordering::Relaxed)) else {
                    break;
                };
                match estimate_bucket(bucket, pass, &workers, &progress, &vehicles_done) {
                    Ok(b) => done.extend(b),
                    Err(e) => {
                        failed.store(true, Ordering::Relaxed);
                        return Err(e);
                    }
                }
            }
            Ok(done)
        })
        .collect::<Result<Vec<Vec<EstimatedBucket>>, String>>();
    progress.finish_and_clear();
    let mut done: Vec<EstimatedBucket> = done?.into_iter().flatten().collect();
    done.sort_by_key(|b| b.index);
    Ok(done)
}

/// Sorts one bucket, runs its vehicles and hands its estimates to the
/// join; `None` for an empty bucket.
fn estimate_bucket(
    bucket: &SpilledBucket,
    pass: &BucketPass<'_>,
    workers: &[Mutex<Worker>],
    progress: &ProgressBar,
    vehicles_done: &AtomicU64,
) -> Result<Option<EstimatedBucket>, String> {
    let (options, engine, dir) = (pass.options, pass.engine, pass.dir);
    if bucket.rows == 0 {
        std::fs::remove_file(&bucket.path).ok();
        pass.join.deliver(bucket.index, BucketOutput::Empty)?;
        return Ok(None);
    }
    let part = dir.join(format!("part-{:05}", bucket.index));
    let fail = |e: io::Error| format!("bucket {} ({}): {e}", bucket.index, bucket.path.display());
    let identify = match &options.identify {
        Some(identify) => Some(BucketIdentify {
            dir: Some(&identify.dir),
            configs: Vec::new(),
            config: engine.config(),
            table: TablePart::create(&dir.join(format!("identify-{:05}", bucket.index))).map_err(fail)?,
            tuning: match identify.tune {
                Some(_) => {
                    Some(TablePart::create(&dir.join(format!("tune-{:05}", bucket.index))).map_err(fail)?)
                }
                None => None,
            },
            report: IdentifyReport::default(),
        }),
        None => None,
    };
    // A bucket's estimates are held in memory, or for a larger bucket
    // written to its part file.
    let writer = if bucket.rows <= pass.max_output_rows as u64 {
        PartWriter::memory(options.format, bucket.rows as usize)
    } else {
        PartWriter::create(&part, options.format)
    };
    let mut sink = BucketSink {
        part: writer.map_err(fail)?,
        estimates: 0,
        rejections: Rejections::default(),
        identify,
        progress,
        vehicles_done,
    };
    let mut stats = EngineStats::default();
    let sorted = engine
        .with_thread_worker(workers, |worker| {
            sort_bucket(bucket, pass.max_rows, &mut |rows| {
                stats += engine.run(worker, rows, &mut sink)?;
                Ok(())
            })
        })
        .map_err(fail)?;
    let BucketSink {
        part: writer,
        estimates,
        rejections,
        identify,
        ..
    } = sink;
    let output = writer.finish().map_err(fail)?;
    if let Some(output) = pass.join.deliver(bucket.index, output)? {
        // No room for it to wait: through its part file.
        let output = output.into_part(&part).map_err(fail)?;
        pass.join.deliver(bucket.index, output)?;
    }
    let (table, tuning, identify) = match identify {
        Some(id) => (
            Some(id.table.finish().map_err(fail)?),
            id.tuning.map(TablePart::finish).transpose().map_err(fail)?,
            Some(id.report),
        ),
        None => (None, None, None),
    };
    Ok(Some(EstimatedBucket {
        index: bucket.index,
        estimates,
        sort: sorted,
        stats,
        rejections,
        table,
        tuning,
        identify,
    }))
}
