//! A worker: one thread that owns a share of the vehicles (SPEC §8). It
//! takes commands from its bounded queue in order — sample batches, state
//! and config queries, recovery queries for its cached estimates, reports
//! of lost sample batches — steps the filters (in lanes, below), publishes estimates and
//! events, and every checkpoint period evicts the idle vehicles and hands its
//! changed ones to its checkpoint writer thread ([`Writer`]), which writes
//! them to the store in one transaction while the worker goes on.
//!
//! Vehicles known only from the store (evicted, or from before a restart)
//! are restored on their next sample or config set, and answered from the
//! store by state and config queries.
//!
//! # Lanes
//!
//! A worker keeps the filters of its vehicles in memory in the estimator's
//! SIMD lanes ([`Lanes`], SPEC §4.10): one set of lanes per shard
//! (`shard_of(id, shard_count)`, the shard a fleet batch of the vehicle comes
//! in on), a vehicle in one lane of its shard's. A vehicle's [`Slot`] holds its
//! lane and its [`Books`] (counters, latest estimate); lanes of vehicles that
//! left memory are reused by the next ones (a free list per shard; lanes are
//! never removed). Every filter kind lives in the lanes. A vehicle the lanes
//! kernel covers (the default filter among them) has no tracker in memory:
//! its filter state is the lanes' arrays, gathered into a tracker only for
//! a rare branch (inside the lanes, into its block's scratch tracker), a
//! checkpoint, or a clock reset. Kinds and state counts the kernel does not cover (`srckf`, `ekf`,
//! …, or a state count other than its block's) keep their own tracker in
//! their lane and are stepped by it
//! ([`Mode::Scalar`](sideslip_estimator::batch::Mode)).
//!
//! A command's vehicles (a fleet batch's entries on one shard, or the one
//! vehicle of a batch on its own key) are stepped sample round by sample
//! round: round k steps every vehicle's k-th sample together, after the
//! service's checks of [`Books::screen`] (clock policy, time order since a
//! config change) and before the accounting of [`Books::record`], the same
//! checks and accounting as a vehicle's own tracker gets in
//! [`Vehicle::process`]. A round with a sample for at least every
//! `WIDTH`-th lane of the shard steps all of its lanes at once, a sparser
//! one only the blocks of its lanes ([`Lanes::step_lane`]). A clock reset,
//! rare, takes the lane out as a tracker, steps it and puts it back. A
//! vehicle that comes twice in one command, or on another shard, starts a
//! new group of rounds, so that its samples keep their order. Vehicles of
//! the group being stepped are never displaced.
//!
//! A checkpoint writes a lane as the tracker it exports
//! ([`Lanes::export`]), which is the record a per-vehicle tracker would
//! have written, bit for bit; a restored vehicle's tracker is installed in
//! a lane as it is. A config set installs a fresh tracker in the lane.

use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use prometheus_client::metrics::histogram::Histogram;
use sideslip_convert::sample_from_wire;
use sideslip_estimator::batch::{Lanes, WIDTH};
use sideslip_estimator::{SampleError, Tracker, TrackerConfig};
use sideslip_proto::{
    shard_of, Codec, ErrorCode, EventKind, Keys, RejectReason, Sample, SampleBatch, VehicleConfig,
    VehicleEstimates, VehicleId, VehicleState,
};
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

use super::publish::{Outbox, Route};
use super::recovery::{Cache, Request, Sequence, SourceIds, CACHE_BATCHES};
use super::stats::Stats;
use super::store::{PendingBatch, Store};
use super::vehicle::{step_restarted, BatchOutcome, Books, ClockPolicy, Screened, Vehicle};
use super::writer::{log_written, Writer};
use sideslip_convert::vehicle_config::{resolve, to_wire, wire_field_name};

/// Whose config a vehicle that cannot be admitted would have run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigOrigin {
    /// The service's default (`[vehicle]` and `[filter]` of its config).
    Default,
    /// The vehicle's own, from its checkpoint.
    Checkpoint,
}

/// Why a vehicle could not be taken into memory.
#[derive(Debug)]
pub enum AdmitError {
    /// `max_vehicles` vehicles are in memory and none of this worker's has
    /// been idle for `displace_after`.
    Limit {
        /// The vehicle limit.
        max_vehicles: u64,
        /// The idle time that allows a vehicle to be displaced.
        displace_after: Duration,
    },
    /// The config the vehicle would run with is invalid in this build.
    InvalidConfig {
        /// Whose config it is.
        origin: ConfigOrigin,
        /// The first bad field, as named on the wire (`filter.max_gap`).
        field: String,
        /// What the estimator said.
        source: sideslip_estimator::ConfigError,
    },
}

impl AdmitError {
    fn invalid(origin: ConfigOrigin, source: sideslip_estimator::ConfigError) -> Self {
        AdmitError::InvalidConfig {
            origin,
            field: wire_field_name(&source.field),
            source,
        }
    }

    /// The reject reason of samples refused for this (`docs/PROTOCOL.md` §8).
    pub fn reason(&self) -> RejectReason {
        match self {
            AdmitError::Limit { .. } => RejectReason::VehicleLimit,
            AdmitError::InvalidConfig { .. } => RejectReason::InvalidConfig,
        }
    }

