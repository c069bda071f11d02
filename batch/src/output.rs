//! The estimate log a batch run writes (SPEC §7, CSV or Parquet): each
//! bucket's part of it.
//!
//! Each bucket's estimates are collected while the buckets are estimated
//! in parallel: CSV text for a CSV output (formatted on the workers), the
//! estimates themselves for a Parquet output, in memory when the bucket was
//! sorted in memory, else in a part file (CSV text, or compact binary
//! records). [`crate::join`] joins them in bucket order into one file,
//! written under a temporary name beside the output and renamed into place
//! when complete.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use sideslip_estimator::Estimate;
use sideslip_proto::csvlog::EstimateLogWriter;
#[cfg(feature = "parquet")]
use sideslip_proto::parquetlog::{EstimateColumns, ROW_GROUP_ROWS};
use sideslip_proto::VehicleId;

use sideslip_convert::wire_estimate;

/// The format of the estimate log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputFormat {
    /// CSV (SPEC §7).
    Csv,
    /// Parquet with the same columns (`sideslip_proto::parquetlog`).
    Parquet,
}

impl OutputFormat {
    /// The format `name` asks for (`csv` or `parquet`), or that the output
    /// file's extension implies (`.parquet`: Parquet, anything else CSV).
    /// Parquet fails in a build without the `parquet` feature.
    pub fn choose(name: Option<&str>, output: &Path) -> Result<OutputFormat, String> {
        let format = match name {
            Some("csv") => OutputFormat::Csv,
            Some("parquet") => OutputFormat::Parquet,
            Some(other) => return Err(format!("--format {other}: use csv or parquet")),
            None if output.extension().is_some_and(|e| e == "parquet") => OutputFormat::Parquet,
            None => OutputFormat::Csv,
        };
        if format == OutputFormat::Parquet && !cfg!(feature = "parquet") {
            return Err(format!("{}: {NO_PARQUET}", output.display()));
        }
        Ok(format)
    }
}

/// Bytes of memory one estimate takes in a part held in memory
/// ([`PartWriter::memory`]), to size the buckets: the estimate itself for a
/// Parquet output, its CSV text (up to 14 shortest round-trip floats and
/// the id; about 200 bytes) for a CSV output.
pub fn memory_bytes_per_row(format: OutputFormat) -> usize {
    match format {
        OutputFormat::Csv => 256,
        OutputFormat::Parquet => std::mem::size_of::<Estimate>(),
    }
}

/// Why a build without the `parquet` feature refuses a Parquet log.
pub const NO_PARQUET: &str = "this build of sideslip has no Parquet support; \
    rebuild with `cargo build --release -p sideslip --features parquet`, or use CSV";

/// Where a CSV part goes: a part file, or memory.
pub enum PartText {
    /// A part file.
    File(BufWriter<File>, PathBuf),
    /// Memory.
    Memory(Vec<u8>),
}

impl Write for PartText {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            PartText::File(out, _) => out.write(buf),
            PartText::Memory(text) => text.write(buf),
        }
    }

    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        match self {
            PartText::File(out, _) => out.write_all(buf),
            PartText::Memory(text) => {
                text.extend_from_slice(buf);
                Ok(())
            }
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match self {
            PartText::File(out, _) => out.flush(),
            PartText::Memory(_) => Ok(()),
        }
    }
}

/// One bucket's estimates on their way to the output.
pub enum PartWriter {
    /// CSV rows (after a header line, which the join drops), in a part
    /// file or in memory.
    Csv {
        /// The part's CSV writer.
        writer: EstimateLogWriter<PartText>,
        /// The id of the vehicle being written, validated once.
        current: Option<(Arc<str>, VehicleId)>,
    },
    /// Binary records for the Parquet writer.
    Binary {
        /// The part file.
        out: BufWriter<File>,
        /// Its path.
        path: PathBuf,
        /// One record, reused.
        record: Vec<u8>,
    },
    /// The estimates of a Parquet output, in memory.
    Estimates {
        /// The bucket's vehicles in order, with their number of estimates.
        vehicles: Vec<(Arc<str>, usize)>,
        /// The estimates, vehicle after vehicle.
        estimates: Vec<Estimate>,
    },
    /// Arrow record batches in memory ([`crate::arrow`]).
    #[cfg(feature = "parquet")]
    Batches {
        /// The rows of the batch being filled.
        columns: Box<EstimateColumns>,
        /// The full batches, of [`ROW_GROUP_ROWS`] rows each.
        batches: Vec<arrow_array::RecordBatch>,
    },
}

