//! A worker's checkpoint writer: a thread that encodes the vehicles a
//! worker exported and writes them to the store, one transaction per
//! checkpoint, while the worker goes on stepping filters (SPEC §8,
//! checkpoints). The worker hands it a checkpoint in chunks
//! ([`Writer::records`], then [`Writer::commit`]); jobs are done in the
//! order they were sent, so a later record of a vehicle is never
//! overwritten by an earlier one. [`Writer::flush`] waits until every job
//! sent is done: the worker calls it before it writes to or reads from the
//! store itself (an eviction, a config set, the final checkpoint), so that
//! the store is up to date when it does.
//!
//! A checkpoint that cannot be written is logged and its vehicles are
//! handed back ([`Writer::take_failed`]): the worker marks them changed
//! again, and the next checkpoint retries them.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;

use sideslip_proto::VehicleId;

use super::store::Store;
use super::vehicle::Vehicle;

/// What the writer thread is asked to do.
enum Job {
    /// Records of the checkpoint being gathered.
    Records(Vec<(VehicleId, Vehicle)>),
    /// Write the records gathered so far in one transaction; then say so
    /// on the sender, if any.
    Commit(Option<Sender<()>>),
}

/// The worker's side of its checkpoint writer thread.
pub struct Writer {
    jobs: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    failed: Receiver<Vec<VehicleId>>,
    /// Jobs sent since the last [`Writer::flush`].
    unflushed: bool,
}

impl Writer {
    /// Starts the writer thread of worker `index` on `store`.
    pub fn start(index: usize, store: Arc<Store>) -> std::io::Result<Writer> {
        let (jobs, queue) = channel();
        let (report, failed) = channel();
        let thread = std::thread::Builder::new()
            .name(format!("sideslip-checkpoint-{index}"))
            .spawn(move || write_jobs(index, &store, &queue, &report))?;
        Ok(Writer {
            jobs: Some(jobs),
            thread: Some(thread),
            failed,
            unflushed: false,
        })
    }

    /// Hands over records of the checkpoint being gathered.
    pub fn records(&mut self, records: Vec<(VehicleId, Vehicle)>) {
        if !records.is_empty() {
            self.send(Job::Records(records));
        }
    }

    /// Ends the checkpoint being gathered: its records are written in one
    /// transaction, in the background.
    pub fn commit(&mut self) {
        self.send(Job::Commit(None));
    }

    /// Waits until every job sent so far is done (nothing to wait for if
    /// nothing was sent since the last flush).
    pub fn flush(&mut self) {
        if !self.unflushed {
            return;
        }
        let (done, wait) = channel();
        self.send(Job::Commit(Some(done)));
        // An error means the thread is gone (it panicked): nothing left to wait for.
        let _ = wait.recv();
        self.unflushed = false;
    }

    /// The vehicles of the checkpoints that could not be written since the
    /// last call.
    pub fn take_failed(&mut self) -> Vec<VehicleId> {
        self.failed.try_iter().flatten().collect()
    }

    fn send(&mut self, job: Job) {
        if let Some(jobs) = &self.jobs {
            if jobs.send(job).is_err() {
                tracing::error!("the checkpoint writer is gone: a checkpoint is not written");
            }
            self.unflushed = true;
        }
    }
}

impl Drop for Writer {
    /// Lets the thread finish the jobs sent and waits for it.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The writer thread: gathers records and writes them at each commit.
fn write_jobs(index: usize, store: &Store, queue: &Receiver<Job>, report: &Sender<Vec<VehicleId>>) {
    let mut gathered: Vec<(VehicleId, Vehicle)> = Vec::new();
    for job in queue {
        match job {
            Job::Records(records) => gathered.extend(records),
            Job::Commit(done) => {
                if !gathered.is_empty() {
                    let records = std::mem::take(&mut gathered);
                    match store.save(records.iter().map(|(id, v)| (id.as_str(), v))) {
                        Ok(n) => log_written(index, n, records.iter().map(|(_, v)| v)),
                        Err(e) => {
                            tracing::error!(worker = index, "checkpoint failed, will retry: {e}");
                            let _ = report.send(records.into_iter().map(|(id, _)| id).collect());
                        }
                    }
                }
                if let Some(done) = done {
                    let _ = done.send(());
                }
            }
        }
    }
}

/// Logs a checkpoint of `vehicles` written by worker `worker`, with the
/// newest estimate it holds: how a log (and cli/tests/serve_process.rs)
/// tells that a given sample is on disk.
pub fn log_written<'a>(worker: usize, vehicles: usize, written: impl IntoIterator<Item = &'a Vehicle>) {
    if vehicles == 0 {
        return;
    }
    let newest_t_us = written
        .into_iter()
        .filter_map(|v| v.books.last.map(|e| e.t_us))
        .max();
    tracing::debug!(
        worker,
        vehicles,
        newest_t_us = newest_t_us.unwrap_or(i64::MIN),
        "checkpoint written"
    );
}
