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
//! The shard keys are the exception, at a fixed cost: the first message on
//! a shard's `estimates` or `events` key declares that key expression
//! ([`ShardKeys`]), at most 2 × S of them whatever the fleet, so that Zenoh
//! keeps its route instead of matching every put against its routing tables
//! again.
//!
//! These calls are synchronous (`zenoh::Wait`): they run on the worker
//! threads and in Zenoh callbacks, never on an async task.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use sideslip_proto::{
    Codec, ErrorCode, ErrorReply, EstimateBatch, Event, EventKind, FleetEstimateBatch, Keys, Message,
    ShardChannel, VehicleEstimates, VehicleId, PROTOCOL_VERSION,
};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::config::ZenohId;
use zenoh::key_expr::KeyExpr;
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
    shard_keys: Arc<ShardKeys>,
}

/// The shard keys the service puts on, declared to Zenoh on first use.
///
/// A put on an undeclared key expression makes Zenoh compute its route
/// from the routing tables each time (`Resource::get_matches` over the
/// tree of declared keys); a declared one is a resource whose route Zenoh
/// keeps until the subscriptions change. A shard's estimates batch is one
/// put per worker command (hundreds per second at a 10 ms gateway tick),
/// and that matching showed in the workers' profile. At most one key
/// expression per shard and channel: declared entities grow with S, not
/// with the fleet.
#[derive(Default)]
struct ShardKeys {
    declared: Mutex<HashMap<(u32, ShardChannel), KeyExpr<'static>>>,
}

impl ShardKeys {
    /// The declared key expression of `key` (shard `shard`'s `channel`
    /// key), declaring it on first use; `None` if Zenoh refused (then the
    /// caller puts on the plain key).
    fn get(
        &self,
        session: &Session,
        shard: u32,
        channel: ShardChannel,
        key: &str,
    ) -> Option<KeyExpr<'static>> {
        let mut declared = self.declared.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(expr) = declared.get(&(shard, channel)) {
            return Some(expr.clone());
        }
        match session.declare_keyexpr(key.to_owned()).wait() {
            Ok(expr) => {
                declared.insert((shard, channel), expr.clone());
                Some(expr)
            }
            Err(e) => {
                tracing::warn!("cannot declare the key expression {key}: {e}; putting on it undeclared");
                None
            }
        }
    }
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
            shard_keys: Arc::default(),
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
    fn put<T: Message>(&self, key: KeyExpr<'static>, message: &T, codec: Codec) -> bool {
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
        let Some(key) = self.shard_key(shard, ShardChannel::Estimates) else {
            return;
        };
        if self.put(key, &batch, codec) {
            Stats::add(&self.stats.estimates_out, n);
        }
    }

    /// Shard `shard`'s `channel` key expression, declared on first use
    /// ([`ShardKeys`]); `None` (logged) if it is not a key expression.
    fn shard_key(&self, shard: u32, channel: ShardChannel) -> Option<KeyExpr<'static>> {
        let key = self.keys.shard(shard, channel);
        if let Some(expr) = self.shard_keys.get(&self.session, shard, channel, &key) {
            return Some(expr);
        }
        match KeyExpr::try_from(key) {
            Ok(expr) => Some(expr),
            Err(e) => {
                tracing::error!("cannot publish on shard {shard}: {e}");
                None
            }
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
            Route::Vehicle => KeyExpr::try_from(self.keys.events(id)).map_err(|e| e.to_string()),
            Route::Shard(s) => self
                .shard_key(s, ShardChannel::Events)
                .ok_or_else(|| "no key expression".to_owned()),
        };
        let key = match key {
            Ok(key) => key,
            Err(e) => return tracing::error!("cannot publish an event of `{id}`: {e}"),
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
