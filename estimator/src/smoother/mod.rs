//! Offline fixed-interval smoothing of a vehicle's whole log: every estimate
//! uses every sample of its segment, past and future.
//!
//! The sample semantics are the [`Tracker`]'s (SPEC §3, §4.6): the forward
//! pass *is* a tracker run over the samples, so rejected samples (out of
//! order, duplicate, non-finite or implausible inputs) get the same
//! [`SampleError`] and no estimate, implausible channels are dropped as
//! absent, absent channels are left out of the update, and the log splits
//! into segments at the tracker's resets: the first sample, gap resets,
//! non-finite and covariance resets, and low-speed samples. Each segment is
//! smoothed on its own, from the reset's prior (the initial state and P₀, or
//! the held low-speed state). Low-speed samples keep the tracker's held
//! estimate: below `low_speed` the single-track model does not apply.
//!
//! Two methods ([`SmootherMethod`]):
//!
//! - [`SmootherMethod::Rts`]: the cubature Rauch–Tung–Striebel smoother
//!   ([`rts`]) behind the configured forward filter (IMCC-AICKF by default,
//!   so the forward pass is already robust to outliers).
//! - [`SmootherMethod::GaussNewton`]: the correntropy-weighted MAP
//!   trajectory by reweighted Gauss–Newton ([`gauss_newton`]), initialised
//!   from the RTS result, each step a block-tridiagonal SPD system solved by
//!   faer's sparse Cholesky with the symbolic analysis cached per segment
//!   length ([`blocks::Patterns`]). Marginal covariances by block selected
//!   inversion.
//!
//! ```
//! use sideslip_estimator::smoother::{smooth, SmootherMethod};
//! use sideslip_estimator::{Sample, TrackerConfig, VehicleParams};
//!
//! let samples: Vec<Sample> = (0..300)
//!     .map(|k| Sample {
//!         t_us: k * 10_000, steer: 0.5, ax: 0.0,
//!         yaw_rate: Some(0.1), ay: Some(2.0), speed: Some(20.0),
//!     })
//!     .collect();
//! // The smoothers run on three states: the default's stiffness scale is off.
//! let mut config = TrackerConfig::default();
//! config.vehicle = VehicleParams::linear();
//! for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
//!     let estimates = smooth(&config, method, &samples)?;
//!     assert_eq!(estimates.len(), samples.len());
//!     let last = estimates[299].as_ref().expect("accepted");
//!     assert!(last.beta.is_finite() && last.covariance[3] > 0.0);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod blocks;
pub mod gauss_newton;
pub mod rts;

use std::fmt;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;
use crate::filter::Measurement;
use crate::tracker::{
    flags, measurement_of, AnyFilter, Estimate, Sample, SampleError, Tracker, TrackerConfig, TrackerFilter,
    OUTLIER_INFLATION,
};
use crate::vehicle::{Controls, SingleTrack, CHANNELS, STATES};

pub use blocks::{Patterns, SystemError};
pub use gauss_newton::GaussNewtonConfig;

/// A mean and covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Moments<const N: usize> {
    /// The mean.
    pub mean: SVector<f64, N>,
    /// The covariance.
    pub covariance: SMatrix<f64, N, N>,
}

/// One step of a segment, node k − 1 → node k: the previous sample's inputs
/// (zero-order hold, SPEC §1.3), the interval and its process noise `Q_k`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<I, const N: usize> {
    /// The inputs `w_{k−1}`.
    pub input: I,
    /// `dt`, s.
    pub dt: f64,
    /// `Q_k = Q_rate·dt`.
    pub process_noise: SMatrix<f64, N, N>,
}

/// One node's measurement with its inputs and nominal noise R.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation<I, const M: usize> {
    /// The inputs `w_k` (h uses the current steering, SPEC §2.1).
    pub input: I,
    /// The measurement, absent channels marked.
    pub measurement: Measurement<M>,
    /// R.
    pub noise: SMatrix<f64, M, M>,
}

/// Which smoother.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SmootherMethod {
    /// Cubature RTS behind the configured forward filter.
    Rts,
    /// Correntropy-weighted Gauss–Newton over the whole segment.
    GaussNewton(GaussNewtonConfig),
}

impl SmootherMethod {
    /// Gauss–Newton with the default options.
    pub fn gauss_newton() -> Self {
        SmootherMethod::GaussNewton(GaussNewtonConfig::default())
    }

    /// The method's name in tables: `rts` or `gauss-newton`.
    pub fn name(&self) -> &'static str {
        match self {
            SmootherMethod::Rts => "rts",
            SmootherMethod::GaussNewton(_) => "gauss-newton",
        }
    }
}

/// Why a log could not be smoothed.
#[derive(Clone, Debug, PartialEq)]
pub enum SmootherError {
    /// The tracker configuration is invalid.
    Config(ConfigError),
    /// A covariance at this sample index is not positive definite.
    Covariance {
        /// Index of the sample in the input.
        index: usize,
    },
    /// The Gauss–Newton system of the segment starting at this sample index
    /// could not be solved.
    System {
        /// Index of the segment's first sample in the input.
        index: usize,
        /// What failed.
        error: SystemError,
    },
}