    /// The error code of a query refused for this (`docs/PROTOCOL.md` §8).
    pub fn code(&self) -> ErrorCode {
        match self {
            AdmitError::Limit { .. } => ErrorCode::Unavailable,
            AdmitError::InvalidConfig { .. } => ErrorCode::InvalidConfig,
        }
    }
}

impl std::fmt::Display for AdmitError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AdmitError::Limit {
                max_vehicles,
                displace_after,
            } => write!(
                f,
                "the vehicle limit is reached (max_vehicles = {max_vehicles}) and no vehicle has been idle \
                 for displace_after = {} s to make room; retry later, or raise max_vehicles",
                displace_after.as_secs_f64()
            ),
            AdmitError::InvalidConfig {
                origin: ConfigOrigin::Default,
                field,
                source,
            } => write!(
                f,
                "the service's default config is invalid: field `{field}`: {}; fix it in the service's config file",
                source.message
            ),
            AdmitError::InvalidConfig {
                origin: ConfigOrigin::Checkpoint,
                field,
                source,
            } => write!(
                f,
                "its checkpointed config is invalid in this build: field `{field}`: {}; \
                 set a valid value with a config set on its config key",
                source.message
            ),
        }
    }
}

impl std::error::Error for AdmitError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            AdmitError::Limit { .. } => None,
            AdmitError::InvalidConfig { source, .. } => Some(source),
        }
    }
}

/// What a worker is asked to do.
pub enum Command {
    /// Run a decoded batch through the vehicle's filter.
    Samples {
        /// The vehicle (from the key).
        id: VehicleId,
        /// The batch.
        batch: SampleBatch,
        /// The codec it came in (estimates and events answer in it).
        codec: Codec,
    },
    /// Run the entries of a fleet batch that came in on shard `shard`
    /// (those of this worker's vehicles, validated, in order) and answer
    /// with one `FleetEstimateBatch` on the shard's estimates key.
    Fleet {
        /// The shard of the key the batch came in on.
        shard: u32,
        /// Each vehicle and its samples.
        vehicles: Vec<(VehicleId, Vec<Sample>)>,
        /// The codec it came in.
        codec: Codec,
    },
    /// Answer a state query for one vehicle, or (`id: None`) for every
    /// vehicle of this worker whose state key matches the query.
    State {
        /// The vehicle, or `None` for a wildcard query.
        id: Option<VehicleId>,
        /// The query to answer.
        query: Query,
        /// The reply codec.
        codec: Codec,
    },
    /// Answer a config get (`change: None`) or apply a config set.
    Config {
        /// The vehicle.
        id: VehicleId,
        /// The decoded (partial) config of a set.
        change: Option<Box<VehicleConfig>>,
        /// The query to answer.
        query: Query,
        /// The reply codec.
        codec: Codec,
    },
    /// Answer an advanced subscriber's recovery query from this worker's
    /// estimates cache (`docs/PROTOCOL.md` §1.1).
    Recover {
        /// Which batches.
        request: Request,
        /// The query to answer.
        query: Query,
    },
    /// Count and report sample batches of `id` that a sequenced publisher
    /// sent and that could not be recovered.
    Lost {
        /// The vehicle.
        id: VehicleId,
        /// How many batches.
        batches: u64,
        /// The codec of the vehicle's batches (the event's).
        codec: Codec,
    },
    /// Finish the queue, checkpoint every vehicle and stop.
    Shutdown,
}

/// The drain deadline of a shutdown: from then on the workers store the
/// sample batches they take off their queues ([`PendingBatch`]) instead of
/// processing them, so a shutdown ends within `drain_timeout` whatever the
/// backlog, and the next start processes them first.
#[derive(Debug, Default)]
pub struct Drain {
    deadline: OnceLock<Instant>,
}

impl Drain {
    /// Starts the drain: batches are processed for `within` more.
    pub fn start(&self, within: Duration) {
        let _ = self.deadline.set(Instant::now() + within);
    }

    /// Whether the deadline has passed.
    pub fn expired(&self) -> bool {
        self.deadline.get().is_some_and(|d| Instant::now() >= *d)
    }
}

/// What every worker shares.
pub struct Context {
    /// The sending side.
    pub outbox: Outbox,
    /// The number of workers.
    pub workers: usize,
    /// The counters.
    pub stats: Arc<Stats>,
    /// The checkpoint database.
    pub store: Arc<Store>,
    /// The config of a vehicle that has none of its own.
    pub default_config: TrackerConfig,
    /// Most vehicles in memory, over all workers.
    pub max_vehicles: u64,
    /// Idle time after which a vehicle is evicted; `None` = never.
    pub idle_timeout: Option<Duration>,
    /// At the vehicle limit, idle time after which a vehicle may be
    /// displaced by a new one.
    pub displace_after: Duration,
    /// Time between checkpoints.
    pub checkpoint_period: Duration,
    /// How far a sample's time may be ahead of the service's clock.
    pub max_clock_skew: Duration,
    /// How far back a vehicle's clock may step before it counts as reset.
    pub clock_reset_after: Duration,
    /// The deployment's shard count: a worker keeps one set of lanes per
    /// shard.
    pub shard_count: u32,
    /// Seconds from taking a sample batch off the queue to its estimates
    /// and events handed to Zenoh, when metrics are on
    /// ([`super::metrics::Metrics::batch_seconds`]).
    pub batch_seconds: Option<Histogram>,
    /// The shutdown's drain deadline.
    pub drain: Arc<Drain>,
}

