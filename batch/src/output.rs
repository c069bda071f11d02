//! The estimate log a batch run writes (SPEC §7, CSV or Parquet).
//!
//! Each bucket's estimates go to a part file while the buckets are
//! estimated in parallel: CSV text for a CSV output (formatted on the
//! workers), compact binary records for a Parquet output. The parts are
//! then joined in bucket order into one file, written under a temporary
//! name beside the output and renamed into place when complete.

use std::fs::File;
#[cfg(any(feature = "parquet", test))]
use std::io::Read;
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
        }
    }

    /// Flushes and closes the part.
    pub fn finish(self) -> io::Result<()> {
        match self {
            PartWriter::Csv { writer, .. } => writer.into_inner()?.flush(),
            PartWriter::Binary { mut out, .. } => out.flush(),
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
fn decode_estimate(r: &mut impl Read, id: &mut Vec<u8>) -> io::Result<Option<Estimate>> {
    fn f64_of(r: &mut impl Read) -> io::Result<f64> {
        let mut b = [0; 8];
        r.read_exact(&mut b)?;
        Ok(f64::from_le_bytes(b))
    }
    let mut len = [0u8; 1];
    if r.read(&mut len)? == 0 {
        return Ok(None);
    }
    id.resize(usize::from(len[0]), 0);
    r.read_exact(id)?;
    let mut t = [0; 8];
    r.read_exact(&mut t)?;
    let mut values = [0.0; 9];
    for v in &mut values {
        *v = f64_of(r)?;
    }
    let mut has_nis = [0; 1];
    r.read_exact(&mut has_nis)?;
    let nis = f64_of(r)?;
    let mut iterations = [0; 1];
    r.read_exact(&mut iterations)?;
    let mut flags = [0; 4];
    r.read_exact(&mut flags)?;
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
/// each part once read: the records are read into row groups of
/// [`ROW_GROUP_ROWS`] rows on this thread, and the columns of up to one row
/// group per worker are encoded in parallel (on the current rayon pool)
/// while nothing else is read; the bytes are those of one
/// [`EstimateParquetWriter`](sideslip_proto::parquetlog::EstimateParquetWriter)
/// fed the same rows.
#[cfg(feature = "parquet")]
fn join_parquet<W: Write + Send>(parts: &[PathBuf], out: W) -> Result<W, String> {
    use rayon::prelude::*;
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let mut writer = EstimateRowGroups::new(out).map_err(|e| text(&e))?;
    let wave = rayon::current_num_threads().max(1);
    let mut rows = EstimateColumns::default();
    let mut pending: Vec<ColumnEncoder> = Vec::new();
    let mut groups = 0;
    let encode = |pending: &mut Vec<ColumnEncoder>, groups: &mut usize, writer: &mut EstimateRowGroups<W>| {
        let encoded = std::mem::take(pending)
            .into_par_iter()
            .map(ColumnEncoder::encode)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| text(&e))?;
        let width = encoded.len() / (*groups).max(1);
        let mut encoded = encoded.into_iter();
        for _ in 0..*groups {
            writer
                .append(encoded.by_ref().take(width).collect())
                .map_err(|e| text(&e))?;
        }
        *groups = 0;
        Ok::<(), String>(())
    };
    let mut id = Vec::with_capacity(128);
    for part in parts {
        let mut reader = BufReader::with_capacity(256 * 1024, File::open(part).map_err(|e| text(&e))?);
        while let Some(e) = decode_estimate(&mut reader, &mut id).map_err(|e| text(&e))? {
            let vehicle = std::str::from_utf8(&id).map_err(|e| text(&e))?;
            rows.push(vehicle, &wire_estimate(&e)).map_err(|e| text(&e))?;
            if rows.len() == ROW_GROUP_ROWS {
                pending.extend(writer.encoders(&mut rows).map_err(|e| text(&e))?);
                groups += 1;
                if groups == wave {
                    encode(&mut pending, &mut groups, &mut writer)?;
                }
            }
        }
        drop(reader);
        std::fs::remove_file(part).map_err(|e| text(&e))?;
    }
    if !rows.is_empty() {
        pending.extend(writer.encoders(&mut rows).map_err(|e| text(&e))?);
        groups += 1;
    }
    encode(&mut pending, &mut groups, &mut writer)?;
    writer.finish().map_err(|e| text(&e))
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
