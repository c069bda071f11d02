//! The messages that travel on the sideslip key expressions (SPEC §8,
//! `docs/PROTOCOL.md`): sample and estimate batches, events, vehicle state,
//! service status and error replies.
//!
//! Every top-level message implements [`Message`] and starts with a
//! `version: u16` field (currently [`PROTOCOL_VERSION`] = 1). Field order is
//! part of the contract: postcard encodes struct fields in declaration order
//! without names, so fields are never reordered and only ever appended in a
//! new protocol version.
//!
//! Units are SI throughout: s, m/s, m/s², rad, rad/s. Time is integer
//! microseconds on the vehicle's clock.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::config::{FilterKind, VehicleConfig};

/// The protocol version this crate speaks; the value of every `version` field.
pub const PROTOCOL_VERSION: u16 = 1;

/// A top-level message: something that is the whole payload of one Zenoh
/// put, reply or query.
///
/// The codec uses [`Message::TYPE_NAME`] for the encoding string
/// (`application/x-postcard;sideslip.v1.<TYPE_NAME>`) and checks
/// [`Message::version`] and [`Message::batch_len`] on decoding.
pub trait Message: Serialize + DeserializeOwned {
    /// The type name on the wire, e.g. `"SampleBatch"`.
    const TYPE_NAME: &'static str;

    /// The value of the message's `version` field.
    fn version(&self) -> u16;

    /// The number of elements of the message's batch, for messages that
    /// carry one (checked against [`crate::codec::Limits::max_batch`]).
    fn batch_len(&self) -> Option<usize> {
        None
    }

    /// Reads the message from the front of a postcard payload and returns
    /// it with the bytes after it. The default is serde's postcard form;
    /// [`VehicleConfig`] also reads its trailing model extension.
    fn take_postcard(bytes: &[u8]) -> postcard::Result<(Self, &[u8])> {
        postcard::take_from_bytes(bytes)
    }
}

/// One raw sensor sample of one vehicle.
///
/// `steer` and `ax` are the filter's inputs and are required. The three
/// measurement channels are optional: `None` (JSON `null` or a missing field)
/// means the sensor gave nothing for this sample. A non-finite value in a
/// channel is treated like `None` by the service (see
/// [`Sample::valid_channels`]); a non-finite `steer` or `ax` makes the sample
/// invalid (see [`Sample::non_finite_input`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time of the sample, integer microseconds on the vehicle's clock.
    pub t_us: i64,
    /// Hand-wheel steering angle, rad (the vehicle's `steering_ratio`
    /// converts it to the road-wheel angle δ).
    pub steer: f64,
    /// Longitudinal acceleration from the IMU, m/s².
    pub ax: f64,
    /// Measured yaw rate (gyro), rad/s; `None` if absent.
    #[serde(default)]
    pub yaw_rate: Option<f64>,
    /// Measured lateral acceleration, m/s²; `None` if absent.
    #[serde(default)]
    pub ay: Option<f64>,
    /// Measured longitudinal speed (wheel speeds), m/s; `None` if absent.
    #[serde(default)]
    pub speed: Option<f64>,
}

impl Sample {
    /// The measurement channels `[yaw_rate, ay, speed]` that carry a finite
    /// value; absent and non-finite channels are `None`.
    ///
    /// ```
    /// use sideslip_proto::Sample;
    /// let s = Sample { t_us: 0, steer: 0.0, ax: 0.0, yaw_rate: Some(f64::NAN), ay: Some(0.5), speed: None };
    /// assert_eq!(s.valid_channels(), [None, Some(0.5), None]);
    /// ```
    pub fn valid_channels(&self) -> [Option<f64>; 3] {
        [self.yaw_rate, self.ay, self.speed].map(|c| c.filter(|v| v.is_finite()))
    }

    /// The name of the first required input (`"steer"` or `"ax"`) that is
    /// not finite, or `None` if both are finite. Such a sample is rejected
    /// with [`RejectReason::NonFiniteInput`].
    pub fn non_finite_input(&self) -> Option<&'static str> {
        if !self.steer.is_finite() {
            Some("steer")
        } else if !self.ax.is_finite() {
            Some("ax")
        } else {
            None
        }
    }
}