impl PartWriter {
    /// Creates the part file at `path`.
    pub fn create(path: &Path, format: OutputFormat) -> io::Result<PartWriter> {
        let file = BufWriter::with_capacity(64 * 1024, File::create(path)?);
        Ok(match format {
            OutputFormat::Csv => PartWriter::Csv {
                writer: EstimateLogWriter::new(PartText::File(file, path.to_owned()))?,
                current: None,
            },
            OutputFormat::Parquet => PartWriter::Binary {
                out: file,
                path: path.to_owned(),
                record: Vec::with_capacity(160),
            },
        })
    }

    /// A part held in memory until it is joined ([`crate::join`]): CSV
    /// text, or the estimates themselves for a Parquet output, with room
    /// for `rows` of them (a bucket gives at most one estimate a row).
    pub fn memory(format: OutputFormat, rows: usize) -> io::Result<PartWriter> {
        Ok(match format {
            OutputFormat::Csv => PartWriter::Csv {
                writer: EstimateLogWriter::new(PartText::Memory(Vec::new()))?,
                current: None,
            },
            OutputFormat::Parquet => PartWriter::Estimates {
                vehicles: Vec::new(),
                estimates: Vec::with_capacity(rows),
            },
        })
    }

    /// Writes one estimate of `vehicle`.
    pub fn write(&mut self, vehicle: &Arc<str>, e: &Estimate) -> io::Result<()> {
        match self {
            PartWriter::Csv { writer, current } => {
                let fresh = !current.as_ref().is_some_and(|(v, _)| Arc::ptr_eq(v, vehicle));
                if fresh {
                    let id = VehicleId::new(vehicle.to_string())
                        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
                    *current = Some((vehicle.clone(), id));
                }
                let Some((_, id)) = current.as_ref() else {
                    return Err(io::Error::other("no current vehicle"));
                };
                writer.write(id, &wire_estimate(e))
            }
            PartWriter::Binary { out, record, .. } => {
                record.clear();
                encode_estimate(vehicle, e, record);
                out.write_all(record)
            }
            PartWriter::Estimates { vehicles, estimates } => {
                match vehicles.last_mut() {
                    Some((v, count)) if Arc::ptr_eq(v, vehicle) => *count += 1,
                    _ => vehicles.push((vehicle.clone(), 1)),
                }
                estimates.push(*e);
                Ok(())
            }
            #[cfg(feature = "parquet")]
            PartWriter::Batches { columns, batches } => {
                columns
                    .push(vehicle, &wire_estimate(e))
                    .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e.to_string()))?;
                if columns.len() >= ROW_GROUP_ROWS {
                    batches.push(
                        columns
                            .finish_batch()
                            .map_err(|e| io::Error::other(e.to_string()))?,
                    );
                }
                Ok(())
            }
        }
    }

    /// A part whose estimates stay in memory as record batches.
    #[cfg(feature = "parquet")]
    pub fn batches() -> PartWriter {
        PartWriter::Batches {
            columns: Box::default(),
            batches: Vec::new(),
        }
    }

    /// The record batches of a part in memory (none for a part file).
    #[cfg(feature = "parquet")]
    pub fn into_batches(self) -> io::Result<Vec<arrow_array::RecordBatch>> {
        match self {
            PartWriter::Batches {
                mut columns,
                mut batches,
            } => {
                if !columns.is_empty() {
                    batches.push(
                        columns
                            .finish_batch()
                            .map_err(|e| io::Error::other(e.to_string()))?,
                    );
                }
                Ok(batches)
            }
            _ => Ok(Vec::new()),
        }
    }

    /// Flushes and closes the part; what it holds for the join.
    pub fn finish(self) -> io::Result<BucketOutput> {
        match self {
            PartWriter::Csv { writer, .. } => match writer.into_inner()? {
                PartText::File(mut out, path) => {
                    out.flush()?;
                    Ok(BucketOutput::Part(path))
                }
                PartText::Memory(text) => Ok(BucketOutput::Csv {
                    body: text.iter().position(|&b| b == b'\n').map_or(0, |i| i + 1),
                    text,
                }),
            },
            PartWriter::Binary { mut out, path, .. } => {
                out.flush()?;
                Ok(BucketOutput::Part(path))
            }
            PartWriter::Estimates { vehicles, estimates } => {
                Ok(BucketOutput::Estimates { vehicles, estimates })
            }
            #[cfg(feature = "parquet")]
            PartWriter::Batches { .. } => Ok(BucketOutput::Empty),
        }
    }
}

/// One bucket's estimates, finished, for the join ([`crate::join`]).
pub enum BucketOutput {
    /// The bucket had no rows.
    Empty,
    /// A part file ([`PartWriter::create`]).
    Part(PathBuf),
    /// CSV text in memory: a header line, then the rows from `body` on.
    Csv {
        /// The text.
        text: Vec<u8>,
        /// Where the rows start.
        body: usize,
    },
    /// The estimates of a Parquet output in memory.
    Estimates {
        /// The vehicles in order, with their number of estimates.
        vehicles: Vec<(Arc<str>, usize)>,
        /// The estimates, vehicle after vehicle.
        estimates: Vec<Estimate>,
    },
}

