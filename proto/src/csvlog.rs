//! The CSV log files of SPEC §7: sample logs (what vehicles sent, with
//! optional ground truth) and estimate logs (what the filter produced).
//!
//! Format rules (both files):
//!
//! - UTF-8, one header line then one record per line; `\n` or `\r\n`; a
//!   leading byte-order mark is ignored; blank lines are skipped.
//! - Columns are found by header name, in any order; unknown columns are
//!   ignored; a missing required column or a duplicated name is an error.
//! - Fields are separated by `,` and trimmed; there is no quoting beyond
//!   stripping one pair of enclosing `"` (no field of these files can
//!   contain a comma).
//! - `t` is seconds as a decimal (`12.345678`, `1e-3`), converted once, on
//!   reading, to integer microseconds by rounding the *decimal text* to the
//!   nearest microsecond, ties away from zero (see [`seconds_to_micros`]).
//!   Writers print microseconds exactly (see [`micros_to_seconds`]).
//! - Floats are printed in the shortest form that parses back to the same
//!   bits (`0.1`, `-2.5e-7`), so a written log reads back exactly.
//! - Sample logs: an empty measurement or truth field is an absent channel
//!   (`None`); a non-finite one (`NaN`, `inf`) is read as absent too.
//!   `steer` and `ax` are required and must be finite.
//!
//! Readers yield one `Result` per record, so one bad row does not stop the
//! file; every error carries its line number and column.
//!
//! ```
//! use sideslip_proto::csvlog::SampleLogReader;
//! let text = "t,vehicle_id,steer,ax,yaw_rate,ay,speed\n\
//!             0.01,car-1,0.02,0.1,0.003,,20.5\n\
//!             0.02,car-1,abc,0.1,,,\n";
//! let mut reader = SampleLogReader::new(text.as_bytes()).unwrap();
//! let first = reader.next().unwrap().unwrap();
//! assert_eq!(first.sample.t_us, 10_000);
//! assert_eq!(first.sample.ay, None);
//! let err = reader.next().unwrap().unwrap_err();
//! assert_eq!(err.line, 3);
//! assert!(err.to_string().contains("column `steer`"));
//! assert!(reader.next().is_none());
//! ```

use std::collections::HashMap;
use std::fmt;
use std::io::{self, BufRead, Write};

use crate::keys::{IdError, VehicleId};
use crate::messages::{Estimate, Sample};

/// The required columns of a sample log.
pub const SAMPLE_COLUMNS: [&str; 7] = ["vehicle_id", "t", "steer", "ax", "yaw_rate", "ay", "speed"];
/// The optional ground-truth columns of a sample log.
pub const TRUTH_COLUMNS: [&str; 3] = ["true_yaw_rate", "true_beta", "true_speed"];
/// The columns of an estimate log.
pub const ESTIMATE_COLUMNS: [&str; 14] = [
    "vehicle_id",
    "t",
    "yaw_rate",
    "beta",
    "speed",
    "p11",
    "p12",
    "p13",
    "p22",
    "p23",
    "p33",
    "nis",
    "iterations",
    "flags",
];

/// Ground truth of one sample (from a simulator), each `None` if absent.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    /// True yaw rate, rad/s.
    pub yaw_rate: Option<f64>,
    /// True sideslip angle, rad.
    pub beta: Option<f64>,
    /// True longitudinal speed, m/s.
    pub speed: Option<f64>,
}

/// One row of a sample log.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleRecord {
    /// The vehicle.
    pub vehicle_id: VehicleId,
    /// The sample (with `t_us` from the `t` column).
    pub sample: Sample,
    /// The truth columns (all `None` if the file has none).
    pub truth: Truth,
}

/// One row of an estimate log.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRecord {
    /// The vehicle.
    pub vehicle_id: VehicleId,
    /// The estimate (with `t_us` from the `t` column).
    pub estimate: Estimate,
}