/// One or more samples of one vehicle, in time order: the payload of
/// `{prefix}/v1/vehicles/{id}/samples`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleBatch {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The samples, oldest first.
    pub samples: Vec<Sample>,
}

impl SampleBatch {
    /// A version-1 batch of these samples.
    pub fn new(samples: Vec<Sample>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            samples,
        }
    }
}

impl Message for SampleBatch {
    const TYPE_NAME: &'static str = "SampleBatch";
    fn version(&self) -> u16 {
        self.version
    }
    fn batch_len(&self) -> Option<usize> {
        Some(self.samples.len())
    }
}

/// The bits of [`Estimate::flags`]. The bit positions are fixed by the
/// protocol; unknown bits must be ignored by readers.
///
/// ```
/// use sideslip_proto::flags;
/// let f = flags::PARTIAL_UPDATE | flags::OUTLIER;
/// assert_eq!(flags::names(f).collect::<Vec<_>>(), ["PARTIAL_UPDATE", "OUTLIER"]);
/// ```
pub mod flags {
    /// Bit 0: first sample of a track; the estimate is the initial state.
    pub const INITIALISED: u32 = 1 << 0;
    /// Bit 1: the gap since the previous sample exceeded `max_gap`; the
    /// filter re-initialised from this sample.
    pub const GAP_RESET: u32 = 1 << 1;
    /// Bit 2: measured speed below `low_speed`; state set from the
    /// measurements, P = P₀, adaptation paused.
    pub const LOW_SPEED: u32 = 1 << 2;
    /// Bit 3: a Cholesky factorisation failed even with jitter; the
    /// covariance was reset to P₀.
    pub const COV_RESET: u32 = 1 << 3;
    /// Bit 4: a non-finite result was produced; the vehicle's filter was
    /// reset.
    pub const NONFINITE_RESET: u32 = 1 << 4;
    /// Bit 5: some measurement channel was absent; the update used only the
    /// present ones.
    pub const PARTIAL_UPDATE: u32 = 1 << 5;
    /// Bit 6: no valid measurement channel; predict-only step.
    pub const PREDICT_ONLY: u32 = 1 << 6;
    /// Bit 7: the robust kernel inflated R by a factor ≥ 10 for this sample.
    pub const OUTLIER: u32 = 1 << 7;
    /// Bit 8: a Cholesky factorisation needed diagonal jitter.
    pub const JITTER: u32 = 1 << 8;
    /// Bit 9: noise adaptation (R and/or Q) is active.
    pub const ADAPTING: u32 = 1 << 9;
    /// A measurement beyond its plausible magnitude was ignored as absent.
    pub const IMPLAUSIBLE: u32 = 1 << 10;
    /// Bit 11: the robust update re-admitted a measurement channel it had
    /// set aside for longer than its bound (`readmit_after`): the channel
    /// took its nominal weight and the covariance was inflated to match
    /// its innovation.
    pub const READMITTED: u32 = 1 << 11;

    /// Every defined flag with its name, in bit order.
    pub const ALL: [(u32, &str); 12] = [
        (INITIALISED, "INITIALISED"),
        (GAP_RESET, "GAP_RESET"),
        (LOW_SPEED, "LOW_SPEED"),
        (COV_RESET, "COV_RESET"),
        (NONFINITE_RESET, "NONFINITE_RESET"),
        (PARTIAL_UPDATE, "PARTIAL_UPDATE"),
        (PREDICT_ONLY, "PREDICT_ONLY"),
        (OUTLIER, "OUTLIER"),
        (JITTER, "JITTER"),
        (ADAPTING, "ADAPTING"),
        (IMPLAUSIBLE, "IMPLAUSIBLE"),
        (READMITTED, "READMITTED"),
    ];

    /// The union of all defined bits.
    pub const KNOWN: u32 = (1 << 12) - 1;

    /// The names of the defined flags set in `flags`, in bit order (unknown
    /// bits are skipped).
    pub fn names(flags: u32) -> impl Iterator<Item = &'static str> {
        ALL.into_iter()
            .filter(move |(bit, _)| flags & bit != 0)
            .map(|(_, name)| name)
    }
}

