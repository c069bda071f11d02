//! Rejected rows of a batch run, counted by reason, with the first few
//! places (file and line) of each; vehicles the identification gave no fit
//! for; and the run's summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use sideslip_estimator::{FilterKind, SampleError};
use sideslip_proto::csvlog::{CsvError, CsvErrorKind};

use super::estimate::{piece_samples, EngineStats, Method, MAX_LANE_ROWS};
use super::input::LayoutRead;
use super::spill::{Origin, SortStats};

/// How many examples are kept per reason: the first rows, by file and line.
pub const EXAMPLES_PER_REASON: usize = 3;

/// Why a row was not estimated. The names are those of the wire's
/// `RejectReason` where one applies, plus the CSV-specific ones.
pub fn reason_of_parse_error(e: &CsvError) -> &'static str {
    let column = e.column.as_deref();
    match &e.kind {
        CsvErrorKind::FieldCount { .. } => "malformed_row",
        CsvErrorKind::VehicleId(_) => "invalid_vehicle_id",
        CsvErrorKind::Empty if column == Some("vehicle_id") => "invalid_vehicle_id",
        CsvErrorKind::BadTime(_) | CsvErrorKind::BadTimeValue(_) => "bad_time",
        CsvErrorKind::Empty if column == Some("t") => "bad_time",
        CsvErrorKind::NonFinite(_) => "non_finite_input",
        _ => "bad_number",
    }
}

/// The reason of a sample the tracker rejected (wire names).
pub fn reason_of_sample_error(e: &SampleError) -> &'static str {
    match e {
        SampleError::NonFiniteInput { .. } => "non_finite_input",
        SampleError::ImplausibleInput { .. } => "implausible_input",
        SampleError::OutOfOrder { .. } => "out_of_order",
        SampleError::Duplicate { .. } => "duplicate",
    }
}

/// One reason's count and its first examples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReasonCount {
    /// Rows rejected for this reason.
    pub count: u64,
    /// The first [`EXAMPLES_PER_REASON`] of them by (file, line), with
    /// what was wrong.
    pub examples: Vec<(Origin, String)>,
}

/// Rejected rows by reason.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rejections {
    /// Counts by reason name.
    pub by_reason: BTreeMap<&'static str, ReasonCount>,
}

impl Rejections {
    /// Counts one rejected row; `message` is made only if it is kept.
    pub fn add(&mut self, reason: &'static str, origin: Origin, message: impl FnOnce() -> String) {
        let entry = self.by_reason.entry(reason).or_default();
        entry.count += 1;
        let examples = &mut entry.examples;
        if examples.len() < EXAMPLES_PER_REASON || examples.last().is_some_and(|(o, _)| origin < *o) {
            let at = examples.partition_point(|(o, _)| *o < origin);
            examples.insert(at, (origin, message()));
            examples.truncate(EXAMPLES_PER_REASON);
        }
    }

    /// Adds `other`'s counts; keeps the first examples of both.
    pub fn merge(&mut self, other: Rejections) {
        for (reason, theirs) in other.by_reason {
            let entry = self.by_reason.entry(reason).or_default();
            entry.count += theirs.count;
            entry.examples.extend(theirs.examples);
            entry.examples.sort_by_key(|(o, _)| *o);
            entry.examples.truncate(EXAMPLES_PER_REASON);
        }
    }

    /// Rejected rows in all.
    pub fn total(&self) -> u64 {
        self.by_reason.values().map(|r| r.count).sum()
    }
}

/// What `--identify` did: where it wrote, and the vehicles it gave no fit
/// for, counted by status with the first few (in output order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IdentifyReport {
    /// The directory of the config files.
    pub dir: PathBuf,
    /// The identification table.
    pub table: PathBuf,
    /// Vehicles identified (a config file each).
    pub identified: u64,
    /// With `--tune`: the tuning table.
    pub tuning_table: Option<PathBuf>,
    /// Vehicles whose noise was fitted (a config file each).
    pub tuned: u64,
    /// Vehicles the tuning gave no fit for (their reasons are in the table).
    pub not_tuned: u64,
    /// Vehicles not identified, by status (`no_excitation`, …).
    pub failed: BTreeMap<&'static str, u64>,
    /// The first [`EXAMPLES_PER_REASON`] of them: vehicle and why.
    pub examples: Vec<(String, String)>,
}

impl IdentifyReport {
    /// Counts a vehicle not identified; `message` is made only if it is kept.
    pub fn add_failure(&mut self, status: &'static str, vehicle: &str, message: impl FnOnce() -> String) {
        *self.failed.entry(status).or_default() += 1;
        if self.examples.len() < EXAMPLES_PER_REASON {
            self.examples.push((vehicle.to_owned(), message()));
        }
    }