/// What is wrong in a CSV log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CsvErrorKind {
    /// Reading failed.
    Io(String),
    /// The file has no header line.
    NoHeader,
    /// The header lacks required columns.
    MissingColumns(Vec<String>),
    /// The header names a column twice.
    DuplicateColumn(String),
    /// The record has another number of fields than the header.
    FieldCount {
        /// Fields in the header.
        expected: usize,
        /// Fields in this record.
        found: usize,
    },
    /// A required field is empty.
    Empty,
    /// The field is not a number.
    NotANumber(String),
    /// A required number is NaN or infinite.
    NonFinite(String),
    /// The field is not an unsigned integer in range (iterations: 0–255,
    /// flags: 0–4294967295).
    NotAnInteger(String),
    /// The time is not a decimal number of seconds, or is out of range.
    BadTime(String),
    /// A binary time (a Parquet `t` cell) that is not finite or does not
    /// fit an `i64` of microseconds; the text says which value and where.
    BadTimeValue(String),
    /// The vehicle id is invalid.
    VehicleId(IdError),
}

/// An error in a CSV log, with its place.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CsvError {
    /// 1-based line number (the header is line 1).
    pub line: u64,
    /// The column, if the error is about one field.
    pub column: Option<String>,
    /// What is wrong.
    pub kind: CsvErrorKind,
}

impl fmt::Display for CsvErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CsvErrorKind::Io(e) => write!(f, "read error: {e}"),
            CsvErrorKind::NoHeader => f.write_str("no header line; the first line must name the columns"),
            CsvErrorKind::MissingColumns(cols) => write!(
                f,
                "header lacks required column(s) {}; columns are found by name",
                cols.join(", ")
            ),
            CsvErrorKind::DuplicateColumn(c) => write!(f, "header names column `{c}` twice"),
            CsvErrorKind::FieldCount { expected, found } => write!(
                f,
                "{found} fields, but the header has {expected}; fields may not contain commas"
            ),
            CsvErrorKind::Empty => f.write_str("empty, but a value is required here"),
            CsvErrorKind::NotANumber(t) => write!(f, "`{t}` is not a number"),
            CsvErrorKind::NonFinite(t) => {
                write!(f, "`{t}` is not finite; this input must be a finite number")
            }
            CsvErrorKind::NotAnInteger(t) => {
                write!(f, "`{t}` is not an unsigned integer in range")
            }
            CsvErrorKind::BadTime(t) => write!(
                f,
                "`{t}` is not a time: give seconds as a decimal number such as 12.345678"
            ),
            CsvErrorKind::BadTimeValue(t) => write!(
                f,
                "{t}: a time must be finite and fit an i64 of microseconds (|t| < 9.2e12 s)"
            ),
            CsvErrorKind::VehicleId(e) => write!(f, "{e}"),
        }
    }
}

impl fmt::Display for CsvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}", self.line)?;
        if let Some(c) = &self.column {
            write!(f, ", column `{c}`")?;
        }
        write!(f, ": {}", self.kind)
    }
}

impl std::error::Error for CsvError {}

// ---------------------------------------------------------------------------
// Time conversion

