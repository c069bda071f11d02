//! Everything the service sends: estimate batches and events on the
//! vehicle keys, and query replies, each in the codec it was addressed in
//! (`docs/PROTOCOL.md` §3). Puts use congestion control `Block`: a slow
//! subscriber slows the service down rather than losing estimates.
//!
//! A vehicle in memory has its own declared publishers ([`Outlet`]): Zenoh
//! caches the route of a declared key expression, whereas each put on an
//! undeclared key is matched against the routing tables, whose size grows
//! with the number of vehicles (`docs/PERFORMANCE.md`, service load
//! benchmark).
//!
//! These calls are synchronous (`zenoh::Wait`): they run on the worker
//! threads and in Zenoh callbacks, never on an async task.

use std::sync::Arc;

use sideslip_proto::{
    Codec, ErrorCode, ErrorReply, EstimateBatch, Event, EventKind, Keys, Message, VehicleId, PROTOCOL_VERSION,
};
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::{Session, Wait};

use super::stats::Stats;

/// The declared publishers of one vehicle in memory; dropping it
/// undeclares them.
pub struct Outlet {
    estimates: Option<Publisher<'static>>,
    events: Option<Publisher<'static>>,
}

/// The service's sending side.
#[derive(Clone)]
pub struct Outbox {
    session: Session,
    keys: Keys,
    stats: Arc<Stats>,
}

impl Outbox {
    /// An outbox on `session` under `keys`' prefix, counting into `stats`.
    pub fn new(session: Session, keys: Keys, stats: Arc<Stats>) -> Self {
        Self { session, keys, stats }
    }

    /// The key builder.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Declares `id`'s estimates and events publishers (congestion control
    /// `Block`). One that cannot be declared is logged and left out: its
    /// messages then go out by plain puts, which work, only slower.
    pub fn outlet(&self, id: &VehicleId) -> Outlet {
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

    /// Publishes one `EstimateBatch` on `…/{id}/estimates`, through the
    /// vehicle's [`Outlet`] when it has one; nothing for an empty batch.
    pub fn estimates(
        &self,
        outlet: Option<&Outlet>,
        id: &VehicleId,
        estimates: Vec<sideslip_proto::Estimate>,
        codec: Codec,
    ) {
        if estimates.is_empty() {
            return;
        }
        let n = estimates.len() as u64;
        let publisher = outlet.and_then(|o| o.estimates.as_ref());
        if self.put(
            publisher,
            || self.keys.estimates(id),
            &EstimateBatch::new(estimates),
            codec,
        ) {
            Stats::add(&self.stats.estimates_out, n);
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