impl fmt::Display for SmootherError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SmootherError::Config(e) => write!(f, "smoother configuration: {e}"),
            SmootherError::Covariance { index } => write!(
                f,
                "covariance at sample {index} is not positive definite; check the noise settings (process_noise, measurement_noise, initial_covariance)"
            ),
            SmootherError::System { index, error } => {
                write!(f, "segment starting at sample {index}: {error}")
            }
        }
    }
}

impl std::error::Error for SmootherError {}

impl From<ConfigError> for SmootherError {
    fn from(e: ConfigError) -> Self {
        SmootherError::Config(e)
    }
}

/// The smoothed log and what the smoother did.
#[derive(Clone, Debug, PartialEq)]
pub struct Smoothing {
    /// One entry per input sample: the smoothed estimate, or why the sample
    /// was rejected.
    pub estimates: Vec<Result<Estimate, SampleError>>,
    /// Segments smoothed (resets + 1).
    pub segments: usize,
    /// Gauss–Newton iterations over all segments (0 for RTS).
    pub iterations: u32,
}

/// An accepted sample as the forward pass saw it.
struct Node {
    index: usize,
    estimate: Estimate,
    controls: Controls,
    measurement: Measurement<CHANNELS>,
    /// Q_rate the filter held before this sample's prediction.
    process_noise_rate: Matrix3<f64>,
}

/// A reusable smoother for one configuration: it keeps faer's symbolic
/// analyses between logs, so a fleet of vehicles with segments of the same
/// length pays for one analysis. Clones share the analyses.
///
/// When rayon (or anything else) already runs vehicles in parallel, call
/// [`use_sequential_linear_algebra`] once so that faer does not split each
/// factorisation across the same cores again.
#[derive(Clone, Debug)]
pub struct Smoother {
    config: TrackerConfig,
    method: SmootherMethod,
    model: SingleTrack,
    patterns: Patterns,
}

/// Makes faer run every factorisation on the calling thread
/// (`faer::set_global_parallelism(Par::Seq)`): the right setting when
/// vehicles are already spread over the cores, as in `sideslip experiments`.
pub fn use_sequential_linear_algebra() {
    faer::set_global_parallelism(faer::Par::Seq);
}

