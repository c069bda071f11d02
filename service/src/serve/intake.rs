//! Intake: the subscriber callback on `{prefix}/v1/vehicles/*/samples` (or
//! the configured partition). For each put it checks the vehicle id in the
//! key, decodes the `SampleBatch` under the size limits, and queues it for
//! the vehicle's worker.
//!
//! A bad input is counted by reason, logged at a rate limit and, when the
//! id is valid, reported as a `sample_rejected` event (`docs/PROTOCOL.md`
//! §8); it never reaches a tracker. When the worker's queue is full the
//! callback waits ([`Overload::Block`]): Zenoh stops reading from the
//! publishers' links and their `Block` congestion control slows them down.
//! Under [`Overload::Drop`] the batch is dropped and counted as
//! `queue_full` instead.
//!
//! The subscriber is a zenoh-ext advanced subscriber (`docs/PROTOCOL.md`
//! §1.1): batches of a sequenced publisher arrive once each and in order,
//! a gap is filled from the publisher's cache before later batches are
//! delivered, and what could not be recovered is reported by
//! [`Intake::on_miss`] for the vehicle (or shard, [`super::fleet`]) whose
//! publisher it was.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use sideslip_proto::keys::KeyTarget;
use sideslip_proto::{
    Channel, Codec, EventKind, GatewayId, Limits, RejectReason, SampleBatch, ShardSet, VehicleId,
};
use zenoh::sample::Sample;
use zenoh::session::EntityGlobalId;
use zenoh_ext::Miss;

use super::config::Overload;
use super::publish::{Outbox, Route};
use super::routing::{TrySend, WorkerQueues};
use super::stats::Stats;
use super::worker::Command;
use crate::acl::Fleet;

/// The intake side of the service.
pub struct Intake {
    /// Routing to the workers.
    pub queues: WorkerQueues,
    /// Decoding limits.
    pub limits: Limits,
    /// Full-queue policy.
    pub overload: Overload,
    /// Counters.
    pub stats: Arc<Stats>,
    /// For `sample_rejected` events.
    pub outbox: Outbox,
    /// The vehicle or shard of each sequenced publisher seen.
    pub sources: Arc<Sources>,
    /// The shards this instance serves, out of the deployment's count.
    pub served: ShardSet,
    /// Which gateway owns which vehicle (`fleet`), if the service was given
    /// the fleet file: entries of fleet batches are checked against it
    /// ([`super::fleet`]).
    pub fleet: Option<Arc<Fleet>>,
}

/// What a sequenced publisher publishes for: one vehicle on its own key,
/// or one shard's fleet batches (of one gateway on its own shard key).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Origin {
    /// `{prefix}/v1/vehicles/{id}/samples`.
    Vehicle(VehicleId),
    /// `{prefix}/v1/shards/{shard}/samples`, or with a gateway
    /// `{prefix}/v1/shards/{shard}/samples/{gateway}`.
    Shard {
        /// The shard.
        shard: u32,
        /// The gateway of the key, if it names one.
        gateway: Option<GatewayId>,
    },
}

/// Which vehicle or shard each sequenced publisher (source id) publishes
/// for, and in which codec, learnt from its batches: a miss names only the
/// source. At most one source per vehicle or shard key is remembered (the
/// latest), so the map is bounded by the vehicles and shard keys seen.
#[derive(Default)]
pub struct Sources {
    maps: Mutex<SourceMaps>,
}

#[derive(Default)]
struct SourceMaps {
    origin_of: HashMap<EntityGlobalId, (Origin, Codec)>,
    source_of: HashMap<Origin, EntityGlobalId>,
}

impl Sources {
    /// Remembers that `source` publishes `origin`'s batches in `codec`.
    pub fn record(&self, source: EntityGlobalId, origin: &Origin, codec: Codec) {
        let mut maps = self.maps.lock().unwrap_or_else(PoisonError::into_inner);
        if maps
            .origin_of
            .get(&source)
            .is_some_and(|(o, c)| o == origin && *c == codec)
        {
            return;
        }
        maps.origin_of.insert(source, (origin.clone(), codec));
        if let Some(old) = maps.source_of.insert(origin.clone(), source) {
            if old != source {
                maps.origin_of.remove(&old);
            }
        }
    }

    /// The origin and codec of `source`, if it was seen.
    pub fn origin(&self, source: &EntityGlobalId) -> Option<(Origin, Codec)> {
        let maps = self.maps.lock().unwrap_or_else(PoisonError::into_inner);
        maps.origin_of.get(source).cloned()
    }
}

