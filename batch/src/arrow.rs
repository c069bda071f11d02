//! The batch engine on Arrow record batches that are in memory already (a
//! data tool's table, handed over the Arrow C stream interface): sample log
//! batches in (the columns of SPEC §7.2, any `t` type of §7.4), estimate
//! log batches out, as `sideslip batch` would write them for the same rows.
//!
//! It is the command's path without its files: the rows are read by the
//! same reader ([`SampleParquetReader::from_batches`], the Parquet reader's
//! column checks and conversions) and the same row loop, which counts bad
//! rows by reason; the samples of this partition's vehicles are gathered by
//! id hash into in-memory buckets (the top bits, as the spill files), each
//! bucket sorted by (id hash, id, time, row) by the spill's in-memory sort
//! ([`ChunkBuilder`]) and run through the same [`Engine`] and sink on
//! `jobs` threads, the buckets' estimates joined in bucket order. The
//! output is therefore the command's: grouped by vehicle in ascending id
//! hash (then id), each vehicle's estimates in time order, with the same
//! values bit for bit (the row number of the input plays the role of the
//! command's line, so a duplicate time keeps the earlier row in both).
//!
//! Memory is not bounded as the command's is: the rows are held once more
//! as samples (about 80 bytes each) while they are estimated.

use std::path::PathBuf;
use std::sync::atomic::AtomicU64;
use std::sync::Mutex;

use arrow_array::RecordBatch;
use arrow_schema::{ArrowError, Schema};
use indicatif::ProgressBar;
use rayon::prelude::*;
use sideslip_estimator::identify::IdentifyConfig;
use sideslip_estimator::smoother::SmootherMethod;
use sideslip_estimator::tune::TuneConfig;
use sideslip_estimator::TrackerConfig;
use sideslip_proto::parquetlog::SampleParquetReader;
use sideslip_proto::partition::Partition;

use crate::estimate::{Engine, EngineStats, Method, Worker, GROUP_BYTES_PER_ROW};
use crate::identify::{self, TablePart};
use crate::input::{InputFile, InputFormat, Rows};
use crate::output::PartWriter;
use crate::report::{IdentifyReport, Rejections};
use crate::spill::ChunkBuilder;
use crate::{tune, BucketIdentify, BucketSink, Source};

/// The sorting memory of the command's default `--memory-budget` (512 MB),
/// from which a lanes group's size follows as in [`crate::run`] (the
/// results do not depend on it).
const DEFAULT_MEMORY_BUDGET: u64 = 512 << 20;

/// Most buckets the rows are gathered into (2^8, as the command's spill).
const MAX_BUCKET_BITS: u32 = 8;

/// A stream of record batches of one schema.
pub type Batches = Box<dyn Iterator<Item = Result<RecordBatch, ArrowError>> + Send>;

/// What an Arrow run does: the options of `sideslip batch` that do not
/// name files.
#[derive(Debug, Clone)]
pub struct ArrowOptions {
    /// Every vehicle's tracker configuration.
    pub tracker: TrackerConfig,
    /// Replace each vehicle's filtered estimates by its smoothed ones.
    pub smooth: Option<SmootherMethod>,
    /// Re-identify each vehicle's parameters (`--identify`).
    pub identify: Option<IdentifyConfig>,
    /// With `identify`: fit each vehicle's noise too (`--tune`).
    pub tune: Option<TuneConfig>,
    /// Which vehicles this run estimates.
    pub partition: Partition,
    /// Worker threads.
    pub jobs: usize,
}

/// What an Arrow run gives back.
#[derive(Debug, Default)]
pub struct ArrowOutput {
    /// The estimate log, record batches of
    /// [`sideslip_proto::parquetlog::estimate_schema`] of at most
    /// [`sideslip_proto::parquetlog::ROW_GROUP_ROWS`] rows, in output order.
    pub estimates: Vec<RecordBatch>,
    /// Rows read.
    pub rows: u64,
    /// Samples of this partition's vehicles.
    pub samples: u64,
    /// Estimates made.
    pub estimated: u64,
    /// Rejected rows by reason (rows numbered from 1 across the batches).
    pub rejections: Rejections,
    /// How the vehicles were estimated.
    pub method: Option<Method>,
    /// What the engine did.
    pub engine: EngineStats,
    /// With `identify`: the text of the identification table
    /// (`identification.csv` of `--identify`), header included.
    pub identification: Option<String>,
    /// With `tune`: the text of the tuning table (`tuning.csv`).
    pub tuning: Option<String>,
    /// With `identify`: each fitted vehicle's id and config file text
    /// (`<id>.json` of `--identify`), in output order.
    pub configs: Vec<(String, String)>,
    /// Vehicles not identified, by status, with the first few.
    pub identify_report: Option<IdentifyReport>,
}

/// One in-memory bucket after estimation.
struct DoneBucket {
    estimates: Vec<RecordBatch>,
    estimated: u64,
    stats: EngineStats,
    rejections: Rejections,
    identify: Option<DoneIdentify>,
}

/// One in-memory bucket's share of the identification.
struct DoneIdentify {
    table: String,
    tuning: Option<String>,
    configs: Vec<(String, String)>,
    report: IdentifyReport,
}