/// The filter's estimate after one sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Time of the sample this estimate is for, microseconds (same clock as
    /// [`Sample::t_us`]).
    pub t_us: i64,
    /// Estimated yaw rate r, rad/s.
    pub yaw_rate: f64,
    /// Estimated sideslip angle at the centre of mass β, rad.
    pub beta: f64,
    /// Estimated longitudinal speed u, m/s.
    pub speed: f64,
    /// Upper triangle of the state covariance P, row by row:
    /// `[p11, p12, p13, p22, p23, p33]` for the state `[r, β, u]`
    /// (units: (rad/s)², rad²/s, m·rad/s², rad², m·rad/s, m²/s²).
    pub covariance: [f64; 6],
    /// Normalised innovation squared of this sample's update (over the
    /// present channels); `None` when there was no update.
    pub nis: Option<f64>,
    /// Number of measurement-update iterations performed (0 for no update).
    pub iterations: u8,
    /// Bit set of [`flags`].
    pub flags: u32,
}

impl Estimate {
    /// The full symmetric 3×3 covariance matrix, row-major.
    pub fn covariance_matrix(&self) -> [[f64; 3]; 3] {
        let [p11, p12, p13, p22, p23, p33] = self.covariance;
        [[p11, p12, p13], [p12, p22, p23], [p13, p23, p33]]
    }
}

/// The estimates for one [`SampleBatch`], in the same order: the payload of
/// `{prefix}/v1/vehicles/{id}/estimates`. Rejected samples have no estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimateBatch {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The estimates, oldest first.
    pub estimates: Vec<Estimate>,
}

impl EstimateBatch {
    /// A version-1 batch of these estimates.
    pub fn new(estimates: Vec<Estimate>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            estimates,
        }
    }
}

impl Message for EstimateBatch {
    const TYPE_NAME: &'static str = "EstimateBatch";
    fn version(&self) -> u16 {
        self.version
    }
    fn batch_len(&self) -> Option<usize> {
        Some(self.estimates.len())
    }
}

/// Why an input was rejected. Also the keys of
/// [`ServiceStatus::counters`]. Wire names are snake_case
/// (`"malformed_payload"`, …); new reasons are only appended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// The payload could not be decoded as the expected message.
    MalformedPayload,
    /// The payload ended before the message was complete.
    Truncated,
    /// The payload or the batch exceeded the configured maximum.
    Oversized,
    /// The encoding string was unknown or named another message type.
    WrongEncoding,
    /// The vehicle id in the key is not 1–128 bytes of `[A-Za-z0-9._-]`.
    InvalidVehicleId,
    /// `steer`, `ax` (or another required number) was NaN or infinite.
    NonFiniteInput,
    /// The sample is older than the vehicle's last accepted sample.
    OutOfOrder,
    /// The sample has the same time as the vehicle's last accepted sample.
    Duplicate,
    /// A configuration was structurally or semantically invalid.
    InvalidConfig,
    /// The vehicle's queue was full and the configured policy dropped it.
    QueueFull,
    /// The message's `version` is not one this service speaks.
    UnsupportedVersion,
    /// `steer` or `ax` was finite but outside its plausible range (the road
    /// wheel angle beyond 1 rad, |ax| beyond 50 m/s²).
    ImplausibleInput,
    /// A new vehicle arrived while the service held its maximum number of
    /// vehicles and none was idle long enough to evict.
    VehicleLimit,
    /// The sample's time is further ahead of the service's clock than the
    /// configured `max_clock_skew` (a spoofed or broken clock).
    FutureTime,
    /// Sample batches that a sequenced (advanced) publisher sent but that
    /// never arrived and could not be recovered from its cache; counted
    /// per batch, not per sample (`docs/PROTOCOL.md` §1.1). Not a rejection
    /// by the service but a loss upstream of it.
    BatchesLost,
    /// An entry of a fleet batch on `…/shards/{s}/samples` is for a vehicle
    /// whose shard is not `s` (counted per sample; the batch's other
    /// entries are estimated).
    WrongShard,
    /// An entry of a fleet batch is for a vehicle that the fleet file the
    /// service was given does not list under the gateway whose key
    /// (`…/shards/{s}/samples/{gateway}`) the batch came in on, or the batch
    /// came in on the plain `…/shards/{s}/samples`, which names no gateway
    /// (counted per sample; the batch's other entries are estimated).
    NotOwned,
}

