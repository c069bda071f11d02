//! What users exchange with sideslip: wire types, key expressions, codecs and
//! the log file formats of SPEC §7. No Zenoh, no mathematics.
//!
//! - [`messages`]: the top-level messages ([`SampleBatch`], [`EstimateBatch`],
//!   [`Event`], [`VehicleState`], [`ServiceStatus`], [`ErrorReply`]) and the
//!   estimate [`flags`].
//! - [`config`]: [`VehicleConfig`], the per-vehicle configuration.
//! - [`keys`]: [`keys::VehicleId`], [`keys::Prefix`], key builders and parsers.
//! - [`codec`]: postcard and JSON by encoding string, with size limits.
//! - [`csvlog`]: sample and estimate CSV logs.
//! - [`partition`]: the partition hash of a vehicle id ([`partition::fnv1a64`])
//!   and fleets split by it.
//! - `parquetlog` (feature `parquet`): the same logs as Parquet files.
//! - [`golden`]: the reference values of the golden vectors.
//! - `security` (feature `security`): TLS and user/password options, their
//!   file checks and Zenoh keys.
//!
//! The contract itself is `docs/PROTOCOL.md`.
//!
//! ```
//! use sideslip_proto::{codec, keys::{Channel, Keys, VehicleId}, Sample, SampleBatch};
//! let id = VehicleId::new("car-7").unwrap();
//! let key = Keys::default().vehicle(&id, Channel::Samples);
//! let batch = SampleBatch::new(vec![Sample {
//!     t_us: 0, steer: 0.0, ax: 0.0, yaw_rate: None, ay: None, speed: Some(10.0),
//! }]);
//! let (payload, encoding) = codec::encode(&batch).unwrap();
//! // … session.put(&key, payload).encoding(encoding) …
//! assert_eq!(key, "sideslip/v1/vehicles/car-7/samples");
//! assert_eq!(codec::decode::<SampleBatch>(&payload, &encoding).unwrap(), batch);
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod codec;
pub mod config;
pub mod csvlog;
pub mod fleet;
pub mod golden;
pub mod keys;
pub mod messages;
#[cfg(feature = "parquet")]
pub mod parquetlog;
pub mod partition;
#[cfg(feature = "security")]
pub mod security;
pub mod shards;

pub use codec::{decode, encode, encode_with, Codec, DecodeError, Limits};
pub use config::{
    Augmentation, FilterConfig, FilterKind, KernelKind, KernelWidth, Memory, TyreModel, VehicleConfig,
    VehicleParamsConfig,
};
pub use fleet::{FleetEstimateBatch, FleetSampleBatch, ShardMap, VehicleEstimates, VehicleSamples};
pub use keys::{Channel, GatewayId, InstanceId, Keys, Prefix, ShardChannel, VehicleId};
pub use messages::{
    flags, ErrorCode, ErrorReply, Estimate, EstimateBatch, Event, EventKind, FilterHealth, Message,
    RejectReason, Sample, SampleBatch, ServiceStatus, VehicleState, MESSAGE_TYPES, PROTOCOL_VERSION,
};
pub use shards::{shard_of, ShardRange, ShardSet, DEFAULT_SHARD_COUNT};
