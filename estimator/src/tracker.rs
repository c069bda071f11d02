//! The per-vehicle tracker: one filter and the sample semantics of SPEC §3
//! and §4.6 around it.
//!
//! A [`Tracker`] turns a vehicle's samples, in time order, into estimates:
//! it initialises on the first sample, derives dt from integer microseconds,
//! rejects out-of-order and duplicate samples, resets across gaps, holds the
//! state in low-speed mode, updates with whatever channels are present,
//! recovers from failed factorisations, and flags every estimate with what
//! happened. An invalid sample returns a [`SampleError`] and leaves the
//! tracker exactly as it was.
//!
//! The tracker's whole state serialises with serde: a checkpoint restored
//! and continued gives bit-identical estimates to never stopping.
//!
//! ```
//! use sideslip_estimator::{Sample, Tracker, TrackerConfig, flags};
//!
//! let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
//! let sample = |t_us| Sample { t_us, steer: 0.3, ax: 0.0, yaw_rate: Some(0.05), ay: Some(1.0), speed: Some(20.0) };
//! let first = tracker.step(&sample(0)).unwrap();
//! assert!(first.flags & flags::INITIALISED != 0);
//! let next = tracker.step(&sample(10_000)).unwrap();
//! assert_eq!(next.flags & flags::INITIALISED, 0);
//! assert!(tracker.step(&sample(10_000)).is_err(), "a duplicate is rejected");
//! ```

use std::fmt;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::adaptation::{DiagonalBounds, NoiseAdaptation};
use crate::augmented::{
    vehicle_block, vehicle_state, Augmentation, AugmentedMatrix, AugmentedSingleTrack, AugmentedVector,
    AUGMENTED_STATES, LOG_STIFFNESS_SCALE,
};
use crate::baseline::{ExtendedKalmanFilter, UnscentedKalmanFilter};
use crate::bias::{BiasedSingleTrack, AY_BIAS, AY_BIAS_INITIAL_VARIANCE, AY_BIAS_PROCESS_NOISE};
use crate::config::{positive, ConfigError, FilterConfig, FilterKind};
use crate::cubature::{CubatureFilter, Form, UpdateRule};
use crate::filter::{Filter, FilterError, Measurement, UpdateReport};
use crate::linalg::{all_finite, cholesky};
use crate::model::Model;
use crate::vehicle::{
    Controls, Integrator, SingleTrack, VehicleParams, CHANNELS, SIDESLIP, SPEED, STATES, YAW_RATE,
};

/// The bits of an estimate's flags word (the same on the wire).
pub mod flags {
    /// First sample of a track: the estimate is the initial state.
    pub const INITIALISED: u32 = 1 << 0;
    /// The gap since the previous sample exceeded `max_gap`: re-initialised.
    pub const GAP_RESET: u32 = 1 << 1;
    /// Measured speed below `low_speed`: state held, filter paused.
    pub const LOW_SPEED: u32 = 1 << 2;
    /// A covariance could not be factorised and was reset to P₀.
    pub const COV_RESET: u32 = 1 << 3;
    /// The filter produced a non-finite value and was re-initialised.
    pub const NONFINITE_RESET: u32 = 1 << 4;
    /// Some measurement channel was absent: a partial update.
    pub const PARTIAL_UPDATE: u32 = 1 << 5;
    /// No measurement channel was present: predict only.
    pub const PREDICT_ONLY: u32 = 1 << 6;
    /// The robust kernel inflated R by 10 or more for this sample.
    pub const OUTLIER: u32 = 1 << 7;
    /// A Cholesky factorisation needed diagonal jitter.
    pub const JITTER: u32 = 1 << 8;
    /// Noise adaptation is active and changed R or Q on this sample.
    pub const ADAPTING: u32 = 1 << 9;
    /// A measurement outside its plausible range was ignored (as absent).
    pub const IMPLAUSIBLE: u32 = 1 << 10;
    /// The robust update re-admitted a channel it had set aside for
    /// `readmit_after` (SPEC §4.7): nominal weight, covariance inflated.
    pub const READMITTED: u32 = 1 << 11;
}

/// The kernel inflation at and above which a sample is flagged OUTLIER
/// (the level at which SPEC §4.7 counts a channel as set aside).
pub const OUTLIER_INFLATION: f64 = crate::cubature::SET_ASIDE_INFLATION;

