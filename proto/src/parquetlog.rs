//! The logs of SPEC §7 as Parquet files (feature `parquet`): the same
//! columns, under the same names, as the CSV logs of [`crate::csvlog`].
//!
//! | column | Arrow type | null |
//! |---|---|---|
//! | `vehicle_id` | `Utf8` | never |
//! | `t` | `Decimal128(18, 6)`: seconds as an exact decimal, i.e. integer microseconds | never |
//! | `steer`, `ax` | `Float64` | never |
//! | `yaw_rate`, `ay`, `speed` | `Float64` | absent channel |
//! | `true_yaw_rate`, `true_beta`, `true_speed` (optional) | `Float64` | absent |
//!
//! and for estimate logs `vehicle_id`, `t` as above, `yaw_rate` … `p33`
//! `Float64`, `nis` `Float64` (null: no update), `iterations` `UInt8`,
//! `flags` `UInt32`.
//!
//! Readers are as forgiving as the CSV readers: columns are found by name,
//! in any order, unknown columns are not even read, strings may be `Utf8`,
//! `LargeUtf8` or `Utf8View`, floats `Float64` or `Float32`. A non-finite
//! measurement is read as absent. A bad row yields a [`CsvError`] whose
//! `line` is the 1-based row number and does not stop the file. Readers
//! decode one batch of rows at a time and writers buffer one row group, so
//! memory does not grow with the file. [`SampleParquetFile`] reads a sample
//! log's row groups apart, on as many threads as wanted. Writers keep a
//! dictionary only for the ids and the estimate log's small integers: the
//! floats and times are written plain (a dictionary of nearly distinct
//! values costs time and saves nothing).
//!
//! The `t` column of a file read may be any of the types data tools write
//! (SPEC §7.4), each converted once to integer microseconds:
//!
//! | `t` type | meaning | conversion |
//! |---|---|---|
//! | `Decimal32/64/128(p, s)` | seconds, any scale | exact, to the nearest µs, ties away from zero |
//! | `Timestamp(s \| ms \| µs \| ns, tz)` | time since the epoch; the timezone is ignored (Arrow stores UTC) | exact; ns to the nearest µs, ties away from zero |
//! | `Int64` | microseconds | as is |
//! | `Float64` | seconds | `t × 10⁶` in double precision, then to the nearest integer, ties to even |
//!
//! A time that is not finite (a float NaN or ±∞) or does not fit an `i64`
//! of microseconds is a row error ([`CsvErrorKind::BadTimeValue`]) naming
//! the value, the row group and the row within it.
//!
//! ```
//! use sideslip_proto::csvlog::{SampleRecord, Truth};
//! use sideslip_proto::parquetlog::{SampleParquetReader, SampleParquetWriter};
//! use sideslip_proto::Sample;
//! let rec = SampleRecord {
//!     vehicle_id: "car-1".parse().unwrap(),
//!     sample: Sample { t_us: -250, steer: 0.1, ax: 0.0, yaw_rate: None, ay: Some(1.5), speed: Some(22.5) },
//!     truth: Truth::default(),
//! };
//! let mut writer = SampleParquetWriter::new(Vec::new(), false).unwrap();
//! writer.write(&rec).unwrap();
//! let bytes = writer.finish().unwrap();
//! let mut reader = SampleParquetReader::new(bytes::Bytes::from(bytes)).unwrap();
//! assert_eq!(reader.next().unwrap().unwrap(), rec);
//! assert!(reader.next().is_none());
//! ```

use std::fmt;
use std::io::Write;
use std::sync::Arc;

use arrow_array::builder::StringBuilder;
use arrow_array::cast::AsArray;
use arrow_array::types::{
    Decimal128Type, Decimal32Type, Decimal64Type, Float32Type, Float64Type, Int64Type,
    TimestampMicrosecondType, TimestampMillisecondType, TimestampNanosecondType, TimestampSecondType,
    UInt32Type, UInt8Type,
};
use arrow_array::{
    Array, ArrayRef, Decimal128Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt8Array,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef, TimeUnit};
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::arrow_writer::{
    compute_leaves, ArrowColumnChunk, ArrowColumnWriter, ArrowRowGroupWriterFactory,
};
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::ChunkReader;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::ColumnPath;

use crate::csvlog::{
    CsvError, CsvErrorKind, EstimateRecord, SampleRecord, Truth, ESTIMATE_COLUMNS, SAMPLE_COLUMNS,
    TRUTH_COLUMNS,
};
use crate::keys::VehicleId;
use crate::messages::{Estimate, Sample};

/// Rows per row group the writers produce (and rows per decoded batch of
/// the readers).
pub const ROW_GROUP_ROWS: usize = 64 * 1024;
const READ_BATCH_ROWS: usize = 8 * 1024;
/// Precision and scale of the `t` column: seconds with six decimals, up to
/// ±10¹² s.
const TIME_PRECISION: u8 = 18;
const TIME_SCALE: i8 = 6;

/// Why a Parquet log cannot be read or written as a whole.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParquetLogError {
    /// The Parquet or Arrow library failed (not a Parquet file, corrupt
    /// data, an I/O error).
    Parquet(String),
    /// The schema lacks required columns.
    MissingColumns(Vec<String>),
    /// A column has a type this reader does not take.
    ColumnType {
        /// The column.
        column: String,
        /// Its type in the file.
        found: String,
        /// What it should be.
        expected: &'static str,
    },
    /// A time does not fit the `Decimal128(18, 6)` column (|t| ≥ 10¹² s).
    TimeOutOfRange(i64),
}

impl fmt::Display for ParquetLogError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParquetLogError::Parquet(e) => write!(f, "parquet: {e}"),
            ParquetLogError::MissingColumns(cols) => write!(
                f,
                "schema lacks required column(s) {}; columns are found by name",
                cols.join(", ")
            ),
            ParquetLogError::ColumnType {
                column,
                found,
                expected,
            } => write!(f, "column `{column}` is {found}; it must be {expected}"),
            ParquetLogError::TimeOutOfRange(t) => {
                write!(f, "time {t} µs does not fit the t column (|t| < 10^12 s)")
            }
        }
    }
}

impl std::error::Error for ParquetLogError {}

impl From<parquet::errors::ParquetError> for ParquetLogError {
    fn from(e: parquet::errors::ParquetError) -> Self {
        ParquetLogError::Parquet(e.to_string())
    }
}

impl From<arrow_schema::ArrowError> for ParquetLogError {
    fn from(e: arrow_schema::ArrowError) -> Self {
        ParquetLogError::Parquet(e.to_string())
    }
}

/// The schema of a sample log, with or without the truth columns.
pub fn sample_schema(with_truth: bool) -> SchemaRef {
    let mut fields = vec![
        Field::new("vehicle_id", DataType::Utf8, false),
        Field::new("t", DataType::Decimal128(TIME_PRECISION, TIME_SCALE), false),
        Field::new("steer", DataType::Float64, false),
        Field::new("ax", DataType::Float64, false),
        Field::new("yaw_rate", DataType::Float64, true),
        Field::new("ay", DataType::Float64, true),
        Field::new("speed", DataType::Float64, true),
    ];
    if with_truth {
        fields.extend(TRUTH_COLUMNS.map(|c| Field::new(c, DataType::Float64, true)));
    }
    Arc::new(Schema::new(fields))
}

