//! Grouping a log by vehicle with bounded memory: samples are spilled as
//! compact binary records into bucket files by the hash of their vehicle id,
//! then each bucket is sorted by (id hash, id, time, file, line), in memory
//! when it fits the budget, otherwise by an external merge sort of sorted
//! runs.
//!
//! A spilled record (little-endian):
//!
//! ```text
//! id length u8 | id bytes | t_us i64 | file u32 | line u64 | steer f64 | ax f64
//! | presence u8 (bit 0 yaw_rate, 1 ay, 2 speed) | the present channels, f64 each
//! ```
//!
//! The sort key is total (no two rows share file and line), so the order of
//! the rows in a bucket file does not matter: the result is the same for
//! any number of reading threads, buckets or memory budget.
//!
//! Sorting a chunk of rows in memory is a stable counting sort by vehicle
//! (linear), then, for each vehicle, a linear check of whether its rows are
//! already in (time, file, line) order; only the vehicles whose rows are not
//! are sorted. A log written vehicle by vehicle or in time order (each
//! vehicle's rows in time order in one file, the usual case) is therefore
//! never compared row against row.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering as AtomicOrdering};
use std::sync::{Arc, Mutex};

use sideslip_estimator::Sample;

use sideslip_proto::partition::fnv1a64;

/// Where a row came from: the input's index and the row's line (CSV, the
/// header is line 1) or row number (Parquet, from 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Origin {
    /// Index of the input file.
    pub file: u32,
    /// Line or row number.
    pub line: u64,
}

/// One sample of one vehicle, in the order the trackers want them.
#[derive(Debug, Clone)]
pub struct SortedRow {
    /// The vehicle id (shared by all rows of one vehicle).
    pub vehicle: Arc<str>,
    /// Where the row came from.
    pub origin: Origin,
    /// The sample.
    pub sample: Sample,
}

/// The sorted rows of a bucket, as handed to the trackers.
pub type RowStream<'a> = dyn Iterator<Item = io::Result<SortedRow>> + 'a;

/// Bytes of one row held in memory by the in-memory sort: the row and its
/// place in the order.
pub const SORT_BYTES_PER_ROW: usize = std::mem::size_of::<MemoryRow>() + std::mem::size_of::<u32>();

const PRESENT_YAW_RATE: u8 = 1;
const PRESENT_AY: u8 = 2;
const PRESENT_SPEED: u8 = 4;

/// Appends the record of one row to `out`.
pub fn encode(vehicle: &str, origin: Origin, s: &Sample, out: &mut Vec<u8>) {
    debug_assert!(vehicle.len() <= 255);
    out.push(vehicle.len() as u8);
    out.extend_from_slice(vehicle.as_bytes());
    out.extend_from_slice(&s.t_us.to_le_bytes());
    out.extend_from_slice(&origin.file.to_le_bytes());
    out.extend_from_slice(&origin.line.to_le_bytes());
    out.extend_from_slice(&s.steer.to_le_bytes());
    out.extend_from_slice(&s.ax.to_le_bytes());
    let channels = [
        (s.yaw_rate, PRESENT_YAW_RATE),
        (s.ay, PRESENT_AY),
        (s.speed, PRESENT_SPEED),
    ];
    let mask = channels
        .iter()
        .filter(|(v, _)| v.is_some())
        .fold(0, |m, (_, bit)| m | bit);
    out.push(mask);
    for v in channels.iter().filter_map(|(v, _)| *v) {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// A record as read back: the id in a reused buffer, the rest by value.
struct Decoded {
    origin: Origin,
    sample: Sample,
}

/// The next `N` bytes of `r`: copied straight out of its buffer when they
/// are there (a fixed-size copy, the usual case), else read.
pub(crate) fn read_array<const N: usize>(r: &mut impl BufRead) -> io::Result<[u8; N]> {
    if let Some(Ok(b)) = r.fill_buf()?.get(..N).map(<[u8; N]>::try_from) {
        r.consume(N);
        return Ok(b);
    }
    let mut b = [0; N];
    r.read_exact(&mut b)?;
    Ok(b)
}

/// The length byte of the next record; `None` at a clean end of file.
pub(crate) fn record_start(r: &mut impl BufRead) -> io::Result<Option<u8>> {
    let Some(&len) = r.fill_buf()?.first() else {
        return Ok(None);
    };
    r.consume(1);
    Ok(Some(len))
}

/// Reads the next record into `id` and returns the rest; `None` at a clean
/// end of file.
fn decode(r: &mut impl BufRead, id: &mut Vec<u8>) -> io::Result<Option<Decoded>> {
    let Some(len) = record_start(r)? else {
        return Ok(None);
    };
    id.resize(usize::from(len), 0);
    r.read_exact(id)?;
    let t_us = i64::from_le_bytes(read_array(r)?);
    let file = u32::from_le_bytes(read_array(r)?);
    let line = u64::from_le_bytes(read_array(r)?);
    let steer = f64::from_le_bytes(read_array(r)?);
    let ax = f64::from_le_bytes(read_array(r)?);
    let [mask] = read_array::<1>(r)?;
    let mut channel = |bit: u8| -> io::Result<Option<f64>> {
        if mask & bit != 0 {
            Ok(Some(f64::from_le_bytes(read_array(r)?)))
        } else {
            Ok(None)
        }
    };
    let sample = Sample {
        t_us,
        steer,
        ax,
        yaw_rate: channel(PRESENT_YAW_RATE)?,
        ay: channel(PRESENT_AY)?,
        speed: channel(PRESENT_SPEED)?,
    };
    Ok(Some(Decoded {
        origin: Origin { file, line },
        sample,
    }))
}

fn id_str(bytes: &[u8]) -> io::Result<&str> {
    std::str::from_utf8(bytes).map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "corrupt spill file"))
}

