//! The queryables: vehicle state, vehicle config (get and set) and service
//! status (`docs/PROTOCOL.md` §9). State and config queries go through the
//! vehicle's worker queue, so a query sees every sample put before it; a
//! wildcard state query goes to every worker, each replying once per
//! matching vehicle on that vehicle's own key. Status is answered from the
//! shared counters directly.
//!
//! The reply codec is the selector's `encoding=json|postcard` if given,
//! else the query payload's codec, else postcard (`docs/PROTOCOL.md` §3).

use std::sync::Arc;

use sideslip_proto::keys::KeyTarget;
use sideslip_proto::{
    Channel, Codec, ErrorCode, Limits, RejectReason, ShardMap, ShardSet, VehicleConfig, VehicleId,
};
use zenoh::query::Query;

use super::publish::Outbox;
use super::routing::WorkerQueues;
use super::stats::Stats;
use super::worker::Command;

/// The query side of the service.
pub struct Queries {
    /// Routing to the workers.
    pub queues: WorkerQueues,
    /// Decoding limits for config payloads.
    pub limits: Limits,
    /// Counters.
    pub stats: Arc<Stats>,
    /// Replies.
    pub outbox: Outbox,
    /// The status key of this instance.
    pub status_key: String,
    /// The shards this instance serves: a query about another shard's
    /// vehicle is left to its instance.
    pub served: ShardSet,
}

/// A selector's `encoding` parameter that names no codec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownEncoding {
    /// The value given.
    pub value: String,
}

impl std::fmt::Display for UnknownEncoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown selector parameter encoding={}; use encoding=json or encoding=postcard",
            self.value
        )
    }
}

impl std::error::Error for UnknownEncoding {}

/// The codec to answer `query` in (`docs/PROTOCOL.md` §3).
pub fn reply_codec(query: &Query) -> Result<Codec, UnknownEncoding> {
    if let Some(value) = query.parameters().get("encoding") {
        return Codec::from_parameter(value).ok_or_else(|| UnknownEncoding {
            value: value.to_owned(),
        });
    }
    Ok(query
        .encoding()
        .and_then(|e| sideslip_proto::codec::Encoding::parse(&e.to_string()).ok())
        .map_or(Codec::Postcard, |e| e.codec))
}

impl Queries {
    /// The codec, or an error reply already sent.
    fn codec(&self, query: &Query) -> Option<Codec> {
        match reply_codec(query) {
            Ok(codec) => Some(codec),
            Err(e) => {
                self.outbox
                    .reply_err(query, ErrorCode::InvalidKey, e.to_string(), Codec::Postcard);
                None
            }
        }
    }

    /// The vehicle of a concrete `…/{id}/{channel}` query key, or an error
    /// reply already sent.
    fn vehicle(&self, query: &Query, channel: Channel, codec: Codec) -> Option<VehicleId> {
        let key = query.key_expr().as_str();
        match self.outbox.keys().parse(key) {
            // Another instance's vehicle: no reply (its instance answers).
            Ok(KeyTarget::Vehicle { id, channel: c }) if c == channel => {
                self.served.contains_vehicle(id.as_str()).then_some(id)
            }
            Ok(_) => {
                let message = format!("`{key}` is not a {channel} key");
                self.outbox
                    .reply_err(query, ErrorCode::InvalidKey, message, codec);
                None
            }
            Err(e @ sideslip_proto::keys::KeyError::InvalidId { .. }) => {
                self.stats
                    .reject(RejectReason::InvalidVehicleId, 1, &e.to_string());
                self.outbox
                    .reply_err(query, ErrorCode::InvalidVehicleId, e.to_string(), codec);
                None
            }
            Err(e) => {
                self.outbox
                    .reply_err(query, ErrorCode::InvalidKey, e.to_string(), codec);
                None
            }
        }
    }

    fn unavailable(&self, query: &Query, codec: Codec) {
        self.outbox.reply_err(
            query,
            ErrorCode::Unavailable,
            "the service is shutting down; retry later".to_owned(),
            codec,
        );
    }

    /// A query on the state queryable.
    pub fn on_state(&self, query: Query) {
        let Some(codec) = self.codec(&query) else { return };
        if query.key_expr().is_wild() {
            let sent = self.queues.broadcast(|| Command::State {
                id: None,
                query: query.clone(),
                codec,
            });
            if sent.is_err() {
                self.unavailable(&query, codec);
            }
            return;
        }
        let Some(id) = self.vehicle(&query, Channel::State, codec) else {
            return;
        };
        let command = Command::State {
            id: Some(id.clone()),
            query: query.clone(),
            codec,
        };
        if self.queues.send(&id, command).is_err() {
            self.unavailable(&query, codec);
        }
    }

    /// A query on the config queryable: a get without payload, a set with a
    /// `VehicleConfig` payload.
    pub fn on_config(&self, query: Query) {
        let Some(codec) = self.codec(&query) else { return };
        if query.key_expr().is_wild() {
            let message = format!(
                "`{}`: a config query names one vehicle: {}/v1/vehicles/{{id}}/config",
                query.key_expr(),
                self.outbox.keys().prefix()
            );
            return self
                .outbox
                .reply_err(&query, ErrorCode::InvalidKey, message, codec);
        }
        let Some(id) = self.vehicle(&query, Channel::Config, codec) else {
            return;
        };
        let change = match query.payload() {
            None => None,
            Some(payload) => {
                let encoding = query.encoding().map(|e| e.to_string()).unwrap_or_default();
                match self
                    .limits
                    .decode::<VehicleConfig>(&payload.to_bytes(), &encoding)
                {
                    Ok(change) => Some(Box::new(change)),
                    Err(e) => {
                        self.stats
                            .reject(e.reject_reason(), 1, &format!("config of vehicle `{id}`: {e}"));
                        return self.outbox.reply_error(&query, &e.to_error_reply(), codec);
                    }
                }
            }
        };
        let command = Command::Config {
            id: id.clone(),
            change,
            query: query.clone(),
            codec,
        };
        if self.queues.send(&id, command).is_err() {
            self.unavailable(&query, codec);
        }
    }

    /// A query on the shard-map queryable: the shards this instance serves,
    /// replied on the instance's own `key` (a wildcard query on
    /// `…/service/*/shards` then gets one reply per instance: replies on the
    /// query's key would be consolidated into one).
    pub fn on_shard_map(&self, query: Query, key: &str, map: &ShardMap) {
        let Some(codec) = self.codec(&query) else { return };
        self.outbox.reply(&query, key, map, codec);
    }

    /// A query on the status queryable.
    pub fn on_status(&self, query: Query) {
        let Some(codec) = self.codec(&query) else { return };
        self.outbox
            .reply(&query, &self.status_key, &self.stats.snapshot(), codec);
    }
}