impl Smoother {
    /// A smoother for `config` (validated) and `method`.
    pub fn new(config: TrackerConfig, method: SmootherMethod) -> Result<Self, SmootherError> {
        config.validate()?;
        if config.vehicle.augment != crate::augmented::Augmentation::None {
            return Err(ConfigError::new(
                "vehicle.augment",
                format!(
                    "the smoothers run on the three-state single track; `augment = \"{}\"` (SPEC §1.6) is for the causal filters: set it to \"none\" to smooth",
                    config.vehicle.augment
                ),
            )
            .into());
        }
        if let SmootherMethod::GaussNewton(gn) = method {
            if !(1..=1000).contains(&gn.max_iterations) {
                return Err(ConfigError::new(
                    "gauss_newton.max_iterations",
                    format!("{} must be between 1 and 1000", gn.max_iterations),
                )
                .into());
            }
            crate::config::positive("gauss_newton.tolerance", gn.tolerance)?;
        }
        Ok(Self {
            model: SingleTrack::new(config.vehicle).with_discretisation(
                config.max_substep,
                config.min_speed,
                config.integrator,
            ),
            config,
            method,
            patterns: Patterns::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The faer symbolic analyses cached so far.
    pub fn patterns(&self) -> &Patterns {
        &self.patterns
    }

    /// Runs faer's symbolic analysis for a segment of `samples` samples now
    /// (it is otherwise done on first use), e.g. before cloning the smoother
    /// into parallel tasks.
    pub fn prepare(&mut self, samples: usize) -> Result<(), SmootherError> {
        self.patterns
            .get(samples, STATES)
            .map(|_| ())
            .map_err(|error| SmootherError::System { index: 0, error })
    }

    /// Smooths one vehicle's log, `samples` in the order the tracker would
    /// receive them.
    pub fn smooth(&mut self, samples: &[Sample]) -> Result<Smoothing, SmootherError> {
        let mut estimates: Vec<Result<Estimate, SampleError>> = Vec::with_capacity(samples.len());
        let nodes = self.forward(samples, &mut estimates)?;
        let mut segments = 0;
        let mut iterations = 0;
        let mut start = 0;
        while start < nodes.len() {
            let mut end = start + 1;
            while end < nodes.len() && !starts_segment(&nodes[end].estimate) {
                end += 1;
            }
            segments += 1;
            iterations += self.smooth_segment(&nodes[start..end], &mut estimates)?;
            start = end;
        }
        Ok(Smoothing {
            estimates,
            segments,
            iterations,
        })
    }

    /// The forward pass: the tracker over every sample.
    fn forward(
        &self,
        samples: &[Sample],
        estimates: &mut Vec<Result<Estimate, SampleError>>,
    ) -> Result<Vec<Node>, SmootherError> {
        let mut tracker = Tracker::new(self.config)?;
        let nominal_rate = Matrix3::from_diagonal(&Vector3::from(self.config.filter.process_noise));
        let mut nodes = Vec::with_capacity(samples.len());
        for (index, sample) in samples.iter().enumerate() {
            let process_noise_rate = match tracker.filter() {
                TrackerFilter::Plain(AnyFilter::Cubature(f)) => f.process_noise_rate(),
                _ => nominal_rate,
            };
            let outcome = tracker.step(sample);
            if let Ok(estimate) = outcome {
                nodes.push(Node {
                    index,
                    estimate,
                    controls: Controls {
                        steer: sample.steer / self.config.vehicle.steering_ratio,
                        ax: sample.ax,
                    },
                    measurement: measurement_of(&self.config, sample),
                    process_noise_rate,
                });
            }
            estimates.push(outcome);
        }
        Ok(nodes)
    }

    /// Smooths one segment and writes its estimates; returns the
    /// Gauss–Newton iterations.
    fn smooth_segment(
        &mut self,
        nodes: &[Node],
        estimates: &mut [Result<Estimate, SampleError>],
    ) -> Result<u32, SmootherError> {
        let offset = nodes[0].index;
        let filtered: Vec<Moments<STATES>> = nodes
            .iter()
            .map(|n| Moments {
                mean: n.estimate.state(),
                covariance: n.estimate.covariance_matrix(),
            })
            .collect();
        let transitions: Vec<Transition<Controls, STATES>> = nodes
            .windows(2)
            .map(|pair| {
                let dt = (pair[1].estimate.t_us - pair[0].estimate.t_us) as f64 / 1e6;
                Transition {
                    input: pair[0].controls,
                    dt,
                    process_noise: pair[1].process_noise_rate * dt,
                }
            })
            .collect();
        let smoothed = rts::smooth_segment(&self.model, &filtered, &transitions, offset)?;
        let (moments, weights, iterations) = match self.method {
            SmootherMethod::Rts => (smoothed, None, 0),
            SmootherMethod::GaussNewton(options) if nodes.len() > 1 => {
                let noise = Matrix3::from_diagonal(&Vector3::from(self.config.filter.measurement_noise));
                let observations: Vec<Option<Observation<Controls, CHANNELS>>> = nodes
                    .iter()
                    .enumerate()
                    .map(|(k, n)| {
                        (k > 0).then_some(Observation {
                            input: n.controls,
                            measurement: n.measurement,
                            noise,
                        })
                    })
                    .collect();
                let segment = gauss_newton::Segment {
                    prior: filtered[0],
                    transitions: &transitions,
                    observations: &observations,
                    offset,
                };
                let kernel = gauss_newton::Kernel::new(
                    &self.config.filter.correntropy,
                    self.config.filter.adaptation.window as usize,
                );
                let initial = smoothed.iter().map(|m| m.mean).collect();
                let solution = segment.solve(&self.model, &kernel, &options, &mut self.patterns, initial)?;
                (solution.moments, Some(solution.weights), solution.iterations)
            }
            SmootherMethod::GaussNewton(_) => (smoothed, None, 0),
        };
        for (k, (node, m)) in nodes.iter().zip(&moments).enumerate() {
            let forward = node.estimate;
            let estimate = if forward.flags & flags::LOW_SPEED != 0 {
                forward
            } else {
                let mut flags = forward.flags;
                if let Some(weights) = &weights {
                    flags &= !flags::OUTLIER;
                    if weights[k] * OUTLIER_INFLATION <= 1.0 {
                        flags |= flags::OUTLIER;
                    }
                }
                let p = &m.covariance;
                Estimate {
                    t_us: forward.t_us,
                    yaw_rate: m.mean[0],
                    beta: m.mean[1],
                    speed: m.mean[2],
                    covariance: [p[(0, 0)], p[(0, 1)], p[(0, 2)], p[(1, 1)], p[(1, 2)], p[(2, 2)]],
                    nis: None,
                    iterations: if weights.is_some() {
                        iterations.min(u32::from(u8::MAX)) as u8
                    } else {
                        forward.iterations
                    },
                    flags,
                }
            };
            estimates[node.index] = Ok(estimate);
        }
        Ok(iterations)
    }
}

/// Whether the tracker restarted at this estimate: a new segment begins.
fn starts_segment(estimate: &Estimate) -> bool {
    estimate.flags & (flags::INITIALISED | flags::LOW_SPEED | flags::COV_RESET) != 0
}

/// Smooths one vehicle's log with `method`: one entry per input sample, the
/// smoothed estimate or the reason the sample was rejected (as
/// [`Tracker::step`] gives it). See the [module documentation](self).
pub fn smooth(
    config: &TrackerConfig,
    method: SmootherMethod,
    samples: &[Sample],
) -> Result<Vec<Result<Estimate, SampleError>>, SmootherError> {
    Ok(Smoother::new(*config, method)?.smooth(samples)?.estimates)
}
