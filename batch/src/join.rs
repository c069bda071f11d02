//! The join of a batch run: the buckets' estimates into the one estimate
//! log, in bucket order, while later buckets are still being estimated.
//!
//! A worker that finishes a bucket hands its output ([`BucketOutput`]) to
//! the [`OrderedJoin`] with the bucket's place in the order. The output of
//! the next place is joined at once (and any that waited behind it); an
//! output that comes early waits in memory, up to the join's waiting
//! limit, or else is written to a part file by its worker and read back in
//! its turn. So the log is always in bucket order, whatever order the
//! buckets finish in, and memory stays bounded.
//!
//! A CSV log is the buckets' text one after the other. A Parquet log is cut
//! into row groups of [`ROW_GROUP_ROWS`] rows across the buckets, as one
//! writer fed all rows would cut it; each full row group's columns are
//! encoded by the worker that filled it, outside the join's lock, and the
//! encoded groups are written in order. The bytes are those of one
//! [`EstimateParquetWriter`](sideslip_proto::parquetlog::EstimateParquetWriter)
//! fed the same rows, and do not depend on the number of buckets, jobs or
//! the memory budget.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[cfg(feature = "parquet")]
use sideslip_convert::wire_estimate;
#[cfg(feature = "parquet")]
use sideslip_proto::parquetlog::{
    ColumnEncoder, EncodedColumn, EstimateColumns, EstimateRowGroups, ROW_GROUP_ROWS,
};

use crate::output::{BucketOutput, OutputFormat};

/// The estimate log being joined; shared by the workers.
pub struct OrderedJoin {
    state: Mutex<JoinState>,
    /// Most bytes of outputs that may wait in memory for an earlier bucket.
    waiting_limit: u64,
    path: PathBuf,
}

struct JoinState {
    /// The place of the next output to join.
    next: usize,
    /// Outputs that came before their turn, by place.
    waiting: BTreeMap<usize, BucketOutput>,
    /// Their bytes in memory.
    waiting_bytes: u64,
    sink: Sink,
}

enum Sink {
    Csv(BufWriter<File>),
    #[cfg(feature = "parquet")]
    Parquet(Box<ParquetSink>),
}

/// A Parquet log's row groups: the one being filled, and those encoded
/// but not yet written (their turn has not come).
#[cfg(feature = "parquet")]
struct ParquetSink {
    writer: EstimateRowGroups<BufWriter<File>>,
    filling: EstimateColumns,
    /// Row groups handed out to be encoded.
    handed: usize,
    /// Row groups written.
    written: usize,
    /// Encoded row groups waiting for their turn, by number.
    encoded: BTreeMap<usize, Vec<EncodedColumn>>,
}

/// A full row group to encode outside the lock: its number and its
/// columns' encoders.
#[cfg(feature = "parquet")]
type GroupToEncode = (usize, Vec<ColumnEncoder>);
#[cfg(not(feature = "parquet"))]
type GroupToEncode = ();

impl OrderedJoin {
    /// Starts the estimate log at `path`; at most `waiting_limit` bytes of
    /// finished outputs wait in memory.
    pub fn create(path: &Path, format: OutputFormat, waiting_limit: u64) -> Result<OrderedJoin, String> {
        let fail = |e: &dyn std::fmt::Display| format!("cannot write {}: {e}", path.display());
        let file = File::create(path).map_err(|e| fail(&e))?;
        let mut out = BufWriter::with_capacity(256 * 1024, file);
        let sink = match format {
            OutputFormat::Csv => {
                sideslip_proto::csvlog::EstimateLogWriter::new(&mut out).map_err(|e| fail(&e))?;
                Sink::Csv(out)
            }
            #[cfg(feature = "parquet")]
            OutputFormat::Parquet => Sink::Parquet(Box::new(ParquetSink {
                writer: EstimateRowGroups::new(out).map_err(|e| fail(&e))?,
                filling: EstimateColumns::default(),
                handed: 0,
                written: 0,
                encoded: BTreeMap::new(),
            })),
            #[cfg(not(feature = "parquet"))]
            OutputFormat::Parquet => return Err(fail(&crate::output::NO_PARQUET)),
        };
        Ok(OrderedJoin {
            state: Mutex::new(JoinState {
                next: 0,
                waiting: BTreeMap::new(),
                waiting_bytes: 0,
                sink,
            }),
            waiting_limit,
            path: path.to_owned(),
        })
    }