/// Converts a decimal number of seconds to integer microseconds, rounding
/// the decimal text exactly (not via a binary float) to the nearest
/// microsecond, ties away from zero. Accepts an optional sign, digits with
/// an optional `.`, and an optional exponent (`e-3`). `None` if the text is
/// not such a number or the result does not fit an `i64`.
///
/// ```
/// use sideslip_proto::csvlog::seconds_to_micros;
/// assert_eq!(seconds_to_micros("1.2345675"), Some(1_234_568));
/// assert_eq!(seconds_to_micros("0.0000005"), Some(1));
/// assert_eq!(seconds_to_micros("0.00000049"), Some(0));
/// assert_eq!(seconds_to_micros("-0.0000005"), Some(-1));
/// assert_eq!(seconds_to_micros("1.5e-3"), Some(1_500));
/// assert_eq!(seconds_to_micros("nan"), None);
/// ```
pub fn seconds_to_micros(text: &str) -> Option<i64> {
    let s = text.trim();
    let (neg, s) = match s.as_bytes().first() {
        Some(b'-') => (true, &s[1..]),
        Some(b'+') => (false, &s[1..]),
        _ => (false, s),
    };
    let (mantissa, exp) = match s.find(['e', 'E']) {
        Some(i) => {
            let e: i64 = s[i + 1..].parse().ok()?;
            (&s[..i], e)
        }
        None => (s, 0),
    };
    let (int_part, frac_part) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    if int_part.is_empty() && frac_part.is_empty() {
        return None;
    }
    if !int_part
        .bytes()
        .chain(frac_part.bytes())
        .all(|b| b.is_ascii_digit())
    {
        return None;
    }
    if !(-400..=400).contains(&exp) {
        return None;
    }
    // value = digits × 10^(exp − frac_len); µs = digits × 10^shift.
    let digits: Vec<u8> = int_part
        .bytes()
        .chain(frac_part.bytes())
        .map(|b| b - b'0')
        .skip_while(|&d| d == 0)
        .collect();
    let shift = exp - frac_part.len() as i64 + 6;
    let mut magnitude: i128 = 0;
    let push = |m: i128, d: u8| -> Option<i128> {
        let v = m.checked_mul(10)?.checked_add(i128::from(d))?;
        (v <= i128::from(i64::MAX) + 1).then_some(v)
    };
    if shift >= 0 {
        for &d in &digits {
            magnitude = push(magnitude, d)?;
        }
        if !digits.is_empty() {
            for _ in 0..shift {
                magnitude = push(magnitude, 0)?;
            }
        }
    } else {
        let drop = usize::try_from(-shift).ok()?;
        let keep = digits.len().saturating_sub(drop);
        for &d in &digits[..keep] {
            magnitude = push(magnitude, d)?;
        }
        // The first dropped digit decides (ties away from zero); a dropped
        // position before the first digit is a leading zero.
        let first_dropped = if digits.len() >= drop { digits[keep] } else { 0 };
        if first_dropped >= 5 {
            magnitude += 1;
        }
    }
    let v = if neg { -magnitude } else { magnitude };
    i64::try_from(v).ok()
}

/// Formats integer microseconds as decimal seconds, exactly: `1234568` →
/// `"1.234568"`, `2000000` → `"2.0"`, `-1` → `"-0.000001"`.
///
/// ```
/// use sideslip_proto::csvlog::{micros_to_seconds, seconds_to_micros};
/// assert_eq!(micros_to_seconds(1_234_568), "1.234568");
/// assert_eq!(micros_to_seconds(-1), "-0.000001");
/// assert_eq!(seconds_to_micros(&micros_to_seconds(i64::MIN)), Some(i64::MIN));
/// ```
pub fn micros_to_seconds(us: i64) -> String {
    let mut out = Vec::with_capacity(24);
    push_micros(&mut out, us);
    String::from_utf8(out).unwrap_or_default()
}

/// Appends [`micros_to_seconds`] of `us` to `out`, without allocating.
pub fn push_micros(out: &mut Vec<u8>, us: i64) {
    if us < 0 {
        out.push(b'-');
    }
    let abs = us.unsigned_abs();
    push_unsigned(out, abs / 1_000_000);
    out.push(b'.');
    let mut frac = abs % 1_000_000;
    let mut digits = [b'0'; 6];
    for d in digits.iter_mut().rev() {
        *d = b'0' + (frac % 10) as u8;
        frac /= 10;
    }
    let kept = digits.iter().rposition(|&d| d != b'0').map_or(1, |last| last + 1);
    out.extend_from_slice(&digits[..kept]);
}

/// Appends the decimal digits of `n` to `out`.
fn push_unsigned(out: &mut Vec<u8>, mut n: u64) {
    let mut digits = [0u8; 20];
    let mut start = digits.len();
    loop {
        start -= 1;
        digits[start] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&digits[start..]);
}

/// Formats a float in the shortest form that parses back to the same value
/// (Rust's `{:?}`: `0.1`, `1e-7`, `NaN`, `inf`).
pub fn format_f64(x: f64) -> String {
    let mut out = Vec::with_capacity(24);
    push_f64(&mut out, x);
    String::from_utf8(out).unwrap_or_default()
}