/// One raw sample of one vehicle (SPEC §2–3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time on the vehicle's clock, µs.
    pub t_us: i64,
    /// Steering angle as the vehicle reports it, rad (hand-wheel angle;
    /// divided by `steering_ratio` to get the road-wheel angle δ).
    pub steer: f64,
    /// Longitudinal acceleration from the IMU, m/s².
    pub ax: f64,
    /// Yaw-rate gyro, rad/s; `None`, NaN or ±∞ when absent.
    pub yaw_rate: Option<f64>,
    /// Lateral accelerometer, m/s²; absent as above.
    pub ay: Option<f64>,
    /// Wheel-speed-derived longitudinal speed, m/s; absent as above.
    pub speed: Option<f64>,
}

/// One estimate: the state after a sample, its covariance and health.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The sample's time, µs.
    pub t_us: i64,
    /// Yaw rate r, rad/s.
    pub yaw_rate: f64,
    /// Sideslip angle β at the centre of mass, rad.
    pub beta: f64,
    /// Longitudinal speed u, m/s.
    pub speed: f64,
    /// Upper triangle of P: p11, p12, p13, p22, p23, p33.
    pub covariance: [f64; 6],
    /// Normalised innovation squared of the update; `None` without one.
    pub nis: Option<f64>,
    /// Gauss–Newton iterations of the update.
    pub iterations: u8,
    /// What happened, as [`flags`] bits.
    pub flags: u32,
}

impl Estimate {
    /// The state `[r, β, u]`.
    pub fn state(&self) -> Vector3<f64> {
        Vector3::new(self.yaw_rate, self.beta, self.speed)
    }

    /// The full symmetric covariance.
    pub fn covariance_matrix(&self) -> Matrix3<f64> {
        let c = &self.covariance;
        Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5])
    }
}

/// Why a sample was rejected. The tracker is unchanged by a rejected sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SampleError {
    /// An input (`steer` or `ax`) is NaN or infinite.
    NonFiniteInput {
        /// `steer` or `ax`.
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// The sample is older than the last accepted one.
    OutOfOrder {
        /// The sample's time, µs.
        t_us: i64,
        /// The last accepted time, µs.
        last_t_us: i64,
    },
    /// An input is finite but outside its plausible range.
    ImplausibleInput {
        /// `steer` or `ax`.
        field: &'static str,
        /// The rejected value (for `steer`, the road-wheel angle).
        value: f64,
        /// The configured limit of its magnitude.
        limit: f64,
    },
    /// The sample has the same time as the last accepted one.
    Duplicate {
        /// The repeated time, µs.
        t_us: i64,
    },
}

impl fmt::Display for SampleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SampleError::NonFiniteInput { field, value } => {
                write!(f, "input `{field}` is {value}; inputs must be finite (send measurements you do not have as absent, not the inputs)")
            }
            SampleError::ImplausibleInput { field, value, limit } => write!(
                f,
                "input `{field}` = {value} is beyond its plausible magnitude {limit}; check the sensor's units (rad, m/s²) and the vehicle's steering_ratio"
            ),
            SampleError::OutOfOrder { t_us, last_t_us } => write!(
                f,
                "sample at t_us = {t_us} is older than the last accepted one at {last_t_us}; send each vehicle's samples in time order"
            ),
            SampleError::Duplicate { t_us } => {
                write!(f, "sample at t_us = {t_us} repeats the last accepted time")
            }
        }
    }
}

impl std::error::Error for SampleError {}

/// Everything that configures one vehicle's tracker.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// The vehicle's parameters.
    pub vehicle: VehicleParams,
    /// The filter and its tuning.
    pub filter: FilterConfig,
    /// Initial speed when the first sample has none, m/s (default 0).
    pub initial_speed: f64,
    /// Below this measured speed the filter holds (low-speed mode), m/s
    /// (default 2).
    pub low_speed: f64,
    /// A longer gap between samples re-initialises the filter, s (default 0.5).
    pub max_gap: f64,
    /// Longest integration sub-step, s (default 0.02).
    pub max_substep: f64,
    /// Speed guard u_min of the model, m/s (default 1).
    pub min_speed: f64,
    /// Euler (default, the reference) or RK4.
    pub integrator: Integrator,
    /// Largest plausible magnitude of each measurement [r, a_y, u]
    /// (default 5 rad/s, 50 m/s², 120 m/s); a value beyond it is ignored as
    /// absent and flagged IMPLAUSIBLE, so one corrupt reading cannot poison
    /// the filter.
    pub measurement_limits: [f64; 3],
    /// Largest plausible magnitude of the inputs [δ (road-wheel), a_x]
    /// (default 1 rad, 50 m/s²); a sample beyond it is rejected.
    pub input_limits: [f64; 2],
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            vehicle: VehicleParams::default(),
            filter: FilterConfig::default(),
            initial_speed: 0.0,
            low_speed: 2.0,
            max_gap: 0.5,
            max_substep: 0.02,
            min_speed: 1.0,
            integrator: Integrator::Euler,
            measurement_limits: [5.0, 50.0, 120.0],
            input_limits: [1.0, 50.0],
        }
    }
}

