//! The Zenoh service (SPEC §8, `docs/PROTOCOL.md`): one robust filter per
//! vehicle, fed by sample batches on Zenoh, publishing estimates and
//! events, answering state, config and status queries, with durable
//! checkpoints.
//!
//! One concern per module, in the order data flows:
//!
//! | module | role |
//! |---|---|
//! | [`config`] | [`ServeConfig`]: every option, TOML, validation |
//! | [`server`] | [`Server`]: session, store, workers, declarations, shutdown |
//! | [`error`] | [`ServeError`]: why the server could not start or stop |
//! | [`intake`] | the samples subscriber: key check, decode, route |
//! | [`fleet`] | the shard-key intake: shard check, decode, per-entry validation, route |
//! | [`routing`] | stable routing of vehicles (by their partition hash) to bounded worker queues |
//! | [`worker`] | a worker's share of the vehicles: trackers, checkpoints, eviction, queries |
//! | [`writer`] | a worker's checkpoint writer thread: encodes and writes its checkpoints in the background |
//! | [`vehicle`] | one vehicle: tracker, counters, batch → estimates and events |
//! | [`queries`] | the state, config and status queryables |
//! | [`publish`] | estimates, events and replies in the caller's codec |
//! | [`recovery`] | sequenced estimates, the workers' estimate caches, recovery queries |
//! | [`store`] | redb checkpoints, one transaction per worker per period |
//! | [`stats`] | counters behind `ServiceStatus`, queue depths, rate-limited warnings |
//! | [`metrics`] | the Prometheus metrics: status counters, queue depths, batch-time histogram |
//! | [`http`] | the `--metrics-listen` endpoint: `/metrics`, `/livez`, `/readyz` over minimal HTTP/1.1 |

pub mod config;
pub mod error;
pub mod fleet;
pub mod http;
pub mod intake;
pub mod metrics;
pub mod publish;
pub mod queries;
pub mod recovery;
pub mod routing;
pub mod server;
pub mod stats;
pub mod store;
pub mod vehicle;
pub mod worker;
pub mod writer;

pub use config::{ConfigFileError, Mode, Overload, ServeConfig, ServeConfigError};
pub use error::ServeError;
pub use server::Server;
pub use store::StoreError;