/// Appends [`format_f64`] of `x` to `out`: the same bytes as Rust's `{:?}`,
/// from the shortest round-trip digits of `ryu` (several times faster, and
/// no allocation; values whose digits could tie take `{:?}`, see
/// [`may_tie`]). `{:?}` writes `0 < |x| < 10⁻⁴` and `|x| ≥ 10¹⁶` in
/// exponent form and everything else as a decimal with at least one
/// fractional digit; ryu agrees except for `10⁻⁵ ≤ |x| < 10⁻⁴`, which it
/// writes as `0.0000ddd` and which is rewritten here as `d.dde-5`.
pub fn push_f64(out: &mut Vec<u8>, x: f64) {
    if may_tie(x) {
        // Writing to a Vec cannot fail.
        let _ = write!(out, "{x:?}");
        return;
    }
    let mut buffer = ryu::Buffer::new();
    let text = buffer.format(x).as_bytes();
    let abs = x.abs();
    let exponent_form = (abs != 0.0 && abs < 1e-4) || abs >= 1e16;
    if !x.is_finite() || !exponent_form || text.contains(&b'e') {
        out.extend_from_slice(text);
        return;
    }
    // `[-]0.0000ddd` (four zeros: 10⁻⁵ ≤ |x| < 10⁻⁴) → `[-]d[.dd]e-5`.
    let (sign, rest) = match text.split_first() {
        Some((b'-', rest)) => (true, rest),
        _ => (false, text),
    };
    let digits = rest.strip_prefix(b"0.0000").unwrap_or(rest);
    if sign {
        out.push(b'-');
    }
    if let Some((first, more)) = digits.split_first() {
        out.push(*first);
        if !more.is_empty() {
            out.push(b'.');
            out.extend_from_slice(more);
        }
    }
    out.extend_from_slice(b"e-5");
}

/// Whether two shortest digit strings may be equally near `x`, where ryu
/// (ties to even) and `{:?}` (ties away) can differ: only when the exact
/// value of `x` has at most 18 significant digits (`m·2^e` with m odd and
/// e < 0 is `m·5^−e` over a power of ten), or `x` is an integer beyond
/// 2⁵³, whose neighbours are more than 1 apart. Such values (0.5, 22.25,
/// large integers) take `{:?}` itself.
fn may_tie(x: f64) -> bool {
    if !x.is_finite() || x == 0.0 {
        return false;
    }
    let bits = x.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1 << 52) - 1);
    let (mantissa, exponent) = if biased == 0 {
        (fraction, -1074)
    } else {
        (fraction | (1 << 52), biased - 1075)
    };
    let zeros = mantissa.trailing_zeros();
    let (odd, exponent) = (mantissa >> zeros, exponent + zeros as i32);
    if exponent >= 0 {
        return x.abs() >= 9_007_199_254_740_992.0;
    }
    let fives = exponent.unsigned_abs();
    fives <= 27 && u128::from(odd) * 5u128.pow(fives) < 10u128.pow(18)
}

/// Appends `x` as [`format_f64`] does if it is finite, nothing otherwise.
fn push_opt(out: &mut Vec<u8>, x: Option<f64>) {
    if let Some(v) = x.filter(|v| v.is_finite()) {
        push_f64(out, v);
    }
}

// ---------------------------------------------------------------------------
// Shared reading machinery

struct Lines<R> {
    reader: R,
    line_no: u64,
    buf: String,
    failed: bool,
}

impl<R: BufRead> Lines<R> {
    fn new(reader: R) -> Self {
        Self {
            reader,
            line_no: 0,
            buf: String::new(),
            failed: false,
        }
    }

    /// The next non-blank line (without its line ending), or `None` at the
    /// end; after an I/O error, `None` forever.
    fn next_line(&mut self) -> Option<Result<(u64, &str), CsvError>> {
        if self.failed {
            return None;
        }
        loop {
            self.buf.clear();
            match self.reader.read_line(&mut self.buf) {
                Ok(0) => return None,
                Ok(_) => {
                    self.line_no += 1;
                    let end = self.buf.trim_end_matches(['\n', '\r']).len();
                    let start = if self.line_no == 1 && self.buf.starts_with('\u{feff}') {
                        '\u{feff}'.len_utf8().min(end)
                    } else {
                        0
                    };
                    if self.buf[start..end].trim().is_empty() {
                        continue;
                    }
                    return Some(Ok((self.line_no, &self.buf[start..end])));
                }
                Err(e) => {
                    self.failed = true;
                    return Some(Err(CsvError {
                        line: self.line_no + 1,
                        column: None,
                        kind: CsvErrorKind::Io(e.to_string()),
                    }));
                }
            }
        }
    }
}

