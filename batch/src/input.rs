//! The inputs of a batch run: sample-log files named on the command line or
//! found in directories, and a row-by-row reader for each (CSV, gzip'd CSV
//! decompressed as it streams, Parquet by row groups) that counts the bytes
//! it reads. A CSV file is also cut at line ends into pieces ([`CsvPieces`])
//! that the workers parse in parallel, each piece's lines numbered as in
//! the whole file.
//!
//! A directory with `bucket=K` subdirectories is a bucketed layout (SPEC
//! §7.6, written by `sideslip repartition`): the files under `bucket=K` hold
//! exactly the vehicles with `fnv1a64(id) mod B = K`, B the number of bucket
//! directories. Partition i/N of such a layout reads only the buckets that
//! can hold its vehicles ([`buckets_for`]).

use std::collections::HashSet;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Cursor, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use flate2::read::MultiGzDecoder;
use sideslip_proto::csvlog::{CsvError, SampleHeader, SampleLogReader, SampleRecord};
#[cfg(feature = "parquet")]
use sideslip_proto::parquetlog::SampleParquetReader;
use sideslip_proto::partition::Partition;
use sideslip_proto::Sample;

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

/// One bucket of a bucketed layout: the files of `bucket=index` of a
/// layout of `count` buckets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bucket {
    /// K, from 0.
    pub index: u64,
    /// B, the layout's number of buckets.
    pub count: u64,
}

impl Bucket {
    /// Whether a vehicle of id hash `hash` belongs in this bucket.
    pub fn holds(&self, hash: u64) -> bool {
        hash % self.count == self.index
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
    /// The bucket it is in, if it is part of a bucketed layout.
    pub bucket: Option<Bucket>,
}

/// The inputs one partition of a run reads.
#[derive(Debug, Clone, Default)]
pub struct Discovery {
    /// The files to read, in order (the index is the `file` of an origin).
    pub files: Vec<InputFile>,
    /// Bytes of all the input files, those of buckets left out included.
    pub total_bytes: u64,
    /// Files left out: in buckets that hold none of the partition's
    /// vehicles.
    pub skipped_files: usize,
    /// The bucketed layouts among the inputs.
    pub layouts: Vec<LayoutRead>,
}

/// How much of one bucketed layout a partition reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayoutRead {
    /// The layout's directory.
    pub dir: PathBuf,
    /// Its number of buckets, B.
    pub buckets: u64,
    /// The buckets read.
    pub read: Vec<u64>,
}

impl LayoutRead {
    /// A warning if the partition reads more than its share of the layout
    /// because the partition count does not divide B.
    pub fn warning(&self, partition: Partition) -> Option<String> {
        (self.read.len() as u64 * partition.count > self.buckets).then(|| {
            format!(
                "{}: {} buckets, which {} partitions do not divide: partition {partition} reads {} of them \
                 (B a multiple of N reads B/N)",
                self.dir.display(),
                self.buckets,
                partition.count,
                self.read.len()
            )
        })
    }
}

/// The buckets of a layout of `buckets` buckets that can hold vehicles of
/// `partition` (SPEC §7.6): a vehicle of hash h is in bucket h mod B and in
/// partition h mod N, so bucket K can hold vehicles of partition i exactly
/// when K ≡ i (mod gcd(B, N)). When N divides B these are the B/N buckets
/// with K mod N = i; otherwise more (all of them when B and N are coprime).
pub fn buckets_for(buckets: u64, partition: Partition) -> Vec<u64> {
    let g = gcd(buckets, partition.count);
    (0..buckets).filter(|k| k % g == partition.index % g).collect()
}

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a.max(1)
}

/// The input files of `paths`, every one of them: files as given,
/// directories searched recursively for `*.csv`, `*.csv.gz` and
/// `*.parquet` (in path order; a bucketed layout's buckets in bucket
/// order). A file named twice is read once.
pub fn discover(paths: &[PathBuf]) -> Result<Vec<InputFile>, String> {
    Ok(discover_partition(paths, Partition { index: 0, count: 1 })?.files)
}