impl TrackerConfig {
    /// A default configuration with the given filter kind.
    pub fn with_kind(kind: FilterKind) -> Self {
        let mut config = Self::default();
        config.filter.kind = kind;
        config
    }

    /// The default configuration of filter `kind` on the paper's model
    /// ([`VehicleParams::linear`]: the linear tyre on the three states
    /// `[r, β, u]`, SPEC §1.1–1.3) instead of the default model (the Fiala
    /// tyre with the stiffness scale, SPEC §1.6). For the paper's
    /// experiments and for what holds on that model only (the linear
    /// reductions, the lanes kernel, the smoothers' tests).
    ///
    /// ```
    /// use sideslip_estimator::{FilterKind, TrackerConfig, VehicleParams};
    /// let paper = TrackerConfig::linear(FilterKind::Ckf);
    /// assert_eq!(paper.vehicle, VehicleParams::linear());
    /// assert_eq!(paper.filter, TrackerConfig::with_kind(FilterKind::Ckf).filter);
    /// ```
    pub fn linear(kind: FilterKind) -> Self {
        Self {
            vehicle: VehicleParams::linear(),
            ..Self::with_kind(kind)
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.vehicle
            .validate()
            .map_err(|e| ConfigError::new(format!("vehicle.{}", e.name), e.to_string()))?;
        self.filter.validate()?;
        if !self.initial_speed.is_finite() {
            return Err(ConfigError::new("initial_speed", "must be a finite speed in m/s"));
        }
        if !(self.low_speed.is_finite() && self.low_speed >= 0.0) {
            return Err(ConfigError::new(
                "low_speed",
                format!("{} must be a finite speed ≥ 0", self.low_speed),
            ));
        }
        for (i, limit) in self.measurement_limits.iter().enumerate() {
            positive(&format!("measurement_limits[{i}]"), *limit)?;
        }
        for (i, limit) in self.input_limits.iter().enumerate() {
            positive(&format!("input_limits[{i}]"), *limit)?;
        }
        positive("max_gap", self.max_gap)?;
        positive("max_substep", self.max_substep)?;
        positive("min_speed", self.min_speed)?;
        if self.max_gap / self.max_substep > 10_000.0 {
            return Err(ConfigError::new(
                "max_substep",
                format!(
                    "max_gap / max_substep = {:.0} sub-steps per sample is too many (at most 10000); raise max_substep or lower max_gap",
                    self.max_gap / self.max_substep
                ),
            ));
        }
        Ok(())
    }

    fn model(&self) -> SingleTrack {
        SingleTrack::new(self.vehicle).with_discretisation(self.max_substep, self.min_speed, self.integrator)
    }

    pub(crate) fn initial_covariance(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::from(self.filter.initial_covariance))
    }
}

/// Any filter of the family on the vehicle model, chosen at run time by
/// [`FilterKind`], on `N` states: the three of the single track, or four
/// with the stiffness scale (SPEC §1.6). The variants differ in size, but a
/// tracker holds exactly one, inline, so that a step never chases a pointer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum AnyFilter<const N: usize = STATES> {
    /// A cubature filter (`ckf` … `imcc-aickf-sqrt`).
    Cubature(CubatureFilter<N, CHANNELS>),
    /// The EKF.
    Ekf(ExtendedKalmanFilter<N, CHANNELS>),
    /// The UKF.
    Ukf(UnscentedKalmanFilter<N, CHANNELS>),
}

/// A diagonal over `N` states: `head` for `[r, β, u]`, `tail` for the
/// augmented states.
fn state_diagonal<const N: usize>(head: [f64; STATES], tail: f64) -> SVector<f64, N> {
    SVector::from_fn(|i, _| if i < STATES { head[i] } else { tail })
}

impl AnyFilter<STATES> {
    /// The filter `config.filter.kind` at the initial state.
    pub fn new(config: &TrackerConfig) -> Result<Self, ConfigError> {
        Self::build(config, Vector3::new(0.0, 0.0, config.initial_speed), 0.0, 0.0)
    }
}