/// One vehicle in memory.
struct Slot {
    /// The shard whose lanes hold its filter.
    shard: u32,
    /// Its lane there.
    lane: usize,
    /// Its counters and latest estimate (taken out while a command steps
    /// it).
    books: Books,
    /// The group of rounds that last stepped it ([`Worker::group`]).
    group: u64,
    last_active: Instant,
    /// Changed since the last checkpoint.
    dirty: bool,
    /// The codec of the vehicle's last batch (for events not caused by one).
    codec: Codec,
    /// The source of its estimates on its own key: their sequence numbers.
    sequence: Sequence,
    /// The path of its last batch (for events not caused by one).
    route: Route,
}

/// One shard's lanes on a worker.
#[derive(Default)]
struct ShardLanes {
    /// A lane per vehicle of the shard in memory, and idle free ones.
    lanes: Lanes,
    /// Lanes of vehicles that left memory, for the next ones.
    free: Vec<usize>,
    /// One sample slot per lane (all `None` between steps).
    samples: Vec<Option<sideslip_estimator::Sample>>,
    /// One result slot per lane.
    out: Vec<Option<Result<sideslip_estimator::Estimate, SampleError>>>,
}

impl ShardLanes {
    /// A lane for `tracker`: a free one, or a new one.
    fn place(&mut self, tracker: Tracker) -> usize {
        match self.free.pop() {
            Some(lane) => {
                self.lanes.install(lane, tracker);
                lane
            }
            None => {
                self.samples.push(None);
                self.out.push(None);
                self.lanes.push(tracker)
            }
        }
    }
}

/// A vehicle's part of the group of rounds being stepped.
struct Entry {
    id: VehicleId,
    samples: Vec<Sample>,
    lane: usize,
    books: Books,
    outcome: BatchOutcome,
}

/// A worker and its vehicles.
pub struct Worker {
    index: usize,
    context: Arc<Context>,
    vehicles: HashMap<VehicleId, Slot>,
    /// The lanes of its vehicles in memory, by shard.
    shards: HashMap<u32, ShardLanes>,
    /// The number of the group of rounds being stepped.
    group: u64,
    /// The entries of the group being stepped, and which of them a round
    /// steps (kept to spare their allocation).
    entries: Vec<Entry>,
    stepped: Vec<usize>,
    /// Vehicles of this worker known only from the store.
    checkpointed: BTreeSet<VehicleId>,
    next_tick: Instant,
    /// The estimates source ids of this worker's vehicles.
    sources: SourceIds,
    /// Its last estimate batches, for recovery.
    cache: Cache,
    /// Batches taken after the drain deadline, stored at the end.
    pending: Vec<PendingBatch>,
    /// Its checkpoint writer thread.
    writer: Writer,
    /// The vehicles of the checkpoint being gathered still to export
    /// ([`CHECKPOINT_CHUNK`] at a time between commands).
    to_export: Vec<VehicleId>,
}

/// Vehicles a worker exports for a checkpoint between two commands: the
/// checkpoint of a large share is spread over many short pauses instead of
/// one long one (the encoding and the write are the writer thread's,
/// [`Writer`]).
const CHECKPOINT_CHUNK: usize = 256;

impl Worker {
    /// Worker `index` with the stored vehicles `checkpointed` of its share,
    /// and its checkpoint writer thread started; fails if that thread
    /// cannot be started.
    pub fn new(
        index: usize,
        context: Arc<Context>,
        checkpointed: BTreeSet<VehicleId>,
    ) -> std::io::Result<Self> {
        let next_tick = Instant::now() + context.checkpoint_period;
        let sources = SourceIds::new(index, context.workers);
        let writer = Writer::start(index, context.store.clone())?;
        Ok(Self {
            index,
            context,
            vehicles: HashMap::new(),
            shards: HashMap::new(),
            group: 0,
            entries: Vec::new(),
            stepped: Vec::new(),
            checkpointed,
            next_tick,
            sources,
            cache: Cache::new(CACHE_BATCHES),
            pending: Vec::new(),
            writer,
            to_export: Vec::new(),
        })
    }

    /// Runs until [`Command::Shutdown`] (or until every sender is gone),
    /// then checkpoints every vehicle in memory.
    pub fn run(mut self, queue: Receiver<Command>) {
        loop {
            let wait = if self.to_export.is_empty() {
                self.next_tick.saturating_duration_since(Instant::now())
            } else {
                Duration::ZERO
            };
            let received = queue.recv_timeout(wait);
            if received.is_ok() {
                self.context.stats.dequeued(self.index);
            }
            match received {
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => break,
                Ok(command) => self.handle(command),
                Err(RecvTimeoutError::Timeout) => {}
            }
            if !self.to_export.is_empty() {
                self.export_chunk();
            }
            if Instant::now() >= self.next_tick {
                self.tick();
                self.next_tick = Instant::now() + self.context.checkpoint_period;
            }
        }
        let all: Vec<VehicleId> = self.vehicles.keys().cloned().collect();
        self.checkpoint(&all);
        self.store_pending();
        tracing::debug!(worker = self.index, vehicles = all.len(), "worker stopped");
    }