/// The schema of an estimate log.
pub fn estimate_schema() -> SchemaRef {
    let mut fields = vec![
        Field::new("vehicle_id", DataType::Utf8, false),
        Field::new("t", DataType::Decimal128(TIME_PRECISION, TIME_SCALE), false),
    ];
    fields.extend(
        ESTIMATE_COLUMNS[2..11]
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.push(Field::new("nis", DataType::Float64, true));
    fields.push(Field::new("iterations", DataType::UInt8, false));
    fields.push(Field::new("flags", DataType::UInt32, false));
    Arc::new(Schema::new(fields))
}

// ---------------------------------------------------------------------------
// Reading

/// What a column may hold, checked once per file.
#[derive(Clone, Copy, PartialEq)]
enum Expect {
    Text,
    Time,
    Float,
    U8,
    U32,
}

impl Expect {
    fn accepts(self, t: &DataType) -> bool {
        match self {
            Expect::Text => matches!(t, DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View),
            Expect::Time => matches!(
                t,
                DataType::Decimal32(..)
                    | DataType::Decimal64(..)
                    | DataType::Decimal128(..)
                    | DataType::Timestamp(..)
                    | DataType::Int64
                    | DataType::Float64
            ),
            Expect::Float => matches!(t, DataType::Float64 | DataType::Float32),
            Expect::U8 => matches!(t, DataType::UInt8),
            Expect::U32 => matches!(t, DataType::UInt32),
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Expect::Text => "a string (Utf8)",
            Expect::Time => {
                "seconds as a decimal (e.g. Decimal128(18, 6)), a Timestamp (s, ms, us or ns), \
                 Int64 microseconds or Float64 seconds"
            }
            Expect::Float => "Float64",
            Expect::U8 => "UInt8",
            Expect::U32 => "UInt32",
        }
    }
}

/// A Parquet file decoded batch by batch, with the rows' columns looked up
/// by name.
struct Rows {
    reader: Box<dyn Iterator<Item = Result<RecordBatch, arrow_schema::ArrowError>> + Send>,
    batch: Option<RecordBatch>,
    /// For each wanted column, its index in the decoded batches (`None`:
    /// an optional column the file does not have).
    columns: Vec<Option<usize>>,
    /// Next row in `batch`.
    pos: usize,
    /// Rows consumed before `batch`.
    row_base: u64,
    /// Rows in the file, from its footer.
    total: u64,
    /// The first row (from 0) of each row group after the first.
    group_starts: Vec<u64>,
    failed: bool,
}

/// A Parquet file's footer checked against the wanted columns: what each
/// of its readers (the whole file, or one row group) is built from.
#[derive(Clone)]
struct Plan {
    metadata: ArrowReaderMetadata,
    /// For each wanted column, its index in the decoded batches.
    columns: Vec<Option<usize>>,
    /// The projection of the wanted columns.
    mask: ProjectionMask,
    /// Rows in the file, from its footer.
    total: u64,
    /// The first row (from 0) of each row group after the first.
    group_starts: Vec<u64>,
}

impl Plan {
    fn open<T: ChunkReader>(input: &T, wanted: &[(&str, Expect, bool)]) -> Result<Plan, ParquetLogError> {
        let metadata = ArrowReaderMetadata::load(input, ArrowReaderOptions::new())?;
        let schema = metadata.schema().clone();
        let total = u64::try_from(metadata.metadata().file_metadata().num_rows()).unwrap_or(0);
        let group_starts = metadata
            .metadata()
            .row_groups()
            .iter()
            .scan(0u64, |start, g| {
                *start += u64::try_from(g.num_rows()).unwrap_or(0);
                Some(*start)
            })
            .collect::<Vec<_>>();
        let group_starts = group_starts[..group_starts.len().saturating_sub(1)].to_vec();
        let found = find_columns(&schema, wanted)?;
        // The projected batches hold the selected columns in file order.
        let mut roots: Vec<usize> = found.iter().flatten().copied().collect();
        roots.sort_unstable();
        let columns = found
            .iter()
            .map(|i| roots.iter().position(|r| Some(*r) == *i))
            .collect();
        let mask = ProjectionMask::roots(metadata.parquet_schema(), roots);
        Ok(Plan {
            metadata,
            columns,
            mask,
            total,
            group_starts,
        })
    }

    /// The number of row groups.
    fn row_groups(&self) -> usize {
        self.metadata.metadata().num_row_groups()
    }

    /// The rows of the whole file (`None`), or of one row group, numbered
    /// as in the file.
    fn rows<T: ChunkReader + 'static>(
        &self,
        input: T,
        group: Option<usize>,
    ) -> Result<Rows, ParquetLogError> {
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(input, self.metadata.clone())
            .with_projection(self.mask.clone())
            .with_batch_size(READ_BATCH_ROWS);
        let (builder, row_base) = match group {
            None => (builder, 0),
            Some(g) if g < self.row_groups() => (
                builder.with_row_groups(vec![g]),
                g.checked_sub(1).map_or(0, |before| self.group_starts[before]),
            ),
            Some(g) => {
                return Err(ParquetLogError::Parquet(format!(
                    "row group {g} of a file of {} row groups",
                    self.row_groups()
                )))
            }
        };
        Ok(Rows {
            reader: Box::new(builder.build()?),
            batch: None,
            columns: self.columns.clone(),
            pos: 0,
            row_base,
            total: self.total,
            group_starts: self.group_starts.clone(),
            failed: false,
        })
    }
}

/// For each wanted column, its index in `schema` (`None`: an optional
/// column `schema` lacks), each checked for a type it may have.
fn find_columns(
    schema: &Schema,
    wanted: &[(&str, Expect, bool)],
) -> Result<Vec<Option<usize>>, ParquetLogError> {
    let mut missing = Vec::new();
    let mut found = Vec::with_capacity(wanted.len());
    for (name, expect, required) in wanted {
        match schema.index_of(name) {
            Ok(i) => {
                let data_type = schema.field(i).data_type();
                if !expect.accepts(data_type) {
                    return Err(ParquetLogError::ColumnType {
                        column: (*name).to_owned(),
                        found: data_type.to_string(),
                        expected: expect.describe(),
                    });
                }
                found.push(Some(i));
            }
            Err(_) if *required => missing.push((*name).to_owned()),
            Err(_) => found.push(None),
        }
    }
    if !missing.is_empty() {
        return Err(ParquetLogError::MissingColumns(missing));
    }
    Ok(found)
}

impl Rows {
    fn open<T: ChunkReader + 'static>(
        input: T,
        wanted: &[(&str, Expect, bool)],
    ) -> Result<Rows, ParquetLogError> {
        Plan::open(&input, wanted)?.rows(input, None)
    }

    /// Advances to the next row: `Some(Ok(row number))` (1-based) with the
    /// row readable through [`Rows::cell`], or an error once.
    fn advance(&mut self) -> Option<Result<u64, CsvError>> {
        if self.failed {
            return None;
        }
        loop {
            if let Some(b) = &self.batch {
                if self.pos < b.num_rows() {
                    self.pos += 1;
                    return Some(Ok(self.row_base + self.pos as u64));
                }
                self.row_base += b.num_rows() as u64;
            }
            self.batch = None;
            self.pos = 0;
            match self.reader.next()? {
                Ok(b) => self.batch = Some(b),
                Err(e) => {
                    self.failed = true;
                    return Some(Err(CsvError {
                        line: self.row_base + 1,
                        column: None,
                        kind: CsvErrorKind::Io(e.to_string()),
                    }));
                }
            }
        }
    }

    /// The row group (from 0) of row `row` (from 1), and the row's number
    /// in it (from 1).
    fn locate(&self, row: u64) -> (usize, u64) {
        let index = row.saturating_sub(1);
        let group = self.group_starts.partition_point(|&start| start <= index);
        let start = if group == 0 {
            0
        } else {
            self.group_starts[group - 1]
        };
        (group, index - start + 1)
    }

    /// The current row's cell of wanted column `k`, `None` if the file lacks
    /// the column.
    fn cell(&self, k: usize) -> Option<Cell<'_>> {
        let batch = self.batch.as_ref()?;
        let column = batch.column(self.columns[k]?);
        Some(Cell {
            array: column,
            row: self.pos - 1,
        })
    }
}

/// One cell of a decoded batch.
struct Cell<'a> {
    array: &'a ArrayRef,
    row: usize,
}

impl Cell<'_> {
    fn is_null(&self) -> bool {
        self.array.is_null(self.row)
    }

    fn text(&self) -> Option<&str> {
        if self.is_null() {
            return None;
        }
        let a = self.array;
        a.as_string_opt::<i32>()
            .map(|s| s.value(self.row))
            .or_else(|| a.as_string_opt::<i64>().map(|s| s.value(self.row)))
            .or_else(|| a.as_string_view_opt().map(|s| s.value(self.row)))
    }

    fn float(&self) -> Option<f64> {
        if self.is_null() {
            return None;
        }
        let a = self.array;
        a.as_primitive_opt::<Float64Type>()
            .map(|x| x.value(self.row))
            .or_else(|| {
                a.as_primitive_opt::<Float32Type>()
                    .map(|x| f64::from(x.value(self.row)))
            })
    }

    /// The time: an integer with its decimal scale (decimals, timestamps,
    /// Int64 microseconds) or float seconds; `None` if null.
    fn time(&self) -> Option<TimeCell> {
        if self.is_null() {
            return None;
        }
        let a = self.array;
        let row = self.row;
        let scaled = |v: i64, scale: i8| Some(TimeCell::Scaled(i128::from(v), scale));
        match a.data_type() {
            DataType::Timestamp(unit, _) => {
                let scale = match unit {
                    TimeUnit::Second => 0,
                    TimeUnit::Millisecond => 3,
                    TimeUnit::Microsecond => 6,
                    TimeUnit::Nanosecond => 9,
                };
                let v = match unit {
                    TimeUnit::Second => a.as_primitive_opt::<TimestampSecondType>()?.value(row),
                    TimeUnit::Millisecond => a.as_primitive_opt::<TimestampMillisecondType>()?.value(row),
                    TimeUnit::Microsecond => a.as_primitive_opt::<TimestampMicrosecondType>()?.value(row),
                    TimeUnit::Nanosecond => a.as_primitive_opt::<TimestampNanosecondType>()?.value(row),
                };
                scaled(v, scale)
            }
            DataType::Int64 => scaled(a.as_primitive_opt::<Int64Type>()?.value(row), 6),
            DataType::Float64 => Some(TimeCell::Seconds(a.as_primitive_opt::<Float64Type>()?.value(row))),
            _ => self.decimal().map(|(v, s)| TimeCell::Scaled(v, s)),
        }
    }

    /// The decimal's unscaled value and scale.
    fn decimal(&self) -> Option<(i128, i8)> {
        if self.is_null() {
            return None;
        }
        let a = self.array;
        let scale = match a.data_type() {
            DataType::Decimal32(_, s) | DataType::Decimal64(_, s) | DataType::Decimal128(_, s) => *s,
            _ => return None,
        };
        let v = a
            .as_primitive_opt::<Decimal128Type>()
            .map(|x| x.value(self.row))
            .or_else(|| {
                a.as_primitive_opt::<Decimal64Type>()
                    .map(|x| i128::from(x.value(self.row)))
            })
            .or_else(|| {
                a.as_primitive_opt::<Decimal32Type>()
                    .map(|x| i128::from(x.value(self.row)))
            })?;
        Some((v, scale))
    }
}