impl<const N: usize> AnyFilter<N> {
    /// The filter `config.filter.kind` at `state`, P₀, Q_rate and the
    /// adaptation's Q bounds of `config` on `[r, β, u]`, and
    /// `extra_variance` / `extra_process_noise` on any further state (whose
    /// Q rate the adaptation holds fixed).
    pub(crate) fn build(
        config: &TrackerConfig,
        state: SVector<f64, N>,
        extra_variance: f64,
        extra_process_noise: f64,
    ) -> Result<Self, ConfigError> {
        let f = &config.filter;
        let covariance = SMatrix::from_diagonal(&state_diagonal(f.initial_covariance, extra_variance));
        let process = SMatrix::from_diagonal(&state_diagonal(f.process_noise, extra_process_noise));
        let measurement = Matrix3::from_diagonal(&Vector3::from(f.measurement_noise));
        let adaptation = || {
            Some(NoiseAdaptation::new(
                f.adaptation,
                DiagonalBounds {
                    floor: Vector3::from(f.adaptation.r_floor),
                    ceiling: Vector3::from(f.adaptation.r_ceiling),
                },
                DiagonalBounds {
                    floor: state_diagonal(f.adaptation.q_floor, extra_process_noise),
                    ceiling: state_diagonal(f.adaptation.q_ceiling, extra_process_noise),
                },
            ))
        };
        let correntropy = UpdateRule::Correntropy(f.correntropy);
        let (form, rule, adaptation) = match f.kind {
            FilterKind::Ekf => {
                return Ok(AnyFilter::Ekf(ExtendedKalmanFilter::new(
                    state,
                    covariance,
                    process,
                    measurement,
                )))
            }
            FilterKind::Ukf => {
                return Ok(AnyFilter::Ukf(UnscentedKalmanFilter::new(
                    state,
                    covariance,
                    process,
                    measurement,
                    &f.unscented,
                )))
            }
            FilterKind::Ckf => (Form::Covariance, UpdateRule::Kalman, None),
            FilterKind::Srckf => (Form::SquareRoot, UpdateRule::Kalman, None),
            FilterKind::MccCkf => {
                let mut single = f.correntropy;
                single.max_iterations = 1;
                (Form::Covariance, UpdateRule::Correntropy(single), None)
            }
            FilterKind::ImccCkf => (Form::Covariance, correntropy, None),
            FilterKind::Aickf => (Form::Covariance, UpdateRule::Kalman, adaptation()),
            FilterKind::ImccAickf => (Form::Covariance, correntropy, adaptation()),
            FilterKind::ImccAickfSqrt => (Form::SquareRoot, correntropy, adaptation()),
        };
        CubatureFilter::new(form, rule, state, covariance, process, measurement, adaptation)
            .map(AnyFilter::Cubature)
            .map_err(|e| ConfigError::new("filter", e.to_string()))
    }
}

macro_rules! each_filter {
    ($self:expr, $f:ident => $body:expr) => {
        match $self {
            AnyFilter::Cubature($f) => $body,
            AnyFilter::Ekf($f) => $body,
            AnyFilter::Ukf($f) => $body,
        }
    };
}

impl<const N: usize> Filter<N, CHANNELS> for AnyFilter<N> {
    fn predict<Mo: Model<N, CHANNELS>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        dt: f64,
    ) -> Result<bool, FilterError> {
        each_filter!(self, f => f.predict(model, input, dt))
    }

    fn update<Mo: Model<N, CHANNELS>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<CHANNELS>,
        dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        each_filter!(self, f => f.update(model, input, measurement, dt))
    }

    fn state(&self) -> SVector<f64, N> {
        each_filter!(self, f => f.state())
    }

    fn covariance(&self) -> SMatrix<f64, N, N> {
        each_filter!(self, f => f.covariance())
    }

    fn reset(&mut self, state: SVector<f64, N>, covariance: SMatrix<f64, N, N>) {
        each_filter!(self, f => f.reset(state, covariance))
    }

    fn reset_covariance(&mut self, covariance: SMatrix<f64, N, N>) {
        each_filter!(self, f => f.reset_covariance(covariance))
    }

    fn set_state(&mut self, state: SVector<f64, N>) {
        each_filter!(self, f => f.set_state(state))
    }

    fn set_adaptation_paused(&mut self, paused: bool) {
        each_filter!(self, f => f.set_adaptation_paused(paused))
    }
}

/// Index of the fourth state of an augmented filter: ζ (SPEC §1.6) or b_y
/// (SPEC §1.7).
const FOURTH_STATE: usize = STATES;
const _: () = assert!(FOURTH_STATE == LOG_STIFFNESS_SCALE && FOURTH_STATE == AY_BIAS);