    /// Stores the batches set aside after the drain deadline.
    fn store_pending(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let samples: usize = self.pending.iter().map(|b| b.samples.len()).sum();
        match self.context.store.save_pending(&self.pending) {
            Ok(n) => tracing::warn!(
                worker = self.index,
                "{n} sample batch(es), {samples} samples, still queued at the drain deadline: \
                 stored with the checkpoints, processed first at the next start"
            ),
            Err(e) => tracing::error!(
                worker = self.index,
                "{} sample batch(es), {samples} samples, still queued at the drain deadline are lost: {e}",
                self.pending.len()
            ),
        }
        self.pending.clear();
    }

    /// Sets a batch aside for the next start (after the drain deadline).
    fn set_aside(&mut self, id: VehicleId, shard: Option<u32>, samples: Vec<Sample>, codec: Codec) {
        self.pending.push(PendingBatch {
            vehicle_id: id.to_string(),
            shard,
            json: codec == Codec::Json,
            samples,
        });
    }

    fn handle(&mut self, command: Command) {
        match command {
            Command::Samples { id, batch, codec } if self.context.drain.expired() => {
                self.set_aside(id, None, batch.samples, codec);
            }
            Command::Fleet {
                shard,
                vehicles,
                codec,
            } if self.context.drain.expired() => {
                for (id, samples) in vehicles {
                    self.set_aside(id, Some(shard), samples, codec);
                }
            }
            Command::Samples { id, batch, codec } => {
                let started = Instant::now();
                self.samples(id, batch, codec);
                self.observe(started);
            }
            Command::Fleet {
                shard,
                vehicles,
                codec,
            } => {
                let started = Instant::now();
                self.fleet(shard, vehicles, codec);
                self.observe(started);
            }
            Command::State {
                id: Some(id),
                query,
                codec,
            } => self.state_one(&id, &query, codec),
            Command::State {
                id: None,
                query,
                codec,
            } => self.state_all(&query, codec),
            Command::Config {
                id,
                change,
                query,
                codec,
            } => self.config(&id, change, &query, codec),
            Command::Recover { request, query } => {
                let outbox = &self.context.outbox;
                let sent = self.cache.answer(&request, &query, outbox.keys(), outbox.zid());
                tracing::debug!(
                    worker = self.index,
                    eid = request.eid,
                    sent,
                    "recovery query answered"
                );
            }
            Command::Lost { id, batches, codec } => self.lost(&id, batches, codec),
            Command::Shutdown => {}
        }
    }

    /// Records a batch's time in the histogram, when metrics are on.
    fn observe(&self, started: Instant) {
        if let Some(histogram) = &self.context.batch_seconds {
            histogram.observe(started.elapsed().as_secs_f64());
        }
    }

    /// Evicts idle vehicles (checkpointing them first, at once) and starts
    /// the checkpoint of the other changed ones: exported a chunk at a time
    /// between commands ([`Worker::export_chunk`]), written by the writer
    /// thread.
    fn tick(&mut self) {
        self.finish_export();
        self.take_failed();
        let now = Instant::now();
        let idle: Vec<VehicleId> = match self.context.idle_timeout {
            Some(limit) => self
                .vehicles
                .iter()
                .filter(|(_, s)| now.duration_since(s.last_active) >= limit)
                .map(|(id, _)| id.clone())
                .collect(),
            None => Vec::new(),
        };
        if !idle.is_empty() {
            let dirty_idle: Vec<VehicleId> = idle
                .iter()
                .filter(|id| self.vehicles.get(*id).is_some_and(|s| s.dirty))
                .cloned()
                .collect();
            if self.checkpoint(&dirty_idle) {
                for id in idle {
                    self.evict(&id, "idle longer than idle_timeout");
                }
            }
        }
        self.to_export = self
            .vehicles
            .iter()
            .filter(|(_, s)| s.dirty)
            .map(|(id, _)| id.clone())
            .collect();
        if self.to_export.is_empty() {
            return;
        }
        self.export_chunk();
    }

    /// Exports the next [`CHECKPOINT_CHUNK`] vehicles of the checkpoint
    /// being gathered to the writer (they count as unchanged from now: a
    /// sample after this marks them changed again); after the last, commits
    /// the checkpoint.
    fn export_chunk(&mut self) {
        let from = self.to_export.len().saturating_sub(CHECKPOINT_CHUNK);
        let chunk: Vec<VehicleId> = self.to_export.drain(from..).collect();
        let mut records = Vec::with_capacity(chunk.len());
        for id in chunk {
            let Some(vehicle) = self.vehicle(&id) else {
                continue; // left memory meanwhile, checkpointed on its way out
            };
            if let Some(slot) = self.vehicles.get_mut(&id) {
                slot.dirty = false;
            }
            records.push((id, vehicle));
        }
        self.writer.records(records);
        if self.to_export.is_empty() {
            self.writer.commit();
        }
    }

    /// Exports the rest of the checkpoint being gathered at once.
    fn finish_export(&mut self) {
        while !self.to_export.is_empty() {
            self.export_chunk();
        }
    }

