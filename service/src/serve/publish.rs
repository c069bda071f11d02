//! Everything the service sends: estimate batches and events on the
//! vehicle keys, and query replies, each in the codec it was addressed in
//! (`docs/PROTOCOL.md` §3). Puts use congestion control `Block`: a slow
//! subscriber slows the service down rather than losing estimates.
//!
//! A vehicle in memory has its own declared publishers ([`Outlet`]): Zenoh
//! caches the route of a declared key expression, whereas each put on an
//! undeclared key is matched against the routing tables, whose size grows
//! with the number of vehicles (`docs/PERFORMANCE.md`, service load
//! benchmark). Its estimates carry a sequence number, and its worker keeps
//! them for the recovery queries of advanced subscribers
//! ([`super::recovery`]).
//!
//! These calls are synchronous (`zenoh::Wait`): they run on the worker
//! threads and in Zenoh callbacks, never on an async task.

use std::sync::Arc;

use sideslip_proto::{
    Codec, ErrorCode, ErrorReply, EstimateBatch, Event, EventKind, Keys, Message, VehicleId, PROTOCOL_VERSION,
};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::config::ZenohId;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::{Session, Wait};

use super::recovery::{source_info, Cache, Sequence};
use super::stats::Stats;

/// The declared publishers of one vehicle in memory and the sequence of its
/// estimate batches; dropping it undeclares the publishers.
pub struct Outlet {
    estimates: Option<Publisher<'static>>,
    events: Option<Publisher<'static>>,
    sequence: Sequence,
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

    /// Declares `id`'s estimates and events publishers (congestion control
    /// `Block`); its estimates source is the made-up entity id `eid`. A
    /// publisher that cannot be declared is logged and left out: its
    /// messages then go out by plain puts, which work, only slower.
    pub fn outlet(&self, id: &VehicleId, eid: u32) -> Outlet {
        let declare = |key: String| match self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
        {
            Ok(publisher) => Some(publisher),
            Err(e) => {
                tracing::warn!("cannot declare a publisher on {key}, falling back to plain puts: {e}");
                None
            }
        };
        Outlet {
            estimates: declare(self.keys.estimates(id)),
            events: declare(self.keys.events(id)),
            sequence: Sequence::new(eid),
        }
    }

    /// Encodes `message` and puts it through `publisher`, or on `key()` if
    /// there is none; false (and logged) if it could not be sent.
    fn put<T: Message>(
        &self,
        publisher: Option<&Publisher<'static>>,
        key: impl FnOnce() -> String,
        message: &T,
        codec: Codec,
    ) -> bool {
        let bytes = match codec.encode(message) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!("{e}");
                return false;
            }
        };
        let encoding = Encoding::from(codec.encoding_for::<T>());
        let result = match publisher {
            Some(publisher) => publisher.put(bytes).encoding(encoding).wait(),
            None => self
                .session
                .put(key(), bytes)
                .encoding(encoding)
                .congestion_control(CongestionControl::Block)
                .wait(),
        };
        match result {
            Ok(()) => true,
            Err(e) => {
                tracing::error!("cannot publish a {}: {e}", std::any::type_name::<T>());
                false
            }
        }
    }

    /// Publishes one `EstimateBatch` on `…/{id}/estimates` through the
    /// vehicle's [`Outlet`], with the next sequence number of its source,
    /// and keeps it in the worker's `cache` (also when the put failed: a
    /// subscriber then recovers it); nothing for an empty batch.
    pub fn estimates(
        &self,
        outlet: &Outlet,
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
        let sequence = &outlet.sequence;
        let sn = sequence.take();
        cache.keep(sequence.eid(), sn, id, payload.clone(), encoding.clone());
        let info = source_info(self.zid, sequence.eid(), sn);
        let result = match &outlet.estimates {
            Some(publisher) => publisher.put(payload).encoding(encoding).source_info(info).wait(),
            None => self
                .session
                .put(self.keys.estimates(id), payload)
                .encoding(encoding)
                .source_info(info)
                .congestion_control(CongestionControl::Block)
                .wait(),
        };
        match result {
            Ok(()) => Stats::add(&self.stats.estimates_out, n),
            Err(e) => tracing::error!("cannot publish the estimates of `{id}`: {e}"),
        }
    }

    /// Publishes one `Event` on `…/{id}/events`, through the vehicle's
    /// [`Outlet`] when it has one.
    pub fn event(
        &self,
        outlet: Option<&Outlet>,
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
        let publisher = outlet.and_then(|o| o.events.as_ref());
        if self.put(publisher, || self.keys.events(id), &event, codec) {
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