/// A filter on the single track with a fourth state and its model: the
/// stiffness scale (SPEC §1.6, the default `M`) or the a_y bias
/// ([`BiasedSingleTrack`], SPEC §1.7).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AugmentedFilter<M = AugmentedSingleTrack> {
    model: M,
    filter: AnyFilter<AUGMENTED_STATES>,
    /// The prior variance of the fourth state, which a reset restores.
    initial_variance: f64,
}

impl<M: Model<AUGMENTED_STATES, CHANNELS, Input = Controls>> AugmentedFilter<M> {
    /// A filter on `model` at the initial state of `config` (the fourth
    /// state at 0) with the fourth state's prior variance and Q rate.
    fn new(
        config: &TrackerConfig,
        model: M,
        initial_variance: f64,
        process_noise: f64,
    ) -> Result<Self, ConfigError> {
        let state = AugmentedVector::new(0.0, 0.0, config.initial_speed, 0.0);
        Ok(Self {
            model,
            filter: AnyFilter::build(config, state, initial_variance, process_noise)?,
            initial_variance,
        })
    }

    /// The augmented state `[r, β, u, ζ]` (or `[r, β, u, b_y]`).
    pub fn augmented_state(&self) -> AugmentedVector {
        self.filter.state()
    }

    /// The augmented covariance.
    pub fn augmented_covariance(&self) -> AugmentedMatrix {
        self.filter.covariance()
    }

    /// The filter on the augmented state.
    pub fn filter(&self) -> &AnyFilter<AUGMENTED_STATES> {
        &self.filter
    }

    /// The filter on the augmented state, for the lanes' gather and
    /// scatter.
    pub(crate) fn filter_mut(&mut self) -> &mut AnyFilter<AUGMENTED_STATES> {
        &mut self.filter
    }

    /// `[x, fourth]`.
    fn augment(state: &Vector3<f64>, fourth: f64) -> AugmentedVector {
        AugmentedVector::new(state[0], state[1], state[2], fourth)
    }

    /// `blockdiag(P, prior variance of the fourth state)`.
    fn augment_covariance(&self, covariance: &Matrix3<f64>) -> AugmentedMatrix {
        let mut p = AugmentedMatrix::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(covariance);
        p[(FOURTH_STATE, FOURTH_STATE)] = self.initial_variance;
        p
    }

    fn predict(&mut self, input: &Controls, dt: f64) -> Result<bool, FilterError> {
        self.filter.predict(&self.model, input, dt)
    }

    fn update(
        &mut self,
        input: &Controls,
        measurement: &Measurement<CHANNELS>,
        dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        self.filter.update(&self.model, input, measurement, dt)
    }

    /// Whether the whole state and covariance are finite and the whole
    /// covariance factorises.
    fn healthy(&self) -> (bool, bool) {
        let (x, p) = (self.filter.state(), self.filter.covariance());
        (all_finite(&x) && all_finite(&p), cholesky(&p).is_some())
    }

    /// Restarts at `state`, `covariance`, the fourth state at its prior.
    fn reset(&mut self, state: Vector3<f64>, covariance: Matrix3<f64>) {
        let p = self.augment_covariance(&covariance);
        self.filter.reset(Self::augment(&state, 0.0), p);
    }

    /// Replaces the covariance, the fourth state's by its prior variance.
    fn reset_covariance(&mut self, covariance: Matrix3<f64>) {
        let p = self.augment_covariance(&covariance);
        self.filter.reset_covariance(p);
    }

    /// Replaces `[r, β, u]`, keeping the fourth state.
    fn set_state(&mut self, state: Vector3<f64>) {
        let fourth = self.filter.state()[FOURTH_STATE];
        self.filter.set_state(Self::augment(&state, fourth));
    }
}

/// The filter a tracker runs: on the three states of the single track, or
/// on the four of an augmented model (SPEC §1.6, §1.7). Either way the
/// tracker sees `[r, β, u]` and its covariance block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// The plain filter inline on purpose: the common case, stepped without a
// pointer chase; the augmented ones are boxed.
#[allow(clippy::large_enum_variant)]
pub enum TrackerFilter {
    /// The single track's `[r, β, u]`.
    Plain(AnyFilter),
    /// `[r, β, u, ζ]` with the stiffness scale, boxed: a tracker is as
    /// large as its largest variant (the memory per vehicle of the
    /// service).
    Augmented(Box<AugmentedFilter>),
    /// `[r, β, u, b_y]` with the a_y bias (SPEC §1.7), boxed likewise.
    /// Last, so that checkpoints of the other variants keep their bytes.
    AyBias(Box<AugmentedFilter<BiasedSingleTrack>>),
}