/// A `t` cell as stored.
#[derive(Debug, Clone, Copy)]
enum TimeCell {
    /// `value × 10^−scale` seconds (decimals, timestamps, Int64 µs).
    Scaled(i128, i8),
    /// Float seconds.
    Seconds(f64),
}

impl TimeCell {
    /// The time in microseconds (SPEC §7.4), `None` if not finite or out
    /// of the `i64` range.
    fn micros(self) -> Option<i64> {
        match self {
            TimeCell::Scaled(value, scale) => decimal_to_micros(value, scale),
            TimeCell::Seconds(seconds) => float_seconds_to_micros(seconds),
        }
    }
}

impl fmt::Display for TimeCell {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TimeCell::Scaled(value, scale) => write!(f, "{value}e-{scale} s"),
            TimeCell::Seconds(seconds) => write!(f, "{seconds} s (Float64)"),
        }
    }
}

/// Converts float seconds to microseconds: `seconds × 10⁶` in double
/// precision, rounded to the nearest integer, ties to even (SPEC §7.4);
/// `None` if not finite or outside the `i64` range.
fn float_seconds_to_micros(seconds: f64) -> Option<i64> {
    /// 2⁶³, exactly representable.
    const LIMIT: f64 = 9_223_372_036_854_775_808.0;
    let micros = (seconds * 1e6).round_ties_even();
    // The range excludes NaN and ±∞ too.
    if (-LIMIT..LIMIT).contains(&micros) {
        Some(micros as i64)
    } else {
        None
    }
}

/// Converts a decimal `value × 10^−scale` seconds to microseconds, exactly,
/// rounding to the nearest microsecond, ties away from zero.
fn decimal_to_micros(value: i128, scale: i8) -> Option<i64> {
    let shift = 6 - i32::from(scale);
    let micros = if shift >= 0 {
        value.checked_mul(10i128.checked_pow(shift.unsigned_abs())?)?
    } else {
        let Some(div) = 10i128.checked_pow(shift.unsigned_abs()) else {
            return Some(0);
        };
        let (q, r) = (value / div, value % div);
        if r.unsigned_abs() * 2 >= div.unsigned_abs() {
            q + value.signum()
        } else {
            q
        }
    };
    i64::try_from(micros).ok()
}

/// A row being turned into a record, with errors naming row and column.
struct RowView<'a> {
    rows: &'a Rows,
    row: u64,
    names: &'a [(&'static str, Expect, bool)],
}

impl RowView<'_> {
    fn err(&self, k: usize, kind: CsvErrorKind) -> CsvError {
        CsvError {
            line: self.row,
            column: Some(self.names[k].0.to_owned()),
            kind,
        }
    }

    fn vehicle_id(&self, k: usize) -> Result<VehicleId, CsvError> {
        let text = self.rows.cell(k).and_then(|c| c.text().map(str::to_owned));
        let text = text.ok_or_else(|| self.err(k, CsvErrorKind::Empty))?;
        VehicleId::new(text).map_err(|e| self.err(k, CsvErrorKind::VehicleId(e)))
    }

    fn time(&self, k: usize) -> Result<i64, CsvError> {
        let cell = self
            .rows
            .cell(k)
            .and_then(|c| c.time())
            .ok_or_else(|| self.err(k, CsvErrorKind::Empty))?;
        cell.micros().ok_or_else(|| {
            let (group, row) = self.rows.locate(self.row);
            self.err(
                k,
                CsvErrorKind::BadTimeValue(format!(
                    "t = {cell} in row group {group}, row {row} of the group"
                )),
            )
        })
    }

    fn finite(&self, k: usize) -> Result<f64, CsvError> {
        let v = self
            .rows
            .cell(k)
            .and_then(|c| c.float())
            .ok_or_else(|| self.err(k, CsvErrorKind::Empty))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(k, CsvErrorKind::NonFinite(format!("{v}"))))
        }
    }

    /// Null, missing or non-finite → `None`.
    fn channel(&self, k: usize) -> Option<f64> {
        self.rows
            .cell(k)
            .and_then(|c| c.float())
            .filter(|v| v.is_finite())
    }

    /// Null or missing → `None`; any number → `Some`.
    fn optional(&self, k: usize) -> Option<f64> {
        self.rows.cell(k).and_then(|c| c.float())
    }

    fn unsigned(&self, k: usize) -> Result<u64, CsvError> {
        let cell = self.rows.cell(k).filter(|c| !c.is_null());
        let cell = cell.ok_or_else(|| self.err(k, CsvErrorKind::Empty))?;
        let a = cell.array;
        a.as_primitive_opt::<UInt8Type>()
            .map(|x| u64::from(x.value(cell.row)))
            .or_else(|| {
                a.as_primitive_opt::<UInt32Type>()
                    .map(|x| u64::from(x.value(cell.row)))
            })
            .ok_or_else(|| self.err(k, CsvErrorKind::NotAnInteger(a.data_type().to_string())))
    }
}

const SAMPLE_READ: [(&str, Expect, bool); 10] = [
    ("vehicle_id", Expect::Text, true),
    ("t", Expect::Time, true),
    ("steer", Expect::Float, true),
    ("ax", Expect::Float, true),
    ("yaw_rate", Expect::Float, true),
    ("ay", Expect::Float, true),
    ("speed", Expect::Float, true),
    ("true_yaw_rate", Expect::Float, false),
    ("true_beta", Expect::Float, false),
    ("true_speed", Expect::Float, false),
];

/// One row of [`SampleParquetReader::next_sample`]: the vehicle id (lent
/// by the reader) and the sample, or why the row cannot be read.
pub type SampleRow<'a> = Result<(&'a str, Sample), CsvError>;

/// Reads a Parquet sample log row by row (see the module docs).
pub struct SampleParquetReader {
    rows: Rows,
    total: u64,
    /// The current batch's columns for [`SampleParquetReader::next_sample`].
    columns: Option<SampleColumns>,
    /// The last vehicle id [`SampleParquetReader::next_sample`] found valid.
    valid_id: String,
    /// A record made by the row-by-row path, whose id `next_sample` lends.
    fallback: Option<SampleRecord>,
}

/// One decoded batch's columns, converted once per batch: what
/// [`SampleParquetReader::next_sample`] reads a row from without looking
/// up, downcasting or converting cell by cell.
struct SampleColumns {
    ids: TextColumn,
    /// The times in microseconds; `None` for a null or a time that does
    /// not convert (the row's error comes from the row-by-row path).
    times: Vec<Option<i64>>,
    /// steer, ax, yaw_rate, ay, speed.
    floats: [Float64Array; 5],
}

/// A string column of any of the accepted types.
enum TextColumn {
    Utf8(StringArray),
    Large(arrow_array::LargeStringArray),
    View(arrow_array::StringViewArray),
}

impl TextColumn {
    fn of(array: &ArrayRef) -> Option<TextColumn> {
        if let Some(a) = array.as_string_opt::<i32>() {
            Some(TextColumn::Utf8(a.clone()))
        } else if let Some(a) = array.as_string_opt::<i64>() {
            Some(TextColumn::Large(a.clone()))
        } else {
            array.as_string_view_opt().map(|a| TextColumn::View(a.clone()))
        }
    }

    /// Row `i`'s text, `None` if null.
    fn get(&self, i: usize) -> Option<&str> {
        match self {
            TextColumn::Utf8(a) => a.is_valid(i).then(|| a.value(i)),
            TextColumn::Large(a) => a.is_valid(i).then(|| a.value(i)),
            TextColumn::View(a) => a.is_valid(i).then(|| a.value(i)),
        }
    }
}