    /// Adds a later bucket's failures (its examples come after ours).
    pub fn merge(&mut self, other: IdentifyReport) {
        for (status, n) in other.failed {
            *self.failed.entry(status).or_default() += n;
        }
        self.examples.extend(other.examples);
        self.examples.truncate(EXAMPLES_PER_REASON);
    }
}

/// The lines on rejected rows: the count, and by reason the count and the
/// first examples, each with its file (of `files`, by index) and line.
pub fn render_rejections(rejections: &Rejections, files: &[PathBuf], s: &mut String) {
    let total = rejections.total();
    if total == 0 {
        let _ = writeln!(s, "rejected rows: none");
        return;
    }
    let _ = writeln!(s, "rejected rows: {total}");
    for (reason, r) in &rejections.by_reason {
        let _ = writeln!(s, "  {reason}: {}", r.count);
        for (origin, message) in &r.examples {
            let file = files
                .get(origin.file as usize)
                .map(|p| p.display().to_string())
                .unwrap_or_default();
            let _ = writeln!(s, "    {file}:{}: {message}", origin.line);
        }
    }
}

/// What a run read of its inputs.
#[derive(Debug, Clone, Default)]
pub struct InputRead {
    /// Bytes read from the input files (headers and footers included).
    pub read_bytes: u64,
    /// Bytes of all the input files, those of buckets left out included.
    pub total_bytes: u64,
    /// Files of a bucketed layout left out: none of the partition's
    /// vehicles can be in them.
    pub skipped_files: usize,
    /// The bucketed layouts among the inputs, and the buckets read.
    pub layouts: Vec<LayoutRead>,
    /// Partitions that read more than their share of a layout.
    pub warnings: Vec<String>,
}

/// What a batch run did.
#[derive(Debug, Clone)]
pub struct Summary {
    /// What was read of the inputs.
    pub input: InputRead,
    /// Input files read, in index order (the `file` of an [`Origin`]).
    pub files: Vec<PathBuf>,
    /// Rows read (data rows, parsed or not).
    pub rows: u64,
    /// Rows of vehicles in this partition, after parsing.
    pub samples: u64,
    /// Vehicles estimated.
    pub vehicles: u64,
    /// Estimates written.
    pub estimates: u64,
    /// Rows rejected, by reason.
    pub rejections: Rejections,
    /// Buckets the rows were spilled into, and how many of them needed the
    /// external merge sort, and its runs.
    pub buckets: usize,
    /// Buckets sorted by external merge.
    pub external_buckets: usize,
    /// Sorted runs written by the external merges, and the vehicles found
    /// already in time order (not sorted) and sorted.
    pub sort: SortStats,
    /// Wall time of the whole run.
    pub wall: Duration,
    /// Wall time of the phases: reading and spilling, sorting and
    /// estimating (with the join of the buckets done so far), and the rest
    /// of the join once the last bucket is estimated.
    pub phases: [Duration; 3],
    /// The filter kind of every vehicle.
    pub filter: FilterKind,
    /// How the estimates were made.
    pub method: Method,
    /// What the estimation did, vehicle by vehicle.
    pub engine: EngineStats,
    /// What `--identify` did.
    pub identify: Option<IdentifyReport>,
}

impl Summary {
    /// The human-readable summary printed at the end of a run.
    pub fn render(&self) -> String {
        let seconds = self.wall.as_secs_f64();
        let rate = if seconds > 0.0 {
            self.samples as f64 / seconds
        } else {
            0.0
        };
        let mut s = String::new();
        let _ = writeln!(
            s,
            "batch: {} vehicles, {} samples, {} estimates from {} rows of {} file(s) in {:.2} s ({:.0} samples/s)",
            self.vehicles,
            self.samples,
            self.estimates,
            self.rows,
            self.files.len(),
            seconds,
            rate
        );
        let _ = writeln!(
            s,
            "sort: {} buckets, {} sorted by external merge ({} runs), {} vehicles already in time order (not sorted), {} sorted; read {:.2} s, sort and estimate {:.2} s, join {:.2} s",
            self.buckets,
            self.external_buckets,
            self.sort.runs,
            self.sort.in_order,
            self.sort.sorted,
            self.phases[0].as_secs_f64(),
            self.phases[1].as_secs_f64(),
            self.phases[2].as_secs_f64()
        );
        self.render_input(&mut s);
        self.render_estimation(&mut s);
        render_rejections(&self.rejections, &self.files, &mut s);
        self.render_identification(&mut s);
        s
    }