impl Intake {
    /// Handles a miss reported by the advanced subscriber: `miss.nb()`
    /// batches of one publisher that could not be recovered. The vehicle's
    /// worker counts them and puts a `batches_lost` event (in order with
    /// the vehicle's batches: the next one is delivered right after). A
    /// shard's lost fleet batches name no vehicle: counted (per batch) and
    /// logged.
    pub fn on_miss(&self, miss: &Miss) {
        let batches = u64::from(miss.nb());
        let (id, codec) = match self.sources.origin(&miss.source()) {
            Some((Origin::Vehicle(id), codec)) => (id, codec),
            Some((Origin::Shard { shard, gateway }, _)) => {
                let of = gateway.map_or_else(String::new, |g| format!(" of gateway `{g}`"));
                let message =
                    format!("{batches} fleet sample batch(es){of} on shard {shard} lost and not recoverable");
                return self.stats.reject(RejectReason::BatchesLost, batches, &message);
            }
            None => {
                let message = format!(
                    "{batches} sample batch(es) of an unknown publisher {:?} lost and not recoverable",
                    miss.source()
                );
                return self.stats.reject(RejectReason::BatchesLost, batches, &message);
            }
        };
        if self
            .queues
            .send(
                &id,
                Command::Lost {
                    id: id.clone(),
                    batches,
                    codec,
                },
            )
            .is_err()
        {
            tracing::warn!("vehicle `{id}`: {batches} lost batch(es) reported during shutdown");
        }
    }

    /// Handles one put on the intake key expression.
    pub fn on_sample(&self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let id = match self.outbox.keys().parse(key) {
            Ok(KeyTarget::Vehicle {
                id,
                channel: Channel::Samples,
            }) => id,
            Ok(_) => {
                let message = format!(
                    "`{key}` is not a samples key; samples go to {{prefix}}/v1/vehicles/{{id}}/samples"
                );
                return self.stats.reject(RejectReason::InvalidVehicleId, 1, &message);
            }
            Err(e) => {
                return self
                    .stats
                    .reject(RejectReason::InvalidVehicleId, 1, &e.to_string())
            }
        };
        if !self.served.contains_vehicle(id.as_str()) {
            return; // another instance's vehicle: not ours to count
        }
        let encoding = sample.encoding().to_string();
        let codec = sideslip_proto::codec::Encoding::parse(&encoding).map_or(Codec::Postcard, |e| e.codec);
        if let Some(info) = sample.source_info() {
            self.sources
                .record(*info.source_id(), &Origin::Vehicle(id.clone()), codec);
        }
        let payload = sample.payload().to_bytes();
        let batch: SampleBatch = match self.limits.decode(&payload, &encoding) {
            Ok(batch) => batch,
            Err(e) => {
                let reason = e.reject_reason();
                let message = e.to_string();
                self.stats
                    .reject(reason, 1, &format!("vehicle `{id}`: {message}"));
                return self.outbox.event(
                    Route::Vehicle,
                    &id,
                    None,
                    EventKind::SampleRejected { reason },
                    message,
                    codec,
                );
            }
        };
        let n = batch.samples.len() as u64;
        Stats::add(&self.stats.samples_in, n);
        if n == 0 {
            return;
        }
        let command = Command::Samples {
            id: id.clone(),
            batch,
            codec,
        };
        match self.overload {
            Overload::Block => {
                if self.queues.send(&id, command).is_err() {
                    tracing::warn!(
                        "vehicle `{id}`: batch of {n} samples arrived during shutdown and was not processed"
                    );
                }
            }
            Overload::Drop => {
                match self.queues.try_send(&id, command) {
                    Ok(()) => {}
                    Err(TrySend::Full(_)) => {
                        let message = format!(
                            "worker queue full: batch of {n} samples dropped by the overload policy `drop`"
                        );
                        self.stats
                            .reject(RejectReason::QueueFull, n, &format!("vehicle `{id}`: {message}"));
                        self.outbox.event(
                            Route::Vehicle,
                            &id,
                            None,
                            EventKind::SampleRejected {
                                reason: RejectReason::QueueFull,
                            },
                            message,
                            codec,
                        );
                    }
                    Err(TrySend::Closed) => {
                        tracing::warn!("vehicle `{id}`: batch of {n} samples arrived during shutdown and was not processed");
                    }
                }
            }
        }
    }
}