// ---------------------------------------------------------------------------
// Pass 1: spilling

/// The bucket files of one batch run, shared by the reading threads.
///
/// A reading thread's full buffer of a bucket's records is kept in memory
/// as it is, while the records kept so far stay within the buckets' memory
/// limit ([`Buckets::hold_in_memory`], none by default), and written to the
/// bucket's file otherwise: a log whose records fit is never written to
/// disk and read back, and a larger one keeps memory within the limit.
pub struct Buckets {
    dir: PathBuf,
    /// log2 of the number of buckets.
    bits: u32,
    files: Vec<Mutex<BucketFile>>,
    /// Local buffer size of a [`BucketSpiller`], bytes.
    flush_bytes: usize,
    /// Most bytes of records kept in memory, all buckets together.
    held_limit: u64,
    /// Bytes of records kept in memory.
    held: AtomicU64,
}

struct BucketFile {
    file: File,
    rows: u64,
    /// Buffers of records kept in memory.
    held: Vec<Vec<u8>>,
}

/// A bucket after spilling: its records (in memory and in its file) and
/// number of rows.
#[derive(Debug)]
pub struct SpilledBucket {
    /// The bucket's index (buckets are in ascending id-hash order).
    pub index: usize,
    /// The file of its records (those not kept in memory).
    pub path: PathBuf,
    /// Rows in it.
    pub rows: u64,
    /// Its records kept in memory, taken by [`sort_bucket`].
    held: Mutex<Vec<Vec<u8>>>,
}

impl SpilledBucket {
    /// Bytes of its records kept in memory.
    pub fn held_bytes(&self) -> u64 {
        self.held
            .lock()
            .map_or(0, |held| held.iter().map(|b| b.capacity() as u64).sum())
    }
}

/// The longest record: an id of 255 bytes and every channel.
const MAX_RECORD_BYTES: usize = 1 + 255 + 8 + 4 + 8 + 8 + 8 + 1 + 3 * 8;

/// Bytes of a spilled record of a typical row (an id of 8 bytes, every
/// channel), to estimate whether a log's records fit in memory.
pub const SPILL_BYTES_PER_ROW: usize = 1 + 8 + 8 + 4 + 8 + 8 + 8 + 1 + 3 * 8;

/// A bucket's records read back: those kept in memory, each buffer freed
/// once read, then those in its file.
struct SpillReader {
    held: std::vec::IntoIter<Vec<u8>>,
    current: Vec<u8>,
    pos: usize,
    /// Reading the file: every buffer in memory has been read.
    in_file: bool,
    file: BufReader<File>,
}

impl SpillReader {
    fn open(bucket: &SpilledBucket) -> io::Result<SpillReader> {
        let held = std::mem::take(
            &mut *bucket
                .held
                .lock()
                .map_err(|_| io::Error::other("a spilling thread panicked"))?,
        );
        Ok(SpillReader {
            held: held.into_iter(),
            current: Vec::new(),
            pos: 0,
            in_file: false,
            file: BufReader::with_capacity(64 * 1024, File::open(&bucket.path)?),
        })
    }
}