impl RejectReason {
    /// Every reason, in wire (discriminant) order.
    pub const ALL: [RejectReason; 17] = [
        RejectReason::MalformedPayload,
        RejectReason::Truncated,
        RejectReason::Oversized,
        RejectReason::WrongEncoding,
        RejectReason::InvalidVehicleId,
        RejectReason::NonFiniteInput,
        RejectReason::OutOfOrder,
        RejectReason::Duplicate,
        RejectReason::InvalidConfig,
        RejectReason::QueueFull,
        RejectReason::UnsupportedVersion,
        RejectReason::ImplausibleInput,
        RejectReason::VehicleLimit,
        RejectReason::FutureTime,
        RejectReason::BatchesLost,
        RejectReason::WrongShard,
        RejectReason::NotOwned,
    ];

    /// The snake_case wire name, e.g. `"out_of_order"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            RejectReason::MalformedPayload => "malformed_payload",
            RejectReason::Truncated => "truncated",
            RejectReason::Oversized => "oversized",
            RejectReason::WrongEncoding => "wrong_encoding",
            RejectReason::InvalidVehicleId => "invalid_vehicle_id",
            RejectReason::NonFiniteInput => "non_finite_input",
            RejectReason::OutOfOrder => "out_of_order",
            RejectReason::Duplicate => "duplicate",
            RejectReason::InvalidConfig => "invalid_config",
            RejectReason::QueueFull => "queue_full",
            RejectReason::UnsupportedVersion => "unsupported_version",
            RejectReason::ImplausibleInput => "implausible_input",
            RejectReason::VehicleLimit => "vehicle_limit",
            RejectReason::FutureTime => "future_time",
            RejectReason::BatchesLost => "batches_lost",
            RejectReason::WrongShard => "wrong_shard",
            RejectReason::NotOwned => "not_owned",
        }
    }
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not a [`RejectReason`], an [`ErrorCode`] or another
/// enumerated wire name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownName {
    /// What kind of name was expected, e.g. `"reject reason"`.
    pub what: &'static str,
    /// The name that was given.
    pub given: String,
    /// The accepted names.
    pub allowed: Vec<&'static str>,
}

impl fmt::Display for UnknownName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown {} `{}`; use one of: {}",
            self.what,
            self.given,
            self.allowed.join(", ")
        )
    }
}

impl std::error::Error for UnknownName {}

impl FromStr for RejectReason {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RejectReason::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| UnknownName {
                what: "reject reason",
                given: s.to_owned(),
                allowed: RejectReason::ALL.iter().map(|r| r.as_str()).collect(),
            })
    }
}

/// What happened, in an [`Event`]. Externally tagged on the wire: unit
/// kinds are a bare string in JSON (`"gap_reset"`), `sample_rejected` is
/// `{"sample_rejected": {"reason": "out_of_order"}}`. New kinds are only
/// appended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// The gap since the previous sample exceeded `max_gap`; the filter
    /// re-initialised (estimate flag GAP_RESET).
    GapReset,
    /// The covariance was reset to P₀ (estimate flag COV_RESET).
    CovarianceReset,
    /// A non-finite result reset the filter (estimate flag NONFINITE_RESET).
    NonFiniteReset,
    /// A sample (or a whole batch) was rejected.
    SampleRejected {
        /// Why.
        reason: RejectReason,
    },
    /// The vehicle was idle or over the vehicle limit; its filter state was
    /// checkpointed and dropped from memory.
    VehicleEvicted,
    /// An evicted or checkpointed vehicle returned; its filter was restored.
    VehicleRestored,
    /// The vehicle's configuration was changed (by a config query).
    ConfigChanged,
    /// A filter was created for a vehicle seen for the first time.
    FilterCreated,
    /// The vehicle's clock went back by more than `clock_reset_after` (a
    /// unit that rebooted): its track was re-initialised from this sample
    /// (estimate flag INITIALISED) instead of rejecting every later sample.
    ClockReset,
    /// Sample batches of this vehicle were lost on the way to the service
    /// and could not be recovered from the publisher's cache (counted under
    /// `batches_lost`; the message says how many). The estimates resume
    /// with the next batch that arrived (`docs/PROTOCOL.md` §1.1).
    BatchesLost,
}