impl SampleColumns {
    /// The columns of the reader's current batch; `None` if a column is
    /// not of a type converted here (the rows then take the row-by-row path).
    fn of(rows: &Rows) -> Option<SampleColumns> {
        let batch = rows.batch.as_ref()?;
        let column = |k: usize| rows.columns[k].map(|i| batch.column(i));
        let ids = TextColumn::of(column(0)?)?;
        let times = batch_micros(column(1)?);
        let float = |k: usize| -> Option<Float64Array> {
            let a = column(k)?;
            a.as_primitive_opt::<Float64Type>().cloned().or_else(|| {
                a.as_primitive_opt::<Float32Type>()
                    .map(|x| x.unary::<_, Float64Type>(f64::from))
            })
        };
        Some(SampleColumns {
            ids,
            times,
            floats: [float(2)?, float(3)?, float(4)?, float(5)?, float(6)?],
        })
    }

    /// Row `i` as a sample if every check passes, `None` otherwise.
    fn sample(&self, i: usize) -> Option<Sample> {
        let value = |k: usize| {
            let a = &self.floats[k];
            a.is_valid(i).then(|| a.value(i))
        };
        let channel = |k: usize| value(k).filter(|v| v.is_finite());
        Some(Sample {
            t_us: self.times[i]?,
            steer: value(0).filter(|v| v.is_finite())?,
            ax: value(1).filter(|v| v.is_finite())?,
            yaw_rate: channel(2),
            ay: channel(3),
            speed: channel(4),
        })
    }
}

/// The times of a `t` column in microseconds, as [`Cell::time`] and
/// [`TimeCell::micros`] convert them, column by column.
fn batch_micros(array: &ArrayRef) -> Vec<Option<i64>> {
    fn each<T: arrow_array::ArrowPrimitiveType>(
        array: &ArrayRef,
        convert: impl Fn(T::Native) -> Option<i64>,
    ) -> Option<Vec<Option<i64>>> {
        let a = array.as_primitive_opt::<T>()?;
        Some(
            (0..a.len())
                .map(|i| if a.is_valid(i) { convert(a.value(i)) } else { None })
                .collect(),
        )
    }
    let scaled = |scale: i8| move |v: i64| decimal_to_micros(i128::from(v), scale);
    let converted = match array.data_type() {
        DataType::Decimal128(_, s) => each::<Decimal128Type>(array, |v| decimal_to_micros(v, *s)),
        DataType::Decimal64(_, s) => each::<Decimal64Type>(array, |v| decimal_to_micros(i128::from(v), *s)),
        DataType::Decimal32(_, s) => each::<Decimal32Type>(array, |v| decimal_to_micros(i128::from(v), *s)),
        DataType::Int64 => each::<Int64Type>(array, Some),
        DataType::Float64 => each::<Float64Type>(array, float_seconds_to_micros),
        DataType::Timestamp(TimeUnit::Second, _) => each::<TimestampSecondType>(array, scaled(0)),
        DataType::Timestamp(TimeUnit::Millisecond, _) => each::<TimestampMillisecondType>(array, scaled(3)),
        DataType::Timestamp(TimeUnit::Microsecond, _) => each::<TimestampMicrosecondType>(array, scaled(6)),
        DataType::Timestamp(TimeUnit::Nanosecond, _) => each::<TimestampNanosecondType>(array, scaled(9)),
        _ => None,
    };
    converted.unwrap_or_else(|| {
        (0..array.len())
            .map(|row| Cell { array, row }.time().and_then(TimeCell::micros))
            .collect()
    })
}

/// A Parquet sample log whose row groups are read apart, each by its own
/// [`SampleParquetReader`] (on any thread): the footer is read and checked
/// once, as [`SampleParquetReader::new`] checks it, and each row group's
/// reader numbers its rows and names its errors as the whole file's reader
/// does.
///
/// ```
/// use sideslip_proto::csvlog::{SampleRecord, Truth};
/// use sideslip_proto::parquetlog::{SampleParquetFile, SampleParquetWriter};
/// use sideslip_proto::Sample;
/// let mut writer = SampleParquetWriter::with_row_groups(Vec::new(), false, 2).unwrap();
/// for k in 0..5 {
///     let sample = Sample { t_us: k * 10_000, steer: 0.1, ax: 0.0, yaw_rate: None, ay: None, speed: Some(20.0) };
///     writer.write(&SampleRecord { vehicle_id: "car-1".parse().unwrap(), sample, truth: Truth::default() }).unwrap();
/// }
/// let file = SampleParquetFile::open(bytes::Bytes::from(writer.finish().unwrap())).unwrap();
/// assert_eq!(file.row_groups(), 3);
/// let mut last = file.row_group(2).unwrap();
/// let (row, sample) = last.next_sample().unwrap();
/// assert_eq!((row, sample.unwrap().1.t_us), (5, 40_000));
/// ```
pub struct SampleParquetFile<T> {
    input: T,
    plan: Plan,
}

impl<T: ChunkReader + Clone + 'static> SampleParquetFile<T> {
    /// Reads and checks the file's footer.
    pub fn open(input: T) -> Result<Self, ParquetLogError> {
        let plan = Plan::open(&input, &SAMPLE_READ)?;
        Ok(Self { input, plan })
    }

    /// The number of row groups.
    pub fn row_groups(&self) -> usize {
        self.plan.row_groups()
    }

    /// The reader of row group `group` (from 0).
    pub fn row_group(&self, group: usize) -> Result<SampleParquetReader, ParquetLogError> {
        Ok(SampleParquetReader::of_rows(
            self.plan.rows(self.input.clone(), Some(group))?,
        ))
    }
}

impl SampleParquetReader {
    fn of_rows(rows: Rows) -> Self {
        Self {
            total: rows.total,
            rows,
            columns: None,
            valid_id: String::new(),
            fallback: None,
        }
    }

    /// Opens the file (a [`std::fs::File`] or [`bytes::Bytes`]) and checks
    /// its schema: the columns of [`SAMPLE_COLUMNS`] are required, the truth
    /// columns optional.
    pub fn new<T: ChunkReader + 'static>(input: T) -> Result<Self, ParquetLogError> {
        debug_assert_eq!(SAMPLE_READ.map(|c| c.0)[..7], SAMPLE_COLUMNS);
        Ok(Self::of_rows(Rows::open(input, &SAMPLE_READ)?))
    }

    /// Reads a sample log that is already Arrow record batches of `schema`
    /// (from a data tool, over the Arrow C stream interface): the columns
    /// are found and checked as in a Parquet file's schema, and the rows
    /// are numbered from 1 across the batches. Row errors name row group 0
    /// and the row's number.
    pub fn from_batches(
        schema: &Schema,
        batches: Box<dyn Iterator<Item = Result<RecordBatch, arrow_schema::ArrowError>> + Send>,
    ) -> Result<Self, ParquetLogError> {
        let columns = find_columns(schema, &SAMPLE_READ)?;
        // A batch of another schema would be read by the wrong columns.
        let fields = schema.fields().clone();
        let checked = batches.map(move |batch| match batch {
            Ok(b) if b.schema().fields() != &fields => Err(arrow_schema::ArrowError::SchemaError(format!(
                "a record batch of schema {} in a stream of schema {}",
                b.schema(),
                Schema::new(fields.clone())
            ))),
            other => other,
        });
        Ok(Self::of_rows(Rows {
            reader: Box::new(checked),
            batch: None,
            columns,
            pos: 0,
            row_base: 0,
            total: 0,
            group_starts: Vec::new(),
            failed: false,
        }))
    }

    /// The next row's number (from 1) and its vehicle id and sample, or
    /// the row's error: the rows, samples and errors of the iterator, which
    /// makes a [`SampleRecord`] (an owned, checked id and the truth) of
    /// every row. Here each batch's columns are converted once, the id is
    /// lent from the batch and checked once for each run of rows of one
    /// vehicle, and the truth is not read. A row that fails a check is
    /// handed to the iterator's path, which names what is wrong.
    pub fn next_sample(&mut self) -> Option<(u64, SampleRow<'_>)> {
        let row = match self.rows.advance()? {
            Ok(row) => row,
            Err(e) => return Some((self.row(), Err(e))),
        };
        if self.rows.pos == 1 {
            self.columns = SampleColumns::of(&self.rows);
        }
        let i = self.rows.pos - 1;
        if let Some(columns) = &self.columns {
            if let (Some(id), Some(sample)) = (columns.ids.get(i), columns.sample(i)) {
                if id == self.valid_id || VehicleId::new(id).is_ok() {
                    if id != self.valid_id {
                        self.valid_id.clear();
                        self.valid_id.push_str(id);
                    }
                    return Some((row, Ok((id, sample))));
                }
            }
        }
        match self.record(row) {
            Ok(record) => {
                let record = self.fallback.insert(record);
                Some((row, Ok((record.vehicle_id.as_str(), record.sample))))
            }
            Err(e) => Some((row, Err(e))),
        }
    }

    /// The number of rows in the file (from its footer; the whole file's
    /// for a reader of one row group too; 0 for record batches).
    pub fn num_rows(&self) -> u64 {
        self.total
    }

    /// Whether the file has any of the truth columns.
    pub fn has_truth(&self) -> bool {
        self.rows.columns[7..].iter().any(Option::is_some)
    }

    /// The row number (from 1) of the record (or error) returned last.
    pub fn row(&self) -> u64 {
        self.rows.row_base + self.rows.pos as u64
    }

    fn record(&self, row: u64) -> Result<SampleRecord, CsvError> {
        let v = RowView {
            rows: &self.rows,
            row,
            names: &SAMPLE_READ,
        };
        Ok(SampleRecord {
            vehicle_id: v.vehicle_id(0)?,
            sample: Sample {
                t_us: v.time(1)?,
                steer: v.finite(2)?,
                ax: v.finite(3)?,
                yaw_rate: v.channel(4),
                ay: v.channel(5),
                speed: v.channel(6),
            },
            truth: Truth {
                yaw_rate: v.channel(7),
                beta: v.channel(8),
                speed: v.channel(9),
            },
        })
    }
}