    /// Marks the vehicles of checkpoints the writer could not write as
    /// changed again, for the next checkpoint.
    fn take_failed(&mut self) {
        for id in self.writer.take_failed() {
            if let Some(slot) = self.vehicles.get_mut(&id) {
                slot.dirty = true;
            }
        }
    }

    /// Waits until the writer has written every record handed to it (the
    /// records of a checkpoint still being gathered go in a transaction of
    /// their own), so that the store holds the latest of them before the
    /// worker writes or reads the store itself. Exports nothing: it may run
    /// while a group of vehicles is being stepped (a displacement), whose
    /// books are out of their slots.
    fn flush_checkpoints(&mut self) {
        self.writer.flush();
        self.take_failed();
    }

    /// Writes these vehicles in one transaction, now, after what the
    /// writer still had to write; false if the write failed (they stay
    /// dirty and in memory).
    fn checkpoint(&mut self, ids: &[VehicleId]) -> bool {
        self.flush_checkpoints();
        let records: Vec<(&str, Vehicle)> = ids
            .iter()
            .filter_map(|id| self.vehicle(id).map(|v| (id.as_str(), v)))
            .collect();
        match self.context.store.save(records.iter().map(|(id, v)| (*id, v))) {
            Ok(n) => {
                for id in ids {
                    if let Some(slot) = self.vehicles.get_mut(id) {
                        slot.dirty = false;
                    }
                }
                log_written(self.index, n, records.iter().map(|(_, v)| v));
                true
            }
            Err(e) => {
                tracing::error!(worker = self.index, "checkpoint failed, will retry: {e}");
                false
            }
        }
    }

    /// Vehicle `id` in memory as the store saves it: its lane exported as a
    /// tracker, and its books.
    fn vehicle(&self, id: &VehicleId) -> Option<Vehicle> {
        let (lanes, lane) = self.lane_of(id)?;
        Some(Vehicle {
            tracker: Box::new(lanes.export(lane)),
            books: self.vehicles.get(id)?.books.clone(),
        })
    }

    /// The lanes and lane of vehicle `id` in memory.
    fn lane_of(&self, id: &VehicleId) -> Option<(&Lanes, usize)> {
        let slot = self.vehicles.get(id)?;
        Some((&self.shards.get(&slot.shard)?.lanes, slot.lane))
    }

    /// Drops a checkpointed (not dirty) vehicle from memory and says so.
    fn evict(&mut self, id: &VehicleId, why: &str) {
        self.drop_to_store(id, why, true);
    }

    /// Checkpoints vehicle `id` if it is dirty, drops it from memory and
    /// sends its `vehicle_evicted` event. With `give_room_back` its room in
    /// `max_vehicles` is freed before the event goes out (so whoever hears
    /// of the eviction finds it in the status counts); without, the caller
    /// takes the room over. False if the vehicle is not in memory or could
    /// not be checkpointed (then it stays).
    fn drop_to_store(&mut self, id: &VehicleId, why: &str, give_room_back: bool) -> bool {
        // Its last record handed to the writer is in the store before it
        // can be restored from there.
        self.flush_checkpoints();
        if self.vehicles.get(id).is_some_and(|s| s.dirty) && !self.checkpoint(std::slice::from_ref(id)) {
            return false;
        }
        let Some(slot) = self.vehicles.remove(id) else {
            return false;
        };
        if let Some(shard) = self.shards.get_mut(&slot.shard) {
            shard.free.push(slot.lane);
        }
        self.checkpointed.insert(id.clone());
        self.context
            .stats
            .vehicles_checkpointed
            .fetch_add(1, Ordering::Relaxed);
        if give_room_back {
            self.context.stats.vehicles.fetch_sub(1, Ordering::Relaxed);
        }
        self.context.outbox.event(
            slot.route,
            id,
            None,
            EventKind::VehicleEvicted,
            format!("{why}: filter checkpointed and dropped from memory; it is restored on the next sample"),
            slot.codec,
        );
        true
    }

    /// Takes room for one more vehicle in memory, displacing this worker's
    /// least recently active vehicle if the limit is reached and that one
    /// has been idle at least `displace_after`. The displaced vehicle's
    /// room goes straight to the new one (the count of vehicles in memory
    /// does not change), so another worker admitting at the same moment
    /// cannot take it in between.
    fn reserve(&mut self) -> bool {
        let stats = &self.context.stats;
        if stats.vehicles.fetch_add(1, Ordering::Relaxed) < self.context.max_vehicles {
            return true;
        }
        stats.vehicles.fetch_sub(1, Ordering::Relaxed);
        let now = Instant::now();
        let oldest = self
            .vehicles
            .iter()
            .filter(|(_, s)| s.group != self.group)
            .min_by_key(|(_, s)| s.last_active)
            .filter(|(_, s)| now.duration_since(s.last_active) >= self.context.displace_after)
            .map(|(id, _)| id.clone());
        oldest.is_some_and(|oldest| {
            self.drop_to_store(&oldest, "displaced by a new vehicle at max_vehicles", false)
        })
    }

