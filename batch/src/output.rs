//! The estimate log a batch run writes (SPEC §7, CSV or Parquet).
//!
//! Each bucket's estimates go to a part file while the buckets are
//! estimated in parallel: CSV text for a CSV output (formatted on the
//! workers), compact binary records for a Parquet output. The parts are
//! then joined in bucket order into one file, written under a temporary
//! name beside the output and renamed into place when complete.

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use sideslip_estimator::Estimate;
use sideslip_proto::csvlog::EstimateLogWriter;
#[cfg(feature = "parquet")]
use sideslip_proto::parquetlog::{ColumnEncoder, EstimateColumns, EstimateRowGroups, ROW_GROUP_ROWS};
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

/// Why a build without the `parquet` feature refuses a Parquet log.
pub const NO_PARQUET: &str = "this build of sideslip has no Parquet support; \
    rebuild with `cargo build --release -p sideslip --features parquet`, or use CSV";

/// One bucket's estimates on their way to the output.
pub enum PartWriter {
    /// CSV rows (after a header line, which [`join`] drops).
    Csv {
        /// The part file's CSV writer.
        writer: EstimateLogWriter<BufWriter<File>>,
        /// The id of the vehicle being written, validated once.
        current: Option<(Arc<str>, VehicleId)>,
    },
    /// Binary records for the Parquet writer.
    Binary {
        /// The part file.
        out: BufWriter<File>,
        /// One record, reused.
        record: Vec<u8>,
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
                writer: EstimateLogWriter::new(file)?,
                current: None,
            },
            OutputFormat::Parquet => PartWriter::Binary {
                out: file,
                record: Vec::with_capacity(160),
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
            PartWriter::Binary { out, record } => {
                record.clear();
                encode_estimate(vehicle, e, record);
                out.write_all(record)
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

    /// Flushes and closes the part.
    pub fn finish(self) -> io::Result<()> {
        match self {
            PartWriter::Csv { writer, .. } => writer.into_inner()?.flush(),
            PartWriter::Binary { mut out, .. } => out.flush(),
            #[cfg(feature = "parquet")]
            PartWriter::Batches { .. } => Ok(()),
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
fn decode_estimate(r: &mut impl BufRead, id: &mut Vec<u8>) -> io::Result<Option<Estimate>> {
    use crate::spill::{read_array, record_start};
    fn f64_of(r: &mut impl BufRead) -> io::Result<f64> {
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

/// Joins `parts` (in order) into the estimate log at `path`, removing each
/// part once copied.
pub fn join(parts: &[PathBuf], format: OutputFormat, path: &Path) -> Result<(), String> {
    let fail = |e: &dyn std::fmt::Display| format!("cannot write {}: {e}", path.display());
    let file = File::create(path).map_err(|e| fail(&e))?;
    let mut out = BufWriter::with_capacity(256 * 1024, file);
    match format {
        OutputFormat::Csv => {
            EstimateLogWriter::new(&mut out).map_err(|e| fail(&e))?;
            for part in parts {
                let mut reader =
                    BufReader::with_capacity(256 * 1024, File::open(part).map_err(|e| fail(&e))?);
                let mut header = Vec::new();
                reader.read_until(b'\n', &mut header).map_err(|e| fail(&e))?;
                io::copy(&mut reader, &mut out).map_err(|e| fail(&e))?;
                drop(reader);
                std::fs::remove_file(part).map_err(|e| fail(&e))?;
            }
            out.flush().map_err(|e| fail(&e))?;
            out.get_ref().sync_all().map_err(|e| fail(&e))?;
        }
        #[cfg(not(feature = "parquet"))]
        OutputFormat::Parquet => return Err(fail(&NO_PARQUET)),
        #[cfg(feature = "parquet")]
        OutputFormat::Parquet => {
            let out = join_parquet(parts, out).map_err(|e| fail(&e))?;
            let file = out.into_inner().map_err(|e| fail(&e.error()))?;
            file.sync_all().map_err(|e| fail(&e))?;
        }
    }
    Ok(())
}

/// Joins the binary `parts` into a Parquet estimate log on `out`, removing
/// each part once read. The records are read into row groups of
/// [`ROW_GROUP_ROWS`] rows on this thread, a wave of one row group per
/// worker at a time; while the next wave is read, the columns of the wave
/// before are encoded in parallel (on the current rayon pool). The bytes
/// are those of one
/// [`EstimateParquetWriter`](sideslip_proto::parquetlog::EstimateParquetWriter)
/// fed the same rows.
#[cfg(feature = "parquet")]
fn join_parquet<W: Write + Send>(parts: &[PathBuf], out: W) -> Result<W, String> {
    use rayon::prelude::*;
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let mut writer = EstimateRowGroups::new(out).map_err(|e| text(&e))?;
    let wave = rayon::current_num_threads().max(1);
    let mut source = PartRows::new(parts);
    let mut groups = source.read_wave(wave)?;
    while !groups.is_empty() {
        let encoders = groups
            .iter_mut()
            .map(|rows| writer.encoders(rows))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| text(&e))?;
        let (encoded, next) = rayon::join(
            || {
                encoders
                    .into_par_iter()
                    .map(|group| {
                        group
                            .into_par_iter()
                            .map(ColumnEncoder::encode)
                            .collect::<Result<Vec<_>, _>>()
                    })
                    .collect::<Result<Vec<_>, _>>()
            },
            || source.read_wave(wave),
        );
        for group in encoded.map_err(|e| text(&e))? {
            writer.append(group).map_err(|e| text(&e))?;
        }
        groups = next?;
    }
    writer.finish().map_err(|e| text(&e))
}

/// The records of the binary parts, in order, read into row groups; each
/// part is removed once read.
#[cfg(feature = "parquet")]
struct PartRows<'a> {
    parts: std::slice::Iter<'a, PathBuf>,
    reader: Option<(BufReader<File>, &'a PathBuf)>,
    id: Vec<u8>,
}

#[cfg(feature = "parquet")]
impl<'a> PartRows<'a> {
    fn new(parts: &'a [PathBuf]) -> Self {
        PartRows {
            parts: parts.iter(),
            reader: None,
            id: Vec::with_capacity(128),
        }
    }

    /// Up to `groups` row groups: full ones of [`ROW_GROUP_ROWS`] rows but
    /// for the file's last; none at the end.
    fn read_wave(&mut self, groups: usize) -> Result<Vec<EstimateColumns>, String> {
        let mut wave = Vec::with_capacity(groups);
        while wave.len() < groups {
            let mut rows = EstimateColumns::default();
            self.fill(&mut rows)?;
            if rows.is_empty() {
                break;
            }
            wave.push(rows);
        }
        Ok(wave)
    }

    /// Reads records into `rows` until it holds [`ROW_GROUP_ROWS`] or the
    /// parts end.
    fn fill(&mut self, rows: &mut EstimateColumns) -> Result<(), String> {
        let text = |e: &dyn std::fmt::Display| e.to_string();
        while rows.len() < ROW_GROUP_ROWS {
            let Some((reader, path)) = self.reader.as_mut() else {
                let Some(path) = self.parts.next() else {
                    return Ok(());
                };
                let file = File::open(path).map_err(|e| text(&e))?;
                self.reader = Some((BufReader::with_capacity(256 * 1024, file), path));
                continue;
            };
            match decode_estimate(reader, &mut self.id).map_err(|e| text(&e))? {
                Some(e) => {
                    let vehicle = std::str::from_utf8(&self.id).map_err(|e| text(&e))?;
                    rows.push(vehicle, &wire_estimate(&e)).map_err(|e| text(&e))?;
                }
                None => {
                    let path = *path;
                    self.reader = None;
                    std::fs::remove_file(path).map_err(|e| text(&e))?;
                }
            }
        }
        Ok(())
    }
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

    /// The join's pipeline (waves of row groups read while the wave before
    /// is encoded) writes the bytes of the one-thread writer, over parts
    /// whose boundaries fall inside row groups, for several pool sizes.
    #[cfg(feature = "parquet")]
    #[test]
    fn the_parquet_join_gives_the_one_thread_writer_s_bytes() {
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
        for k in 0..rows {
            reference
                .write_str(&vehicle(k), &wire_estimate(&estimate(k)))
                .unwrap();
        }
        let reference = reference.finish().unwrap();
        for threads in [1, 2, 3] {
            // Parts of uneven sizes, one of them empty.
            let bounds = [0, 5, 5, 70_000, 140_001, rows];
            let parts: Vec<PathBuf> = bounds
                .windows(2)
                .enumerate()
                .map(|(i, w)| {
                    let path = dir.join(format!("part-{threads}-{i}"));
                    let mut part = PartWriter::create(&path, OutputFormat::Parquet).unwrap();
                    for k in w[0]..w[1] {
                        part.write(&Arc::from(vehicle(k)), &estimate(k)).unwrap();
                    }
                    part.finish().unwrap();
                    path
                })
                .collect();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let joined = pool.install(|| join_parquet(&parts, Vec::new())).unwrap();
            assert!(joined == reference, "{threads} threads");
            assert!(parts.iter().all(|p| !p.exists()), "parts removed");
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