impl Iterator for SampleParquetReader {
    type Item = Result<SampleRecord, CsvError>;
    fn next(&mut self) -> Option<Self::Item> {
        Some(self.rows.advance()?.and_then(|row| self.record(row)))
    }
}

fn estimate_read() -> Vec<(&'static str, Expect, bool)> {
    ESTIMATE_COLUMNS
        .iter()
        .map(|&c| {
            let expect = match c {
                "vehicle_id" => Expect::Text,
                "t" => Expect::Time,
                "iterations" => Expect::U8,
                "flags" => Expect::U32,
                _ => Expect::Float,
            };
            (c, expect, true)
        })
        .collect()
}

/// Reads a Parquet estimate log row by row.
pub struct EstimateParquetReader {
    rows: Rows,
    names: Vec<(&'static str, Expect, bool)>,
}

impl EstimateParquetReader {
    /// Opens the file and checks that every column of [`ESTIMATE_COLUMNS`]
    /// is there with its type.
    pub fn new<T: ChunkReader + 'static>(input: T) -> Result<Self, ParquetLogError> {
        let names = estimate_read();
        Ok(Self {
            rows: Rows::open(input, &names)?,
            names,
        })
    }

    fn record(&self, row: u64) -> Result<EstimateRecord, CsvError> {
        let v = RowView {
            rows: &self.rows,
            row,
            names: &self.names,
        };
        let number = |k: usize| v.optional(k).ok_or_else(|| v.err(k, CsvErrorKind::Empty));
        let mut covariance = [0.0; 6];
        for (i, c) in covariance.iter_mut().enumerate() {
            *c = number(5 + i)?;
        }
        let iterations = v.unsigned(12)?;
        Ok(EstimateRecord {
            vehicle_id: v.vehicle_id(0)?,
            estimate: Estimate {
                t_us: v.time(1)?,
                yaw_rate: number(2)?,
                beta: number(3)?,
                speed: number(4)?,
                covariance,
                nis: v.optional(11),
                iterations: u8::try_from(iterations)
                    .map_err(|_| v.err(12, CsvErrorKind::NotAnInteger(iterations.to_string())))?,
                flags: u32::try_from(v.unsigned(13)?).unwrap_or(u32::MAX),
            },
        })
    }
}

impl Iterator for EstimateParquetReader {
    type Item = Result<EstimateRecord, CsvError>;
    fn next(&mut self) -> Option<Self::Item> {
        Some(self.rows.advance()?.and_then(|row| self.record(row)))
    }
}

// ---------------------------------------------------------------------------
// Writing

/// The columns written with a dictionary: the ids, and the estimate log's
/// small integers. Measured values (floats) and times are nearly all
/// distinct, so their dictionary only costs (hashing every value until it
/// overflows and falls back to plain) and does not compress them.
const DICTIONARY_COLUMNS: [&str; 3] = ["vehicle_id", "iterations", "flags"];

fn writer_properties(group_rows: usize) -> WriterProperties {
    DICTIONARY_COLUMNS
        .iter()
        .fold(
            WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .set_max_row_group_row_count(Some(group_rows))
                .set_dictionary_enabled(false),
            |builder, column| builder.set_column_dictionary_enabled(ColumnPath::from(*column), true),
        )
        .build()
}

fn time_micros(t_us: i64) -> Result<i128, ParquetLogError> {
    if t_us.unsigned_abs() >= 10u64.pow(u32::from(TIME_PRECISION)) {
        return Err(ParquetLogError::TimeOutOfRange(t_us));
    }
    Ok(i128::from(t_us))
}

fn time_array(values: Vec<i128>) -> Result<ArrayRef, ParquetLogError> {
    Ok(Arc::new(
        Decimal128Array::from(values).with_precision_and_scale(TIME_PRECISION, TIME_SCALE)?,
    ))
}

/// Writes a Parquet sample log, one row group per [`ROW_GROUP_ROWS`] rows.
pub struct SampleParquetWriter<W: Write + Send> {
    writer: ArrowWriter<W>,
    schema: SchemaRef,
    with_truth: bool,
    /// Rows per row group (and rows buffered at most).
    group_rows: usize,
    ids: Vec<String>,
    times: Vec<i128>,
    /// steer, ax, yaw_rate, ay, speed, then the three truth columns.
    values: [Vec<Option<f64>>; 8],
}

impl<W: Write + Send> SampleParquetWriter<W> {
    /// Starts the file; with `with_truth` the truth columns are written too.
    pub fn new(out: W, with_truth: bool) -> Result<Self, ParquetLogError> {
        Self::with_row_groups(out, with_truth, ROW_GROUP_ROWS)
    }

    /// As [`SampleParquetWriter::new`], with row groups of `group_rows`
    /// rows (at least 1) instead of [`ROW_GROUP_ROWS`]: the writer buffers
    /// one row group, so many writers open at once may want smaller ones.
    pub fn with_row_groups(out: W, with_truth: bool, group_rows: usize) -> Result<Self, ParquetLogError> {
        let group_rows = group_rows.max(1);
        let schema = sample_schema(with_truth);
        let writer = ArrowWriter::try_new(out, schema.clone(), Some(writer_properties(group_rows)))?;
        Ok(Self {
            writer,
            schema,
            with_truth,
            group_rows,
            ids: Vec::new(),
            times: Vec::new(),
            values: Default::default(),
        })
    }

    /// Buffers one record (absent or non-finite channels as null); a full
    /// row group is written out.
    pub fn write(&mut self, rec: &SampleRecord) -> Result<(), ParquetLogError> {
        let s = &rec.sample;
        let finite = |v: Option<f64>| v.filter(|x| x.is_finite());
        self.times.push(time_micros(s.t_us)?);
        self.ids.push(rec.vehicle_id.as_str().to_owned());
        let t = &rec.truth;
        let row = [
            Some(s.steer),
            Some(s.ax),
            finite(s.yaw_rate),
            finite(s.ay),
            finite(s.speed),
            finite(t.yaw_rate),
            finite(t.beta),
            finite(t.speed),
        ];
        for (column, v) in self.values.iter_mut().zip(row) {
            column.push(v);
        }
        if self.ids.len() >= self.group_rows {
            self.flush_rows()?;
        }
        Ok(())
    }

    fn flush_rows(&mut self) -> Result<(), ParquetLogError> {
        if self.ids.is_empty() {
            return Ok(());
        }
        let width = if self.with_truth { 8 } else { 5 };
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(std::mem::take(&mut self.ids))),
            time_array(std::mem::take(&mut self.times))?,
        ];
        for column in self.values.iter_mut().take(width) {
            columns.push(Arc::new(Float64Array::from(std::mem::take(column))));
        }
        for column in self.values.iter_mut().skip(width) {
            column.clear();
        }
        let batch = RecordBatch::try_new(self.schema.clone(), columns)?;
        self.writer.write(&batch)?;
        Ok(())
    }

    /// Writes the last row group and the footer, and returns the output.
    pub fn finish(mut self) -> Result<W, ParquetLogError> {
        self.flush_rows()?;
        Ok(self.writer.into_inner()?)
    }
}

/// Estimate rows buffered column by column: one row group of an estimate
/// log before it is encoded.
#[derive(Debug, Default)]
pub struct EstimateColumns {
    /// The rows' ids (appended without a `String` each).
    ids: StringBuilder,
    times: Vec<i128>,
    /// yaw_rate, beta, speed, p11 … p33.
    values: [Vec<f64>; 9],
    nis: Vec<Option<f64>>,
    iterations: Vec<u8>,
    flags: Vec<u32>,
}

