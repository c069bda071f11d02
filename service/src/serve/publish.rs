//! Everything the service sends: estimate batches and events on the
//! vehicle keys or on the shard keys (a vehicle's messages go out on the
//! path its samples came in on, [`Route`]), and query replies, each in the
//! codec it was addressed in (`docs/PROTOCOL.md` §3, §15). Puts use congestion control `Block`: a slow
//! subscriber slows the service down rather than losing estimates.
//!
//! Every message goes out with a plain `session.put`; the service declares
//! no publisher per vehicle. A declared publisher puts one more node under
//! `{prefix}/v1/vehicles/` in Zenoh's routing tables, and Zenoh 1.10 matches
//! every put on an undeclared key (the vehicles' own, the natural way for a
//! client) against all of them: with declared publishers a batch to a
//! different vehicle cost the service CPU in proportion to the fleet
//! (`docs/PERFORMANCE.md`, "Per-vehicle keys: service CPU per batch").
//! A vehicle's estimates carry a sequence number of its own source, and its
//! worker keeps them for the recovery queries of advanced subscribers
//! ([`super::recovery`]).
//!
//! These calls are synchronous (`zenoh::Wait`): they run on the worker
//! threads and in Zenoh callbacks, never on an async task.

use std::sync::Arc;

use sideslip_proto::{
    Codec, ErrorCode, ErrorReply, EstimateBatch, Event, EventKind, FleetEstimateBatch, Keys, Message,
    ShardChannel, VehicleEstimates, VehicleId, PROTOCOL_VERSION,
};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::config::ZenohId;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::{Session, Wait};

use super::recovery::{source_info, Cache, Sequence};
use super::stats::Stats;

/// The path a vehicle's samples came in on, which its estimates and events
/// take out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// The vehicle's own keys, `{prefix}/v1/vehicles/{id}/…`.
    Vehicle,
    /// Shard `s`'s keys, `{prefix}/v1/shards/{s}/…`.
    Shard(u32),
}

/// The service's sending side.
#[derive(Clone)]
pub struct Outbox {
    session: Session,
    zid: ZenohId,
    keys: Keys,
    stats: Arc<Stats>,
}

impl Outbox {
    /// An outbox on `session` under `keys`' prefix, counting into `stats`.
    pub fn new(session: Session, keys: Keys, stats: Arc<Stats>) -> Self {
        let zid = session.zid();
        Self {
            session,
            zid,
            keys,
            stats,
        }
    }

    /// The Zenoh id of the session (of every estimates source id).
    pub fn zid(&self) -> ZenohId {
        self.zid
    }

    /// The key builder.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Encodes `message` and puts it on `key`; false (and logged) if it
    /// could not be sent.
    fn put<T: Message>(&self, key: String, message: &T, codec: Codec) -> bool {
        let bytes = match codec.encode(message) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!("{e}");
                return false;
            }
        };
        let result = self
            .session
            .put(key, bytes)
            .encoding(Encoding::from(codec.encoding_for::<T>()))
            .congestion_control(CongestionControl::Block)
            .wait();
        match result {
            Ok(()) => true,
            Err(e) => {
                tracing::error!("cannot publish a {}: {e}", std::any::type_name::<T>());
                false
            }
        }
    }

    /// Publishes one `EstimateBatch` on `…/{id}/estimates` with the next
    /// sequence number of the vehicle's source `sequence`, and keeps it in
    /// the worker's `cache` (also when the put failed: a subscriber then
    /// recovers it); nothing for an empty batch.
    pub fn estimates(
        &self,
        sequence: &Sequence,
        cache: &mut Cache,
        id: &VehicleId,
        estimates: Vec<sideslip_proto::Estimate>,
        codec: Codec,
    ) {
        if estimates.is_empty() {
            return;
        }
        let n = estimates.len() as u64;
        let batch = EstimateBatch::new(estimates);
        let payload = match codec.encode(&batch) {
            Ok(b) => ZBytes::from(b),
            Err(e) => return tracing::error!("{e}"),
        };
        let encoding = Encoding::from(codec.encoding_for::<EstimateBatch>());
        let sn = sequence.take();
        cache.keep(sequence.eid(), sn, id, payload.clone(), encoding.clone());
        let info = source_info(self.zid, sequence.eid(), sn);
        let result = self
            .session
            .put(self.keys.estimates(id), payload)
            .encoding(encoding)
            .source_info(info)
            .congestion_control(CongestionControl::Block)
            .wait();
        match result {
            Ok(()) => Stats::add(&self.stats.estimates_out, n),
            Err(e) => tracing::error!("cannot publish the estimates of `{id}`: {e}"),
        }
    }

    /// Publishes one `FleetEstimateBatch` on `…/shards/{shard}/estimates`
    /// (unsequenced: shard estimates are not recoverable); nothing if no
    /// vehicle has an estimate.
    pub fn fleet_estimates(&self, shard: u32, vehicles: Vec<VehicleEstimates>, codec: Codec) {
        let n: u64 = vehicles.iter().map(|v| v.estimates.len() as u64).sum();
        if n == 0 {
            return;
        }
        let batch = FleetEstimateBatch::new(vehicles);
        if self.put(self.keys.shard(shard, ShardChannel::Estimates), &batch, codec) {
            Stats::add(&self.stats.estimates_out, n);
        }
    }

    /// Publishes one `Event` about `id` on `…/vehicles/{id}/events` or, for
    /// a vehicle on a shard route, `…/shards/{s}/events`.
    pub fn event(
        &self,
        route: Route,
        id: &VehicleId,
        t_us: Option<i64>,
        kind: EventKind,
        message: String,
        codec: Codec,
    ) {
        let event = Event {
            version: PROTOCOL_VERSION,
            vehicle_id: id.to_string(),
            t_us,
            kind,
            message,
        };
        let key = match route {
            Route::Vehicle => self.keys.events(id),
            Route::Shard(s) => self.keys.shard(s, ShardChannel::Events),
        };
        if self.put(key, &event, codec) {
            Stats::add(&self.stats.events_out, 1);
        }
    }

    /// Replies `message` to `query` on `key`.
    pub fn reply<T: Message>(&self, query: &Query, key: &str, message: &T, codec: Codec) {
        let bytes = match codec.encode(message) {
            Ok(b) => b,
            Err(e) => return self.reply_err(query, ErrorCode::Internal, e.to_string(), codec),
        };
        if let Err(e) = query
            .reply(key, bytes)
            .encoding(Encoding::from(codec.encoding_for::<T>()))
            .wait()
        {
            tracing::warn!("cannot reply on {key}: {e}");
        }
    }

    /// Replies an `ErrorReply` to `query`.
    pub fn reply_err(&self, query: &Query, code: ErrorCode, message: String, codec: Codec) {
        self.reply_error(query, &ErrorReply::new(code, message), codec);
    }

    /// Replies an existing `ErrorReply` to `query`.
    pub fn reply_error(&self, query: &Query, error: &ErrorReply, codec: Codec) {
        let bytes = match codec.encode(error) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!("{e}");
                return;
            }
        };
        if let Err(e) = query
            .reply_err(bytes)
            .encoding(Encoding::from(codec.encoding_for::<ErrorReply>()))
            .wait()
        {
            tracing::warn!("cannot send an error reply to {}: {e}", query.key_expr());
        }
    }
}