/// `$body` with `$a` bound to the augmented filter of either fourth state,
/// `$plain` for the three-state one.
macro_rules! each_tracker_filter {
    ($self:expr, $f:ident => $plain:expr, $a:ident => $body:expr) => {
        match $self {
            TrackerFilter::Plain($f) => $plain,
            TrackerFilter::Augmented($a) => $body,
            TrackerFilter::AyBias($a) => $body,
        }
    };
}

impl TrackerFilter {
    /// The filter `config` asks for, on the model `model` of its vehicle.
    pub fn new(config: &TrackerConfig, model: &SingleTrack) -> Result<Self, ConfigError> {
        match config.vehicle.augment {
            Augmentation::None => AnyFilter::new(config).map(TrackerFilter::Plain),
            Augmentation::StiffnessScale => {
                let a = &config.filter.augmented;
                let model = AugmentedSingleTrack::new(*model);
                AugmentedFilter::new(config, model, a.initial_variance, a.process_noise)
                    .map(|f| TrackerFilter::Augmented(Box::new(f)))
            }
            Augmentation::AyBias => {
                let model = BiasedSingleTrack::new(*model);
                AugmentedFilter::new(config, model, AY_BIAS_INITIAL_VARIANCE, AY_BIAS_PROCESS_NOISE)
                    .map(|f| TrackerFilter::AyBias(Box::new(f)))
            }
        }
    }

    fn predict(&mut self, model: &SingleTrack, input: &Controls, dt: f64) -> Result<bool, FilterError> {
        each_tracker_filter!(self, f => f.predict(model, input, dt), a => a.predict(input, dt))
    }

    fn update(
        &mut self,
        model: &SingleTrack,
        input: &Controls,
        measurement: &Measurement<CHANNELS>,
        dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        each_tracker_filter!(
            self,
            f => f.update(model, input, measurement, dt),
            a => a.update(input, measurement, dt)
        )
    }

    /// The state `[r, β, u]`.
    pub fn state(&self) -> Vector3<f64> {
        each_tracker_filter!(self, f => f.state(), a => vehicle_state(&a.filter.state()))
    }

    /// The covariance of `[r, β, u]`.
    pub fn covariance(&self) -> Matrix3<f64> {
        each_tracker_filter!(self, f => f.covariance(), a => vehicle_block(&a.filter.covariance()))
    }

    /// The fourth state's estimate and variance, if there is one: ζ
    /// (SPEC §1.6) or b_y in m/s² (SPEC §1.7).
    pub fn fourth_state(&self) -> Option<(f64, f64)> {
        each_tracker_filter!(
            self,
            _f => None,
            a => Some((a.filter.state()[FOURTH_STATE], a.filter.covariance()[(FOURTH_STATE, FOURTH_STATE)]))
        )
    }

    /// Whether the whole state and covariance are finite and the whole
    /// covariance factorises (augmented states included).
    fn healthy(&self) -> (bool, bool) {
        each_tracker_filter!(
            self,
            f => {
                let (x, p) = (f.state(), f.covariance());
                (all_finite(&x) && all_finite(&p), cholesky(&p).is_some())
            },
            a => a.healthy()
        )
    }

    /// Restarts at `state`, `covariance` (the augmented states at their
    /// prior), forgetting any adaptation.
    fn reset(&mut self, state: Vector3<f64>, covariance: Matrix3<f64>) {
        each_tracker_filter!(self, f => f.reset(state, covariance), a => a.reset(state, covariance))
    }

    /// Replaces the covariance (the augmented states' by their prior
    /// variance), keeping the state and adapted noise.
    fn reset_covariance(&mut self, covariance: Matrix3<f64>) {
        each_tracker_filter!(self, f => f.reset_covariance(covariance), a => a.reset_covariance(covariance))
    }

    /// Replaces `[r, β, u]`, keeping the augmented states.
    fn set_state(&mut self, state: Vector3<f64>) {
        each_tracker_filter!(self, f => f.set_state(state), a => a.set_state(state))
    }

    fn set_adaptation_paused(&mut self, paused: bool) {
        each_tracker_filter!(
            self,
            f => f.set_adaptation_paused(paused),
            a => a.filter.set_adaptation_paused(paused)
        )
    }
}

/// The last accepted sample's time and inputs (the zero-order hold of the
/// next prediction).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct LastSample {
    pub(crate) t_us: i64,
    pub(crate) controls: Controls,
}