fn split_fields(line: &str) -> Vec<&str> {
    line.split(',')
        .map(|f| {
            let f = f.trim();
            f.strip_prefix('"').and_then(|g| g.strip_suffix('"')).unwrap_or(f)
        })
        .collect()
}

/// Column positions found from the header.
#[derive(Debug, Clone)]
struct Header {
    width: usize,
    index: HashMap<String, usize>,
    /// The position of each of [`KNOWN_COLUMNS`], looked up once.
    known: [Option<usize>; KNOWN_COLUMNS.len()],
}

/// Every column the readers look for; a [`Col`] is a place in this list.
const KNOWN_COLUMNS: [&str; 20] = [
    "vehicle_id",
    "t",
    "steer",
    "ax",
    "yaw_rate",
    "ay",
    "speed",
    "true_yaw_rate",
    "true_beta",
    "true_speed",
    "beta",
    "p11",
    "p12",
    "p13",
    "p22",
    "p23",
    "p33",
    "nis",
    "iterations",
    "flags",
];

/// A column the readers look for, by its place in [`KNOWN_COLUMNS`].
#[derive(Debug, Clone, Copy)]
struct Col(usize);

impl Col {
    /// The column of `name`, one of [`KNOWN_COLUMNS`] (checked when the
    /// constant is evaluated: see [`col!`]).
    const fn named(name: &str) -> Col {
        let mut i = 0;
        while i < KNOWN_COLUMNS.len() {
            if const_eq(KNOWN_COLUMNS[i], name) {
                return Col(i);
            }
            i += 1;
        }
        panic!("not one of KNOWN_COLUMNS")
    }

    fn name(self) -> &'static str {
        KNOWN_COLUMNS[self.0]
    }
}

/// The [`Col`] of a column name, found at compile time.
macro_rules! col {
    ($name:literal) => {
        const { Col::named($name) }
    };
}

const fn const_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

impl Header {
    fn read<R: BufRead>(lines: &mut Lines<R>, required: &[&str]) -> Result<Header, CsvError> {
        let (line_no, line) = match lines.next_line() {
            Some(r) => r?,
            None => {
                return Err(CsvError {
                    line: 1,
                    column: None,
                    kind: CsvErrorKind::NoHeader,
                })
            }
        };
        let fields = split_fields(line);
        let mut index = HashMap::new();
        for (i, name) in fields.iter().enumerate().filter(|(_, n)| !n.is_empty()) {
            if index.insert((*name).to_owned(), i).is_some() {
                return Err(CsvError {
                    line: line_no,
                    column: None,
                    kind: CsvErrorKind::DuplicateColumn((*name).to_owned()),
                });
            }
        }
        let missing: Vec<String> = required
            .iter()
            .filter(|c| !index.contains_key(**c))
            .map(|c| (*c).to_owned())
            .collect();
        if !missing.is_empty() {
            return Err(CsvError {
                line: line_no,
                column: None,
                kind: CsvErrorKind::MissingColumns(missing),
            });
        }
        let mut known = [None; KNOWN_COLUMNS.len()];
        for (slot, name) in known.iter_mut().zip(KNOWN_COLUMNS) {
            *slot = index.get(name).copied();
        }
        Ok(Header {
            width: fields.len(),
            index,
            known,
        })
    }

    fn has(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }
}

/// One record's fields, with helpers that turn a field into a typed value
/// or an error naming its line and column.
struct Row<'a> {
    line: u64,
    fields: Vec<&'a str>,
    header: &'a Header,
}