impl BucketOutput {
    /// Bytes it holds in memory (about).
    pub fn memory_bytes(&self) -> u64 {
        match self {
            BucketOutput::Empty | BucketOutput::Part(_) => 0,
            BucketOutput::Csv { text, .. } => text.capacity() as u64,
            BucketOutput::Estimates { vehicles, estimates } => {
                (estimates.capacity() * std::mem::size_of::<Estimate>()
                    + vehicles.capacity() * std::mem::size_of::<(Arc<str>, usize)>()) as u64
            }
        }
    }

    /// The same output in the part file at `path` (an output held in
    /// memory is written there; a part file or nothing stays as it is).
    pub fn into_part(self, path: &Path) -> io::Result<BucketOutput> {
        match self {
            BucketOutput::Empty | BucketOutput::Part(_) => Ok(self),
            BucketOutput::Csv { text, .. } => {
                std::fs::write(path, text)?;
                Ok(BucketOutput::Part(path.to_owned()))
            }
            BucketOutput::Estimates { vehicles, estimates } => {
                let mut out = BufWriter::with_capacity(64 * 1024, File::create(path)?);
                let mut record = Vec::with_capacity(160);
                let mut rows = estimates.iter();
                for (vehicle, count) in &vehicles {
                    for e in rows.by_ref().take(*count) {
                        record.clear();
                        encode_estimate(vehicle, e, &mut record);
                        out.write_all(&record)?;
                    }
                }
                out.flush()?;
                Ok(BucketOutput::Part(path.to_owned()))
            }
        }
    }
}

fn encode_estimate(vehicle: &str, e: &Estimate, out: &mut Vec<u8>) {
    out.push(vehicle.len() as u8);
    out.extend_from_slice(vehicle.as_bytes());
    out.extend_from_slice(&e.t_us.to_le_bytes());
    for v in [e.yaw_rate, e.beta, e.speed].iter().chain(&e.covariance) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.push(u8::from(e.nis.is_some()));
    out.extend_from_slice(&e.nis.unwrap_or(0.0).to_le_bytes());
    out.push(e.iterations);
    out.extend_from_slice(&e.flags.to_le_bytes());
}