/// One vehicle's filter with the sample semantics of SPEC §3 and §4.6.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tracker {
    config: TrackerConfig,
    pub(crate) model: SingleTrack,
    pub(crate) filter: TrackerFilter,
    pub(crate) last: Option<LastSample>,
    pub(crate) low_speed: bool,
    last_estimate: Option<Estimate>,
}

impl Tracker {
    /// A tracker that has seen no sample yet. Fails with the first invalid
    /// field of `config`.
    pub fn new(config: TrackerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let model = config.model();
        Ok(Self {
            filter: TrackerFilter::new(&config, &model)?,
            model,
            config,
            last: None,
            low_speed: false,
            last_estimate: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The filter, for inspection.
    pub fn filter(&self) -> &TrackerFilter {
        &self.filter
    }

    /// The latest estimate, if any sample was accepted.
    pub fn last_estimate(&self) -> Option<&Estimate> {
        self.last_estimate.as_ref()
    }

    /// Sets the latest estimate: a lane of `batch::Lanes` keeps its own
    /// and hands it back when it is exported as a tracker.
    pub(crate) fn set_last_estimate(&mut self, estimate: Option<Estimate>) {
        self.last_estimate = estimate;
    }

    /// Forgets the last sample's time: the next sample starts a new track
    /// (flag INITIALISED) whatever its time, as after a gap longer than
    /// `max_gap`; the configuration and the filter's noise statistics are
    /// kept. For a vehicle whose clock went back (a unit that rebooted),
    /// where time order cannot be kept.
    pub fn restart_track(&mut self) {
        self.last = None;
        self.last_estimate = None;
    }

    /// Processes one sample. On error nothing changes.
    pub fn step(&mut self, sample: &Sample) -> Result<Estimate, SampleError> {
        for (field, value) in [("steer", sample.steer), ("ax", sample.ax)] {
            if !value.is_finite() {
                return Err(SampleError::NonFiniteInput { field, value });
            }
        }
        let dt_us = match self.last {
            None => None,
            Some(last) => {
                let dt_us = i128::from(sample.t_us) - i128::from(last.t_us);
                if dt_us == 0 {
                    return Err(SampleError::Duplicate { t_us: sample.t_us });
                }
                if dt_us < 0 {
                    return Err(SampleError::OutOfOrder {
                        t_us: sample.t_us,
                        last_t_us: last.t_us,
                    });
                }
                Some((dt_us as f64 / 1e6, last.controls))
            }
        };
        let controls = Controls {
            steer: sample.steer / self.config.vehicle.steering_ratio,
            ax: sample.ax,
        };
        for ((field, value), limit) in [("steer", controls.steer), ("ax", controls.ax)]
            .into_iter()
            .zip(self.config.input_limits)
        {
            if value.abs() > limit {
                return Err(SampleError::ImplausibleInput { field, value, limit });
            }
        }
        let mut flags = 0;
        let mut channels = [sample.yaw_rate, sample.ay, sample.speed];
        for (channel, limit) in channels.iter_mut().zip(self.config.measurement_limits) {
            if channel.is_some_and(|v| v.abs() > limit) {
                *channel = None;
                flags |= flags::IMPLAUSIBLE;
            }
        }
        let measurement = Measurement::from_options(channels);
        let mut report = UpdateReport::default();
        match dt_us {
            None => {
                self.initialise(&measurement);
                flags |= flags::INITIALISED;
            }
            Some((dt, _)) if dt > self.config.max_gap => {
                self.initialise(&measurement);
                flags |= flags::INITIALISED | flags::GAP_RESET;
            }
            Some((dt, previous)) => {
                let speed = if measurement.present[SPEED] {
                    measurement.values[SPEED]
                } else {
                    self.filter.state()[SPEED]
                };
                if speed < self.config.low_speed {
                    self.hold_low_speed(&measurement);
                    flags |= flags::LOW_SPEED;
                } else {
                    let step_flags;
                    (report, step_flags) = self.filter_step(&previous, &controls, &measurement, dt);
                    flags |= step_flags;
                }
            }
        }
        if measurement.count() == 0 && flags & (flags::INITIALISED | flags::LOW_SPEED) == 0 {
            flags |= flags::PREDICT_ONLY;
        } else if !measurement.is_complete() && measurement.count() > 0 {
            flags |= flags::PARTIAL_UPDATE;
        }
        self.last = Some(LastSample {
            t_us: sample.t_us,
            controls,
        });
        let estimate = self.estimate(sample.t_us, &report, flags);
        self.last_estimate = Some(estimate);
        Ok(estimate)
    }

    /// Predict and update, with the recovery of SPEC §4.6.
    fn filter_step(
        &mut self,
        previous: &Controls,
        controls: &Controls,
        measurement: &Measurement<CHANNELS>,
        dt: f64,
    ) -> (UpdateReport, u32) {
        let mut flags = 0;
        if self.low_speed {
            self.low_speed = false;
            self.filter.set_adaptation_paused(false);
        }
        let initial_covariance = self.config.initial_covariance();
        let predicted = match self.filter.predict(&self.model, previous, dt) {
            Ok(jittered) => Ok(jittered),
            Err(_) => {
                flags |= flags::COV_RESET;
                self.filter.reset_covariance(initial_covariance);
                self.filter.predict(&self.model, previous, dt)
            }
        };
        let mut report = UpdateReport::default();
        match predicted {
            Err(_) => {
                self.initialise(measurement);
                flags |= flags::INITIALISED;
            }
            Ok(jittered) => {
                if jittered {
                    flags |= flags::JITTER;
                }
                let updated = match self.filter.update(&self.model, controls, measurement, dt) {
                    Ok(r) => Ok(r),
                    Err(_) => {
                        flags |= flags::COV_RESET;
                        self.filter.reset_covariance(initial_covariance);
                        self.filter.update(&self.model, controls, measurement, dt)
                    }
                };
                match updated {
                    Ok(r) => report = r,
                    Err(_) => {
                        self.initialise(measurement);
                        flags |= flags::INITIALISED;
                    }
                }
            }
        }
        let (finite, factorises) = self.filter.healthy();
        if !finite {
            self.initialise(measurement);
            report = UpdateReport::default();
            flags |= flags::NONFINITE_RESET | flags::INITIALISED;
        } else if !factorises {
            self.filter.reset_covariance(initial_covariance);
            flags |= flags::COV_RESET;
        }
        if report.jittered {
            flags |= flags::JITTER;
        }
        if report.inflation >= OUTLIER_INFLATION {
            flags |= flags::OUTLIER;
        }
        if report.adapting {
            flags |= flags::ADAPTING;
        }
        if report.readmitted {
            flags |= flags::READMITTED;
        }
        (report, flags)
    }

    /// `x₀ = [r_m, 0, u_m]` (absent: 0 and the initial speed), P₀, fresh
    /// adaptation (SPEC §3).
    fn initialise(&mut self, measurement: &Measurement<CHANNELS>) {
        let state = self.measured_state(measurement, self.config.initial_speed);
        self.filter.reset(state, self.config.initial_covariance());
        self.filter.set_adaptation_paused(false);
        self.low_speed = false;
    }

    /// Low-speed mode (SPEC §4.6): state `[r_m, 0, u_m]`, P₀, adaptation
    /// paused.
    fn hold_low_speed(&mut self, measurement: &Measurement<CHANNELS>) {
        let state = self.measured_state(measurement, self.filter.state()[SPEED]);
        self.filter.set_state(state);
        self.filter.reset_covariance(self.config.initial_covariance());
        self.filter.set_adaptation_paused(true);
        self.low_speed = true;
    }

    fn measured_state(&self, measurement: &Measurement<CHANNELS>, fallback_speed: f64) -> Vector3<f64> {
        let pick = |channel: usize, fallback: f64| {
            if measurement.present[channel] {
                measurement.values[channel]
            } else {
                fallback
            }
        };
        Vector3::new(pick(YAW_RATE, 0.0), 0.0, pick(SPEED, fallback_speed))
    }

    fn estimate(&self, t_us: i64, report: &UpdateReport, flags: u32) -> Estimate {
        let x = self.filter.state();
        let p = self.filter.covariance();
        Estimate {
            t_us,
            yaw_rate: x[YAW_RATE],
            beta: x[SIDESLIP],
            speed: x[SPEED],
            covariance: [p[(0, 0)], p[(0, 1)], p[(0, 2)], p[(1, 1)], p[(1, 2)], p[(2, 2)]],
            nis: report.nis.filter(|v| v.is_finite()),
            iterations: report.iterations,
            flags,
        }
    }
}

/// The sample's measurement as the tracker uses it: absent and non-finite
/// channels absent, and channels beyond `measurement_limits` dropped
/// (SPEC §3). The offline algorithms read a log through it.
pub(crate) fn measurement_of(config: &TrackerConfig, sample: &Sample) -> Measurement<3> {
    let mut channels = [sample.yaw_rate, sample.ay, sample.speed];
    for (channel, limit) in channels.iter_mut().zip(config.measurement_limits) {
        if channel.is_some_and(|v| v.abs() > limit) {
            *channel = None;
        }
    }
    Measurement::from_options(channels)
}
