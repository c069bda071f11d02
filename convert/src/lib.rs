//! The one place where sideslip's wire types (`sideslip-proto`), estimator
//! types (`sideslip-estimator`) and simulator types (`sideslip-sim`) meet.
//! The service, the batch engine, the commands and the tests all convert
//! through it, so a field is mapped once.
//!
//! | module | role |
//! |---|---|
//! | [`samples`] | samples and estimates: simulator → estimator ↔ wire |
//! | [`vehicle_config`] | wire `VehicleConfig` ↔ estimator `TrackerConfig`, and the validation of a config set |
//! | [`config_file`] | a vehicle config file (TOML or JSON) → `TrackerConfig` |
//!
//! ```
//! use sideslip_convert::{sample_from_wire, wire_sample};
//! let wire = sideslip_proto::Sample {
//!     t_us: 0, steer: 0.1, ax: 0.0, yaw_rate: Some(0.05), ay: None, speed: Some(20.0),
//! };
//! let sample = sample_from_wire(&wire);
//! assert_eq!(sample.speed, Some(20.0));
//! assert_eq!(wire_sample(&sample), wire);
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod config_file;
pub mod samples;
pub mod vehicle_config;

pub use samples::{sample_from_sim, sample_from_wire, wire_estimate, wire_sample, wire_sample_from_sim};
