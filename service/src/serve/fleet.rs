//! The shard-key intake (`docs/PROTOCOL.md` §15): the subscriber callback
//! on `{prefix}/v1/shards/*/samples/**` (or on each served shard's
//! `…/shards/{s}/samples/**`), which takes the plain shard key
//! `…/shards/{s}/samples` and each gateway's own `…/shards/{s}/samples/{gateway}`.
//! For each put it checks the shard in the key, decodes the `FleetSampleBatch`
//! under the size limits (`max_batch` applies to the samples of all its
//! entries together), validates every entry and hands each worker its
//! vehicles' entries in one command, in batch order.
//!
//! - A shard this instance does not serve is another instance's: ignored,
//!   not counted.
//! - A batch that cannot be decoded is counted once under its reason and
//!   logged (it names no vehicle, so no event).
//! - An entry with an invalid vehicle id is counted as
//!   `invalid_vehicle_id` per sample; an entry whose vehicle does not hash
//!   to the key's shard, or any entry on a shard number at or above the
//!   deployment's shard count, as `wrong_shard` per sample, with a
//!   `sample_rejected` event on the shard's events key. The batch's other
//!   entries are estimated. A key whose shard chunk is not a shard number
//!   (`007`, `x`) is counted once as `wrong_shard`, one whose gateway chunk
//!   is not a valid gateway id once as `not_owned`.
//! - With the fleet file (`fleet`, [`Fleet::owner`]), an entry whose
//!   vehicle the file does not list under the gateway of the key, and every
//!   entry of a batch on the plain key (which names no gateway), is counted
//!   as `not_owned` per sample, with a `sample_rejected` event. Zenoh does
//!   not tell the service who published a batch; the access-control rules
//!   let a gateway put only on its own key (`docs/DEPLOY.md`), so the key
//!   names the sender, and this check is what keeps a gateway to its own
//!   vehicles within a shard it shares.
//!
//! Full queues are handled as on the per-vehicle keys ([`Overload`]).

use std::collections::BTreeMap;

use sideslip_proto::keys::{KeyError, KeyTarget};
use sideslip_proto::{
    shard_of, Codec, EventKind, FleetSampleBatch, GatewayId, RejectReason, Sample, ShardChannel, VehicleId,
};
use zenoh::sample::Sample as ZenohSample;

use super::config::Overload;
use super::intake::{Intake, Origin};
use super::publish::Route;
use super::routing::{worker_of, TrySend};
use super::stats::Stats;
use super::worker::Command;
use crate::acl::Fleet;

/// One worker's share of a fleet batch.
type Entries = Vec<(VehicleId, Vec<Sample>)>;

impl Intake {
    /// Handles one put on the fleet intake key expression.
    pub fn on_fleet_sample(&self, sample: &ZenohSample) {
        let key = sample.key_expr().as_str();
        let (shard, gateway) = match self.outbox.keys().parse(key) {
            Ok(KeyTarget::Shard {
                shard,
                channel: ShardChannel::Samples,
            }) => (shard, None),
            Ok(KeyTarget::GatewaySamples { shard, gateway }) => (shard, Some(gateway)),
            Ok(_) => {
                let message = format!(
                    "`{key}` is not a shard samples key; fleet batches go to {{prefix}}/v1/shards/{{s}}/samples/{{gateway}}"
                );
                return self.stats.reject(RejectReason::WrongShard, 1, &message);
            }
            // A gateway chunk that is no gateway id: per batch.
            Err(e @ KeyError::InvalidId { .. }) => {
                return self.stats.reject(RejectReason::NotOwned, 1, &e.to_string())
            }
            // A shard chunk that is no shard number (`007`, `x`): per batch.
            Err(e) => return self.stats.reject(RejectReason::WrongShard, 1, &e.to_string()),
        };
        let count = self.served.count();
        if shard < count && !self.served.contains(shard) {
            return;
        }
        let encoding = sample.encoding().to_string();
        let codec = sideslip_proto::codec::Encoding::parse(&encoding).map_or(Codec::Postcard, |e| e.codec);
        if let Some(info) = sample.source_info() {
            let origin = Origin::Shard {
                shard,
                gateway: gateway.clone(),
            };
            self.sources.record(*info.source_id(), &origin, codec);
        }
        let batch: FleetSampleBatch = match self.limits.decode(&sample.payload().to_bytes(), &encoding) {
            Ok(batch) => batch,
            Err(e) => {
                return self.stats.reject(
                    e.reject_reason(),
                    1,
                    &format!("fleet batch on shard {shard}: {e}"),
                )
            }
        };
        Stats::add(&self.stats.samples_in, batch.sample_count() as u64);
        let mut by_worker: BTreeMap<usize, Entries> = BTreeMap::new();
        for entry in batch.vehicles {
            let n = entry.samples.len() as u64;
            let id = match VehicleId::new(entry.vehicle_id.clone()) {
                Ok(id) => id,
                Err(e) => {
                    let message = format!("fleet batch on shard {shard}: entry `{}`: {e}", entry.vehicle_id);
                    self.stats.reject(RejectReason::InvalidVehicleId, n, &message);
                    continue;
                }
            };
            if shard >= count || shard_of(id.as_str(), count) != shard {
                let message = if shard >= count {
                    format!(
                        "vehicle `{id}` came in on shard {shard}, and this deployment has {count} shards (0 to {}); \
                         the gateway's shard count differs from the service's",
                        count - 1
                    )
                } else {
                    format!(
                        "vehicle `{id}` belongs to shard {} of {count}, not to shard {shard} it came in on",
                        shard_of(id.as_str(), count)
                    )
                };
                self.reject_entry(shard, &id, RejectReason::WrongShard, n, message, codec);
                continue;
            }
            if let Some(message) = self
                .fleet
                .as_deref()
                .and_then(|f| not_owned(f, &id, gateway.as_ref(), shard))
            {
                self.reject_entry(shard, &id, RejectReason::NotOwned, n, message, codec);
                continue;
            }
            if n == 0 {
                continue;
            }
            by_worker
                .entry(worker_of(id.as_str(), self.queues.len()))
                .or_default()
                .push((id, entry.samples));
        }
        for (worker, vehicles) in by_worker {
            self.queue_fleet(shard, worker, vehicles, codec);
        }
    }
}