    /// Makes sure `id` is in memory: restored from the store, or created
    /// with the default config. A restored vehicle's config must be valid
    /// unless the caller is about to replace it (`replacing_config`).
    fn ensure(
        &mut self,
        id: &VehicleId,
        codec: Codec,
        route: Route,
        replacing_config: bool,
    ) -> Result<(), AdmitError> {
        if self.vehicles.contains_key(id) {
            return Ok(());
        }
        if !self.reserve() {
            return Err(AdmitError::Limit {
                max_vehicles: self.context.max_vehicles,
                displace_after: self.context.displace_after,
            });
        }
        match self.admit(id, replacing_config) {
            Ok((vehicle, restored)) => {
                self.install(id, vehicle, restored, codec, route);
                Ok(())
            }
            Err(e) => {
                self.context.stats.vehicles.fetch_sub(1, Ordering::Relaxed);
                Err(e)
            }
        }
    }

    /// The vehicle `id` from the store (true) or new (false), its config
    /// checked.
    fn admit(&mut self, id: &VehicleId, replacing_config: bool) -> Result<(Vehicle, bool), AdmitError> {
        let stored = if self.checkpointed.contains(id) {
            match self.context.store.load(id.as_str()) {
                Ok(v) => v,
                Err(e) => {
                    tracing::error!("{e}; starting a new filter for it");
                    None
                }
            }
        } else {
            None
        };
        let (vehicle, restored) = match stored {
            Some(vehicle) => {
                if !replacing_config {
                    // A record does not validate its config when it is decoded.
                    sideslip_estimator::Tracker::new(*vehicle.config())
                        .map_err(|e| AdmitError::invalid(ConfigOrigin::Checkpoint, e))?;
                }
                (vehicle, true)
            }
            None => (
                Vehicle::new(self.context.default_config)
                    .map_err(|e| AdmitError::invalid(ConfigOrigin::Default, e))?,
                false,
            ),
        };
        if self.checkpointed.remove(id) {
            self.context
                .stats
                .vehicles_checkpointed
                .fetch_sub(1, Ordering::Relaxed);
        }
        Ok((vehicle, restored))
    }

    /// Puts an admitted vehicle in memory (its tracker in a lane of its
    /// shard's) and says if it was restored.
    fn install(&mut self, id: &VehicleId, vehicle: Vehicle, restored: bool, codec: Codec, route: Route) {
        if restored {
            self.context.outbox.event(
                route,
                id,
                None,
                EventKind::VehicleRestored,
                "filter restored from its checkpoint".to_owned(),
                codec,
            );
        }
        let shard = shard_of(id.as_str(), self.context.shard_count);
        let lane = self.shards.entry(shard).or_default().place(*vehicle.tracker);
        self.vehicles.insert(
            id.clone(),
            Slot {
                shard,
                lane,
                books: vehicle.books,
                group: 0,
                last_active: Instant::now(),
                dirty: !restored,
                codec,
                sequence: Sequence::new(self.sources.next_id()),
                route,
            },
        );
    }

    /// A batch on the vehicle's own key: estimates on its estimates key,
    /// sequenced for recovery.
    fn samples(&mut self, id: VehicleId, batch: SampleBatch, codec: Codec) {
        let done = self.step_vehicles(vec![(id, batch.samples)], codec, Route::Vehicle);
        let outbox = &self.context.outbox;
        for (id, outcome) in done {
            if let Some(slot) = self.vehicles.get(&id) {
                outbox.estimates(&slot.sequence, &mut self.cache, &id, outcome.estimates, codec);
            }
            for (t_us, kind, message) in outcome.events {
                outbox.event(Route::Vehicle, &id, t_us, kind, message, codec);
            }
        }
    }

    /// This worker's entries of a fleet batch on shard `shard`: every
    /// vehicle's estimates, in entry order, in one `FleetEstimateBatch`.
    fn fleet(&mut self, shard: u32, vehicles: Vec<(VehicleId, Vec<Sample>)>, codec: Codec) {
        let route = Route::Shard(shard);
        let done = self.step_vehicles(vehicles, codec, route);
        let mut out = Vec::with_capacity(done.len());
        let outbox = &self.context.outbox;
        for (id, outcome) in done {
            for (t_us, kind, message) in outcome.events {
                outbox.event(route, &id, t_us, kind, message, codec);
            }
            if !outcome.estimates.is_empty() {
                out.push(VehicleEstimates {
                    vehicle_id: id.to_string(),
                    estimates: outcome.estimates,
                });
            }
        }
        outbox.fleet_estimates(shard, out, codec);
    }

    /// Runs each vehicle's samples through its filter (admitting it
    /// first), in groups of rounds (see the module docs), and returns the
    /// outcomes of the admitted vehicles in order, for the caller to send;
    /// admission events go out on `route` at once. A vehicle that cannot be
    /// admitted is counted and reported.
    fn step_vehicles(
        &mut self,
        vehicles: Vec<(VehicleId, Vec<Sample>)>,
        codec: Codec,
        route: Route,
    ) -> Vec<(VehicleId, BatchOutcome)> {
        let mut done = Vec::with_capacity(vehicles.len());
        let mut entries = std::mem::take(&mut self.entries);
        let mut group_shard = None;
        self.group += 1;
        for (id, samples) in vehicles {
            let shard = shard_of(id.as_str(), self.context.shard_count);
            let again = self.vehicles.get(&id).is_some_and(|s| s.group == self.group);
            if again || group_shard.is_some_and(|s| s != shard) {
                self.step_group(&mut entries, &mut done);
                self.group += 1;
            }
            group_shard = Some(shard);
            if let Some((lane, books)) = self.enter(&id, &samples, codec, route) {
                entries.push(Entry {
                    id,
                    outcome: BatchOutcome {
                        estimates: Vec::with_capacity(samples.len()),
                        ..BatchOutcome::default()
                    },
                    samples,
                    lane,
                    books,
                });
            }
        }
        self.step_group(&mut entries, &mut done);
        // No group is being stepped between commands.
        self.group += 1;
        self.entries = entries;
        done
    }