impl EstimateColumns {
    /// Appends one estimate of `vehicle_id` (an id already validated).
    pub fn push(&mut self, vehicle_id: &str, e: &Estimate) -> Result<(), ParquetLogError> {
        self.times.push(time_micros(e.t_us)?);
        self.ids.append_value(vehicle_id);
        let c = e.covariance;
        let row = [e.yaw_rate, e.beta, e.speed, c[0], c[1], c[2], c[3], c[4], c[5]];
        for (column, v) in self.values.iter_mut().zip(row) {
            column.push(v);
        }
        self.nis.push(e.nis);
        self.iterations.push(e.iterations);
        self.flags.push(e.flags);
        Ok(())
    }

    /// Rows buffered.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether no row is buffered.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The buffered rows as a record batch of [`estimate_schema`], leaving
    /// this empty.
    pub fn finish_batch(&mut self) -> Result<RecordBatch, ParquetLogError> {
        self.take_batch(&estimate_schema())
    }

    /// As [`EstimateColumns::finish_batch`], with the schema at hand.
    fn take_batch(&mut self, schema: &SchemaRef) -> Result<RecordBatch, ParquetLogError> {
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(self.ids.finish()),
            time_array(std::mem::take(&mut self.times))?,
        ];
        for column in &mut self.values {
            columns.push(Arc::new(Float64Array::from(std::mem::take(column))));
        }
        columns.push(Arc::new(Float64Array::from(std::mem::take(&mut self.nis))));
        columns.push(Arc::new(UInt8Array::from(std::mem::take(&mut self.iterations))));
        columns.push(Arc::new(UInt32Array::from(std::mem::take(&mut self.flags))));
        Ok(RecordBatch::try_new(schema.clone(), columns)?)
    }
}

/// Writes a Parquet estimate log, one row group per [`ROW_GROUP_ROWS`] rows.
///
/// ```
/// use sideslip_proto::parquetlog::{EstimateParquetReader, EstimateParquetWriter};
/// use sideslip_proto::Estimate;
/// let id = "car-1".parse().unwrap();
/// let e = Estimate { t_us: 20_000, yaw_rate: 0.1, beta: -0.002, speed: 20.0,
///     covariance: [1e-4, 0.0, 0.0, 1e-6, 0.0, 0.01], nis: None, iterations: 3, flags: 0b100000 };
/// let mut w = EstimateParquetWriter::new(Vec::new()).unwrap();
/// w.write(&id, &e).unwrap();
/// let bytes = bytes::Bytes::from(w.finish().unwrap());
/// let back = EstimateParquetReader::new(bytes).unwrap().next().unwrap().unwrap();
/// assert_eq!((back.vehicle_id, back.estimate), (id, e));
/// ```
pub struct EstimateParquetWriter<W: Write + Send> {
    writer: ArrowWriter<W>,
    schema: SchemaRef,
    rows: EstimateColumns,
}

impl<W: Write + Send> EstimateParquetWriter<W> {
    /// Starts the file.
    pub fn new(out: W) -> Result<Self, ParquetLogError> {
        let schema = estimate_schema();
        let writer = ArrowWriter::try_new(out, schema.clone(), Some(writer_properties(ROW_GROUP_ROWS)))?;
        Ok(Self {
            writer,
            schema,
            rows: EstimateColumns::default(),
        })
    }

    /// Buffers one estimate of `vehicle_id`; a full row group is written out.
    pub fn write(&mut self, vehicle_id: &VehicleId, e: &Estimate) -> Result<(), ParquetLogError> {
        self.write_str(vehicle_id.as_str(), e)
    }

    /// As [`EstimateParquetWriter::write`], for an id already validated.
    pub fn write_str(&mut self, vehicle_id: &str, e: &Estimate) -> Result<(), ParquetLogError> {
        self.rows.push(vehicle_id, e)?;
        if self.rows.len() >= ROW_GROUP_ROWS {
            self.flush_rows()?;
        }
        Ok(())
    }

    fn flush_rows(&mut self) -> Result<(), ParquetLogError> {
        if self.rows.is_empty() {
            return Ok(());
        }
        let batch = self.rows.take_batch(&self.schema)?;
        self.writer.write(&batch)?;
        Ok(())
    }

    /// Writes the last row group and the footer, and returns the output.
    pub fn finish(mut self) -> Result<W, ParquetLogError> {
        self.flush_rows()?;
        Ok(self.writer.into_inner()?)
    }
}

/// Writes a Parquet estimate log whose row groups are encoded elsewhere,
/// column by column, on any threads: the same bytes as an
/// [`EstimateParquetWriter`] given the same rows. Full groups of
/// [`ROW_GROUP_ROWS`] rows go to [`EstimateRowGroups::encoders`], whose
/// [`ColumnEncoder::encode`] may run in parallel, and their results, in
/// order, to [`EstimateRowGroups::append`].
pub struct EstimateRowGroups<W: Write + Send> {
    file: SerializedFileWriter<W>,
    factory: ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    /// Row groups handed out to encoders so far.
    groups: usize,
}

/// The encoding of one column of one row group, to run on any thread.
pub struct ColumnEncoder {
    writer: ArrowColumnWriter,
    field: arrow_schema::FieldRef,
    column: ArrayRef,
}

/// One encoded column chunk, for [`EstimateRowGroups::append`].
pub struct EncodedColumn(ArrowColumnChunk);

impl ColumnEncoder {
    /// Encodes the column.
    pub fn encode(mut self) -> Result<EncodedColumn, ParquetLogError> {
        for leaf in compute_leaves(&self.field, &self.column)? {
            self.writer.write(&leaf)?;
        }
        Ok(EncodedColumn(self.writer.close()?))
    }
}

impl<W: Write + Send> EstimateRowGroups<W> {
    /// Starts the file.
    pub fn new(out: W) -> Result<Self, ParquetLogError> {
        let schema = estimate_schema();
        let writer = ArrowWriter::try_new(out, schema.clone(), Some(writer_properties(ROW_GROUP_ROWS)))?;
        let (file, factory) = writer.into_serialized_writer()?;
        Ok(Self {
            file,
            factory,
            schema,
            groups: 0,
        })
    }

    /// The encoders of the next row group: the rows of `rows` (at most
    /// [`ROW_GROUP_ROWS`]; fewer only for the last group), which is left
    /// empty. One encoder per column, in column order.
    pub fn encoders(&mut self, rows: &mut EstimateColumns) -> Result<Vec<ColumnEncoder>, ParquetLogError> {
        if rows.len() > ROW_GROUP_ROWS {
            return Err(ParquetLogError::Parquet(format!(
                "a row group of {} rows, more than {ROW_GROUP_ROWS}",
                rows.len()
            )));
        }
        let batch = rows.take_batch(&self.schema)?;
        let writers = self.factory.create_column_writers(self.groups)?;
        self.groups += 1;
        Ok(writers
            .into_iter()
            .zip(self.schema.fields().iter())
            .zip(batch.columns())
            .map(|((writer, field), column)| ColumnEncoder {
                writer,
                field: field.clone(),
                column: column.clone(),
            })
            .collect())
    }

    /// Writes one row group: its encoded columns, in column order.
    pub fn append(&mut self, columns: Vec<EncodedColumn>) -> Result<(), ParquetLogError> {
        let mut group = self.file.next_row_group()?;
        for EncodedColumn(chunk) in columns {
            chunk.append_to_row_group(&mut group)?;
        }
        group.close()?;
        Ok(())
    }