impl<'a> Row<'a> {
    fn new(line: u64, text: &'a str, header: &'a Header) -> Result<Row<'a>, CsvError> {
        let fields = split_fields(text);
        if fields.len() != header.width {
            return Err(CsvError {
                line,
                column: None,
                kind: CsvErrorKind::FieldCount {
                    expected: header.width,
                    found: fields.len(),
                },
            });
        }
        Ok(Row { line, fields, header })
    }

    fn err(&self, column: Col, kind: CsvErrorKind) -> CsvError {
        CsvError {
            line: self.line,
            column: Some(column.name().to_owned()),
            kind,
        }
    }

    /// The field of `column`, `None` if the file has no such column.
    fn get(&self, column: Col) -> Option<&'a str> {
        self.header.known[column.0].map(|i| self.fields[i])
    }

    fn required(&self, column: Col) -> Result<&'a str, CsvError> {
        match self.get(column) {
            Some(f) if !f.is_empty() => Ok(f),
            _ => Err(self.err(column, CsvErrorKind::Empty)),
        }
    }

    fn vehicle_id(&self) -> Result<VehicleId, CsvError> {
        let f = self.required(col!("vehicle_id"))?;
        VehicleId::new(f).map_err(|e| self.err(col!("vehicle_id"), CsvErrorKind::VehicleId(e)))
    }

    fn time(&self) -> Result<i64, CsvError> {
        let f = self.required(col!("t"))?;
        seconds_to_micros(f).ok_or_else(|| self.err(col!("t"), CsvErrorKind::BadTime(f.to_owned())))
    }

    fn number(&self, column: Col) -> Result<f64, CsvError> {
        let f = self.required(column)?;
        f.parse::<f64>()
            .map_err(|_| self.err(column, CsvErrorKind::NotANumber(f.to_owned())))
    }

    fn finite(&self, column: Col) -> Result<f64, CsvError> {
        let v = self.number(column)?;
        if v.is_finite() {
            Ok(v)
        } else {
            let text = self.get(column).unwrap_or_default().to_owned();
            Err(self.err(column, CsvErrorKind::NonFinite(text)))
        }
    }

    /// Empty or missing column → `None`; non-finite → `None` (absent).
    fn channel(&self, column: Col) -> Result<Option<f64>, CsvError> {
        match self.get(column) {
            None | Some("") => Ok(None),
            Some(_) => Ok(Some(self.number(column)?).filter(|v| v.is_finite())),
        }
    }

    /// Empty → `None`; any number (also non-finite) → `Some`.
    fn optional(&self, column: Col) -> Result<Option<f64>, CsvError> {
        match self.get(column) {
            None | Some("") => Ok(None),
            Some(_) => self.number(column).map(Some),
        }
    }

    fn unsigned<T: std::str::FromStr>(&self, column: Col) -> Result<T, CsvError> {
        let f = self.required(column)?;
        f.parse::<T>()
            .map_err(|_| self.err(column, CsvErrorKind::NotAnInteger(f.to_owned())))
    }
}

// ---------------------------------------------------------------------------
// Sample logs

/// The header of a sample log: where its columns are (see
/// [`SampleLogReader::continuing`]).
#[derive(Debug, Clone)]
pub struct SampleHeader(Header);

/// Reads a sample log record by record.
pub struct SampleLogReader<R> {
    lines: Lines<R>,
    header: Header,
}

impl<R: BufRead> SampleLogReader<R> {
    /// Reads the header. Fails if there is none, a column is duplicated or a
    /// required column (see [`SAMPLE_COLUMNS`]) is missing.
    pub fn new(reader: R) -> Result<Self, CsvError> {
        let mut lines = Lines::new(reader);
        let header = Header::read(&mut lines, &SAMPLE_COLUMNS)?;
        Ok(Self { lines, header })
    }

    /// The header this reader found, to read other pieces of the same file
    /// with [`SampleLogReader::continuing`].
    pub fn header(&self) -> SampleHeader {
        SampleHeader(self.header.clone())
    }

    /// Reads `reader`, a piece of a sample log whose header is `header`:
    /// the lines after line `lines_before` of the file (the header being
    /// line 1), numbered as in the whole file. A file cut at line ends
    /// into pieces read this way, in any order or in parallel, yields the
    /// records (and errors, with their lines) of reading it whole.
    pub fn continuing(reader: R, header: &SampleHeader, lines_before: u64) -> Self {
        let mut lines = Lines::new(reader);
        lines.line_no = lines_before;
        Self {
            lines,
            header: header.0.clone(),
        }
    }