    /// Admits `id` for a command and takes its books out for the group;
    /// `None` if it could not be admitted (counted and reported).
    fn enter(
        &mut self,
        id: &VehicleId,
        samples: &[Sample],
        codec: Codec,
        route: Route,
    ) -> Option<(usize, Books)> {
        let n = samples.len() as u64;
        if let Err(error) = self.ensure(id, codec, route, false) {
            let reason = error.reason();
            let message = format!("vehicle `{id}`: batch of {n} samples rejected: {error}");
            self.context.stats.reject(reason, n, &message);
            let t_us = samples.first().map(|s| s.t_us);
            self.context.outbox.event(
                route,
                id,
                t_us,
                EventKind::SampleRejected { reason },
                message,
                codec,
            );
            return None;
        }
        let slot = self.vehicles.get_mut(id)?;
        if slot.books.is_fresh() {
            let kind = self
                .shards
                .get(&slot.shard)
                .map(|s| s.lanes.config(slot.lane).filter.kind);
            if let Some(kind) = kind {
                self.context.outbox.event(
                    route,
                    id,
                    samples.first().map(|s| s.t_us),
                    EventKind::FilterCreated,
                    format!("new vehicle: {kind} filter created"),
                    codec,
                );
            }
        }
        slot.group = self.group;
        slot.last_active = Instant::now();
        slot.dirty = true;
        slot.codec = codec;
        slot.route = route;
        Some((slot.lane, std::mem::take(&mut slot.books)))
    }

    /// Steps the group `entries` (distinct vehicles of one shard) round by
    /// round, gives their books back and moves their outcomes to `done`.
    fn step_group(&mut self, entries: &mut Vec<Entry>, done: &mut Vec<(VehicleId, BatchOutcome)>) {
        let Some(first) = entries.first() else {
            return;
        };
        let context = &self.context;
        let shard = shard_of(first.id.as_str(), context.shard_count);
        let clock = ClockPolicy::now(context.max_clock_skew, context.clock_reset_after);
        let rounds = entries.iter().map(|e| e.samples.len()).max().unwrap_or(0);
        if let Some(lanes) = self.shards.get_mut(&shard) {
            for round in 0..rounds {
                step_round(lanes, entries, round, &clock, &mut self.stepped);
            }
        }
        for entry in entries.drain(..) {
            for (reason, message) in &entry.outcome.rejected {
                let id = &entry.id;
                context
                    .stats
                    .reject(*reason, 1, &format!("vehicle `{id}`: {message}"));
            }
            if let Some(slot) = self.vehicles.get_mut(&entry.id) {
                slot.books = entry.books;
            }
            done.push((entry.id, entry.outcome));
        }
    }

    /// Counts `batches` lost batches of `id` and says so on its events key.
    fn lost(&mut self, id: &VehicleId, batches: u64, codec: Codec) {
        let message = format!(
            "{batches} sample batch(es) lost on the way and not recoverable from the publisher's cache; \
             estimates resume with the next batch received"
        );
        self.context.stats.reject(
            RejectReason::BatchesLost,
            batches,
            &format!("vehicle `{id}`: {message}"),
        );
        self.context
            .outbox
            .event(Route::Vehicle, id, None, EventKind::BatchesLost, message, codec);
    }

    /// The state of `id` from memory or from the store.
    fn state_of(&self, id: &VehicleId) -> Option<VehicleState> {
        if let (Some(slot), Some((lanes, lane))) = (self.vehicles.get(id), self.lane_of(id)) {
            return Some(slot.books.state(id.as_str(), lanes.config(lane)));
        }
        if self.checkpointed.contains(id) {
            match self.context.store.load(id.as_str()) {
                Ok(v) => return v.map(|v| v.state(id.as_str())),
                Err(e) => tracing::error!("{e}"),
            }
        }
        None
    }

    fn state_one(&mut self, id: &VehicleId, query: &Query, codec: Codec) {
        let outbox = &self.context.outbox;
        match self.state_of(id) {
            Some(state) => outbox.reply(query, &outbox.keys().state(id), &state, codec),
            None => outbox.reply_err(
                query,
                ErrorCode::UnknownVehicle,
                format!("vehicle `{id}` is not known to this instance (no sample seen, no checkpoint)"),
                codec,
            ),
        }
    }

