//! `sideslip repartition`: sample logs rewritten as a bucketed layout (SPEC
//! §7.6), `DIR/bucket=K/part-00000.parquet` for K = 0 … B−1, bucket K holding
//! the rows of the vehicles with `fnv1a64(id) mod B = K`, so that partition
//! i/N of a batch run reads only its share ([`crate::input::buckets_for`]).
//!
//! The inputs (any sample logs `sideslip batch` reads) are read one after
//! the other, each row appended to its bucket's Parquet writer: a vehicle's
//! rows keep their order, so a log in time order stays in time order and its
//! batch run skips the sort. Every bucket gets its part file, an empty
//! bucket a file of no rows, so that a copy of the layout keeps all B
//! directories. The layout is written under a temporary name beside DIR and
//! renamed into place when complete. Rows that cannot be parsed are counted
//! by reason, with their file and line, and not written.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[cfg(feature = "parquet")]
use sideslip_proto::csvlog::CsvErrorKind;
#[cfg(feature = "parquet")]
use sideslip_proto::partition::fnv1a64;

use crate::input::{discover, InputFile, Rows};
#[cfg(feature = "parquet")]
use crate::report::reason_of_parse_error;
use crate::report::{render_rejections, Rejections};
#[cfg(feature = "parquet")]
use crate::spill::Origin;

/// The most buckets a layout may have.
pub const MAX_BUCKETS: u64 = 4096;
/// Bytes a buffered row is counted at, to size the row groups.
const BUFFER_BYTES_PER_ROW: u64 = 256;

/// What `sideslip repartition` is asked to do.
#[derive(Debug, Clone)]
pub struct RepartitionOptions {
    /// Sample logs or directories of them.
    pub inputs: Vec<PathBuf>,
    /// The layout's directory (must not exist).
    pub output: PathBuf,
    /// B, the number of buckets.
    pub buckets: u64,
    /// Memory for the writers' buffered row groups, bytes, shared by the B
    /// writers.
    pub memory_budget: u64,
}

/// What a repartition did.
#[derive(Debug, Clone)]
pub struct RepartitionSummary {
    /// Input files read, in index order.
    pub files: Vec<PathBuf>,
    /// Data rows read, parsed or not.
    pub rows: u64,
    /// Rows written, by bucket.
    pub bucket_rows: Vec<u64>,
    /// Rows per row group of the part files.
    pub group_rows: usize,
    /// Rows that could not be parsed, by reason.
    pub rejections: Rejections,
    /// The layout's directory.
    pub output: PathBuf,
    /// Wall time.
    pub wall: Duration,
}

impl RepartitionSummary {
    /// The summary printed at the end of the run.
    pub fn render(&self) -> String {
        use std::fmt::Write as _;
        let written: u64 = self.bucket_rows.iter().sum();
        let seconds = self.wall.as_secs_f64();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "repartition: {written} of {} rows of {} file(s) into {} buckets in {} in {seconds:.2} s ({:.0} rows/s)",
            self.rows,
            self.files.len(),
            self.bucket_rows.len(),
            self.output.display(),
            if seconds > 0.0 { self.rows as f64 / seconds } else { 0.0 }
        );
        let fewest = self.bucket_rows.iter().min().copied().unwrap_or(0);
        let most = self.bucket_rows.iter().max().copied().unwrap_or(0);
        let _ = writeln!(
            s,
            "buckets: {fewest} to {most} rows each, row groups of {} rows",
            self.group_rows
        );
        render_rejections(&self.rejections, &self.files, &mut s);
        s
    }
}