impl io::Read for SpillReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = {
            let available = self.fill_buf()?;
            let n = available.len().min(buf.len());
            buf[..n].copy_from_slice(&available[..n]);
            n
        };
        self.consume(n);
        Ok(n)
    }
}

impl BufRead for SpillReader {
    fn fill_buf(&mut self) -> io::Result<&[u8]> {
        while !self.in_file && self.pos == self.current.len() {
            match self.held.next() {
                Some(next) => {
                    self.current = next;
                    self.pos = 0;
                }
                None => {
                    self.current = Vec::new();
                    self.pos = 0;
                    self.in_file = true;
                }
            }
        }
        if self.in_file {
            self.file.fill_buf()
        } else {
            Ok(&self.current[self.pos..])
        }
    }

    fn consume(&mut self, n: usize) {
        if self.in_file {
            self.file.consume(n);
        } else {
            self.pos = (self.pos + n).min(self.current.len());
        }
    }
}

impl Buckets {
    /// Creates `2^bits` empty bucket files in `dir`; each spilling thread
    /// buffers up to `flush_bytes` per bucket.
    pub fn create(dir: &Path, bits: u32, flush_bytes: usize) -> io::Result<Buckets> {
        let files = (0..1usize << bits)
            .map(|b| {
                let file = File::create(dir.join(format!("bucket-{b:05}.bin")))?;
                Ok(Mutex::new(BucketFile {
                    file,
                    rows: 0,
                    held: Vec::new(),
                }))
            })
            .collect::<io::Result<Vec<_>>>()?;
        Ok(Buckets {
            dir: dir.to_owned(),
            bits,
            files,
            flush_bytes,
            held_limit: 0,
            held: AtomicU64::new(0),
        })
    }

    /// Keeps up to `limit` bytes of records in memory instead of writing
    /// them to the bucket files.
    pub fn hold_in_memory(mut self, limit: u64) -> Buckets {
        self.held_limit = limit;
        self
    }

    /// The bucket of an id hash: its top bits, so that buckets in index
    /// order hold ascending hashes.
    pub fn bucket_of(&self, hash: u64) -> usize {
        if self.bits == 0 {
            0
        } else {
            (hash >> (64 - self.bits)) as usize
        }
    }

    /// A per-thread spiller.
    pub fn spiller(&self) -> BucketSpiller<'_> {
        BucketSpiller {
            buckets: self,
            buffers: vec![(Vec::new(), 0); self.files.len()],
        }
    }

    /// Takes `bytes` of the memory for records, if they fit the limit.
    fn take_memory(&self, bytes: u64) -> bool {
        self.held
            .fetch_update(AtomicOrdering::Relaxed, AtomicOrdering::Relaxed, |held| {
                held.checked_add(bytes).filter(|&n| n <= self.held_limit)
            })
            .is_ok()
    }

    /// Closes the files and lists the buckets in index order.
    pub fn finish(self) -> io::Result<Vec<SpilledBucket>> {
        self.files
            .into_iter()
            .enumerate()
            .map(|(index, f)| {
                let f = f
                    .into_inner()
                    .map_err(|_| io::Error::other("a spilling thread panicked"))?;
                Ok(SpilledBucket {
                    index,
                    path: self.dir.join(format!("bucket-{index:05}.bin")),
                    rows: f.rows,
                    held: Mutex::new(f.held),
                })
            })
            .collect()
    }
}

/// One reading thread's buffers in front of the shared bucket files.
pub struct BucketSpiller<'a> {
    buckets: &'a Buckets,
    /// Encoded records and their count, per bucket.
    buffers: Vec<(Vec<u8>, u64)>,
}