/// The input files partition `partition` reads: as [`discover`], but of a
/// bucketed layout only the buckets that can hold its vehicles.
pub fn discover_partition(paths: &[PathBuf], partition: Partition) -> Result<Discovery, String> {
    let mut found: Vec<(PathBuf, Option<Bucket>)> = Vec::new();
    let mut discovery = Discovery::default();
    for path in paths {
        let meta = std::fs::metadata(path).map_err(|e| format!("input {}: {e}", path.display()))?;
        if !meta.is_dir() {
            found.push((path.clone(), None));
            continue;
        }
        if let Some(buckets) = bucket_dirs(path)? {
            let count = buckets.len() as u64;
            let read = buckets_for(count, partition);
            for (index, dir) in buckets.iter().enumerate() {
                let mut inside = Vec::new();
                walk(dir, &mut inside)?;
                inside.sort();
                let bucket = Bucket {
                    index: index as u64,
                    count,
                };
                if read.contains(&bucket.index) {
                    found.extend(inside.into_iter().map(|p| (p, Some(bucket))));
                } else {
                    discovery.skipped_files += inside.len();
                    discovery.total_bytes += inside.iter().map(|p| file_len(p)).sum::<Result<u64, _>>()?;
                }
            }
            discovery.layouts.push(LayoutRead {
                dir: path.clone(),
                buckets: count,
                read,
            });
            continue;
        }
        let mut inside = Vec::new();
        walk(path, &mut inside)?;
        if inside.is_empty() {
            return Err(format!(
                "input directory {} holds no *.csv, *.csv.gz or *.parquet file",
                path.display()
            ));
        }
        inside.sort();
        found.extend(inside.into_iter().map(|p| (p, None)));
    }
    let mut seen = HashSet::new();
    for (path, bucket) in found {
        let canonical = std::fs::canonicalize(&path).map_err(|e| format!("input {}: {e}", path.display()))?;
        if !seen.insert(canonical) {
            continue;
        }
        let len = file_len(&path)?;
        discovery.total_bytes += len;
        discovery.files.push(InputFile {
            format: InputFormat::of(&path),
            path,
            len,
            bucket,
        });
    }
    if discovery.files.len() > u32::MAX as usize {
        return Err("more than 4294967295 input files".into());
    }
    Ok(discovery)
}

fn file_len(path: &Path) -> Result<u64, String> {
    std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|e| format!("input {}: {e}", path.display()))
}