/// Rewrites the inputs as a bucketed layout (see the module docs).
pub fn repartition(options: &RepartitionOptions) -> Result<RepartitionSummary, String> {
    let started = Instant::now();
    if !(1..=MAX_BUCKETS).contains(&options.buckets) {
        return Err(format!("--buckets must be from 1 to {MAX_BUCKETS}"));
    }
    if options.output.exists() {
        return Err(format!(
            "{} exists; a layout is written into a new directory",
            options.output.display()
        ));
    }
    let files = discover(&options.inputs)?;
    if files.is_empty() {
        return Err("no input files".into());
    }
    // Every input is a sample log; the layout has truth columns if one has.
    let mut with_truth = false;
    for f in &files {
        with_truth |= Rows::open(f)?.has_truth();
    }
    let group_rows = usize::try_from(options.memory_budget / options.buckets / BUFFER_BYTES_PER_ROW)
        .unwrap_or(usize::MAX)
        .clamp(1024, max_group_rows());
    let staging = staging_dir(&options.output)?;
    let result = write_layout(&files, &staging, options.buckets, with_truth, group_rows);
    let (rows, bucket_rows, rejections) = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    std::fs::rename(&staging, &options.output).map_err(|e| {
        let _ = std::fs::remove_dir_all(&staging);
        format!("cannot move the layout to {}: {e}", options.output.display())
    })?;
    Ok(RepartitionSummary {
        files: files.into_iter().map(|f| f.path).collect(),
        rows,
        bucket_rows,
        group_rows,
        rejections,
        output: options.output.clone(),
        wall: started.elapsed(),
    })
}

#[cfg(feature = "parquet")]
fn max_group_rows() -> usize {
    sideslip_proto::parquetlog::ROW_GROUP_ROWS
}

#[cfg(not(feature = "parquet"))]
fn max_group_rows() -> usize {
    1024
}

/// A fresh temporary directory beside `output`.
fn staging_dir(output: &Path) -> Result<PathBuf, String> {
    let parent = match output.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    let name = output
        .file_name()
        .ok_or_else(|| format!("--output {} is not a directory name", output.display()))?
        .to_string_lossy();
    let dir = parent.join(format!(".{name}.repartition-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)
        .map_err(|e| format!("cannot create the temporary directory {}: {e}", dir.display()))?;
    Ok(dir)
}

/// What the writing saw: rows read, rows per bucket, rejected rows.
type Written = (u64, Vec<u64>, Rejections);

#[cfg(not(feature = "parquet"))]
fn write_layout(_: &[InputFile], dir: &Path, _: u64, _: bool, _: usize) -> Result<Written, String> {
    Err(format!("{}: {}", dir.display(), crate::output::NO_PARQUET))
}

#[cfg(feature = "parquet")]
fn write_layout(
    files: &[InputFile],
    dir: &Path,
    buckets: u64,
    with_truth: bool,
    group_rows: usize,
) -> Result<Written, String> {
    use sideslip_proto::parquetlog::SampleParquetWriter;
    use std::fs::File;
    use std::io::BufWriter;

    let mut writers = Vec::with_capacity(buckets as usize);
    for k in 0..buckets {
        let bucket = dir.join(format!("bucket={k}"));
        std::fs::create_dir(&bucket).map_err(|e| format!("cannot create {}: {e}", bucket.display()))?;
        let path = bucket.join("part-00000.parquet");
        let file = File::create(&path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let out = BufWriter::with_capacity(256 * 1024, file);
        let writer = SampleParquetWriter::with_row_groups(out, with_truth, group_rows)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        writers.push((path, writer));
    }
    let mut rows_read = 0;
    let mut bucket_rows = vec![0u64; buckets as usize];
    let mut rejections = Rejections::default();
    for (index, file) in files.iter().enumerate() {
        for row in Rows::open(file)? {
            rows_read += 1;
            match row {
                Ok(record) => {
                    let k = (fnv1a64(record.vehicle_id.as_str().as_bytes()) % buckets) as usize;
                    let (path, writer) = &mut writers[k];
                    writer
                        .write(&record)
                        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
                    bucket_rows[k] += 1;
                }
                Err(e) if matches!(e.kind, CsvErrorKind::Io(_)) => {
                    return Err(format!("{}: {e}", file.path.display()));
                }
                Err(e) => {
                    let origin = Origin {
                        file: index as u32,
                        line: e.line,
                    };
                    rejections.add(reason_of_parse_error(&e), origin, || match &e.column {
                        Some(c) => format!("column `{c}`: {}", e.kind),
                        None => e.kind.to_string(),
                    });
                }
            }
        }
    }
    for (path, writer) in writers {
        let fail = |e: &dyn std::fmt::Display| format!("cannot write {}: {e}", path.display());
        let out = writer.finish().map_err(|e| fail(&e))?;
        let file = out.into_inner().map_err(|e| fail(&e.error()))?;
        file.sync_all().map_err(|e| fail(&e))?;
    }
    Ok((rows_read, bucket_rows, rejections))
}