impl BucketSpiller<'_> {
    /// Spills one row of `vehicle` (whose hash is `hash`).
    pub fn push(&mut self, vehicle: &str, hash: u64, origin: Origin, sample: &Sample) -> io::Result<()> {
        let b = self.buckets.bucket_of(hash);
        let (buf, rows) = &mut self.buffers[b];
        if buf.capacity() == 0 {
            // Room for the last record past the flush size: a buffer kept
            // in memory never grew.
            buf.reserve_exact(self.buckets.flush_bytes + MAX_RECORD_BYTES);
        }
        encode(vehicle, origin, sample, buf);
        *rows += 1;
        if buf.len() >= self.buckets.flush_bytes {
            self.flush_bucket(b)?;
        }
        Ok(())
    }

    fn flush_bucket(&mut self, b: usize) -> io::Result<()> {
        let (buf, rows) = &mut self.buffers[b];
        if buf.is_empty() {
            return Ok(());
        }
        let mut file = self.buckets.files[b]
            .lock()
            .map_err(|_| io::Error::other("a spilling thread panicked"))?;
        // A buffer far from full (the last of a thread) is kept as a copy
        // of its length.
        let keep = if buf.len() < buf.capacity() / 2 {
            buf.len()
        } else {
            buf.capacity()
        };
        if self.buckets.take_memory(keep as u64) {
            let held = if keep == buf.len() {
                let copy = buf.clone();
                buf.clear();
                copy
            } else {
                std::mem::take(buf)
            };
            file.held.push(held);
        } else {
            file.file.write_all(buf)?;
            buf.clear();
        }
        file.rows += *rows;
        *rows = 0;
        Ok(())
    }

    /// Writes out everything buffered.
    pub fn flush(&mut self) -> io::Result<()> {
        (0..self.buffers.len()).try_for_each(|b| self.flush_bucket(b))
    }
}

// ---------------------------------------------------------------------------
// Pass 2: sorting a bucket

/// A row held by the in-memory sort (the id as an index into the bucket's
/// id table).
#[derive(Clone, Copy)]
struct MemoryRow {
    vehicle: u32,
    file: u32,
    line: u64,
    sample: Sample,
}

/// How a bucket was sorted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SortStats {
    /// Sorted runs written (0: the bucket was sorted in memory).
    pub runs: u64,
    /// Vehicles whose rows in a chunk were found already in time order, so
    /// not sorted (a vehicle counts once per chunk it has rows in: once,
    /// unless the bucket was sorted by external merge).
    pub in_order: u64,
    /// Vehicles whose rows in a chunk had to be sorted (counted likewise).
    pub sorted: u64,
}

impl std::ops::AddAssign for SortStats {
    fn add_assign(&mut self, other: SortStats) {
        self.runs += other.runs;
        self.in_order += other.in_order;
        self.sorted += other.sorted;
    }
}

