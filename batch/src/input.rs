//! The inputs of a batch run: sample-log files named on the command line or
//! found in directories, and a row-by-row reader for each (CSV, gzip'd CSV
//! decompressed as it streams, Parquet by row groups).

use std::collections::HashSet;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use sideslip_proto::csvlog::{CsvError, SampleLogReader, SampleRecord};
#[cfg(feature = "parquet")]
use sideslip_proto::parquetlog::SampleParquetReader;

/// How an input file is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFormat {
    /// A CSV sample log (SPEC §7).
    Csv,
    /// A gzip-compressed CSV sample log.
    CsvGz,
    /// A Parquet sample log (`sideslip_proto::parquetlog`).
    Parquet,
}

impl InputFormat {
    /// The format a file name says: `*.parquet`, `*.gz`, anything else CSV.
    pub fn of(path: &Path) -> InputFormat {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.ends_with(".parquet") {
            InputFormat::Parquet
        } else if name.ends_with(".gz") {
            InputFormat::CsvGz
        } else {
            InputFormat::Csv
        }
    }

    /// Whether a file found in a directory is a sample log.
    fn is_log_name(name: &str) -> bool {
        name.ends_with(".csv") || name.ends_with(".csv.gz") || name.ends_with(".parquet")
    }
}

/// One input file.
#[derive(Debug, Clone)]
pub struct InputFile {
    /// The path as found.
    pub path: PathBuf,
    /// Its format.
    pub format: InputFormat,
    /// Its size in bytes.
    pub len: u64,
}

/// The input files of `paths`: files as given, directories searched
/// recursively for `*.csv`, `*.csv.gz` and `*.parquet` (in path order). A
/// file named twice is read once.
pub fn discover(paths: &[PathBuf]) -> Result<Vec<InputFile>, String> {
    let mut found = Vec::new();
    for path in paths {
        let meta = std::fs::metadata(path).map_err(|e| format!("input {}: {e}", path.display()))?;
        if meta.is_dir() {
            let mut inside = Vec::new();
            walk(path, &mut inside)?;
            if inside.is_empty() {
                return Err(format!(
                    "input directory {} holds no *.csv, *.csv.gz or *.parquet file",
                    path.display()
                ));
            }
            inside.sort();
            found.extend(inside);
        } else {
            found.push(path.clone());
        }
    }
    let mut seen = HashSet::new();
    let mut files = Vec::new();
    for path in found {
        let canonical = std::fs::canonicalize(&path).map_err(|e| format!("input {}: {e}", path.display()))?;
        if !seen.insert(canonical) {
            continue;
        }
        let len = std::fs::metadata(&path)
            .map_err(|e| format!("input {}: {e}", path.display()))?
            .len();
        files.push(InputFile {
            format: InputFormat::of(&path),
            path,
            len,
        });
    }
    if files.len() > u32::MAX as usize {
        return Err("more than 4294967295 input files".into());
    }
    Ok(files)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
    for entry in entries {
        let entry = entry.map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
        let path = entry.path();
        let kind = entry
            .file_type()
            .map_err(|e| format!("cannot stat {}: {e}", path.display()))?;
        if kind.is_dir() {
            walk(&path, out)?;
        } else if entry.file_name().to_str().is_some_and(InputFormat::is_log_name) {
            out.push(path);
        }
    }
    Ok(())
}

/// The rows of one input file.
pub enum Rows {
    /// A (decompressed) CSV log.
    Csv(SampleLogReader<Box<dyn BufRead + Send>>),
    /// A Parquet log.
    #[cfg(feature = "parquet")]
    Parquet(SampleParquetReader),
}

impl Rows {
    /// Opens `input` and reads its header (or Parquet schema); fails if the
    /// file cannot be opened or is not a sample log.
    pub fn open(input: &InputFile) -> Result<Rows, String> {
        let path = &input.path;
        let file = File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        let reader: Box<dyn BufRead + Send> = match input.format {
            #[cfg(not(feature = "parquet"))]
            InputFormat::Parquet => return Err(format!("{}: {}", path.display(), crate::output::NO_PARQUET)),
            #[cfg(feature = "parquet")]
            InputFormat::Parquet => {
                return SampleParquetReader::new(file)
                    .map(Rows::Parquet)
                    .map_err(|e| format!("{}: {e}", path.display()));
            }
            InputFormat::Csv => Box::new(BufReader::with_capacity(256 * 1024, file)),
            InputFormat::CsvGz => Box::new(BufReader::with_capacity(
                256 * 1024,
                MultiGzDecoder::new(BufReader::new(file)),
            )),
        };
        SampleLogReader::new(reader)
            .map(Rows::Csv)
            .map_err(|e| format!("{}: {e}", path.display()))
    }
}

impl Rows {
    /// The line (CSV; the header is line 1) or row number (Parquet, from 1)
    /// of the record returned last.
    pub fn line(&self) -> u64 {
        match self {
            Rows::Csv(r) => r.line(),
            #[cfg(feature = "parquet")]
            Rows::Parquet(r) => r.row(),
        }
    }
}

impl Iterator for Rows {
    type Item = Result<SampleRecord, CsvError>;
    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Rows::Csv(r) => r.next(),
            #[cfg(feature = "parquet")]
            Rows::Parquet(r) => r.next(),
        }
    }
}