    fn state_all(&mut self, query: &Query, codec: Codec) {
        let keys: &Keys = self.context.outbox.keys();
        let wanted: &KeyExpr<'_> = query.key_expr();
        let ids: Vec<VehicleId> = self
            .vehicles
            .keys()
            .chain(self.checkpointed.iter())
            .filter(|id| {
                KeyExpr::try_from(keys.state(id)).is_ok_and(|k: KeyExpr<'static>| k.intersects(wanted))
            })
            .cloned()
            .collect();
        for id in ids {
            if let Some(state) = self.state_of(&id) {
                self.context.outbox.reply(query, &keys.state(&id), &state, codec);
            }
        }
    }

    /// The config in force for `id` (its own, or the default).
    fn config_of(&self, id: &VehicleId) -> TrackerConfig {
        if let Some((lanes, lane)) = self.lane_of(id) {
            return *lanes.config(lane);
        }
        if self.checkpointed.contains(id) {
            if let Ok(Some(v)) = self.context.store.load(id.as_str()) {
                return *v.config();
            }
        }
        self.context.default_config
    }

    fn config(&mut self, id: &VehicleId, change: Option<Box<VehicleConfig>>, query: &Query, codec: Codec) {
        let key = self.context.outbox.keys().config(id);
        let Some(change) = change else {
            let current = to_wire(&self.config_of(id));
            return self.context.outbox.reply(query, &key, &current, codec);
        };
        let applied = match resolve(&change, &self.config_of(id)) {
            Ok(applied) => applied,
            Err(e) => {
                let message = e.to_string();
                self.context.stats.reject(
                    RejectReason::InvalidConfig,
                    1,
                    &format!("vehicle `{id}`: {message}"),
                );
                return self
                    .context
                    .outbox
                    .reply_err(query, ErrorCode::InvalidConfig, message, codec);
            }
        };
        let route = self.vehicles.get(id).map_or(Route::Vehicle, |s| s.route);
        if let Err(error) = self.ensure(id, codec, route, true) {
            let message = format!("vehicle `{id}` cannot be configured: {error}");
            self.context.stats.reject(error.reason(), 1, &message);
            return self.context.outbox.reply_err(query, error.code(), message, codec);
        }
        let Some(slot) = self.vehicles.get(id) else {
            return;
        };
        let changed = self.config_of(id) != applied;
        if changed {
            let configured = match Tracker::new(applied) {
                Ok(tracker) => Vehicle {
                    tracker: Box::new(tracker),
                    books: slot.books.clone(),
                },
                // `resolve` built a tracker with this config already.
                Err(e) => {
                    return self
                        .context
                        .outbox
                        .reply_err(query, ErrorCode::Internal, e.to_string(), codec)
                }
            };
            // Persisted before it is applied and acknowledged
            // (docs/PROTOCOL.md §9): a set that cannot be written changes
            // nothing.
            self.flush_checkpoints();
            if let Err(e) = self.context.store.save([(id.as_str(), &configured)]) {
                tracing::error!(
                    worker = self.index,
                    "config set of vehicle `{id}` not applied: {e}"
                );
                let message =
                    format!("the config of vehicle `{id}` was not applied, it could not be persisted: {e}; retry later");
                return self
                    .context
                    .outbox
                    .reply_err(query, ErrorCode::Unavailable, message, codec);
            }
            if let Some(slot) = self.vehicles.get_mut(id) {
                if let Some(shard) = self.shards.get_mut(&slot.shard) {
                    shard.lanes.install(slot.lane, *configured.tracker);
                }
                slot.dirty = false;
            }
        }
        self.context.outbox.reply(query, &key, &to_wire(&applied), codec);
        if changed {
            self.context.outbox.event(
                route,
                id,
                None,
                EventKind::ConfigChanged,
                format!(
                    "config changed ({} filter); the filter restarts from the next sample",
                    applied.filter.kind
                ),
                codec,
            );
        }
    }
}

/// Round `round` of a group: each entry's sample `round` through the
/// service's checks, then the filters of those that pass stepped together
/// (all the shard's lanes, or only the blocks of theirs when they are
/// few), and their results accounted.
fn step_round(
    shard: &mut ShardLanes,
    entries: &mut [Entry],
    round: usize,
    clock: &ClockPolicy,
    stepped: &mut Vec<usize>,
) {
    stepped.clear();
    for (e, entry) in entries.iter_mut().enumerate() {
        let Some(wire) = entry.samples.get(round) else {
            continue;
        };
        let sample = sample_from_wire(wire);
        let lane = entry.lane;
        let started = shard.lanes.last_estimate(lane).is_some();
        match entry.books.screen(&mut entry.outcome, &sample, clock, started) {
            Screened::Rejected => {}
            Screened::Step => {
                shard.samples[lane] = Some(sample);
                stepped.push(e);
            }
            Screened::ClockReset(last) => {
                let mut tracker = shard.lanes.export(lane);
                let result = step_restarted(&mut tracker, &sample);
                if result.is_ok() {
                    shard.lanes.install(lane, tracker);
                }
                entry
                    .books
                    .record(&mut entry.outcome, &sample, result, Some(last));
            }
        }
    }
    let all_lanes = stepped.len() * WIDTH >= shard.lanes.len();
    if all_lanes && !stepped.is_empty() {
        shard.lanes.step_sequential(&shard.samples, &mut shard.out);
    }
    for &e in stepped.iter() {
        let entry = &mut entries[e];
        let lane = entry.lane;
        let Some(sample) = shard.samples[lane].take() else {
            continue;
        };
        let result = if all_lanes {
            shard.out[lane].take()
        } else {
            Some(shard.lanes.step_lane(lane, &sample))
        };
        if let Some(result) = result {
            entry.books.record(&mut entry.outcome, &sample, result, None);
        }
    }
}