/// Sorts `bucket` and hands its rows, grouped by vehicle and in time order,
/// to `consume`. At most `max_rows` rows are held in memory at once; a
/// larger bucket is sorted in runs of `max_rows` written next to it and
/// merged.
pub fn sort_bucket(
    bucket: &SpilledBucket,
    max_rows: usize,
    consume: &mut dyn FnMut(&mut RowStream<'_>) -> io::Result<()>,
) -> io::Result<SortStats> {
    let mut reader = SpillReader::open(bucket)?;
    // A chunk's order is a list of u32 row indices.
    let max_rows = max_rows.clamp(1, u32::MAX as usize);
    let mut stats = SortStats::default();
    if bucket.rows <= max_rows as u64 {
        let rows = read_chunk(&mut reader, max_rows, bucket.rows as usize)?;
        drop(reader);
        std::fs::remove_file(&bucket.path)?;
        stats += rows.stats;
        consume(&mut rows.into_rows())?;
        return Ok(stats);
    }
    let mut runs = Vec::new();
    loop {
        let chunk = read_chunk(&mut reader, max_rows, max_rows)?;
        if chunk.rows.is_empty() {
            break;
        }
        stats += chunk.stats;
        let path = bucket.path.with_extension(format!("run-{}", runs.len()));
        let mut out = BufWriter::with_capacity(64 * 1024, File::create(&path)?);
        let mut buf = Vec::with_capacity(256);
        for row in chunk.into_rows() {
            let row = row?;
            buf.clear();
            encode(&row.vehicle, row.origin, &row.sample, &mut buf);
            out.write_all(&buf)?;
        }
        out.flush()?;
        runs.push(path);
    }
    drop(reader);
    std::fs::remove_file(&bucket.path)?;
    stats.runs = runs.len() as u64;
    // Each run gets an equal share of the read buffers (4 KiB at least).
    let buffer = (max_rows * SORT_BYTES_PER_ROW / runs.len()).clamp(4096, 64 * 1024);
    let mut merge = Merge::open(&runs, buffer)?;
    consume(&mut merge)?;
    drop(merge);
    for path in runs {
        std::fs::remove_file(path)?;
    }
    Ok(stats)
}

/// One sorted chunk of a bucket, held in memory ([`ChunkBuilder::sort`]).
pub struct Chunk {
    /// Vehicle ids, by the index in [`MemoryRow::vehicle`].
    ids: Vec<Arc<str>>,
    /// The rows as read.
    rows: Vec<MemoryRow>,
    /// Indices into `rows` in sorted order.
    order: Vec<u32>,
    /// Vehicles found in order and sorted.
    stats: SortStats,
}

/// Rows gathered in memory to be sorted into a [`Chunk`]: a bucket's spilled
/// records, or rows that are in memory already (Arrow record batches).
#[derive(Default)]
pub struct ChunkBuilder {
    /// The index in `ids` of each vehicle id seen.
    index: HashMap<Vec<u8>, u32>,
    ids: Vec<Arc<str>>,
    rows: Vec<MemoryRow>,
    /// The vehicle of the row before: a vehicle's rows usually come in runs.
    last: Option<(Vec<u8>, u32)>,
}

impl ChunkBuilder {
    /// An empty builder with room for `rows` rows.
    pub fn with_capacity(rows: usize) -> Self {
        ChunkBuilder {
            rows: Vec::with_capacity(rows),
            ..ChunkBuilder::default()
        }
    }

    /// Rows gathered.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no row is gathered.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Adds one row of vehicle `id` (at most 2³² − 1 vehicles).
    pub fn push(&mut self, id: &str, origin: Origin, sample: Sample) -> io::Result<()> {
        self.push_bytes(id.as_bytes(), origin, sample)
    }

    /// As [`ChunkBuilder::push`], the id's UTF-8 checked once per vehicle.
    fn push_bytes(&mut self, id: &[u8], origin: Origin, sample: Sample) -> io::Result<()> {
        let vehicle = match (&self.last, self.index.get(id)) {
            (Some((last_id, v)), _) if last_id.as_slice() == id => *v,
            (_, Some(&v)) => v,
            (_, None) => {
                let v = u32::try_from(self.ids.len()).map_err(|_| io::Error::other("too many vehicles"))?;
                self.ids.push(Arc::from(id_str(id)?));
                self.index.insert(id.to_vec(), v);
                v
            }
        };
        if self
            .last
            .as_ref()
            .is_none_or(|(last_id, _)| last_id.as_slice() != id)
        {
            self.last = Some((id.to_vec(), vehicle));
        }
        self.rows.push(MemoryRow {
            vehicle,
            file: origin.file,
            line: origin.line,
            sample,
        });
        Ok(())
    }

    /// Sorts the rows by (id hash, id, time, file, line); fails beyond 2³²
    /// rows.
    pub fn sort(self) -> io::Result<Chunk> {
        if u32::try_from(self.rows.len()).is_err() {
            return Err(io::Error::other("more than 2^32 rows in one chunk"));
        }
        let ids = self.ids;
        // Rank the ids by (hash, id); then one integer compare orders vehicles.
        let mut by_rank: Vec<u32> = (0..ids.len() as u32).collect();
        by_rank.sort_unstable_by(|&a, &b| vehicle_order(&ids[a as usize], &ids[b as usize]));
        let mut rank = vec![0u32; ids.len()];
        for (r, &v) in by_rank.iter().enumerate() {
            rank[v as usize] = r as u32;
        }
        let (order, stats) = order_rows(&self.rows, &rank);
        Ok(Chunk {
            ids,
            rows: self.rows,
            order,
            stats,
        })
    }
}

/// Reads up to `max_rows` records (`expected` of them, to size the memory
/// once) and sorts them.
fn read_chunk(reader: &mut impl BufRead, max_rows: usize, expected: usize) -> io::Result<Chunk> {
    let mut chunk = ChunkBuilder::with_capacity(expected.min(max_rows));
    let mut id = Vec::with_capacity(128);
    while chunk.len() < max_rows {
        let Some(d) = decode(reader, &mut id)? else {
            break;
        };
        chunk.push_bytes(&id, d.origin, d.sample)?;
    }
    chunk.sort()
}

/// The order of `rows` by (vehicle rank, time, file, line), as indices into
/// `rows` (fewer than 2³² of them): a stable counting sort by rank, then each
/// vehicle's rows sorted only if a linear check finds them out of order.
fn order_rows(rows: &[MemoryRow], rank: &[u32]) -> (Vec<u32>, SortStats) {
    let key = |i: &u32| {
        let r = &rows[*i as usize];
        (r.sample.t_us, r.file, r.line)
    };
    // starts[v]: the first place of the vehicle of rank v, then its next.
    let mut starts = vec![0usize; rank.len() + 1];
    for r in rows {
        starts[rank[r.vehicle as usize] as usize + 1] += 1;
    }
    for v in 1..starts.len() {
        starts[v] += starts[v - 1];
    }
    let bounds = starts.clone();
    let mut order = vec![0u32; rows.len()];
    for (i, r) in rows.iter().enumerate() {
        let next = &mut starts[rank[r.vehicle as usize] as usize];
        order[*next] = i as u32;
        *next += 1;
    }
    let mut stats = SortStats::default();
    for segment in bounds.windows(2) {
        let vehicle = &mut order[segment[0]..segment[1]];
        if vehicle.is_sorted_by_key(key) {
            stats.in_order += 1;
        } else {
            vehicle.sort_unstable_by_key(key);
            stats.sorted += 1;
        }
    }
    (order, stats)
}

impl Chunk {
    /// How many of its vehicles were found in order and how many sorted.
    pub fn stats(&self) -> SortStats {
        self.stats
    }

    /// Its rows in sorted order.
    pub fn into_rows(self) -> impl Iterator<Item = io::Result<SortedRow>> {
        let ids = self.ids;
        let rows = self.rows;
        self.order.into_iter().map(move |i| {
            let r = rows[i as usize];
            Ok(SortedRow {
                vehicle: ids[r.vehicle as usize].clone(),
                origin: Origin {
                    file: r.file,
                    line: r.line,
                },
                sample: r.sample,
            })
        })
    }
}

/// The order of vehicles in a bucket and in the output: by id hash, then id.
pub fn vehicle_order(a: &str, b: &str) -> Ordering {
    fnv1a64(a.as_bytes())
        .cmp(&fnv1a64(b.as_bytes()))
        .then_with(|| a.cmp(b))
}

/// The head of one sorted run in the merge.
struct Head {
    hash: u64,
    id: Vec<u8>,
    row: Decoded,
    run: usize,
}

impl Head {
    fn key(&self) -> (u64, &[u8], i64, Origin) {
        (self.hash, &self.id, self.row.sample.t_us, self.row.origin)
    }
}

impl PartialEq for Head {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl Eq for Head {}
impl PartialOrd for Head {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Head {
    /// Reversed: the heap's top is the smallest key.
    fn cmp(&self, other: &Self) -> Ordering {
        other.key().cmp(&self.key())
    }
}

/// A k-way merge of sorted runs.
struct Merge {
    readers: Vec<BufReader<File>>,
    heap: BinaryHeap<Head>,
    last: Option<Arc<str>>,
    failed: bool,
}

impl Merge {
    fn open(runs: &[PathBuf], buffer: usize) -> io::Result<Merge> {
        let mut merge = Merge {
            readers: Vec::with_capacity(runs.len()),
            heap: BinaryHeap::with_capacity(runs.len()),
            last: None,
            failed: false,
        };
        for (run, path) in runs.iter().enumerate() {
            merge
                .readers
                .push(BufReader::with_capacity(buffer, File::open(path)?));
            merge.refill(run, Vec::with_capacity(128))?;
        }
        Ok(merge)
    }

    /// Pushes the next record of `run`, read into `id`, onto the heap.
    fn refill(&mut self, run: usize, mut id: Vec<u8>) -> io::Result<()> {
        if let Some(row) = decode(&mut self.readers[run], &mut id)? {
            self.heap.push(Head {
                hash: fnv1a64(&id),
                id,
                row,
                run,
            });
        }
        Ok(())
    }

    fn next_row(&mut self) -> io::Result<Option<SortedRow>> {
        let Some(head) = self.heap.pop() else {
            return Ok(None);
        };
        let vehicle = match &self.last {
            Some(last) if last.as_bytes() == head.id.as_slice() => last.clone(),
            _ => {
                let v: Arc<str> = Arc::from(id_str(&head.id)?);
                self.last = Some(v.clone());
                v
            }
        };
        let row = SortedRow {
            vehicle,
            origin: head.row.origin,
            sample: head.row.sample,
        };
        self.refill(head.run, head.id)?;
        Ok(Some(row))
    }
}

impl Iterator for Merge {
    type Item = io::Result<SortedRow>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = self.next_row().transpose();
        if matches!(r, Some(Err(_))) {
            self.failed = true;
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_us: i64, k: u64) -> Sample {
        Sample {
            t_us,
            steer: k as f64 * 0.01,
            ax: -0.5,
            yaw_rate: k.is_multiple_of(2).then_some(0.1 + k as f64),
            ay: k.is_multiple_of(3).then_some(1.5),
            speed: Some(20.0 + k as f64 * 1e-3),
        }
    }

    #[test]
    fn records_round_trip() {
        let mut buf = Vec::new();
        let rows = [("car-1", 5, 3), ("x".repeat(128).as_str(), -7, 4), ("b", 0, 5)].map(|(id, t, k)| {
            (
                id.to_owned(),
                Origin {
                    file: k as u32,
                    line: k * 1000,
                },
                sample(t, k),
            )
        });
        for (id, o, s) in &rows {
            encode(id, *o, s, &mut buf);
        }
        let mut r = &buf[..];
        let mut id = Vec::new();
        for (want_id, o, s) in &rows {
            let d = decode(&mut r, &mut id).unwrap().unwrap();
            assert_eq!(id_str(&id).unwrap(), want_id);
            assert_eq!((d.origin, d.sample), (*o, *s));
        }
        assert!(decode(&mut r, &mut id).unwrap().is_none());
    }

    /// 2000 rows of 13 vehicles in a deterministic shuffle of (vehicle,
    /// time), each with its own line.
    fn shuffled_rows() -> Vec<(String, Origin, Sample)> {
        let mut k: u64 = 7;
        (0..2000u64)
            .map(|i| {
                k = k
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let vehicle = format!("v{}", (k >> 33) % 13);
                let t = ((k >> 20) % 500) as i64;
                (vehicle, Origin { file: 0, line: i + 2 }, sample(t, i))
            })
            .collect()
    }

    /// Spills `rows` in their order into `bits` buckets and returns the
    /// rows of every bucket in order, sorted with `max_rows`, and how.
    fn spill_and_sort(rows: &[(String, Origin, Sample)], bits: u32, max_rows: usize, dir: &Path) -> Sorted {
        spill_and_sort_holding(rows, bits, max_rows, 0, dir).0
    }

    /// The rows of every bucket in order (vehicle, time, origin), and how
    /// they were sorted.
    type Sorted = (Vec<(String, i64, Origin)>, SortStats);

    /// As [`spill_and_sort`], keeping up to `held` bytes of records in
    /// memory; also the bytes the bucket files held.
    fn spill_and_sort_holding(
        rows: &[(String, Origin, Sample)],
        bits: u32,
        max_rows: usize,
        held: u64,
        dir: &Path,
    ) -> (Sorted, u64) {
        std::fs::create_dir_all(dir).unwrap();
        let buckets = Buckets::create(dir, bits, 100).unwrap().hold_in_memory(held);
        let mut spiller = buckets.spiller();
        for (vehicle, origin, sample) in rows {
            spiller
                .push(vehicle, fnv1a64(vehicle.as_bytes()), *origin, sample)
                .unwrap();
        }
        spiller.flush().unwrap();
        drop(spiller);
        let mut out = Vec::new();
        let mut stats = SortStats::default();
        let mut on_disk = 0;
        for bucket in buckets.finish().unwrap() {
            on_disk += std::fs::metadata(&bucket.path).unwrap().len();
            stats += sort_bucket(&bucket, max_rows, &mut |rows| {
                for r in rows {
                    let r = r?;
                    out.push((r.vehicle.to_string(), r.sample.t_us, r.origin));
                }
                Ok(())
            })
            .unwrap();
            assert_eq!(bucket.held_bytes(), 0, "the sort takes the records in memory");
        }
        std::fs::remove_dir_all(dir).unwrap();
        ((out, stats), on_disk)
    }

    #[test]
    fn records_held_in_memory_within_the_limit_give_the_same_order() {
        let base = std::env::temp_dir().join(format!("sideslip-held-test-{}", std::process::id()));
        let rows = shuffled_rows();
        let (reference, on_disk) = spill_and_sort_holding(&rows, 2, usize::MAX, 0, &base.join("a"));
        assert!(on_disk > 0);
        // All of it in memory; a part; with the external sort too.
        let (all, none_on_disk) = spill_and_sort_holding(&rows, 2, usize::MAX, u64::MAX, &base.join("b"));
        assert_eq!(all.0, reference.0);
        assert_eq!(none_on_disk, 0);
        let limit = on_disk / 3;
        let (part, rest_on_disk) = spill_and_sort_holding(&rows, 2, usize::MAX, limit, &base.join("c"));
        assert_eq!(part.0, reference.0);
        assert!(
            rest_on_disk > 0 && rest_on_disk < on_disk,
            "{rest_on_disk} of {on_disk}"
        );
        let (merged, _) = spill_and_sort_holding(&rows, 0, 97, limit, &base.join("d"));
        assert!(merged.1.runs >= 20);
        assert_eq!(merged.0, reference.0);
    }

    #[test]
    fn the_records_held_stay_within_the_limit() {
        let dir = std::env::temp_dir().join(format!("sideslip-held-limit-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let rows = shuffled_rows();
        let limit = 5_000;
        let buckets = Buckets::create(&dir, 3, 100).unwrap().hold_in_memory(limit);
        let mut spiller = buckets.spiller();
        for (vehicle, origin, sample) in &rows {
            spiller
                .push(vehicle, fnv1a64(vehicle.as_bytes()), *origin, sample)
                .unwrap();
        }
        spiller.flush().unwrap();
        drop(spiller);
        let spilled = buckets.finish().unwrap();
        let held: u64 = spilled.iter().map(SpilledBucket::held_bytes).sum();
        assert!(held > limit / 2 && held <= limit, "{held} bytes held");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn external_sort_equals_in_memory_sort_for_any_bucket_count() {
        let base = std::env::temp_dir().join(format!("sideslip-spill-test-{}", std::process::id()));
        let rows = shuffled_rows();
        let (reference, stats) = spill_and_sort(&rows, 0, usize::MAX, &base.join("a"));
        assert_eq!(stats.runs, 0);
        assert_eq!(reference.len(), 2000);
        let mut expected = reference.clone();
        expected.sort_by(|a, b| vehicle_order(&a.0, &b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
        assert_eq!(reference, expected);
        let (external, stats) = spill_and_sort(&rows, 0, 97, &base.join("b"));
        assert!(stats.runs >= 20, "{stats:?}");
        assert_eq!(external, reference);
        let (bucketed, _) = spill_and_sort(&rows, 3, 50, &base.join("c"));
        assert_eq!(bucketed, reference);
    }

    #[test]
    fn rows_already_in_time_order_skip_the_sort_and_give_the_same_output() {
        let base = std::env::temp_dir().join(format!("sideslip-presorted-test-{}", std::process::id()));
        let shuffled = shuffled_rows();
        // The same rows as a log in time order (vehicles interleaved).
        let mut in_time_order = shuffled.clone();
        in_time_order.sort_by_key(|(_, origin, s)| (s.t_us, *origin));
        for (bits, max_rows) in [(0, usize::MAX), (2, usize::MAX), (0, 97)] {
            let (sorted, sorting) = spill_and_sort(&shuffled, bits, max_rows, &base.join("s"));
            let (skipped, skipping) = spill_and_sort(&in_time_order, bits, max_rows, &base.join("t"));
            assert_eq!(skipped, sorted, "bits {bits}, max_rows {max_rows}");
            assert_eq!(skipping.sorted, 0, "{skipping:?}");
            assert!(sorting.sorted > 0, "{sorting:?}");
            if max_rows == usize::MAX {
                // In memory, each vehicle is checked once.
                assert_eq!((skipping.in_order, sorting.in_order + sorting.sorted), (13, 13));
            }
        }
    }

    #[test]
    fn the_counting_order_equals_a_full_sort() {
        let rows: Vec<MemoryRow> = shuffled_rows()
            .into_iter()
            .map(|(v, o, s)| MemoryRow {
                vehicle: v[1..].parse().unwrap(),
                file: o.file,
                line: o.line,
                sample: s,
            })
            .collect();
        // Any ranking of the 13 vehicles.
        let rank: Vec<u32> = (0..13).map(|v| (v * 5) % 13).collect();
        let (order, stats) = order_rows(&rows, &rank);
        let mut expected: Vec<u32> = (0..rows.len() as u32).collect();
        expected.sort_by_key(|&i| {
            let r = &rows[i as usize];
            (rank[r.vehicle as usize], r.sample.t_us, r.file, r.line)
        });
        assert_eq!(order, expected);
        assert_eq!(stats.sorted, 13);
        let (again, stats) = order_rows(
            &order.iter().map(|&i| rows[i as usize]).collect::<Vec<_>>(),
            &rank,
        );
        assert_eq!(again, (0..rows.len() as u32).collect::<Vec<_>>());
        assert_eq!((stats.in_order, stats.sorted), (13, 0));
    }
}
