//! The vehicle model and the robust filter family of sideslip: pure
//! computation, no I/O.
//!
//! - [`vehicle`]: the 3-DOF single-track model of SPEC §1–2 ([`SingleTrack`]).
//! - [`augmented`]: the single track with an online cornering-stiffness
//!   scale as a fourth state (SPEC §1.6).
//! - [`bias`]: the single track with an online lateral-accelerometer offset
//!   as a fourth state instead (SPEC §1.7).
//! - [`tyre`]: the axles' lateral force laws, linear or Fiala (SPEC §1.4).
//! - [`model`]: the [`Model`] trait every filter is written against.
//! - [`cubature`]: CKF, SRCKF, MCC-CKF, IMCC-CKF, AICKF and IMCC-AICKF in
//!   covariance and square-root form (SPEC §4.1–4.4).
//! - [`baseline`]: EKF and UKF (SPEC §4.5).
//! - [`tracker`]: one vehicle's filter with the sample semantics of SPEC §3
//!   and §4.6 ([`Tracker`]).
//! - [`config`]: filter kinds and every tuning option.
//! - `smoother` (feature `offline`, on by default): offline RTS and
//!   correntropy Gauss–Newton smoothing of a whole log.
//! - `identify` (feature `offline`): robust re-identification of the
//!   cornering stiffnesses from a log.
//! - [`tune`]: the process and measurement noise fitted to a log by a robust
//!   innovation likelihood (SPEC §4.8).
//! - [`evaluate`]: scoring estimates against a real log's ground truth (SPEC §6.3).
//! - [`batch`]: many vehicles at once — any filter kind in structure-of-arrays
//!   lanes with the tracker's exact semantics (SPEC §3, §4, §4.6):
//!   [`batch::Lanes`] steps one sample per lane per call, [`batch::run_fleet`]
//!   runs whole tracks across rayon.
//!
//! ```
//! use sideslip_estimator::{Sample, Tracker, TrackerConfig};
//!
//! let mut tracker = Tracker::new(TrackerConfig::default())?;
//! for k in 0..100 {
//!     let sample = Sample { t_us: k * 10_000, steer: 0.5, ax: 0.0,
//!                           yaw_rate: Some(0.1), ay: Some(2.0), speed: Some(20.0) };
//!     let estimate = tracker.step(&sample)?;
//!     assert!(estimate.beta.is_finite());
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod adaptation;
pub mod augmented;
pub mod baseline;
pub mod batch;
pub mod bias;
pub mod config;
pub mod cubature;
pub mod evaluate;
pub mod filter;
#[cfg(feature = "offline")]
pub mod identify;
pub mod linalg;
pub mod metrics;
pub mod model;
#[cfg(feature = "offline")]
pub mod smoother;
pub mod tracker;
pub mod tune;
pub mod tyre;
pub mod vehicle;

#[cfg(test)]
mod test_models;

pub use augmented::{Augmentation, AugmentedSingleTrack};
pub use baseline::{ExtendedKalmanFilter, UnscentedKalmanFilter};
pub use bias::BiasedSingleTrack;
pub use config::{
    AdaptationConfig, AugmentedNoise, ConfigError, CorrentropyConfig, FilterConfig, FilterKind, KernelShape,
    KernelWidth, Memory, UnscentedConfig,
};
pub use cubature::{CubatureFilter, Form, UpdateRule};
pub use filter::{Filter, FilterError, Measurement, UpdateReport};
pub use metrics::{rmse, Rmse};
pub use model::{LinearModel, Model};
pub use tracker::{
    flags, AnyFilter, AugmentedFilter, Estimate, Sample, SampleError, Tracker, TrackerConfig, TrackerFilter,
};
pub use tyre::TyreModel;
pub use vehicle::{Controls, Integrator, ParamError, SingleTrack, VehicleParams};
