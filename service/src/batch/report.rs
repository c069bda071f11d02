//! Rejected rows of a batch run, counted by reason, with the first few
//! places (file and line) of each, and the run's summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use sideslip_estimator::SampleError;
use sideslip_proto::csvlog::{CsvError, CsvErrorKind};

use super::spill::Origin;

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
        CsvErrorKind::BadTime(_) => "bad_time",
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

/// What a batch run did.
#[derive(Debug, Clone)]
pub struct Summary {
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
    /// Sorted runs written by the external merges.
    pub runs: u64,
    /// Wall time of the whole run.
    pub wall: Duration,
    /// Wall time of the phases: reading and spilling, sorting and
    /// estimating, joining the output.
    pub phases: [Duration; 3],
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
            "sort: {} buckets, {} sorted by external merge ({} runs); read {:.2} s, sort and estimate {:.2} s, join {:.2} s",
            self.buckets,
            self.external_buckets,
            self.runs,
            self.phases[0].as_secs_f64(),
            self.phases[1].as_secs_f64(),
            self.phases[2].as_secs_f64()
        );
        let total = self.rejections.total();
        if total == 0 {
            let _ = writeln!(s, "rejected rows: none");
        } else {
            let _ = writeln!(s, "rejected rows: {total}");
            for (reason, r) in &self.rejections.by_reason {
                let _ = writeln!(s, "  {reason}: {}", r.count);
                for (origin, message) in &r.examples {
                    let file = self
                        .files
                        .get(origin.file as usize)
                        .map(|p| p.display().to_string())
                        .unwrap_or_default();
                    let _ = writeln!(s, "    {file}:{}: {message}", origin.line);
                }
            }
        }
        s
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