/// Why `fleet` does not let `gateway` (the key's, `None` for the plain shard
/// key) put vehicle `id` on shard `shard`; `None` if it owns it.
fn not_owned(fleet: &Fleet, id: &VehicleId, gateway: Option<&GatewayId>, shard: u32) -> Option<String> {
    let owner = fleet.owner(id);
    match (gateway, owner) {
        (Some(gateway), Some(owner)) if gateway == owner => None,
        (None, _) => Some(format!(
            "vehicle `{id}` came in on the plain key of shard {shard}, which names no gateway; \
             with a fleet file the service takes fleet batches only on the owner's key \
             {{prefix}}/v1/shards/{shard}/samples/{{gateway}}"
        )),
        (Some(gateway), Some(owner)) => Some(format!(
            "vehicle `{id}` is owned by gateway `{owner}` in the fleet file, not by `{gateway}` \
             whose key of shard {shard} it came in on"
        )),
        (Some(gateway), None) => Some(format!(
            "vehicle `{id}` is in no gateway's list in the fleet file; it came in on gateway \
             `{gateway}`'s key of shard {shard}"
        )),
    }
}

impl Intake {
    /// Counts an entry's `n` samples under `reason` and says so on the
    /// shard's events key.
    fn reject_entry(
        &self,
        shard: u32,
        id: &VehicleId,
        reason: RejectReason,
        n: u64,
        message: String,
        codec: Codec,
    ) {
        self.stats.reject(reason, n, &message);
        let route = Route::Shard(shard);
        self.outbox.event(
            route,
            id,
            None,
            EventKind::SampleRejected { reason },
            message,
            codec,
        );
    }

    /// Queues one worker's entries under the overload policy.
    fn queue_fleet(&self, shard: u32, worker: usize, vehicles: Entries, codec: Codec) {
        let command = Command::Fleet {
            shard,
            vehicles,
            codec,
        };
        let refused = match self.overload {
            Overload::Block => match self.queues.send_to(worker, command) {
                Ok(()) => return,
                Err(_) => None,
            },
            Overload::Drop => match self.queues.try_send_to(worker, command) {
                Ok(()) => return,
                Err(TrySend::Full(command)) => Some(command),
                Err(TrySend::Closed) => None,
            },
        };
        let Some(command) = refused else {
            return tracing::warn!(
                "fleet batch on shard {shard} arrived during shutdown and was not processed"
            );
        };
        if let Command::Fleet { vehicles, .. } = *command {
            for (id, samples) in vehicles {
                let n = samples.len() as u64;
                let message = format!(
                    "worker queue full: {n} samples of a fleet batch dropped by the overload policy `drop`"
                );
                self.reject_entry(shard, &id, RejectReason::QueueFull, n, message, codec);
            }
        }
    }
}