/// Reads back one record of [`encode_estimate`] into `id` and the
/// estimate; `None` at the end of the part.
#[cfg(any(feature = "parquet", test))]
pub(crate) fn decode_estimate(r: &mut impl io::BufRead, id: &mut Vec<u8>) -> io::Result<Option<Estimate>> {
    use crate::spill::{read_array, record_start};
    fn f64_of(r: &mut impl io::BufRead) -> io::Result<f64> {
        Ok(f64::from_le_bytes(read_array(r)?))
    }
    let Some(len) = record_start(r)? else {
        return Ok(None);
    };
    id.resize(usize::from(len), 0);
    r.read_exact(id)?;
    let t = read_array::<8>(r)?;
    let mut values = [0.0; 9];
    for v in &mut values {
        *v = f64_of(r)?;
    }
    let has_nis = read_array::<1>(r)?;
    let nis = f64_of(r)?;
    let iterations = read_array::<1>(r)?;
    let flags = read_array::<4>(r)?;
    let [yaw_rate, beta, speed, c @ ..] = values;
    Ok(Some(Estimate {
        t_us: i64::from_le_bytes(t),
        yaw_rate,
        beta,
        speed,
        covariance: c,
        nis: (has_nis[0] != 0).then_some(nis),
        iterations: iterations[0],
        flags: u32::from_le_bytes(flags),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_estimates_round_trip() {
        let e = Estimate {
            t_us: -250,
            yaw_rate: 0.125,
            beta: -1e-7,
            speed: 22.5,
            covariance: [1e-4, -2e-6, 3e-6, 4e-7, -5e-8, 1e-2],
            nis: Some(7.25),
            iterations: 3,
            flags: 672,
        };
        let mut buf = Vec::new();
        encode_estimate("car-42", &e, &mut buf);
        encode_estimate("b", &Estimate { nis: None, ..e }, &mut buf);
        let mut r = &buf[..];
        let mut id = Vec::new();
        assert_eq!(decode_estimate(&mut r, &mut id).unwrap(), Some(e));
        assert_eq!(id, b"car-42");
        assert_eq!(
            decode_estimate(&mut r, &mut id).unwrap(),
            Some(Estimate { nis: None, ..e })
        );
        assert_eq!(decode_estimate(&mut r, &mut id).unwrap(), None);
    }

    /// The ordered join writes the bytes of the one-thread writer over
    /// parts whose boundaries fall inside row groups, handed over in any
    /// order, some in memory and some (no room to wait) as part files, for
    /// several pool sizes; and a CSV log is the parts' rows in order.
    #[cfg(feature = "parquet")]
    #[test]
    fn the_ordered_join_gives_the_one_thread_writer_s_bytes_in_any_order() {
        use crate::join::OrderedJoin;
        use sideslip_proto::parquetlog::EstimateParquetWriter;
        let dir = std::env::temp_dir().join(format!("sideslip-join-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let rows = 4 * ROW_GROUP_ROWS + 123;
        let estimate = |k: usize| Estimate {
            t_us: k as i64 * 10_000,
            yaw_rate: (k as f64 * 0.01).sin(),
            beta: -1e-3 * (k % 17) as f64,
            speed: 20.0 + (k % 5) as f64,
            covariance: [1e-4, -2e-6, 3e-6, 4e-7, -5e-8, 1e-2 + k as f64 * 1e-9],
            nis: (!k.is_multiple_of(3)).then_some(k as f64 * 1e-3),
            iterations: (k % 4) as u8,
            flags: (k % 7) as u32,
        };
        let vehicle = |k: usize| format!("car-{}", k / 1000);
        let mut reference = EstimateParquetWriter::new(Vec::new()).unwrap();
        let mut csv_reference = EstimateLogWriter::new(Vec::new()).unwrap();
        for k in 0..rows {
            let id = VehicleId::new(vehicle(k)).unwrap();
            reference.write(&id, &wire_estimate(&estimate(k))).unwrap();
            csv_reference.write(&id, &wire_estimate(&estimate(k))).unwrap();
        }
        let reference = reference.finish().unwrap();
        let csv_reference = csv_reference.into_inner().unwrap();
        // Parts of uneven sizes, one of them empty, handed over in this order.
        let bounds = [0, 5, 5, 70_000, 140_001, 200_000, rows];
        let order = [3, 0, 5, 1, 4, 2];
        for (format, threads, waiting_limit) in [
            (OutputFormat::Parquet, 1, u64::MAX),
            (OutputFormat::Parquet, 2, 0),
            (OutputFormat::Parquet, 3, 8 << 20),
            (OutputFormat::Csv, 2, 0),
            (OutputFormat::Csv, 2, u64::MAX),
        ] {
            let label = format!("{format:?}, {threads} threads, waiting limit {waiting_limit}");
            let path = dir.join("joined");
            let join = OrderedJoin::create(&path, format, waiting_limit).unwrap();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut parts = Vec::new();
            pool.install(|| {
                for &place in &order {
                    let (a, b) = (bounds[place], bounds[place + 1]);
                    let mut part = PartWriter::memory(format, b - a).unwrap();
                    let mut current: Option<Arc<str>> = None;
                    for k in a..b {
                        let id = vehicle(k);
                        let v = match &current {
                            Some(v) if **v == *id => v.clone(),
                            _ => current.insert(Arc::from(id)).clone(),
                        };
                        part.write(&v, &estimate(k)).unwrap();
                    }
                    let output = part.finish().unwrap();
                    if let Some(back) = join.deliver(place, output).unwrap() {
                        let file = dir.join(format!("part-{place}"));
                        let part = back.into_part(&file).unwrap();
                        parts.push(file);
                        assert!(join.deliver(place, part).unwrap().is_none(), "{label}");
                    }
                }
            });
            join.finish(order.len()).unwrap();
            let joined = std::fs::read(&path).unwrap();
            match format {
                OutputFormat::Parquet => assert!(joined == reference, "{label}"),
                OutputFormat::Csv => assert!(joined == csv_reference, "{label}"),
            }
            if waiting_limit == 0 {
                assert!(parts.len() >= 3, "{label}: {} part files", parts.len());
            }
            assert!(parts.iter().all(|p| !p.exists()), "{label}: parts removed");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn format_follows_the_flag_then_the_extension() {
        let choose = |n, p: &str| OutputFormat::choose(n, Path::new(p));
        let parquet = if cfg!(feature = "parquet") {
            Ok(OutputFormat::Parquet)
        } else {
            Err(format!("x.parquet: {NO_PARQUET}"))
        };
        assert_eq!(choose(None, "x.parquet"), parquet);
        assert_eq!(choose(Some("parquet"), "x.parquet"), parquet);
        assert_eq!(choose(None, "x.csv"), Ok(OutputFormat::Csv));
        assert_eq!(choose(Some("csv"), "x.parquet"), Ok(OutputFormat::Csv));
        assert!(choose(Some("json"), "x").is_err());
    }
}