    /// Writes the footer and returns the output.
    pub fn finish(self) -> Result<W, ParquetLogError> {
        Ok(self.file.into_inner()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Parquet file of `columns` (any schema) in memory.
    fn file_of(columns: Vec<(&str, ArrayRef)>) -> bytes::Bytes {
        let batch = RecordBatch::try_from_iter(columns).unwrap();
        let mut w = ArrowWriter::try_new(Vec::new(), batch.schema(), None).unwrap();
        w.write(&batch).unwrap();
        bytes::Bytes::from(w.into_inner().unwrap())
    }

    #[test]
    fn foreign_sample_files_are_read_by_column_name_and_bad_rows_named() {
        let f = |v: Vec<Option<f64>>| -> ArrayRef { Arc::new(Float64Array::from(v)) };
        let t: ArrayRef = Arc::new(
            Decimal128Array::from(vec![
                Some(12_345_675),
                Some(0),
                None,
                Some(10_000_000),
                Some(20_000_000),
            ])
            .with_precision_and_scale(12, 7)
            .unwrap(),
        );
        let ids: ArrayRef = Arc::new(StringArray::from(vec![
            Some("car-1"),
            Some("car 1"),
            Some("car-1"),
            Some("car-1"),
            None,
        ]));
        let bytes = file_of(vec![
            (
                "speed",
                f(vec![Some(20.0), None, None, Some(f64::NAN), Some(1.0)]),
            ),
            ("extra", f(vec![None; 5])),
            ("ay", f(vec![Some(1.0); 5])),
            ("yaw_rate", f(vec![None; 5])),
            ("ax", f(vec![Some(0.0), Some(0.0), Some(0.0), None, Some(0.0)])),
            (
                "steer",
                f(vec![
                    Some(0.5),
                    Some(0.5),
                    Some(0.5),
                    Some(f64::INFINITY),
                    Some(0.5),
                ]),
            ),
            ("t", t),
            ("vehicle_id", ids),
        ]);
        assert_both_ways_agree(bytes.clone());
        let mut reader = SampleParquetReader::new(bytes).unwrap();
        assert_eq!(reader.num_rows(), 5);
        let first = reader.next().unwrap().unwrap();
        assert_eq!(first.vehicle_id.as_str(), "car-1");
        assert_eq!(first.sample.t_us, 1_234_568);
        assert_eq!(
            (first.sample.yaw_rate, first.sample.ay, first.sample.speed),
            (None, Some(1.0), Some(20.0))
        );
        let errors: Vec<(u64, String, bool)> = reader
            .map(|r| {
                let e = r.unwrap_err();
                (
                    e.line,
                    e.column.unwrap(),
                    matches!(e.kind, CsvErrorKind::NonFinite(_)),
                )
            })
            .collect();
        assert_eq!(
            errors,
            [
                (2, "vehicle_id".to_owned(), false),
                (3, "t".to_owned(), false),
                (4, "steer".to_owned(), true),
                (5, "vehicle_id".to_owned(), false),
            ]
        );
    }

    #[test]
    fn missing_columns_and_wrong_types_are_refused_up_front() {
        let f: ArrayRef = Arc::new(Float64Array::from(vec![1.0]));
        let text: ArrayRef = Arc::new(StringArray::from(vec!["1.0"]));
        let err = SampleParquetReader::new(file_of(vec![("t", text)]))
            .err()
            .unwrap();
        assert!(
            matches!(err, ParquetLogError::ColumnType { ref column, .. } if column == "t"),
            "{err}"
        );
        let err = SampleParquetReader::new(file_of(vec![("steer", f)]))
            .err()
            .unwrap();
        let ParquetLogError::MissingColumns(cols) = err else {
            panic!("{err}")
        };
        assert_eq!(cols, ["vehicle_id", "t", "ax", "yaw_rate", "ay", "speed"]);
    }

    #[test]
    fn rows_are_numbered_across_batches_and_row_groups() {
        let n = ROW_GROUP_ROWS + READ_BATCH_ROWS + 17;
        let mut w = SampleParquetWriter::new(Vec::new(), false).unwrap();
        for k in 0..n {
            let rec = SampleRecord {
                vehicle_id: VehicleId::new(format!("v{}", k % 7)).unwrap(),
                sample: Sample {
                    t_us: k as i64 * 10_000 - 5,
                    steer: k as f64 * 1e-3,
                    ax: 0.0,
                    yaw_rate: (!k.is_multiple_of(3)).then_some(0.1),
                    ay: None,
                    speed: Some(20.0),
                },
                truth: Truth::default(),
            };
            w.write(&rec).unwrap();
        }
        let bytes = bytes::Bytes::from(w.finish().unwrap());
        assert_both_ways_agree(bytes.clone());
        let mut reader = SampleParquetReader::new(bytes).unwrap();
        let mut k: usize = 0;
        while let Some(rec) = reader.next() {
            let rec = rec.unwrap();
            k += 1;
            assert_eq!(reader.row(), k as u64);
            assert_eq!(rec.sample.t_us, (k - 1) as i64 * 10_000 - 5);
            assert_eq!(rec.sample.yaw_rate.is_some(), !(k - 1).is_multiple_of(3));
        }
        assert_eq!(k, n);
    }

    /// A sample file whose `t` column is `t` and whose other columns are
    /// those of `expected_times.len()` fixed rows, in row groups of
    /// `group_rows`.
    fn file_with_times(t: ArrayRef, group_rows: usize) -> bytes::Bytes {
        let n = t.len();
        let f = |v: f64| -> ArrayRef { Arc::new(Float64Array::from(vec![v; n])) };
        let ids: ArrayRef = Arc::new(StringArray::from(vec!["car-1"; n]));
        let batch = RecordBatch::try_from_iter(vec![
            ("vehicle_id", ids),
            ("t", t),
            ("steer", f(0.25)),
            ("ax", f(-0.5)),
            ("yaw_rate", f(0.125)),
            ("ay", f(1.5)),
            ("speed", f(22.5)),
        ])
        .unwrap();
        let props = WriterProperties::builder()
            .set_max_row_group_row_count(Some(group_rows))
            .build();
        let mut w = ArrowWriter::try_new(Vec::new(), batch.schema(), Some(props)).unwrap();
        w.write(&batch).unwrap();
        bytes::Bytes::from(w.into_inner().unwrap())
    }

    /// The times read back from a file, or each row's error (the same by
    /// both ways of reading, checked).
    fn times_of(bytes: bytes::Bytes) -> Vec<Result<i64, CsvError>> {
        assert_both_ways_agree(bytes.clone());
        SampleParquetReader::new(bytes)
            .unwrap()
            .map(|r| r.map(|rec| rec.sample.t_us))
            .collect()
    }

    /// Asserts that [`SampleParquetReader::next_sample`] gives every row's
    /// number, id and sample, or error, as the record iterator does, and
    /// so do the readers of the row groups apart ([`SampleParquetFile`],
    /// read last group first).
    fn assert_both_ways_agree(bytes: bytes::Bytes) {
        let mut records = SampleParquetReader::new(bytes.clone()).unwrap();
        let mut expected = Vec::new();
        while let Some(r) = records.next() {
            expected.push((
                records.row(),
                r.map(|rec| (rec.vehicle_id.into_string(), rec.sample)),
            ));
        }
        let mut samples = SampleParquetReader::new(bytes.clone()).unwrap();
        let mut got = Vec::new();
        while let Some((row, r)) = samples.next_sample() {
            got.push((row, r.map(|(id, sample)| (id.to_owned(), sample))));
        }
        // Errors may hold NaN: compare their text.
        assert_eq!(format!("{got:?}"), format!("{expected:?}"));
        assert_eq!(got.len(), expected.len());
        let file = SampleParquetFile::open(bytes).unwrap();
        let mut groups: Vec<_> = (0..file.row_groups())
            .rev()
            .map(|g| {
                let mut reader = file.row_group(g).unwrap();
                let mut rows = Vec::new();
                while let Some((row, r)) = reader.next_sample() {
                    rows.push((row, r.map(|(id, sample)| (id.to_owned(), sample))));
                }
                rows
            })
            .collect();
        groups.reverse();
        let apart: Vec<_> = groups.into_iter().flatten().collect();
        assert_eq!(format!("{apart:?}"), format!("{expected:?}"));
        assert!(file.row_group(file.row_groups()).is_err());
    }

    #[test]
    fn every_time_type_data_tools_write_reads_back_to_the_same_samples() {
        use arrow_array::{
            Int64Array, TimestampMicrosecondArray, TimestampMillisecondArray, TimestampNanosecondArray,
            TimestampSecondArray,
        };
        // Whole seconds, so that every unit can hold them exactly.
        let micros: Vec<i64> = vec![-3_000_000, 0, 1_000_000, 1_766_102_400_000_000];
        let seconds: Vec<i64> = micros.iter().map(|m| m / 1_000_000).collect();
        let scaled = |k: i64| micros.iter().map(|m| m / k).collect::<Vec<i64>>();
        let reference = {
            let t = Decimal128Array::from(micros.iter().map(|&m| i128::from(m)).collect::<Vec<_>>())
                .with_precision_and_scale(TIME_PRECISION, TIME_SCALE)
                .unwrap();
            file_with_times(Arc::new(t), 1024)
        };
        let expected: Vec<SampleRecord> = SampleParquetReader::new(reference)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(expected.iter().map(|r| r.sample.t_us).collect::<Vec<_>>(), micros);
        let ns: Vec<i64> = micros.iter().map(|m| m * 1000).collect();
        let columns: Vec<(&str, ArrayRef)> = vec![
            (
                "timestamp[s]",
                Arc::new(TimestampSecondArray::from(seconds.clone())),
            ),
            (
                "timestamp[s, UTC]",
                Arc::new(TimestampSecondArray::from(seconds.clone()).with_timezone("UTC")),
            ),
            (
                "timestamp[ms]",
                Arc::new(TimestampMillisecondArray::from(scaled(1000))),
            ),
            (
                "timestamp[ms, +02:00]",
                Arc::new(TimestampMillisecondArray::from(scaled(1000)).with_timezone("+02:00")),
            ),
            (
                "timestamp[us]",
                Arc::new(TimestampMicrosecondArray::from(micros.clone())),
            ),
            (
                "timestamp[us, Europe/Berlin]",
                Arc::new(TimestampMicrosecondArray::from(micros.clone()).with_timezone("Europe/Berlin")),
            ),
            (
                "timestamp[ns]",
                Arc::new(TimestampNanosecondArray::from(ns.clone())),
            ),
            (
                "timestamp[ns, UTC]",
                Arc::new(TimestampNanosecondArray::from(ns).with_timezone("UTC")),
            ),
            ("int64 us", Arc::new(Int64Array::from(micros.clone()))),
            (
                "float64 s",
                Arc::new(Float64Array::from(
                    micros.iter().map(|&m| m as f64 / 1e6).collect::<Vec<_>>(),
                )),
            ),
            (
                "decimal128(20, 9) s",
                Arc::new(
                    Decimal128Array::from(micros.iter().map(|&m| i128::from(m) * 1000).collect::<Vec<_>>())
                        .with_precision_and_scale(20, 9)
                        .unwrap(),
                ),
            ),
        ];
        for (name, t) in columns {
            let back: Vec<SampleRecord> = SampleParquetReader::new(file_with_times(t, 1024))
                .unwrap_or_else(|e| panic!("{name}: {e}"))
                .map(|r| r.unwrap_or_else(|e| panic!("{name}: {e}")))
                .collect();
            assert_eq!(back, expected, "{name}");
        }
    }

    #[test]
    fn float_seconds_round_to_the_nearest_microsecond_ties_to_even() {
        assert_eq!(float_seconds_to_micros(0.01), Some(10_000));
        assert_eq!(float_seconds_to_micros(1.234_567_4), Some(1_234_567));
        assert_eq!(float_seconds_to_micros(-1.234_567_6), Some(-1_234_568));
        // Exact ties: 1/128 s = 7812.5 µs and 3/128 s = 23437.5 µs, both
        // exact in binary, go to the even neighbour.
        assert_eq!(float_seconds_to_micros(1.0 / 128.0), Some(7_812));
        assert_eq!(float_seconds_to_micros(-1.0 / 128.0), Some(-7_812));
        assert_eq!(float_seconds_to_micros(3.0 / 128.0), Some(23_438));
        // A pandas time of 2026-12-19 in float seconds keeps its µs.
        assert_eq!(
            float_seconds_to_micros(1_766_102_400.000_125),
            Some(1_766_102_400_000_125)
        );
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 9.3e12, -9.3e12] {
            assert_eq!(float_seconds_to_micros(bad), None, "{bad}");
        }
        assert_eq!(float_seconds_to_micros(9.2e12), Some(9_200_000_000_000_000_000));
    }

    #[test]
    fn bad_times_are_row_errors_naming_the_row_group_and_row() {
        use arrow_array::{TimestampNanosecondArray, TimestampSecondArray};
        let t: ArrayRef = Arc::new(Float64Array::from(vec![
            0.0,
            0.01,
            0.02,
            f64::NAN,
            0.04,
            f64::INFINITY,
        ]));
        let times = times_of(file_with_times(t, 2));
        assert_eq!(times[..3], [Ok(0), Ok(10_000), Ok(20_000)]);
        assert_eq!(times[4], Ok(40_000));
        for (k, group, row, value) in [(3, 1, 2, "NaN"), (5, 2, 2, "inf")] {
            let e = times[k].clone().unwrap_err();
            assert_eq!((e.line, e.column.as_deref()), (k as u64 + 1, Some("t")));
            let CsvErrorKind::BadTimeValue(text) = &e.kind else {
                panic!("{e}")
            };
            assert_eq!(
                text,
                &format!("t = {value} s (Float64) in row group {group}, row {row} of the group")
            );
            assert!(e.to_string().contains("must be finite"), "{e}");
        }
        // Seconds beyond the i64 of microseconds; nanoseconds rounded.
        let t: ArrayRef = Arc::new(TimestampSecondArray::from(vec![i64::MAX / 1000, 5]));
        let times = times_of(file_with_times(t, 1024));
        assert!(matches!(&times[0], Err(e) if matches!(e.kind, CsvErrorKind::BadTimeValue(_))));
        assert_eq!(times[1], Ok(5_000_000));
        let t: ArrayRef = Arc::new(TimestampNanosecondArray::from(vec![1_499, 1_500, -1_500, 2_500]));
        assert_eq!(times_of(file_with_times(t, 1024)), [Ok(1), Ok(2), Ok(-2), Ok(3)]);
    }

    #[test]
    fn a_time_column_of_another_type_is_refused_naming_the_accepted_ones() {
        let t: ArrayRef = Arc::new(arrow_array::Int32Array::from(vec![1]));
        let err = SampleParquetReader::new(file_with_times(t, 1024)).err().unwrap();
        let text = err.to_string();
        assert!(text.starts_with("column `t` is Int32; it must be"), "{text}");
        for accepted in ["Decimal128", "Timestamp", "Int64 microseconds", "Float64 seconds"] {
            assert!(text.contains(accepted), "{text}");
        }
    }

    #[test]
    fn decimal_times_round_exactly_ties_away_from_zero() {
        assert_eq!(decimal_to_micros(1_234_568, 6), Some(1_234_568));
        assert_eq!(decimal_to_micros(12_345_675, 7), Some(1_234_568));
        assert_eq!(decimal_to_micros(-5, 7), Some(-1));
        assert_eq!(decimal_to_micros(4, 7), Some(0));
        assert_eq!(decimal_to_micros(15, 4), Some(1_500));
        assert_eq!(decimal_to_micros(3, -2), Some(300_000_000));
        assert_eq!(decimal_to_micros(i128::MAX, 0), None);
        assert_eq!(decimal_to_micros(7, 60), Some(0));
    }

    /// Float32 channels and a LargeUtf8 id column take the columnar way too.
    #[test]
    fn other_column_types_read_the_same_both_ways() {
        use arrow_array::{Float32Array, Int64Array, LargeStringArray};
        let n = 300;
        let f32s = |scale: f32| -> ArrayRef {
            Arc::new(Float32Array::from(
                (0..n)
                    .map(|k: usize| (!k.is_multiple_of(5)).then_some(k as f32 * scale))
                    .collect::<Vec<_>>(),
            ))
        };
        let ids: ArrayRef = Arc::new(LargeStringArray::from(
            (0..n).map(|k| format!("car-{}", k / 70)).collect::<Vec<_>>(),
        ));
        let t: ArrayRef = Arc::new(Int64Array::from(
            (0..n as i64).map(|k| k * 10_000).collect::<Vec<_>>(),
        ));
        let steer: ArrayRef = Arc::new(Float32Array::from(vec![0.25f32; n]));
        let bytes = file_of(vec![
            ("vehicle_id", ids),
            ("t", t),
            ("steer", steer),
            ("ax", f32s(1e-3)),
            ("yaw_rate", f32s(1e-4)),
            ("ay", f32s(1e-2)),
            ("speed", f32s(0.1)),
        ]);
        assert_both_ways_agree(bytes);
    }

    /// Row groups encoded column by column, out of order on other threads,
    /// give the bytes of the one-thread writer.
    #[test]
    fn row_groups_encoded_elsewhere_give_the_writer_s_bytes() {
        let n = 2 * ROW_GROUP_ROWS + 1_234;
        let estimate = |k: usize| Estimate {
            t_us: k as i64 * 10_000 - 7,
            yaw_rate: (k as f64 * 0.001).sin(),
            beta: -1e-5 * k as f64,
            speed: 20.0 + (k % 13) as f64,
            covariance: [1e-4, -2e-6, 3e-6, 4e-7, -5e-8, 1e-2 + k as f64 * 1e-9],
            nis: (!k.is_multiple_of(3)).then_some(k as f64 * 0.5),
            iterations: (k % 4) as u8,
            flags: (k % 64) as u32,
        };
        let id = |k: usize| format!("car-{}", k / 10_000);
        let mut one = EstimateParquetWriter::new(Vec::new()).unwrap();
        for k in 0..n {
            one.write_str(&id(k), &estimate(k)).unwrap();
        }
        let expected = one.finish().unwrap();
        let mut groups = EstimateRowGroups::new(Vec::new()).unwrap();
        let mut rows = EstimateColumns::default();
        let mut pending = Vec::new();
        for k in 0..n {
            rows.push(&id(k), &estimate(k)).unwrap();
            if rows.len() == ROW_GROUP_ROWS || k + 1 == n {
                pending.push(groups.encoders(&mut rows).unwrap());
            }
        }
        assert_eq!(pending.len(), 3);
        let encoded: Vec<Vec<EncodedColumn>> = std::thread::scope(|scope| {
            let handles: Vec<Vec<_>> = pending
                .into_iter()
                .map(|group| {
                    group
                        .into_iter()
                        .rev()
                        .map(|column| scope.spawn(move || column.encode().unwrap()))
                        .collect()
                })
                .collect();
            handles
                .into_iter()
                .map(|group| {
                    let mut columns: Vec<EncodedColumn> =
                        group.into_iter().map(|h| h.join().unwrap()).collect();
                    columns.reverse();
                    columns
                })
                .collect()
        });
        for columns in encoded {
            groups.append(columns).unwrap();
        }
        assert!(groups.finish().unwrap() == expected);
    }
}