    /// The line number of the record (or error) returned last; the header
    /// is line 1 and blank lines count.
    pub fn line(&self) -> u64 {
        self.lines.line_no
    }

    /// Whether the file has any of the truth columns.
    pub fn has_truth(&self) -> bool {
        TRUTH_COLUMNS.iter().any(|c| self.header.has(c))
    }

    fn parse(header: &Header, line: u64, text: &str) -> Result<SampleRecord, CsvError> {
        let row = Row::new(line, text, header)?;
        let vehicle_id = row.vehicle_id()?;
        let sample = Sample {
            t_us: row.time()?,
            steer: row.finite(col!("steer"))?,
            ax: row.finite(col!("ax"))?,
            yaw_rate: row.channel(col!("yaw_rate"))?,
            ay: row.channel(col!("ay"))?,
            speed: row.channel(col!("speed"))?,
        };
        let truth = Truth {
            yaw_rate: row.channel(col!("true_yaw_rate"))?,
            beta: row.channel(col!("true_beta"))?,
            speed: row.channel(col!("true_speed"))?,
        };
        Ok(SampleRecord {
            vehicle_id,
            sample,
            truth,
        })
    }
}

impl<R: BufRead> Iterator for SampleLogReader<R> {
    type Item = Result<SampleRecord, CsvError>;
    fn next(&mut self) -> Option<Self::Item> {
        Some(
            self.lines
                .next_line()?
                .and_then(|(line, text)| Self::parse(&self.header, line, text)),
        )
    }
}

/// Writes a sample log.
///
/// ```
/// use sideslip_proto::csvlog::{SampleLogReader, SampleLogWriter, SampleRecord, Truth};
/// use sideslip_proto::Sample;
/// let rec = SampleRecord {
///     vehicle_id: "car-1".parse().unwrap(),
///     sample: Sample { t_us: 1_500_000, steer: 0.1, ax: -0.25, yaw_rate: None, ay: Some(1.0), speed: Some(22.2) },
///     truth: Truth::default(),
/// };
/// let mut w = SampleLogWriter::new(Vec::new(), false).unwrap();
/// w.write(&rec).unwrap();
/// let text = w.into_inner().unwrap();
/// assert_eq!(String::from_utf8_lossy(&text),
///            "vehicle_id,t,steer,ax,yaw_rate,ay,speed\ncar-1,1.5,0.1,-0.25,,1.0,22.2\n");
/// let back = SampleLogReader::new(&text[..]).unwrap().next().unwrap().unwrap();
/// assert_eq!(back, rec);
/// ```
pub struct SampleLogWriter<W: Write> {
    out: W,
    truth: bool,
    /// One record's text, reused.
    line: Vec<u8>,
}

impl<W: Write> SampleLogWriter<W> {
    /// Writes the header; with `with_truth` also the truth columns.
    pub fn new(mut out: W, with_truth: bool) -> io::Result<Self> {
        let mut header = SAMPLE_COLUMNS.join(",");
        if with_truth {
            header.push(',');
            header.push_str(&TRUTH_COLUMNS.join(","));
        }
        writeln!(out, "{header}")?;
        Ok(Self {
            out,
            truth: with_truth,
            line: Vec::with_capacity(256),
        })
    }

    /// Writes one record (absent or non-finite channels as empty fields;
    /// the truth is written only if the writer was made `with_truth`).
    pub fn write(&mut self, rec: &SampleRecord) -> io::Result<()> {
        let s = &rec.sample;
        let line = &mut self.line;
        line.clear();
        line.extend_from_slice(rec.vehicle_id.as_str().as_bytes());
        line.push(b',');
        push_micros(line, s.t_us);
        line.push(b',');
        push_f64(line, s.steer);
        line.push(b',');
        push_f64(line, s.ax);
        for channel in [s.yaw_rate, s.ay, s.speed] {
            line.push(b',');
            push_opt(line, channel);
        }
        if self.truth {
            for channel in [rec.truth.yaw_rate, rec.truth.beta, rec.truth.speed] {
                line.push(b',');
                push_opt(line, channel);
            }
        }
        line.push(b'\n');
        self.out.write_all(line)
    }

