//! The Rust client of the sideslip service. It depends on `sideslip-proto`
//! alone, so that an edge gateway builds it without the estimator.
//!
//! - [`Client`]: one Zenoh session to the service: [`Client::publish`]
//!   samples, follow estimates and events ([`Client::subscribe_estimates`],
//!   [`Client::subscribe_events`]), query [`Client::state`],
//!   [`Client::states`], [`Client::config`], [`Client::set_config`],
//!   [`Client::status`] and [`Client::instances`].
//! - [`ClientConfig`]: endpoints, Zenoh mode, key prefix, codec, query
//!   timeout, the publishers' cache for recovery. Multicast scouting is
//!   always off.
//! - [`Error`]: the service's refusals ([`Error::Service`]) and everything
//!   else that can go wrong, each with a message that says what to do.
//! - [`FleetPublisher`], [`FleetSubscriber`] and [`FleetEvents`]
//!   ([`fleet`]): for gateways and backends with many vehicles, samples
//!   grouped by shard per tick on the shard keys (`docs/PROTOCOL.md` §15)
//!   and estimates and events handed out by vehicle id; Zenoh entities grow
//!   with the shards, not with the fleet. [`Client::shard_maps`] tells the
//!   deployment's shard count.
//! - [`replay`]: turning a SPEC §7 sample log into paced per-vehicle
//!   batches; [`config_edit`]: `key=value` edits of a [`VehicleConfig`].
//!
//! The wire contract is `docs/PROTOCOL.md`; the message types are those of
//! [`sideslip_proto`], re-exported here.
//!
//! ```no_run
//! use sideslip_client::{Client, ClientConfig, Sample, VehicleId};
//!
//! # #[tokio::main(flavor = "multi_thread")]
//! # async fn main() -> Result<(), sideslip_client::Error> {
//! // Connect to `sideslip serve` on tcp/127.0.0.1:7447.
//! let client = Client::connect(ClientConfig::default()).await?;
//! let car: VehicleId = "car-1".parse().expect("a valid id");
//!
//! // Follow the car's estimates, then send it two samples.
//! let estimates = client.subscribe_estimates(Some(&car)).await?;
//! let samples = [
//!     Sample { t_us: 0, steer: 0.02, ax: 0.1, yaw_rate: Some(0.01), ay: Some(0.3), speed: Some(20.0) },
//!     Sample { t_us: 10_000, steer: 0.02, ax: 0.1, yaw_rate: Some(0.01), ay: None, speed: Some(20.0) },
//! ];
//! client.publish(&car, &samples).await?;
//! if let Some(Ok((vehicle, batch))) = estimates.recv().await {
//!     for e in &batch.estimates {
//!         println!("{vehicle} t={} µs: sideslip {:.4} rad", e.t_us, e.beta);
//!     }
//! }
//!
//! // Ask for its state; a service refusal is an Error::Service.
//! match client.state(&car).await {
//!     Ok(state) => println!("{} samples accepted", state.samples_accepted),
//!     Err(sideslip_client::Error::Service { code, message }) => eprintln!("{code}: {message}"),
//!     Err(other) => return Err(other),
//! }
//! client.close().await
//! # }
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod client;
pub mod config;
pub mod config_edit;
mod error;
pub mod fleet;
pub mod replay;
mod subscription;

pub use client::Client;
pub use config::{ClientConfig, Mode, DEFAULT_ENDPOINT, DEFAULT_PUBLISHER_CACHE, DEFAULT_QUERY_TIMEOUT};
pub use error::{Error, Result};
pub use fleet::{
    FleetEvents, FleetOptions, FleetPublisher, FleetStats, FleetSubscriber, FleetSubscriberOptions,
};
pub use subscription::Subscription;

pub use sideslip_proto::shards::{shard_of, ShardSet, DEFAULT_SHARD_COUNT};
pub use sideslip_proto::{
    self as proto, Codec, ErrorCode, ErrorReply, Estimate, EstimateBatch, Event, EventKind, FilterKind,
    FleetEstimateBatch, FleetSampleBatch, GatewayId, InstanceId, Prefix, RejectReason, Sample, SampleBatch,
    ServiceStatus, VehicleConfig, VehicleEstimates, VehicleId, VehicleSamples, VehicleState,
};