/// Something the service reports about one vehicle: the payload of
/// `{prefix}/v1/vehicles/{id}/events`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The vehicle the event is about (the same id as in the key).
    pub vehicle_id: String,
    /// Time of the sample that caused the event, microseconds; `None` if
    /// the event is not tied to one sample (e.g. eviction).
    pub t_us: Option<i64>,
    /// What happened.
    pub kind: EventKind,
    /// A human-readable explanation.
    pub message: String,
}

impl Message for Event {
    const TYPE_NAME: &'static str = "Event";
    fn version(&self) -> u16 {
        self.version
    }
}

/// Health counters of one vehicle's filter, in [`VehicleState`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FilterHealth {
    /// Re-initialisations after a gap (`GAP_RESET`) since the filter was created.
    pub gap_resets: u64,
    /// Covariance resets (`COV_RESET`).
    pub covariance_resets: u64,
    /// Non-finite resets (`NONFINITE_RESET`).
    pub non_finite_resets: u64,
    /// Samples handled in low-speed mode (`LOW_SPEED`).
    pub low_speed_samples: u64,
    /// Samples flagged `OUTLIER`.
    pub outliers: u64,
    /// Samples whose Cholesky factorisation needed jitter (`JITTER`).
    pub jitter_events: u64,
    /// Whether noise adaptation is currently active.
    pub adapting: bool,
    /// Mean NIS over the recent window, if any update happened (dimensionless;
    /// ≈ number of channels for a consistent filter).
    pub mean_nis: Option<f64>,
}

/// Latest estimate and filter health of one vehicle: the reply to a query on
/// `{prefix}/v1/vehicles/{id}/state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleState {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The vehicle.
    pub vehicle_id: String,
    /// The latest estimate; `None` if no sample was accepted yet.
    pub last: Option<Estimate>,
    /// Samples accepted since the filter was created.
    pub samples_accepted: u64,
    /// Samples rejected since the filter was created.
    pub samples_rejected: u64,
    /// The kind of filter running for this vehicle.
    pub filter: FilterKind,
    /// Filter health counters.
    pub health: FilterHealth,
}

impl Message for VehicleState {
    const TYPE_NAME: &'static str = "VehicleState";
    fn version(&self) -> u16 {
        self.version
    }
}

impl Message for VehicleConfig {
    const TYPE_NAME: &'static str = "VehicleConfig";
    fn version(&self) -> u16 {
        self.version
    }

    fn take_postcard(bytes: &[u8]) -> postcard::Result<(Self, &[u8])> {
        VehicleConfig::take_postcard(bytes)
    }
}

/// Counters, vehicles, version and uptime of one service instance: the reply
/// to a query on `{prefix}/v1/service/{instance}/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceStatus {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The instance name (the `{instance}` key chunk).
    pub instance: String,
    /// The software version of the service, e.g. `"sideslip 0.1.0"`.
    pub version_string: String,
    /// Seconds since the service started.
    pub uptime_s: f64,
    /// Vehicles with a filter in memory.
    pub vehicles: u64,
    /// Vehicles evicted to the checkpoint store (not in memory).
    pub vehicles_checkpointed: u64,
    /// Worker threads.
    pub workers: u32,
    /// Samples received (accepted or not).
    pub samples_in: u64,
    /// Estimates published.
    pub estimates_out: u64,
    /// Events published.
    pub events_out: u64,
    /// Rejected inputs by reason; reasons with a zero count may be omitted.
    pub counters: BTreeMap<RejectReason, u64>,
}

impl ServiceStatus {
    /// The total number of rejections over all reasons (`batches_lost`,
    /// a loss upstream of the service, is not one).
    pub fn rejected_total(&self) -> u64 {
        self.counters
            .iter()
            .filter(|(r, _)| **r != RejectReason::BatchesLost)
            .map(|(_, n)| *n)
            .fold(0, u64::saturating_add)
    }

