//! Routing of vehicles to workers: the **stable** partition hash of the
//! vehicle id ([`fnv1a64`], the same in every process and every build)
//! picks one of the N worker queues. Every
//! message about a vehicle goes to the same worker, so its samples are
//! processed in order, by one thread, without locks (SPEC §8).
//!
//! The queues are bounded: [`WorkerQueues::send`] waits for room, which is how
//! a slow worker pushes back on intake and, through Zenoh's congestion
//! control, on the publishers. Every command sent is counted in its
//! worker's queue depth ([`Stats::queued`]) until the worker takes it.

use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;

use sideslip_proto::partition::fnv1a64;
use sideslip_proto::VehicleId;

use super::stats::Stats;
use super::worker::Command;

/// The worker (0..workers) that owns vehicle `id`.
pub fn worker_of(id: &str, workers: usize) -> usize {
    (fnv1a64(id.as_bytes()) % workers.max(1) as u64) as usize
}

/// The senders of the worker queues.
#[derive(Clone)]
pub struct WorkerQueues {
    senders: Vec<SyncSender<Command>>,
    stats: Arc<Stats>,
}

/// A worker queue that is gone (the service is shutting down).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Closed;

/// Why [`WorkerQueues::try_send`] did not queue a command.
pub enum TrySend {
    /// The worker's queue is full; the command is handed back.
    Full(Box<Command>),
    /// The worker is gone.
    Closed,
}

impl WorkerQueues {
    /// The queues, one per worker, counting their depths in
    /// `stats`.
    pub fn new(senders: Vec<SyncSender<Command>>, stats: Arc<Stats>) -> Self {
        Self { senders, stats }
    }

    /// The number of workers.
    pub fn len(&self) -> usize {
        self.senders.len()
    }

    /// Whether there is no worker.
    pub fn is_empty(&self) -> bool {
        self.senders.is_empty()
    }

    /// Sends to worker `worker` with `send`, counting the command in the
    /// queue depth unless it was not sent.
    fn counted<E>(
        &self,
        worker: usize,
        send: impl FnOnce(&SyncSender<Command>) -> Result<(), E>,
    ) -> Result<(), E> {
        self.stats.queued(worker);
        let sent = send(&self.senders[worker]);
        if sent.is_err() {
            self.stats.dequeued(worker);
        }
        sent
    }

    /// Queues `command` for the worker of `id`, waiting while its queue is
    /// full ([`send_waiting`]).
    pub fn send(&self, id: &VehicleId, command: Command) -> Result<(), Closed> {
        let worker = worker_of(id.as_str(), self.senders.len());
        self.counted(worker, |s| send_waiting(s, command))
    }

    /// Queues `command` for worker `worker`, waiting while its queue is full
    /// ([`send_waiting`]).
    pub fn send_to(&self, worker: usize, command: Command) -> Result<(), Closed> {
        if worker >= self.senders.len() {
            return Err(Closed);
        }
        self.counted(worker, |s| send_waiting(s, command))
    }

    /// Queues `command` for the worker of `id` if its queue has room.
    pub fn try_send(&self, id: &VehicleId, command: Command) -> Result<(), TrySend> {
        let worker = worker_of(id.as_str(), self.senders.len());
        self.counted(worker, |s| {
            s.try_send(command).map_err(|e| match e {
                TrySendError::Full(c) => TrySend::Full(Box::new(c)),
                TrySendError::Disconnected(_) => TrySend::Closed,
            })
        })
    }

    /// Queues `command` for worker `worker` if its queue has room.
    pub fn try_send_to(&self, worker: usize, command: Command) -> Result<(), TrySend> {
        if worker >= self.senders.len() {
            return Err(TrySend::Closed);
        }
        self.counted(worker, |s| {
            s.try_send(command).map_err(|e| match e {
                TrySendError::Full(c) => TrySend::Full(Box::new(c)),
                TrySendError::Disconnected(_) => TrySend::Closed,
            })
        })
    }

    /// Queues `make()` for every worker (waiting for room); fails if any
    /// worker is gone.
    pub fn broadcast(&self, make: impl Fn() -> Command) -> Result<(), Closed> {
        for worker in 0..self.senders.len() {
            self.counted(worker, |s| send_waiting(s, make()))?;
        }
        Ok(())
    }
}

/// Sends `command`, waiting for room if the queue is full. The sends come
/// from Zenoh callbacks, which run on the threads of Zenoh's RX runtime (2
/// by default) that read every link: a wait there stalls the other links
/// that thread serves. On a multi-thread Tokio runtime the wait is therefore
/// announced with `block_in_place`, which hands the thread's other tasks to
/// another thread while this one waits; only the link whose batch waits is
/// held back (that is the intended back-pressure). Elsewhere (a plain thread,
/// a current-thread runtime, where `block_in_place` would panic) it just
/// waits.
fn send_waiting(sender: &SyncSender<Command>, command: Command) -> Result<(), Closed> {
    use tokio::runtime::{Handle, RuntimeFlavor};
    match sender.try_send(command) {
        Ok(()) => Ok(()),
        Err(TrySendError::Disconnected(_)) => Err(Closed),
        Err(TrySendError::Full(command)) => {
            let wait = || sender.send(command).map_err(|_| Closed);
            match Handle::try_current().map(|h| h.runtime_flavor()) {
                Ok(RuntimeFlavor::MultiThread) => tokio::task::block_in_place(wait),
                _ => wait(),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routing_is_stable_and_spreads_vehicles() {
        // Fixed values: the routing must not change between builds or runs.
        assert_eq!(
            worker_of("foobar", 1000),
            (0x8594_4171_f739_67e8_u64 % 1000) as usize
        );
        let mut counts = [0usize; 4];
        for k in 0..4000 {
            counts[worker_of(&format!("sim-{k:04}"), 4)] += 1;
        }
        assert!(counts.iter().all(|&n| (800..1200).contains(&n)), "{counts:?}");
        assert_eq!(worker_of("anything", 1), 0);
    }
}