/// Runs the batch engine on `batches` (of `schema`); see the module docs.
/// Fails as the command does on a bad configuration, and on a schema that
/// lacks a sample log's columns or has one of a type the reader does not
/// take, or on a batch that cannot be read; bad rows are only counted.
pub fn run_batches(schema: &Schema, batches: Batches, options: &ArrowOptions) -> Result<ArrowOutput, String> {
    if options.jobs == 0 {
        return Err("jobs must be at least 1".into());
    }
    let per_worker = (DEFAULT_MEMORY_BUDGET / options.jobs as u64).max(1);
    let group_rows = usize::try_from(per_worker / 4 / GROUP_BYTES_PER_ROW as u64).unwrap_or(usize::MAX);
    let engine = Engine::new(options.tracker, options.smooth, options.identify, group_rows)?
        .with_tuning(options.tune)?;
    if options.smooth.is_some() || options.identify.is_some() {
        sideslip_estimator::smoother::use_sequential_linear_algebra();
    }
    let reader =
        SampleParquetReader::from_batches(schema, batches).map_err(|e| format!("sample table: {e}"))?;
    let bits = (4 * options.jobs as u64)
        .next_power_of_two()
        .trailing_zeros()
        .min(MAX_BUCKET_BITS);
    let mut buckets: Vec<ChunkBuilder> = (0..1usize << bits).map(|_| ChunkBuilder::default()).collect();
    let file = InputFile {
        path: PathBuf::from("<table>"),
        format: InputFormat::Parquet,
        len: 0,
        bucket: None,
    };
    let source = Source {
        index: 0,
        file: &file,
        read_bytes: &Default::default(),
    };
    let read = crate::read_rows(
        &source,
        Rows::Parquet(Box::new(reader)),
        options.partition,
        &ProgressBar::hidden(),
        &mut |id, hash, origin, sample| {
            let bucket = if bits == 0 {
                0
            } else {
                (hash >> (64 - bits)) as usize
            };
            buckets[bucket]
                .push(id, origin, *sample)
                .map_err(|e| format!("sample table: {e}"))
        },
    )
    .map_err(|e| e.strip_prefix("<table>: ").map_or(e.clone(), str::to_owned))?;

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs)
        .build()
        .map_err(|e| format!("cannot start {} worker threads: {e}", options.jobs))?;
    let done = pool.install(|| {
        let workers = engine.thread_workers();
        buckets
            .into_par_iter()
            .filter(|b| !b.is_empty())
            .map(|bucket| estimate_bucket(bucket, &engine, options, &workers))
            .collect::<Result<Vec<_>, String>>()
    })?;

    let mut out = ArrowOutput {
        rows: read.rows,
        samples: read.samples,
        rejections: read.rejections,
        method: Some(engine.method()),
        ..ArrowOutput::default()
    };
    let mut identification = options.identify.map(|_| format!("{}\n", identify::TABLE_HEADER));
    let mut tuning = options.tune.map(|_| format!("{}\n", tune::TABLE_HEADER));
    let mut report = options.identify.map(|_| IdentifyReport::default());
    for b in done {
        out.estimates.extend(b.estimates);
        out.estimated += b.estimated;
        out.engine += b.stats;
        out.rejections.merge(b.rejections);
        if let Some(id) = b.identify {
            identification.get_or_insert_with(String::new).push_str(&id.table);
            if let (Some(all), Some(part)) = (tuning.as_mut(), id.tuning) {
                all.push_str(&part);
            }
            out.configs.extend(id.configs);
            if let Some(r) = report.as_mut() {
                r.merge(id.report);
            }
        }
    }
    if let Some(r) = report.as_mut() {
        r.identified = out.engine.identified;
        r.tuned = out.engine.tuned;
        r.not_tuned = out.engine.not_tuned;
    }
    out.identification = identification;
    out.tuning = tuning;
    out.identify_report = report;
    Ok(out)
}

/// Sorts one in-memory bucket and runs its vehicles through `engine`, into
/// record batches.
fn estimate_bucket(
    bucket: ChunkBuilder,
    engine: &Engine,
    options: &ArrowOptions,
    workers: &[Mutex<Worker>],
) -> Result<DoneBucket, String> {
    let fail = |e: std::io::Error| format!("estimating: {e}");
    let progress = ProgressBar::hidden();
    let vehicles_done = AtomicU64::new(0);
    let mut sink = BucketSink {
        part: PartWriter::batches(),
        estimates: 0,
        rejections: Rejections::default(),
        identify: options.identify.map(|_| BucketIdentify {
            dir: None,
            configs: Vec::new(),
            config: engine.config(),
            table: TablePart::Memory(String::new()),
            tuning: options.tune.map(|_| TablePart::Memory(String::new())),
            report: IdentifyReport::default(),
        }),
        progress: &progress,
        vehicles_done: &vehicles_done,
    };
    let mut rows = bucket.sort().map_err(fail)?.into_rows();
    let stats = engine
        .with_thread_worker(workers, |worker| engine.run(worker, &mut rows, &mut sink))
        .map_err(fail)?;
    let BucketSink {
        part,
        estimates,
        rejections,
        identify,
        ..
    } = sink;
    Ok(DoneBucket {
        estimates: part.into_batches().map_err(fail)?,
        estimated: estimates,
        stats,
        rejections,
        identify: identify.map(|id| DoneIdentify {
            table: id.table.into_text(),
            tuning: id.tuning.map(TablePart::into_text),
            configs: id.configs,
            report: id.report,
        }),
    })
}