    fn fail(&self, e: &dyn std::fmt::Display) -> String {
        format!("cannot write {}: {e}", self.path.display())
    }

    fn lock(&self) -> Result<std::sync::MutexGuard<'_, JoinState>, String> {
        self.state
            .lock()
            .map_err(|_| self.fail(&"a joining thread panicked"))
    }

    /// Hands over the output of the bucket at `place` (places 0, 1, … each
    /// handed over once). It is joined now if its turn has come, else kept
    /// to wait if there is room; `Some(output)` gives it back when there is
    /// none: the caller writes it to a part file
    /// ([`BucketOutput::into_part`]) and hands that over instead, which is
    /// always taken.
    pub fn deliver(&self, place: usize, output: BucketOutput) -> Result<Option<BucketOutput>, String> {
        let groups = {
            let mut state = self.lock()?;
            if place != state.next {
                let bytes = output.memory_bytes();
                if bytes > 0 && state.waiting_bytes + bytes > self.waiting_limit {
                    return Ok(Some(output));
                }
                state.waiting_bytes += bytes;
                state.waiting.insert(place, output);
                return Ok(None);
            }
            let mut groups = Vec::new();
            let mut output = output;
            loop {
                self.append(&mut state.sink, output, &mut groups)?;
                state.next += 1;
                let next = state.next;
                match state.waiting.remove(&next) {
                    Some(o) => {
                        state.waiting_bytes -= o.memory_bytes();
                        output = o;
                    }
                    None => break,
                }
            }
            groups
        };
        self.encode(groups)?;
        Ok(None)
    }

    /// Appends one output to the log; full row groups of a Parquet log are
    /// added to `groups` to be encoded.
    fn append(
        &self,
        sink: &mut Sink,
        output: BucketOutput,
        groups: &mut Vec<GroupToEncode>,
    ) -> Result<(), String> {
        let fail = |e: &dyn std::fmt::Display| self.fail(e);
        match sink {
            Sink::Csv(out) => {
                let _ = groups;
                match output {
                    BucketOutput::Empty => {}
                    BucketOutput::Csv { text, body } => out.write_all(&text[body..]).map_err(|e| fail(&e))?,
                    BucketOutput::Part(part) => {
                        let file = File::open(&part).map_err(|e| fail(&e))?;
                        let mut reader = BufReader::with_capacity(256 * 1024, file);
                        let mut header = Vec::new();
                        reader.read_until(b'\n', &mut header).map_err(|e| fail(&e))?;
                        io::copy(&mut reader, out).map_err(|e| fail(&e))?;
                        drop(reader);
                        std::fs::remove_file(&part).map_err(|e| fail(&e))?;
                    }
                    BucketOutput::Estimates { .. } => return Err(fail(&"estimates for a CSV log")),
                }
            }
            #[cfg(feature = "parquet")]
            Sink::Parquet(sink) => match output {
                BucketOutput::Empty => {}
                BucketOutput::Estimates { vehicles, estimates } => {
                    let mut rows = estimates.iter();
                    for (vehicle, count) in &vehicles {
                        for e in rows.by_ref().take(*count) {
                            sink.push(vehicle, &wire_estimate(e), groups)
                                .map_err(|e| fail(&e))?;
                        }
                    }
                }
                BucketOutput::Part(part) => {
                    let file = File::open(&part).map_err(|e| fail(&e))?;
                    let mut reader = BufReader::with_capacity(256 * 1024, file);
                    let mut id = Vec::with_capacity(128);
                    while let Some(e) =
                        crate::output::decode_estimate(&mut reader, &mut id).map_err(|e| fail(&e))?
                    {
                        let vehicle = std::str::from_utf8(&id).map_err(|e| fail(&e))?;
                        sink.push(vehicle, &wire_estimate(&e), groups)
                            .map_err(|e| fail(&e))?;
                    }
                    drop(reader);
                    std::fs::remove_file(&part).map_err(|e| fail(&e))?;
                }
                BucketOutput::Csv { .. } => return Err(fail(&"CSV text for a Parquet log")),
            },
        }
        Ok(())
    }

    /// Encodes full row groups (their columns in parallel) and writes
    /// those whose turn has come.
    #[cfg(feature = "parquet")]
    fn encode(&self, groups: Vec<GroupToEncode>) -> Result<(), String> {
        use rayon::prelude::*;
        for (number, encoders) in groups {
            let columns = encoders
                .into_par_iter()
                .map(ColumnEncoder::encode)
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| self.fail(&e))?;
            let mut state = self.lock()?;
            let Sink::Parquet(sink) = &mut state.sink else {
                return Err(self.fail(&"row groups for a CSV log"));
            };
            sink.encoded.insert(number, columns);
            sink.write_ready().map_err(|e| self.fail(&e))?;
        }
        Ok(())
    }

    #[cfg(not(feature = "parquet"))]
    fn encode(&self, _groups: Vec<GroupToEncode>) -> Result<(), String> {
        Ok(())
    }

    /// Writes the rest and closes the log, once every place has been
    /// handed over (`places` of them).
    pub fn finish(self, places: usize) -> Result<(), String> {
        let state = self
            .state
            .into_inner()
            .map_err(|_| format!("cannot write {}: a joining thread panicked", self.path.display()))?;
        let fail = |e: &dyn std::fmt::Display| format!("cannot write {}: {e}", self.path.display());
        if state.next != places || !state.waiting.is_empty() {
            return Err(fail(&format!("{} of {places} bucket outputs joined", state.next)));
        }
        let file = match state.sink {
            Sink::Csv(mut out) => {
                out.flush().map_err(|e| fail(&e))?;
                out.into_inner().map_err(|e| fail(&e.error()))?
            }
            #[cfg(feature = "parquet")]
            Sink::Parquet(mut sink) => {
                if !sink.filling.is_empty() {
                    use rayon::prelude::*;
                    let encoders = sink.writer.encoders(&mut sink.filling).map_err(|e| fail(&e))?;
                    let columns = encoders
                        .into_par_iter()
                        .map(ColumnEncoder::encode)
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(|e| fail(&e))?;
                    sink.encoded.insert(sink.handed, columns);
                    sink.handed += 1;
                    sink.write_ready().map_err(|e| fail(&e))?;
                }
                if sink.written != sink.handed {
                    return Err(fail(&"a row group was not encoded"));
                }
                let out = sink.writer.finish().map_err(|e| fail(&e))?;
                out.into_inner().map_err(|e| fail(&e.error()))?
            }
        };
        file.sync_all().map_err(|e| fail(&e))
    }
}

#[cfg(feature = "parquet")]
impl ParquetSink {
    /// Appends one row; a full row group goes to `groups`.
    fn push(
        &mut self,
        vehicle: &str,
        e: &sideslip_proto::Estimate,
        groups: &mut Vec<GroupToEncode>,
    ) -> Result<(), sideslip_proto::parquetlog::ParquetLogError> {
        self.filling.push(vehicle, e)?;
        if self.filling.len() == ROW_GROUP_ROWS {
            groups.push((self.handed, self.writer.encoders(&mut self.filling)?));
            self.handed += 1;
        }
        Ok(())
    }

    /// Writes the encoded row groups whose turn has come.
    fn write_ready(&mut self) -> Result<(), sideslip_proto::parquetlog::ParquetLogError> {
        while let Some(columns) = self.encoded.remove(&self.written) {
            self.writer.append(columns)?;
            self.written += 1;
        }
        Ok(())
    }
}
