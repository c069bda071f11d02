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
//!    records to bucket files chosen by the top bits of the FNV-1a 64 hash
//!    of the vehicle id ([`spill`]), in a temporary directory beside the
//!    output. Rows that do not parse are counted by reason with their file
//!    and line ([`report`]).
//! 2. **Sort and estimate.** The buckets are processed in parallel
//!    (`--jobs`). Each is sorted by (id hash, id, time, file, line): in
//!    memory if its rows fit the worker's share of `--memory-budget`,
//!    otherwise by an external merge sort of sorted runs. Its rows then
//!    stream through the filters ([`estimate`]): groups of vehicles stepped
//!    together in the estimator's lanes, or one tracker per vehicle, or
//!    with `--smooth` the smoother over each vehicle's log; and with
//!    `--identify` each vehicle's log through the re-identification of its
//!    cornering stiffnesses ([`identify`]), and with `--tune` of its noise
//!    ([`tune`]). Its estimates go to a part file
//!    ([`output`]).
//! 3. **Join.** The parts are joined in bucket order into the output, which
//!    is renamed into place when complete (and the identification table
//!    likewise).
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
pub mod output;
pub mod repartition;
pub mod report;
pub mod spill;
pub mod tune;

use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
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
use output::{OutputFormat, PartWriter};
use report::{reason_of_parse_error, reason_of_sample_error, IdentifyReport, InputRead, Rejections, Summary};
use spill::{sort_bucket, Buckets, Origin, SortStats, SpilledBucket, SORT_BYTES_PER_ROW};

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
/// Estimated CSV bytes per row, used only to choose the number of buckets.
const CSV_BYTES_PER_ROW: u64 = 60;

/// Runs the batch and returns its summary.
pub fn run(options: &Options) -> Result<Summary, String> {
    let started = Instant::now();
    if options.jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    let per_worker = (options.memory_budget / options.jobs as u64).max(1);
    // The sort holds up to three quarters of a worker's share, the lanes
    // group the last quarter (the spill buffers of pass 1 are gone by then).
    let group_rows = usize::try_from(per_worker / 4 / GROUP_BYTES_PER_ROW as u64).unwrap_or(usize::MAX);
    // Every tracker (and smoother) can be made: checked before any work.
    let engine = Engine::new(
        options.tracker,
        options.smooth,
        options.identify.as_ref().map(|i| i.config),
        group_rows,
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
    for f in files {
        Rows::open_counted(f, &read_bytes)?;
    }
    if let Some(identify) = &options.identify {
        identify::prepare_dir(&identify.dir)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs)
        .build()
        .map_err(|e| format!("cannot start {} worker threads: {e}", options.jobs))?;
    let scratch = Scratch::create(&options.output)?;
    let max_rows = usize::try_from(per_worker * 3 / 4 / SORT_BYTES_PER_ROW as u64)
        .unwrap_or(usize::MAX)
        .max(1024);
    let bits = options
        .bucket_bits
        .unwrap_or_else(|| choose_bucket_bits(files, max_rows, options.jobs));
    // Each reading thread holds one buffer per bucket: a quarter of its share.
    let flush_bytes = usize::try_from(per_worker / 4 / (1u64 << bits))
        .unwrap_or(usize::MAX)
        .clamp(1024, 64 * 1024);

    let buckets = Buckets::create(&scratch.dir, bits, flush_bytes)
        .map_err(|e| format!("cannot create spill files in {}: {e}", scratch.dir.display()))?;
    let reading = Instant::now();
    let read = pool.install(|| spill_inputs(files, &buckets, options, &read_bytes))?;
    let spilled = buckets
        .finish()
        .map_err(|e| format!("cannot write spill files in {}: {e}", scratch.dir.display()))?;

    let estimating = Instant::now();
    let estimated =
        pool.install(|| estimate_buckets(&spilled, &scratch.dir, max_rows, &engine, options, read.samples))?;
    let joining = Instant::now();

    let parts: Vec<PathBuf> = estimated.iter().map(|b| b.part.clone()).collect();
    let staged = scratch.dir.join("output");
    // The Parquet join encodes row groups on the workers.
    pool.install(|| output::join(&parts, options.format, &staged))?;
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
    part: PathBuf,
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

/// Pass 2: sorts every bucket and runs its vehicles through `engine`.
fn estimate_buckets(
    buckets: &[SpilledBucket],
    dir: &Path,
    max_rows: usize,
    engine: &Engine,
    options: &Options,
    samples: u64,
) -> Result<Vec<EstimatedBucket>, String> {
    let progress = bar(
        options,
        Some(samples),
        "estimating [{bar:40}] {pos}/{len} samples, {msg} vehicles done, {elapsed} elapsed, ETA {eta}",
    );
    let vehicles_done = AtomicU64::new(0);
    // One set of buffers (and smoother) per worker thread, reused by its
    // buckets.
    let workers: Vec<Mutex<Worker>> = (0..rayon::current_num_threads())
        .map(|_| Mutex::new(engine.worker()))
        .collect();
    let results = buckets
        .par_iter()
        .filter(|b| b.rows > 0)
        .map(|bucket| {
            let part = dir.join(format!("part-{:05}", bucket.index));
            let fail = |e: io::Error| format!("bucket {} ({}): {e}", bucket.index, bucket.path.display());
            let identify = match &options.identify {
                Some(identify) => Some(BucketIdentify {
                    dir: Some(&identify.dir),
                    configs: Vec::new(),
                    config: engine.config(),
                    table: TablePart::create(&dir.join(format!("identify-{:05}", bucket.index)))
                        .map_err(fail)?,
                    tuning: match identify.tune {
                        Some(_) => Some(
                            TablePart::create(&dir.join(format!("tune-{:05}", bucket.index)))
                                .map_err(fail)?,
                        ),
                        None => None,
                    },
                    report: IdentifyReport::default(),
                }),
                None => None,
            };
            let mut sink = BucketSink {
                part: PartWriter::create(&part, options.format).map_err(fail)?,
                estimates: 0,
                rejections: Rejections::default(),
                identify,
                progress: &progress,
                vehicles_done: &vehicles_done,
            };
            // This thread's buffers; fresh ones should they be taken (a
            // thread that stole another bucket while waiting) or poisoned.
            let slot = rayon::current_thread_index().unwrap_or(0) % workers.len().max(1);
            let mut guard = workers[slot].try_lock().ok();
            let mut own = None;
            let worker = match guard.as_deref_mut() {
                Some(worker) => worker,
                None => own.insert(engine.worker()),
            };
            let mut stats = EngineStats::default();
            let sorted = sort_bucket(bucket, max_rows, &mut |rows| {
                stats += engine.run(worker, rows, &mut sink)?;
                Ok(())
            })
            .map_err(fail)?;
            drop(guard);
            let BucketSink {
                part: writer,
                estimates,
                rejections,
                identify,
                ..
            } = sink;
            writer.finish().map_err(fail)?;
            let (table, tuning, identify) = match identify {
                Some(id) => (
                    Some(id.table.finish().map_err(fail)?),
                    id.tuning.map(TablePart::finish).transpose().map_err(fail)?,
                    Some(id.report),
                ),
                None => (None, None, None),
            };
            Ok(EstimatedBucket {
                part,
                estimates,
                sort: sorted,
                stats,
                rejections,
                table,
                tuning,
                identify,
            })
        })
        .collect::<Result<Vec<_>, String>>();
    progress.finish_and_clear();
    results
}