    /// The lines on what was read of the inputs.
    fn render_input(&self, s: &mut String) {
        let input = &self.input;
        let percent = if input.total_bytes > 0 {
            100.0 * input.read_bytes as f64 / input.total_bytes as f64
        } else {
            0.0
        };
        let _ = write!(
            s,
            "input: {} bytes read of {} bytes of input files ({percent:.1} %)",
            input.read_bytes, input.total_bytes
        );
        for layout in &input.layouts {
            let _ = write!(
                s,
                "; bucketed layout {}: {} of {} buckets read",
                layout.dir.display(),
                layout.read.len(),
                layout.buckets
            );
        }
        if input.skipped_files > 0 {
            let _ = write!(s, ", {} files left out", input.skipped_files);
        }
        let _ = writeln!(s);
        for warning in &input.warnings {
            let _ = writeln!(s, "warning: {warning}");
        }
    }

    /// The line on how the estimates were made.
    fn render_estimation(&self, s: &mut String) {
        let e = &self.engine;
        let kind = self.filter.name();
        match self.method {
            Method::Lanes => {
                let _ = write!(
                    s,
                    "estimates: filtered by {kind}, {} vehicles stepped together in lanes",
                    e.in_lanes
                );
                if e.by_tracker > 0 {
                    let _ = write!(
                        s,
                        ", {} with more than {MAX_LANE_ROWS} rows by a tracker each",
                        e.by_tracker
                    );
                }
                let _ = writeln!(s);
            }
            Method::Tracker => {
                let _ = writeln!(
                    s,
                    "estimates: filtered by {kind}, one tracker per vehicle (the lanes kernel does not cover this filter kind or its options)"
                );
            }
            Method::Smooth(method) => {
                let _ = write!(
                    s,
                    "estimates: SMOOTHED by {} behind the {kind} filter ({} vehicles, {} segments); the estimate log holds smoothed estimates (nis empty), not filtered ones",
                    method.name(),
                    e.smoothed,
                    e.segments
                );
                if e.split > 0 {
                    let piece = piece_samples(method);
                    let _ = write!(
                        s,
                        "; {} vehicles longer than {piece} samples were smoothed in pieces of that many, each from a fresh start",
                        e.split
                    );
                }
                if e.failed_pieces > 0 {
                    let _ = write!(
                        s,
                        "; {} pieces could not be smoothed (rejected rows: smoothing_failed)",
                        e.failed_pieces
                    );
                }
                let _ = writeln!(s);
            }
        }
    }

    /// The lines on what `--identify` did.
    fn render_identification(&self, s: &mut String) {
        let Some(report) = &self.identify else {
            return;
        };
        let failed: u64 = report.failed.values().sum();
        let _ = writeln!(
            s,
            "identification: {} of {} vehicles identified, a vehicle config each in {}; table {}",
            report.identified,
            report.identified + failed,
            report.dir.display(),
            report.table.display()
        );
        if failed > 0 {
            let by_status: Vec<String> = report.failed.iter().map(|(k, n)| format!("{k}: {n}")).collect();
            let _ = writeln!(s, "  not identified: {failed} ({})", by_status.join(", "));
            for (vehicle, message) in &report.examples {
                let _ = writeln!(s, "    {vehicle}: {message}");
            }
        }
        if let Some(table) = &report.tuning_table {
            let _ = writeln!(
                s,
                "tuning: noise fitted for {} of {} vehicles, into the same config files; table {}",
                report.tuned,
                report.tuned + report.not_tuned,
                table.display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_first_examples_whatever_the_order_of_arrival() {
        let origins: Vec<Origin> = [9, 3, 7, 1, 8, 2].map(|line| Origin { file: 0, line }).to_vec();
        let mut one = Rejections::default();
        for o in &origins {
            one.add("duplicate", *o, || format!("line {}", o.line));
        }
        let mut split = Rejections::default();
        let mut other = Rejections::default();
        for (i, o) in origins.iter().enumerate() {
            let target = if i.is_multiple_of(2) {
                &mut split
            } else {
                &mut other
            };
            target.add("duplicate", *o, || format!("line {}", o.line));
        }
        split.merge(other);
        assert_eq!(one, split);
        let kept: Vec<u64> = one.by_reason["duplicate"]
            .examples
            .iter()
            .map(|(o, _)| o.line)
            .collect();
        assert_eq!(kept, [1, 2, 3]);
        assert_eq!(one.total(), 6);
    }
}