/// The bucket directories `bucket=0` … `bucket=B-1` of `dir` in bucket
/// order, or `None` if `dir` has no `bucket=K` subdirectory. A layout with
/// a gap in its buckets, or with logs beside its bucket directories, is
/// refused: its B would be wrong, or its extra rows unaccounted for.
fn bucket_dirs(dir: &Path) -> Result<Option<Vec<PathBuf>>, String> {
    let list_error = |e: io::Error| format!("cannot list {}: {e}", dir.display());
    let mut buckets: Vec<(u64, PathBuf)> = Vec::new();
    let mut others: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(list_error)? {
        let entry = entry.map_err(list_error)?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let is_dir = entry.file_type().map_err(list_error)?.is_dir();
        match name.strip_prefix("bucket=").map(str::parse::<u64>) {
            Some(Ok(k)) if is_dir => buckets.push((k, entry.path())),
            _ if is_dir || InputFormat::is_log_name(&name) => others.push(entry.path()),
            _ => {}
        }
    }
    if buckets.is_empty() {
        return Ok(None);
    }
    if let Some(other) = others.first() {
        return Err(format!(
            "input directory {} is a bucketed layout (bucket=K directories) but also holds {}: \
             a layout holds only its bucket directories",
            dir.display(),
            other.display()
        ));
    }
    buckets.sort();
    let count = buckets.len() as u64;
    if buckets.iter().enumerate().any(|(i, (k, _))| *k != i as u64) {
        let found: Vec<String> = buckets.iter().map(|(k, _)| k.to_string()).collect();
        return Err(format!(
            "input directory {} is a bucketed layout of {count} bucket directories, so they must be \
             bucket=0 … bucket={}; found bucket={}: a layout keeps every bucket's directory, empty ones too",
            dir.display(),
            count - 1,
            found.join(", ")
        ));
    }
    Ok(Some(buckets.into_iter().map(|(_, p)| p).collect()))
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

/// A shared count of bytes read from the inputs.
pub type ReadCounter = Arc<AtomicU64>;

/// A reader that adds what it reads to a [`ReadCounter`].
pub struct Counted<R> {
    inner: R,
    counter: ReadCounter,
}

impl<R> Counted<R> {
    /// Counts the bytes read from `inner` into `counter`.
    pub fn new(inner: R, counter: ReadCounter) -> Self {
        Counted { inner, counter }
    }
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.counter.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// A Parquet input file whose reads are counted: the bytes the Parquet
/// decoder asks for (footer, page headers, pages of the columns read).
/// Clones share the open file and read it at positions, never moving a
/// shared offset, so the row groups can be read on several threads.
#[cfg(feature = "parquet")]
#[derive(Clone)]
pub struct CountedFile {
    file: Arc<File>,
    len: u64,
    counter: ReadCounter,
}

#[cfg(feature = "parquet")]
impl CountedFile {
    /// Opens `input` for the Parquet reader, counting into `counter`.
    pub fn open(input: &InputFile, counter: &ReadCounter) -> Result<CountedFile, String> {
        let path = &input.path;
        let file = File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        let len = file
            .metadata()
            .map_err(|e| format!("cannot open {}: {e}", path.display()))?
            .len();
        Ok(CountedFile {
            file: Arc::new(file),
            len,
            counter: counter.clone(),
        })
    }
}

/// A reader of a shared file from a position on.
#[cfg(feature = "parquet")]
pub struct FileAt {
    file: Arc<File>,
    position: u64,
}

#[cfg(feature = "parquet")]
impl Read for FileAt {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        use std::os::unix::fs::FileExt;
        let n = self.file.read_at(buf, self.position)?;
        self.position += n as u64;
        Ok(n)
    }
}

#[cfg(feature = "parquet")]
impl parquet::file::reader::Length for CountedFile {
    fn len(&self) -> u64 {
        self.len
    }
}

#[cfg(feature = "parquet")]
impl parquet::file::reader::ChunkReader for CountedFile {
    /// Counted above the buffer: the bytes the decoder takes, not the
    /// buffer's read-ahead past a page header.
    type T = Counted<BufReader<FileAt>>;

    fn get_read(&self, start: u64) -> parquet::errors::Result<Self::T> {
        let at = FileAt {
            file: self.file.clone(),
            position: start,
        };
        Ok(Counted::new(BufReader::new(at), self.counter.clone()))
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<bytes::Bytes> {
        use std::os::unix::fs::FileExt;
        let mut buffer = vec![0; length];
        self.file.read_exact_at(&mut buffer, start).map_err(|e| {
            if e.kind() == io::ErrorKind::UnexpectedEof {
                parquet::errors::ParquetError::EOF(format!(
                    "expected to read {length} bytes at {start}: the file ends before"
                ))
            } else {
                e.into()
            }
        })?;
        self.counter.fetch_add(length as u64, Ordering::Relaxed);
        Ok(buffer.into())
    }
}

/// Bytes of a CSV piece: the lines of about this many bytes (more if one
/// line is longer). The workers hold one piece each while they parse it.
pub const PIECE_BYTES: usize = 4 << 20;

/// A CSV (or gzip'd CSV) sample log cut at line ends into pieces of about
/// [`PIECE_BYTES`], read one after the other (by whichever worker asks
/// next); the header is read first, with the rest of the first piece.
pub struct CsvPieces {
    source: PieceSource,
    header: SampleHeader,
}

/// The (decompressed) bytes of a CSV input, cut at line ends.
struct PieceSource {
    reader: Box<dyn Read + Send>,
    /// About how many bytes a piece holds.
    piece_bytes: usize,
    /// The bytes after the last line end read so far.
    carry: Vec<u8>,
    /// Line ends before `carry`.
    lines: u64,
    /// The input is exhausted (or failed).
    done: bool,
}

/// One piece of a [`CsvPieces`]: whole lines of the file.
pub struct Piece {
    /// The lines' bytes, the last one ending the piece.
    pub bytes: Vec<u8>,
    /// Lines of the file before this piece (the header is line 1).
    pub lines_before: u64,
}

impl CsvPieces {
    /// Opens a CSV input, reads its first piece and its header, and
    /// returns the rows of the first piece and the pieces after it. Fails
    /// if the file cannot be read or has no valid header.
    pub fn open(input: &InputFile, counter: &ReadCounter) -> Result<(Rows, CsvPieces), String> {
        CsvPieces::open_with(input, counter, PIECE_BYTES)
    }

    /// As [`CsvPieces::open`], with pieces of about `piece_bytes`.
    fn open_with(
        input: &InputFile,
        counter: &ReadCounter,
        piece_bytes: usize,
    ) -> Result<(Rows, CsvPieces), String> {
        let path = &input.path;
        let file = File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        let counted = Counted::new(file, counter.clone());
        let reader: Box<dyn Read + Send> = match input.format {
            InputFormat::CsvGz => Box::new(MultiGzDecoder::new(BufReader::new(counted))),
            _ => Box::new(counted),
        };
        let mut source = PieceSource {
            reader,
            piece_bytes: piece_bytes.max(1),
            carry: Vec::new(),
            lines: 0,
            done: false,
        };
        let first = match source.next() {
            Some(piece) => piece.map_err(|e| format!("{}: {e}", path.display()))?,
            None => Piece {
                bytes: Vec::new(),
                lines_before: 0,
            },
        };
        let reader: Box<dyn BufRead + Send> = Box::new(Cursor::new(first.bytes));
        let rows = SampleLogReader::new(reader).map_err(|e| format!("{}: {e}", path.display()))?;
        let header = rows.header();
        Ok((Rows::Csv(Box::new(rows)), CsvPieces { source, header }))
    }

    /// What parses the pieces (the file's header), for the workers.
    pub fn parser(&self) -> PieceParser {
        PieceParser {
            header: self.header.clone(),
        }
    }
}

/// Parses the pieces of one CSV file: its header.
pub struct PieceParser {
    header: SampleHeader,
}

impl PieceParser {
    /// The rows of `piece`, numbered as in the file.
    pub fn rows(&self, piece: Piece) -> Rows {
        let reader: Box<dyn BufRead + Send> = Box::new(Cursor::new(piece.bytes));
        let rows = SampleLogReader::continuing(reader, &self.header, piece.lines_before);
        Rows::Csv(Box::new(rows))
    }
}

impl Iterator for CsvPieces {
    type Item = io::Result<Piece>;

    fn next(&mut self) -> Option<io::Result<Piece>> {
        self.source.next()
    }
}

impl PieceSource {
    /// Reads until `bytes` holds at least `piece_bytes` and a line end,
    /// or the input ends; `true` at the end.
    fn fill(&mut self, bytes: &mut Vec<u8>) -> io::Result<bool> {
        let mut has_line_end = bytes.contains(&b'\n');
        loop {
            if bytes.len() >= self.piece_bytes && has_line_end {
                return Ok(false);
            }
            let start = bytes.len();
            let more = self.piece_bytes.saturating_sub(start);
            bytes.resize(start + more.max(self.piece_bytes.min(64 * 1024)), 0);
            let read = loop {
                match self.reader.read(&mut bytes[start..]) {
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    other => break other,
                }
            };
            match read {
                Ok(0) => {
                    bytes.truncate(start);
                    return Ok(true);
                }
                Ok(n) => {
                    bytes.truncate(start + n);
                    has_line_end |= bytes[start..].contains(&b'\n');
                }
                Err(e) => {
                    bytes.truncate(start);
                    return Err(e);
                }
            }
        }
    }
}

impl Iterator for PieceSource {
    type Item = io::Result<Piece>;

    fn next(&mut self) -> Option<io::Result<Piece>> {
        if self.done {
            return None;
        }
        let mut bytes = std::mem::take(&mut self.carry);
        bytes.reserve(self.piece_bytes + self.piece_bytes.min(64 * 1024));
        let ended = match self.fill(&mut bytes) {
            Ok(ended) => ended,
            Err(e) => {
                self.done = true;
                return Some(Err(e));
            }
        };
        if ended {
            self.done = true;
        } else if let Some(last) = bytes.iter().rposition(|&b| b == b'\n') {
            self.carry = bytes[last + 1..].to_vec();
            bytes.truncate(last + 1);
        }
        if bytes.is_empty() {
            return None;
        }
        let lines_before = self.lines;
        self.lines += bytes.iter().filter(|&&b| b == b'\n').count() as u64;
        Some(Ok(Piece { bytes, lines_before }))
    }
}

/// The rows of one input file.
pub enum Rows {
    /// A (decompressed) CSV log.
    Csv(Box<SampleLogReader<Box<dyn BufRead + Send>>>),
    /// A Parquet log.
    #[cfg(feature = "parquet")]
    Parquet(Box<SampleParquetReader>),
}

impl Rows {
    /// Opens `input` and reads its header (or Parquet schema); fails if the
    /// file cannot be opened or is not a sample log.
    pub fn open(input: &InputFile) -> Result<Rows, String> {
        Rows::open_counted(input, &ReadCounter::default())
    }

    /// As [`Rows::open`], adding every byte read from the file to `counter`.
    pub fn open_counted(input: &InputFile, counter: &ReadCounter) -> Result<Rows, String> {
        let path = &input.path;
        let open = || {
            let file = File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
            Ok::<_, String>(Counted::new(file, counter.clone()))
        };
        let reader: Box<dyn BufRead + Send> = match input.format {
            #[cfg(not(feature = "parquet"))]
            InputFormat::Parquet => return Err(format!("{}: {}", path.display(), crate::output::NO_PARQUET)),
            #[cfg(feature = "parquet")]
            InputFormat::Parquet => {
                return SampleParquetReader::new(CountedFile::open(input, counter)?)
                    .map(|reader| Rows::Parquet(Box::new(reader)))
                    .map_err(|e| format!("{}: {e}", path.display()));
            }
            InputFormat::Csv => Box::new(BufReader::with_capacity(256 * 1024, open()?)),
            InputFormat::CsvGz => Box::new(BufReader::with_capacity(
                256 * 1024,
                MultiGzDecoder::new(BufReader::new(open()?)),
            )),
        };
        SampleLogReader::new(reader)
            .map(|reader| Rows::Csv(Box::new(reader)))
            .map_err(|e| format!("{}: {e}", path.display()))
    }
}

impl Rows {
    /// Whether the file has any of the truth columns.
    pub fn has_truth(&self) -> bool {
        match self {
            Rows::Csv(r) => r.has_truth(),
            #[cfg(feature = "parquet")]
            Rows::Parquet(r) => r.has_truth(),
        }
    }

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

impl Rows {
    /// Hands every row to `f`, in order, with its line (CSV; the header is
    /// line 1) or row number (Parquet, from 1): its vehicle id and sample,
    /// or why it could not be read; stops at the first error of `f`. A
    /// Parquet file's rows are read from its columns without a record per
    /// row ([`SampleParquetReader::next_sample`]); the truth is not read.
    pub fn for_each_sample<E>(
        &mut self,
        mut f: impl FnMut(u64, Result<(&str, &Sample), CsvError>) -> Result<(), E>,
    ) -> Result<(), E> {
        match self {
            Rows::Csv(reader) => {
                while let Some(row) = reader.next() {
                    let line = reader.line();
                    match row {
                        Ok(record) => f(line, Ok((record.vehicle_id.as_str(), &record.sample)))?,
                        Err(e) => f(line, Err(e))?,
                    }
                }
            }
            #[cfg(feature = "parquet")]
            Rows::Parquet(reader) => {
                while let Some((line, row)) = reader.next_sample() {
                    match row {
                        Ok((id, sample)) => f(line, Ok((id, &sample)))?,
                        Err(e) => f(line, Err(e))?,
                    }
                }
            }
        }
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn partition(index: u64, count: u64) -> Partition {
        Partition { index, count }
    }

    /// Every row's line and id and sample, or error, from `rows`.
    fn rows_of(mut rows: Rows, out: &mut Vec<(u64, String)>) {
        rows.for_each_sample(|line, row| {
            let row = row.map(|(id, sample)| (id.to_owned(), *sample));
            out.push((line, format!("{row:?}")));
            Ok::<(), ()>(())
        })
        .unwrap();
    }

    #[test]
    fn a_csv_file_read_in_pieces_gives_the_rows_and_lines_of_reading_it_whole() {
        let dir = std::env::temp_dir().join(format!("sideslip-pieces-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A byte-order mark, CRLF and LF, blank lines, bad rows, and a last
        // line without a line end.
        let mut text = String::from("\u{feff}t,vehicle_id,steer,ax,yaw_rate,ay,speed\r\n");
        for k in 0..400 {
            match k % 37 {
                5 => text.push('\n'),
                9 => text.push_str(&format!("{k}.0,car-{},abc,0,,,\n", k % 3)),
                11 => text.push_str("car-1,1.0\r\n"),
                _ => text.push_str(&format!("{}.01,car-{},0.{k},-0.5,0.1,,20.5\r\n", k / 3, k % 3)),
            }
        }
        text.push_str("9.99,car-9,0.1,0.0,,,1.0");
        let plain = dir.join("log.csv");
        std::fs::write(&plain, &text).unwrap();
        let gz = dir.join("log.csv.gz");
        let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        std::io::Write::write_all(&mut encoder, text.as_bytes()).unwrap();
        std::fs::write(&gz, encoder.finish().unwrap()).unwrap();
        for path in [&plain, &gz] {
            let input = discover(std::slice::from_ref(path)).unwrap().remove(0);
            let mut whole = Vec::new();
            rows_of(Rows::open(&input).unwrap(), &mut whole);
            assert_eq!(whole.len(), 400 - 11 + 1, "{}", path.display());
            for piece_bytes in [1, 50, 333, 4096, PIECE_BYTES] {
                let counter = ReadCounter::default();
                let (first, pieces) = CsvPieces::open_with(&input, &counter, piece_bytes).unwrap();
                let mut got = Vec::new();
                rows_of(first, &mut got);
                let parser = pieces.parser();
                let mut count = 1;
                for piece in pieces {
                    rows_of(parser.rows(piece.unwrap()), &mut got);
                    count += 1;
                }
                assert_eq!(got, whole, "{} in pieces of {piece_bytes} bytes", path.display());
                assert!(count > 1 || piece_bytes >= text.len(), "{count} pieces");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_partition_reads_exactly_the_buckets_that_can_hold_its_vehicles() {
        assert_eq!(buckets_for(8, partition(1, 4)), [1, 5]);
        assert_eq!(buckets_for(8, partition(0, 1)), (0..8).collect::<Vec<_>>());
        assert_eq!(buckets_for(4, partition(6, 8)), [2]);
        assert_eq!(buckets_for(6, partition(1, 4)), [1, 3, 5]);
        assert_eq!(buckets_for(5, partition(1, 3)), (0..5).collect::<Vec<_>>());
        // Every vehicle of the partition is in a bucket read.
        for (b, n) in [(8, 4), (4, 8), (6, 4), (5, 3), (16, 16), (1, 3)] {
            for i in 0..n {
                let read = buckets_for(b, partition(i, n));
                for k in 0..2000u64 {
                    let hash = sideslip_proto::partition::fnv1a64(format!("car-{k}").as_bytes());
                    if partition(i, n).contains(hash) {
                        assert!(read.contains(&(hash % b)), "B {b}, {i}/{n}, hash {hash}");
                    }
                }
                let layout = LayoutRead {
                    dir: PathBuf::new(),
                    buckets: b,
                    read: read.clone(),
                };
                // A warning exactly when it reads more than 1/N of the buckets.
                assert_eq!(
                    layout.warning(partition(i, n)).is_some(),
                    read.len() as u64 * n > b,
                    "B {b}, {i}/{n}"
                );
                assert_eq!(
                    layout.warning(partition(i, n)).is_some(),
                    b % n != 0,
                    "B {b}, {i}/{n}"
                );
            }
        }
    }
}