    /// Flushes the output.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the output.
    pub fn into_inner(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

// ---------------------------------------------------------------------------
// Estimate logs

/// Reads an estimate log record by record.
pub struct EstimateLogReader<R> {
    lines: Lines<R>,
    header: Header,
}

impl<R: BufRead> EstimateLogReader<R> {
    /// Reads the header. Every column of [`ESTIMATE_COLUMNS`] is required
    /// (a `nis` field may be empty).
    pub fn new(reader: R) -> Result<Self, CsvError> {
        let mut lines = Lines::new(reader);
        let header = Header::read(&mut lines, &ESTIMATE_COLUMNS)?;
        Ok(Self { lines, header })
    }

    fn parse(header: &Header, line: u64, text: &str) -> Result<EstimateRecord, CsvError> {
        let row = Row::new(line, text, header)?;
        let vehicle_id = row.vehicle_id()?;
        let mut covariance = [0.0; 6];
        let columns = [
            col!("p11"),
            col!("p12"),
            col!("p13"),
            col!("p22"),
            col!("p23"),
            col!("p33"),
        ];
        for (c, column) in covariance.iter_mut().zip(columns) {
            *c = row.number(column)?;
        }
        let estimate = Estimate {
            t_us: row.time()?,
            yaw_rate: row.number(col!("yaw_rate"))?,
            beta: row.number(col!("beta"))?,
            speed: row.number(col!("speed"))?,
            covariance,
            nis: row.optional(col!("nis"))?,
            iterations: row.unsigned(col!("iterations"))?,
            flags: row.unsigned(col!("flags"))?,
        };
        Ok(EstimateRecord { vehicle_id, estimate })
    }
}

impl<R: BufRead> Iterator for EstimateLogReader<R> {
    type Item = Result<EstimateRecord, CsvError>;
    fn next(&mut self) -> Option<Self::Item> {
        Some(
            self.lines
                .next_line()?
                .and_then(|(line, text)| Self::parse(&self.header, line, text)),
        )
    }
}

/// Writes an estimate log.
///
/// ```
/// use sideslip_proto::csvlog::{EstimateLogReader, EstimateLogWriter};
/// use sideslip_proto::Estimate;
/// let id = "car-1".parse().unwrap();
/// let e = Estimate { t_us: 20_000, yaw_rate: 0.1, beta: -0.002, speed: 20.0,
///     covariance: [1e-4, 0.0, 0.0, 1e-6, 0.0, 0.01], nis: None, iterations: 3, flags: 0b100000 };
/// let mut w = EstimateLogWriter::new(Vec::new()).unwrap();
/// w.write(&id, &e).unwrap();
/// let text = w.into_inner().unwrap();
/// let back = EstimateLogReader::new(&text[..]).unwrap().next().unwrap().unwrap();
/// assert_eq!(back.estimate, e);
/// ```
pub struct EstimateLogWriter<W: Write> {
    out: W,
    /// One record's text, reused.
    line: Vec<u8>,
}

impl<W: Write> EstimateLogWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{}", ESTIMATE_COLUMNS.join(","))?;
        Ok(Self {
            out,
            line: Vec::with_capacity(320),
        })
    }

    /// Writes one estimate of `vehicle_id`.
    pub fn write(&mut self, vehicle_id: &VehicleId, e: &Estimate) -> io::Result<()> {
        let line = &mut self.line;
        line.clear();
        line.extend_from_slice(vehicle_id.as_str().as_bytes());
        line.push(b',');
        push_micros(line, e.t_us);
        for v in [e.yaw_rate, e.beta, e.speed].iter().chain(&e.covariance) {
            line.push(b',');
            push_f64(line, *v);
        }
        line.push(b',');
        if let Some(nis) = e.nis {
            push_f64(line, nis);
        }
        line.push(b',');
        push_unsigned(line, u64::from(e.iterations));
        line.push(b',');
        push_unsigned(line, u64::from(e.flags));
        line.push(b'\n');
        self.out.write_all(line)
    }

    /// Writes one [`EstimateRecord`].
    pub fn write_record(&mut self, rec: &EstimateRecord) -> io::Result<()> {
        self.write(&rec.vehicle_id, &rec.estimate)
    }

    /// Flushes the output.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the output.
    pub fn into_inner(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