    /// Sample batches lost on the way to the service and not recovered
    /// (the `batches_lost` counter).
    pub fn batches_lost(&self) -> u64 {
        self.counters
            .get(&RejectReason::BatchesLost)
            .copied()
            .unwrap_or(0)
    }
}

impl Message for ServiceStatus {
    const TYPE_NAME: &'static str = "ServiceStatus";
    fn version(&self) -> u16 {
        self.version
    }
}

/// The class of an [`ErrorReply`]. Wire names are snake_case; new codes are
/// only appended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The query's payload could not be decoded.
    MalformedPayload,
    /// The query's payload ended early.
    Truncated,
    /// The query's payload exceeded the maximum size.
    Oversized,
    /// The query's encoding was unknown or named another message type.
    WrongEncoding,
    /// The query's message version is not supported.
    UnsupportedVersion,
    /// The vehicle id in the key is invalid.
    InvalidVehicleId,
    /// The key expression is not one the service answers.
    InvalidKey,
    /// The configuration was rejected by validation; nothing was changed.
    InvalidConfig,
    /// No such vehicle is known to this instance.
    UnknownVehicle,
    /// The service is overloaded or shutting down; retry later.
    Unavailable,
    /// An internal error; the message says more.
    Internal,
}

impl ErrorCode {
    /// Every code, in wire (discriminant) order.
    pub const ALL: [ErrorCode; 11] = [
        ErrorCode::MalformedPayload,
        ErrorCode::Truncated,
        ErrorCode::Oversized,
        ErrorCode::WrongEncoding,
        ErrorCode::UnsupportedVersion,
        ErrorCode::InvalidVehicleId,
        ErrorCode::InvalidKey,
        ErrorCode::InvalidConfig,
        ErrorCode::UnknownVehicle,
        ErrorCode::Unavailable,
        ErrorCode::Internal,
    ];

    /// The snake_case wire name, e.g. `"invalid_config"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            ErrorCode::MalformedPayload => "malformed_payload",
            ErrorCode::Truncated => "truncated",
            ErrorCode::Oversized => "oversized",
            ErrorCode::WrongEncoding => "wrong_encoding",
            ErrorCode::UnsupportedVersion => "unsupported_version",
            ErrorCode::InvalidVehicleId => "invalid_vehicle_id",
            ErrorCode::InvalidKey => "invalid_key",
            ErrorCode::InvalidConfig => "invalid_config",
            ErrorCode::UnknownVehicle => "unknown_vehicle",
            ErrorCode::Unavailable => "unavailable",
            ErrorCode::Internal => "internal",
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ErrorCode {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ErrorCode::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .ok_or_else(|| UnknownName {
                what: "error code",
                given: s.to_owned(),
                allowed: ErrorCode::ALL.iter().map(|c| c.as_str()).collect(),
            })
    }
}

/// The payload of a Zenoh error reply (`reply_err`) to any query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The class of error, for programs.
    pub code: ErrorCode,
    /// What went wrong and what to do about it, for people.
    pub message: String,
}

impl ErrorReply {
    /// A version-1 error reply.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            code,
            message: message.into(),
        }
    }
}

impl fmt::Display for ErrorReply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.code, self.message)
    }
}

impl Message for ErrorReply {
    const TYPE_NAME: &'static str = "ErrorReply";
    fn version(&self) -> u16 {
        self.version
    }
}

/// The names of all top-level message types, as used in encoding strings.
pub const MESSAGE_TYPES: [&str; 10] = [
    SampleBatch::TYPE_NAME,
    EstimateBatch::TYPE_NAME,
    Event::TYPE_NAME,
    VehicleState::TYPE_NAME,
    VehicleConfig::TYPE_NAME,
    ServiceStatus::TYPE_NAME,
    ErrorReply::TYPE_NAME,
    crate::fleet::FleetSampleBatch::TYPE_NAME,
    crate::fleet::FleetEstimateBatch::TYPE_NAME,
    crate::fleet::ShardMap::TYPE_NAME,
];
