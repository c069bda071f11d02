//! Gateways for fleets (`docs/PROTOCOL.md`, shard keys): a
//! [`FleetPublisher`] that groups many vehicles' samples by shard per tick,
//! a [`FleetSubscriber`] that hands the estimates out by vehicle id, and
//! [`FleetEvents`] for the events of vehicles on shard keys.
//!
//! A vehicle's shard is `fnv1a64(id) mod shard_count`
//! ([`sideslip_proto::shards::shard_of`]), `shard_count` fixed per
//! deployment (default 256; the service reports its count). Per-vehicle keys
//! cost Zenoh entities per vehicle on both sides; shard keys cost at most
//! one publisher per shard, however large the fleet.

mod buffer;
mod events;
mod publisher;
mod subscriber;

use std::time::Duration;

pub use events::FleetEvents;
pub use publisher::{FleetPublisher, FleetStats};
pub use subscriber::{FleetSubscriber, FleetSubscriberOptions};

use sideslip_proto::shards::MAX_SHARD_COUNT;
use sideslip_proto::GatewayId;

use crate::error::{Error, Result};

/// The default tick of a [`FleetPublisher`], ms.
pub const DEFAULT_PERIOD_MS: u64 = 10;
/// The default number of samples that make a shard's batch go out before the tick.
pub const DEFAULT_MAX_SAMPLES: usize = 1000;
/// The default number of fleet batches each shard's publisher keeps for
/// recovery (2.56 s of batches at a 10 ms tick).
pub const DEFAULT_FLEET_CACHE: usize = 256;
/// The largest batch (samples over all vehicles) the service accepts by default.
pub const MAX_BATCH: usize = 10_000;

/// How a [`FleetPublisher`] groups and sends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetOptions {
    /// The deployment's number of shards (the service's; default 256).
    pub shard_count: u32,
    /// The tick: every shard's buffer goes out at least this often (default 10 ms).
    pub period: Duration,
    /// A shard's buffer goes out as soon as it holds this many samples, and
    /// no batch holds more (1 to 10 000; default 1000).
    pub max_samples: usize,
    /// Fleet batches each shard's publisher keeps so that the service
    /// recovers those lost in a link cut (default 256); 0 for publishers
    /// without cache or sequence numbers. Memory: shards used × this × the
    /// batch size.
    pub publisher_cache: usize,
    /// The gateway's id (its identity in the fleet file and the
    /// access-control rules): with it, the batches go to the gateway's own
    /// shard keys `{prefix}/v1/shards/{s}/samples/{gateway}`, the only ones
    /// the rules of a deployment with access control let it put on, and the
    /// ones on which a service given the fleet file takes its vehicles
    /// (`docs/PROTOCOL.md` §15, `docs/DEPLOY.md`). Without (the default),
    /// the plain `{prefix}/v1/shards/{s}/samples`.
    pub gateway: Option<GatewayId>,
}

/// Refuses a shard count of 0 or above [`MAX_SHARD_COUNT`].
fn check_shard_count(count: u32) -> Result<()> {
    match count {
        1..=MAX_SHARD_COUNT => Ok(()),
        _ => Err(Error::InvalidInput(format!(
            "shard count {count} is out of range: give 1 to {MAX_SHARD_COUNT}, the service's (default 256)"
        ))),
    }
}
