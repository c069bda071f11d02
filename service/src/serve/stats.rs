//! The service-wide counters behind `ServiceStatus` (`docs/PROTOCOL.md`
//! §4.6), shared lock-free by intake, workers and queryables, and the
//! rate-limited warning log for rejected inputs.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sideslip_proto::{RejectReason, ServiceStatus, PROTOCOL_VERSION};

/// Counters of one service instance. Every field only grows, except the two
/// vehicle gauges and the queue depths.
#[derive(Debug)]
pub struct Stats {
    started: Instant,
    instance: String,
    workers: u32,
    /// Samples received in decoded batches (accepted or not).
    pub samples_in: AtomicU64,
    /// Estimates published.
    pub estimates_out: AtomicU64,
    /// Events published.
    pub events_out: AtomicU64,
    /// Vehicles with a filter in memory.
    pub vehicles: AtomicU64,
    /// Vehicles known only from the checkpoint store.
    pub vehicles_checkpointed: AtomicU64,
    rejected: [AtomicU64; RejectReason::ALL.len()],
    /// Per worker: commands queued and not yet taken, counting a sender
    /// waiting for room in a full queue.
    queue_depths: Box<[AtomicU64]>,
    log: RateLimitedLog,
}

impl Stats {
    /// Zeroed counters for `instance` with `workers` workers; warnings for
    /// the same reason are logged at most once per `log_interval`.
    pub fn new(instance: String, workers: u32, log_interval: Duration) -> Self {
        Self {
            started: Instant::now(),
            instance,
            workers,
            samples_in: AtomicU64::new(0),
            estimates_out: AtomicU64::new(0),
            events_out: AtomicU64::new(0),
            vehicles: AtomicU64::new(0),
            vehicles_checkpointed: AtomicU64::new(0),
            rejected: std::array::from_fn(|_| AtomicU64::new(0)),
            queue_depths: (0..workers).map(|_| AtomicU64::new(0)).collect(),
            log: RateLimitedLog::new(log_interval),
        }
    }

    /// Counts `n` rejected inputs under `reason` and logs `message` (rate
    /// limited per reason).
    pub fn reject(&self, reason: RejectReason, n: u64, message: &str) {
        self.rejected[reason as usize].fetch_add(n, Ordering::Relaxed);
        self.log.warn(reason, message);
    }

    /// Adds `n` to a counter.
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    /// The rejections counted under `reason`.
    pub fn rejected(&self, reason: RejectReason) -> u64 {
        self.rejected[reason as usize].load(Ordering::Relaxed)
    }

    /// Counts one command entering worker `worker`'s queue (called before
    /// the send, so the worker can never take it first).
    pub fn queued(&self, worker: usize) {
        if let Some(depth) = self.queue_depths.get(worker) {
            depth.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Counts one command leaving worker `worker`'s queue: taken by the
    /// worker, or not sent after all.
    pub fn dequeued(&self, worker: usize) {
        if let Some(depth) = self.queue_depths.get(worker) {
            // Never below zero, whatever the order of the calls.
            let _ = depth.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
        }
    }

    /// Every worker's queue depth, by worker index.
    pub fn queue_depths(&self) -> Vec<u64> {
        self.queue_depths
            .iter()
            .map(|d| d.load(Ordering::Relaxed))
            .collect()
    }

    /// The current status (zero counters omitted).
    pub fn snapshot(&self) -> ServiceStatus {
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let counters: BTreeMap<RejectReason, u64> = RejectReason::ALL
            .into_iter()
            .map(|r| (r, self.rejected(r)))
            .filter(|(_, n)| *n > 0)
            .collect();
        ServiceStatus {
            version: PROTOCOL_VERSION,
            instance: self.instance.clone(),
            version_string: concat!("sideslip ", env!("CARGO_PKG_VERSION")).to_owned(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            vehicles: load(&self.vehicles),
            vehicles_checkpointed: load(&self.vehicles_checkpointed),
            workers: self.workers,
            samples_in: load(&self.samples_in),
            estimates_out: load(&self.estimates_out),
            events_out: load(&self.events_out),
            counters,
        }
    }
}

/// Per reason: when the last line was written and how many were suppressed
/// since.
#[derive(Debug, Default, Clone, Copy)]
struct LogSlot {
    last: Option<Instant>,
    suppressed: u64,
}

/// At most one warning per reject reason per interval; the next line that
/// gets through says how many were suppressed.
#[derive(Debug)]
pub struct RateLimitedLog {
    interval: Duration,
    slots: Mutex<[LogSlot; RejectReason::ALL.len()]>,
}

impl RateLimitedLog {
    /// A log that lets one line per reason through per `interval`.
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            slots: Mutex::new([LogSlot::default(); RejectReason::ALL.len()]),
        }
    }

    /// Logs `message` at warn level unless a line for `reason` was logged
    /// less than one interval ago. Returns whether it was logged.
    pub fn warn(&self, reason: RejectReason, message: &str) -> bool {
        let now = Instant::now();
        let suppressed = {
            let Ok(mut slots) = self.slots.lock() else {
                return false;
            };
            let slot = &mut slots[reason as usize];
            if slot.last.is_some_and(|t| now.duration_since(t) < self.interval) {
                slot.suppressed += 1;
                return false;
            }
            slot.last = Some(now);
            std::mem::take(&mut slot.suppressed)
        };
        if suppressed > 0 {
            tracing::warn!(
                reason = reason.as_str(),
                "{message} ({suppressed} similar suppressed)"
            );
        } else {
            tracing::warn!(reason = reason.as_str(), "{message}");
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_by_reason_and_omits_zeros() {
        let stats = Stats::new("i".into(), 2, Duration::from_secs(1));
        stats.reject(RejectReason::Duplicate, 3, "dup");
        stats.reject(RejectReason::Truncated, 1, "short");
        let s = stats.snapshot();
        assert_eq!(s.counters.len(), 2);
        assert_eq!(s.counters[&RejectReason::Duplicate], 3);
        assert_eq!(s.rejected_total(), 4);
        assert_eq!(s.workers, 2);
    }

    #[test]
    fn queue_depths_follow_sends_and_takes_and_never_go_negative() {
        let stats = Stats::new("i".into(), 2, Duration::from_secs(1));
        stats.queued(1);
        stats.queued(1);
        stats.dequeued(1);
        stats.dequeued(0);
        stats.queued(7);
        assert_eq!(stats.queue_depths(), [0, 1]);
    }

    #[test]
    fn the_log_lets_one_line_per_reason_per_interval_through() {
        let log = RateLimitedLog::new(Duration::from_secs(3600));
        assert!(log.warn(RejectReason::OutOfOrder, "a"));
        assert!(!log.warn(RejectReason::OutOfOrder, "b"));
        assert!(
            log.warn(RejectReason::Duplicate, "c"),
            "reasons are limited separately"
        );
        let unlimited = RateLimitedLog::new(Duration::ZERO);
        assert!(unlimited.warn(RejectReason::OutOfOrder, "a"));
        assert!(unlimited.warn(RejectReason::OutOfOrder, "b"));
    }
}
