//! Re-identification of a vehicle's cornering stiffnesses (and optionally
//! its yaw inertia) from its own log, by robust iteratively reweighted
//! Gauss–Newton on the output error of the single-track model (SPEC §1,
//! P1–P4).
//!
//! The model's lateral dynamics are simulated open loop over the log,
//! driven by the measured road-wheel steering δ with the speed held at the
//! measured u, and restarted at every segment start (the tracker's resets)
//! from the *smoothed* state, β included. The residuals are the measured
//! yaw rate and lateral acceleration minus the simulated ones:
//!
//! ```text
//! e_k = [r_m,k − r_k(θ),  a_y,m,k − a_y,k(θ)],   θ = (c_f, c_r[, I_z])
//! ```
//!
//! Each iteration standardises the two channels by their robust scales
//! (1.4826·MAD, re-estimated every iteration), weights each residual with a
//! Huber or correntropy (SPEC §4.3 kernel) weight, and solves the weighted
//! stacked linearised system (forward-difference sensitivities, columns
//! scaled to the starting θ) by faer's dense Householder QR. The 95 %
//! intervals are ±1.96 standard errors from the weighted residual covariance
//! `s²·(JᵀWJ)⁻¹` (its diagonal by triangular solves with the QR's R), with s²
//! inflated by `(1 + ρ₁)/(1 − ρ₁)` for the lag-1 autocorrelation ρ₁ of the
//! weighted residuals, since 100 Hz residuals are not independent.
//!
//! Why the output error and not the equation error on the smoothed β: a β
//! smoothed with wrong stiffnesses follows the wrong model, and the
//! equation-error fit then reproduces them (measured on the model's own
//! data: from 0.7 × the true c_f, 32 smooth ↔ fit rounds only reached
//! 0.79 ×). The simulated output depends on the stiffnesses only through
//! the dynamics, so the fit is not anchored to its start. The smoothed state
//! still sets each segment's initial condition, and [`identify`] re-smooths
//! with the fitted parameters and fits again until they move by less than
//! 0.1 % (at most `rounds` times). Only samples in the linear range of the
//! tyres (|a_y| ≤ 4 m/s² by default) give residuals.
//!
//! ```
//! use sideslip_estimator::identify::{identify, IdentifyConfig, IdentifyError};
//! use sideslip_estimator::{Sample, TrackerConfig};
//!
//! // A straight line cannot tell the stiffnesses apart: a clear error.
//! let straight: Vec<Sample> = (0..500)
//!     .map(|k| Sample { t_us: k * 10_000, steer: 0.0, ax: 0.0,
//!                       yaw_rate: Some(0.0), ay: Some(0.0), speed: Some(20.0) })
//!     .collect();
//! let error = identify(&TrackerConfig::default(), &IdentifyConfig::default(), &straight).unwrap_err();
//! assert!(matches!(error, IdentifyError::NoExcitation { .. }));
//! assert!(error.to_string().contains("lateral excitation"));
//! ```

use std::fmt;

use faer::linalg::solvers::SolveLstsq;
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{positive, ConfigError};
use crate::linalg::solve_lower;
use crate::model::Model;
use crate::smoother::{Smoother, SmootherError, SmootherMethod};
use crate::tracker::measurement_of;
use crate::tracker::{flags, Estimate, Sample, SampleError, TrackerConfig};
use crate::vehicle::{Controls, SingleTrack, VehicleParams, LATERAL_ACCELERATION, SPEED, YAW_RATE};

/// The two-sided 95 % normal quantile.
const Z_95: f64 = 1.959_963_984_540_054;

/// How residuals are weighted in the reweighted least squares.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobustLoss {
    /// Plain least squares (no reweighting).
    LeastSquares,
    /// Huber: weight `min(1, k/|z|)` of the standardised residual z.
    Huber {
        /// The threshold k (1.345: 95 % efficiency on Gaussian data).
        threshold: f64,
    },
    /// Correntropy (SPEC §4.3 kernel): weight `exp(−z²/2σ²)`.
    Correntropy {
        /// The kernel width σ on standardised residuals.
        sigma: f64,
    },
}

impl RobustLoss {
    fn weight(&self, z: f64) -> f64 {
        match *self {
            RobustLoss::LeastSquares => 1.0,
            RobustLoss::Huber { threshold } => {
                if z.abs() <= threshold {
                    1.0
                } else {
                    threshold / z.abs()
                }
            }
            RobustLoss::Correntropy { sigma } => (-(z * z) / (2.0 * sigma * sigma)).exp(),
        }
    }
}

/// Options of [`identify`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdentifyConfig {
    /// Fit the yaw inertia I_z as well (default false: c_f and c_r only).
    pub fit_yaw_inertia: bool,
    /// The robust weighting (default Huber, k = 1.345).
    pub loss: RobustLoss,
    /// Most smooth ↔ fit alternations (default 4).
    pub rounds: u32,
    /// Most reweighting iterations per fit (default 50).
    pub max_iterations: u32,
    /// The fit stops when no parameter moves by more than this fraction
    /// (default 1e-7); the rounds stop at 1e-3.
    pub tolerance: f64,
    /// The smoother that provides β̂ and ṙ (default RTS).
    pub smoother: SmootherMethod,
    /// Samples with |a_y| above this are beyond the tyres' linear range and
    /// not used, m/s² (default 4).
    pub max_lateral_acceleration: f64,
    /// A sample counts as exciting with |a_y| at least this, m/s² (default 1).
    pub excitation: f64,
    /// Fewest exciting samples for a fit (default 100, 1 s at 100 Hz).
    pub min_excited_samples: usize,
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        Self {
            fit_yaw_inertia: false,
            loss: RobustLoss::Huber { threshold: 1.345 },
            rounds: 4,
            max_iterations: 50,
            tolerance: 1e-7,
            smoother: SmootherMethod::Rts,
            max_lateral_acceleration: 4.0,
            excitation: 1.0,
            min_excited_samples: 100,
        }
    }
}

impl IdentifyConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self.loss {
            RobustLoss::LeastSquares => {}
            RobustLoss::Huber { threshold } => positive("loss.threshold", threshold)?,
            RobustLoss::Correntropy { sigma } => positive("loss.sigma", sigma)?,
        }
        if !(1..=100).contains(&self.rounds) {
            return Err(ConfigError::new(
                "rounds",
                format!("{} must be between 1 and 100", self.rounds),
            ));
        }
        if !(1..=1000).contains(&self.max_iterations) {
            return Err(ConfigError::new(
                "max_iterations",
                format!("{} must be between 1 and 1000", self.max_iterations),
            ));
        }
        positive("tolerance", self.tolerance)?;
        positive("max_lateral_acceleration", self.max_lateral_acceleration)?;
        positive("excitation", self.excitation)?;
        if self.excitation >= self.max_lateral_acceleration {
            return Err(ConfigError::new(
                "excitation",
                format!(
                    "{} must be below max_lateral_acceleration = {}",
                    self.excitation, self.max_lateral_acceleration
                ),
            ));
        }
        Ok(())
    }
}

/// A fitted parameter with its 95 % confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The estimate.
    pub estimate: f64,
    /// Its standard error.
    pub std_error: f64,
    /// Lower end of the 95 % interval.
    pub lower: f64,
    /// Upper end of the 95 % interval.
    pub upper: f64,
}

impl Interval {
    fn new(estimate: f64, std_error: f64) -> Self {
        Self {
            estimate,
            std_error,
            lower: estimate - Z_95 * std_error,
            upper: estimate + Z_95 * std_error,
        }
    }

    /// Whether `value` lies in the interval.
    pub fn contains(&self, value: f64) -> bool {
        (self.lower..=self.upper).contains(&value)
    }
}

/// The result of a re-identification.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Identification {
    /// The vehicle's parameters with the fitted values in place.
    pub params: VehicleParams,
    /// Front axle cornering stiffness c_f, N/rad.
    pub cornering_front: Interval,
    /// Rear axle cornering stiffness c_r, N/rad.
    pub cornering_rear: Interval,
    /// Yaw inertia I_z, kg·m², when fitted.
    pub yaw_inertia: Option<Interval>,
    /// RMS of the yaw-rate output error, rad/s.
    pub yaw_rate_residual_rms: f64,
    /// RMS of the lateral-acceleration output error, m/s².
    pub lateral_residual_rms: f64,
    /// Samples used (each gives one lateral and one yaw row).
    pub samples_used: usize,
    /// Reweighting iterations of the last fit.
    pub iterations: u32,
    /// Smooth ↔ fit rounds run.
    pub rounds: u32,
}

/// Why a log could not be identified.
#[derive(Clone, Debug, PartialEq)]
pub enum IdentifyError {
    /// An option or the tracker configuration is invalid.
    Config(ConfigError),
    /// The smoother failed.
    Smoother(SmootherError),
    /// Too few samples with lateral excitation.
    NoExcitation {
        /// Usable samples with |a_y| ≥ the threshold.
        excited: usize,
        /// How many are needed.
        required: usize,
        /// The threshold, m/s².
        threshold: f64,
    },
    /// The data do not separate the parameters (rank-deficient regressors).
    NotIdentifiable,
    /// The fit gave a non-physical value (e.g. a negative stiffness).
    NonPhysical {
        /// The parameter's name.
        name: &'static str,
        /// Its fitted value.
        value: f64,
    },
}

impl fmt::Display for IdentifyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            IdentifyError::Config(e) => write!(f, "identification options: {e}"),
            IdentifyError::Smoother(e) => write!(f, "smoothing the log for identification: {e}"),
            IdentifyError::NoExcitation { excited, required, threshold } => write!(
                f,
                "the log has too little lateral excitation to identify cornering stiffness: {excited} usable samples with |a_y| ≥ {threshold} m/s², at least {required} needed; use a log with cornering or lane changes (a straight line cannot be used)"
            ),
            IdentifyError::NotIdentifiable => f.write_str(
                "the log does not separate front and rear stiffness (regressors are collinear); use a log with transient steering such as lane changes",
            ),
            IdentifyError::NonPhysical { name, value } => write!(
                f,
                "the fit gave a non-physical `{name}` = {value}; the log may be dominated by tyre saturation or sensor faults"
            ),
        }
    }
}

impl std::error::Error for IdentifyError {}

impl From<ConfigError> for IdentifyError {
    fn from(e: ConfigError) -> Self {
        IdentifyError::Config(e)
    }
}

impl From<SmootherError> for IdentifyError {
    fn from(e: SmootherError) -> Self {
        IdentifyError::Smoother(e)
    }
}

/// One accepted sample as the output-error simulation uses it.
#[derive(Clone, Copy, Debug)]
struct Step {
    /// At a segment start: the smoothed state the simulation restarts from.
    restart: Option<Vector3<f64>>,
    /// Seconds since the previous step.
    dt: f64,
    /// Road-wheel steering δ and a_x of this sample.
    controls: Controls,
    /// Measured speed (held over absent samples), m/s.
    speed: f64,
    /// Measured yaw rate and a_y, when this sample gives residual rows.
    rows: Option<[f64; 2]>,
}

/// The log prepared for the simulation: accepted, non-low-speed samples.
fn prepare(
    config: &TrackerConfig,
    options: &IdentifyConfig,
    samples: &[Sample],
    smoothed: &[Result<Estimate, SampleError>],
) -> Vec<Step> {
    let mut steps = Vec::with_capacity(samples.len());
    let mut previous: Option<(i64, f64)> = None;
    let mut restart_next = true;
    for (sample, estimate) in samples.iter().zip(smoothed) {
        let Ok(estimate) = estimate else { continue };
        if estimate.flags & flags::LOW_SPEED != 0 {
            restart_next = true;
            previous = None;
            continue;
        }
        let measurement = measurement_of(config, sample);
        let speed = if measurement.present[SPEED] {
            measurement.values[SPEED]
        } else {
            previous.map_or(estimate.speed, |(_, u)| u)
        };
        let restart = restart_next
            || estimate.flags & (flags::INITIALISED | flags::COV_RESET) != 0
            || previous.is_none();
        restart_next = false;
        let dt = previous.map_or(0.0, |(t, _)| (estimate.t_us - t) as f64 / 1e6);
        let (r, ay) = (
            measurement.values[YAW_RATE],
            measurement.values[LATERAL_ACCELERATION],
        );
        let usable = measurement.present[YAW_RATE]
            && measurement.present[LATERAL_ACCELERATION]
            && ay.abs() <= options.max_lateral_acceleration
            && speed >= config.low_speed.max(config.min_speed)
            && !restart;
        steps.push(Step {
            restart: restart.then(|| estimate.state()),
            dt,
            controls: Controls {
                steer: sample.steer / config.vehicle.steering_ratio,
                ax: sample.ax,
            },
            speed,
            rows: usable.then_some([r, ay]),
        });
        previous = Some((estimate.t_us, speed));
    }
    steps
}

/// The model's yaw rate and a_y over the log, open loop from each segment's
/// restart state, driven by the measured steering with the speed held at
/// its measured value: one `[r, a_y]` per step that has rows.
fn simulate(config: &TrackerConfig, params: &VehicleParams, steps: &[Step], out: &mut Vec<[f64; 2]>) {
    out.clear();
    let model = SingleTrack::new(*params).with_discretisation(
        config.max_substep,
        config.min_speed,
        config.integrator,
    );
    let mut state = Vector3::zeros();
    let mut held = Controls::default();
    for step in steps {
        match step.restart {
            Some(start) => state = start,
            None => {
                state[SPEED] = step.speed;
                state = model.transition(&state, &held, step.dt);
            }
        }
        state[SPEED] = step.speed;
        held = step.controls;
        if step.rows.is_some() {
            out.push([
                state[YAW_RATE],
                model.measure(&state, &step.controls)[LATERAL_ACCELERATION],
            ]);
        }
    }
}

/// One reweighted Gauss–Newton fit.
struct Fit {
    /// c_f, c_r, I_z.
    theta: [f64; 3],
    /// Standard errors of θ.
    std_errors: [f64; 3],
    iterations: u32,
    /// RMS of the yaw-rate and a_y residuals.
    rms: [f64; 2],
}

/// 1.4826·median|r|: a residual scale that outliers do not inflate.
fn robust_scale(residuals: &mut [f64]) -> f64 {
    if residuals.is_empty() {
        return 1.0;
    }
    for r in residuals.iter_mut() {
        *r = r.abs();
    }
    let middle = residuals.len() / 2;
    let (_, median, _) = residuals.select_nth_unstable_by(middle, f64::total_cmp);
    (1.4826 * *median).max(1e-12)
}

fn with_theta(params: &VehicleParams, theta: &[f64; 3]) -> VehicleParams {
    VehicleParams {
        cornering_front: theta[0],
        cornering_rear: theta[1],
        yaw_inertia: theta[2],
        ..*params
    }
}

/// The reweighted Gauss–Newton fit of the output error, from `params`.
fn fit(
    config: &TrackerConfig,
    params: &VehicleParams,
    steps: &[Step],
    options: &IdentifyConfig,
) -> Result<Fit, IdentifyError> {
    let parameters = if options.fit_yaw_inertia { 3 } else { 2 };
    let measured: Vec<[f64; 2]> = steps.iter().filter_map(|s| s.rows).collect();
    let n = measured.len();
    let rows = 2 * n;
    let mut theta = [params.cornering_front, params.cornering_rear, params.yaw_inertia];
    // Unknowns are ratios to the starting values, so columns are O(1).
    let column_scale = theta;
    let mut predicted = Vec::with_capacity(n);
    let mut perturbed = Vec::with_capacity(n);
    let mut sensitivities = vec![vec![[0.0; 2]; n]; parameters];
    let mut residuals = vec![0.0; rows];
    let mut weights = vec![1.0; rows];
    let mut standardised = vec![0.0; rows];
    let mut scales = [1.0; 2];
    let mut scratch = Vec::with_capacity(n);
    let mut triangle = Matrix3::<f64>::identity();
    let mut iterations = 0;
    for it in 1..=options.max_iterations {
        iterations = it;
        simulate(config, &with_theta(params, &theta), steps, &mut predicted);
        for (i, (m, p)) in measured.iter().zip(&predicted).enumerate() {
            residuals[2 * i] = m[0] - p[0];
            residuals[2 * i + 1] = m[1] - p[1];
        }
        for (group, scale) in scales.iter_mut().enumerate() {
            scratch.clear();
            scratch.extend(residuals.iter().skip(group).step_by(2));
            *scale = robust_scale(&mut scratch);
        }
        for k in 0..rows {
            standardised[k] = residuals[k] / scales[k % 2];
            weights[k] = options.loss.weight(standardised[k]);
        }
        // Sensitivities ∂(r, a_y)/∂φ_j by forward differences.
        for (j, sensitivity) in sensitivities.iter_mut().enumerate() {
            let step = 1e-6;
            let mut shifted = theta;
            shifted[j] += step * column_scale[j];
            simulate(config, &with_theta(params, &shifted), steps, &mut perturbed);
            for (i, (a, b)) in perturbed.iter().zip(&predicted).enumerate() {
                sensitivity[i] = [(a[0] - b[0]) / step, (a[1] - b[1]) / step];
            }
        }
        // The weighted, standardised stacked system, solved by faer's QR.
        let mut design = Mat::<f64>::zeros(rows, parameters);
        let mut target = Mat::<f64>::zeros(rows, 1);
        for k in 0..rows {
            let w = weights[k].sqrt() / scales[k % 2];
            for (j, sensitivity) in sensitivities.iter().enumerate() {
                design[(k, j)] = sensitivity[k / 2][k % 2] * w;
            }
            target[(k, 0)] = residuals[k] * w;
        }
        let qr = design.qr();
        let thin = qr.thin_R();
        for i in 0..parameters {
            for j in i..parameters {
                triangle[(i, j)] = thin[(i, j)];
            }
        }
        let column_norm = |j: usize| (0..rows).map(|k| design[(k, j)].powi(2)).sum::<f64>().sqrt();
        let degenerate = |j: usize| {
            let pivot = triangle[(j, j)].abs();
            pivot.is_nan() || pivot <= 1e-6 * column_norm(j).max(f64::MIN_POSITIVE)
        };
        if (0..parameters).any(degenerate) {
            return Err(IdentifyError::NotIdentifiable);
        }
        let solution = qr.solve_lstsq(&target);
        let mut change = 0.0_f64;
        for j in 0..parameters {
            let delta = solution[(j, 0)];
            change = change.max((delta * column_scale[j] / theta[j]).abs());
            theta[j] += delta * column_scale[j];
        }
        if !change.is_finite() || theta.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            let names = ["cornering_front", "cornering_rear", "yaw_inertia"];
            let (name, value) = names
                .into_iter()
                .zip(theta)
                .find(|(_, v)| !(v.is_finite() && *v > 0.0))
                .unwrap_or(("cornering_front", theta[0]));
            return Err(IdentifyError::NonPhysical { name, value });
        }
        if change <= options.tolerance {
            break;
        }
    }
    // Weighted residual variance of the standardised rows, inflated for the
    // lag-1 autocorrelation of the weighted residuals of each channel.
    let weight_sum: f64 = weights.iter().sum();
    let weighted: Vec<f64> = weights
        .iter()
        .zip(&standardised)
        .map(|(w, z)| w.sqrt() * z)
        .collect();
    let variance = weighted.iter().map(|v| v * v).sum::<f64>() / (weight_sum - parameters as f64).max(1.0);
    let (mut lag, mut power) = (0.0, 0.0);
    for group in 0..2 {
        let series: Vec<f64> = weighted.iter().skip(group).step_by(2).copied().collect();
        lag += series.windows(2).map(|p| p[0] * p[1]).sum::<f64>();
        power += series.iter().map(|v| v * v).sum::<f64>();
    }
    let rho = if power > 0.0 {
        (lag / power).clamp(0.0, 0.99)
    } else {
        0.0
    };
    let inflation = (1.0 + rho) / (1.0 - rho);
    // diag((RᵀR)⁻¹)_j = ‖R⁻ᵀe_j‖², by a triangular solve with Rᵀ (lower).
    let lower = triangle.transpose();
    let mut std_errors = [0.0; 3];
    for (j, se) in std_errors.iter_mut().enumerate().take(parameters) {
        let mut unit = Vector3::zeros();
        unit[j] = 1.0;
        *se = (variance * inflation * solve_lower(&lower, &unit).norm_squared()).sqrt() * column_scale[j];
    }
    simulate(config, &with_theta(params, &theta), steps, &mut predicted);
    let count = n.max(1) as f64;
    let rms = [0, 1].map(|c| {
        (measured
            .iter()
            .zip(&predicted)
            .map(|(m, p)| (m[c] - p[c]).powi(2))
            .sum::<f64>()
            / count)
            .sqrt()
    });
    Ok(Fit {
        theta,
        std_errors,
        iterations,
        rms,
    })
}

/// Re-identifies c_f, c_r (and I_z when `options.fit_yaw_inertia`) of the
/// vehicle of `config` from its log `samples`, starting from
/// `config.vehicle` and alternating smoothing and fitting (module docs).
pub fn identify(
    config: &TrackerConfig,
    options: &IdentifyConfig,
    samples: &[Sample],
) -> Result<Identification, IdentifyError> {
    options.validate()?;
    config.validate()?;
    // The fit is of the stiffnesses themselves, which the online scale of
    // SPEC §1.6 would only duplicate (and the smoothers run on three
    // states): identify on the three-state model, and hand back the
    // caller's augmentation with the fitted values.
    let mut current = *config;
    current.vehicle.augment = crate::augmented::Augmentation::None;
    let mut last = None;
    let mut rounds = 0;
    for _ in 0..options.rounds {
        rounds += 1;
        let smoothed = Smoother::new(current, options.smoother)?
            .smooth(samples)?
            .estimates;
        let steps = prepare(&current, options, samples, &smoothed);
        let excited = steps
            .iter()
            .filter_map(|s| s.rows)
            .filter(|[_, ay]| ay.abs() >= options.excitation)
            .count();
        if excited < options.min_excited_samples {
            return Err(IdentifyError::NoExcitation {
                excited,
                required: options.min_excited_samples,
                threshold: options.excitation,
            });
        }
        let result = fit(&current, &current.vehicle, &steps, options)?;
        let previous = current.vehicle;
        current.vehicle = with_theta(&previous, &result.theta);
        let moved = [
            (previous.cornering_front, result.theta[0]),
            (previous.cornering_rear, result.theta[1]),
            (previous.yaw_inertia, result.theta[2]),
        ]
        .iter()
        .map(|(old, new)| ((new - old) / old).abs())
        .fold(0.0, f64::max);
        last = Some((result, steps.iter().filter(|s| s.rows.is_some()).count()));
        if moved <= 1e-3 {
            break;
        }
    }
    let (result, samples_used) = last.ok_or(IdentifyError::NotIdentifiable)?;
    Ok(Identification {
        params: VehicleParams {
            augment: config.vehicle.augment,
            ..current.vehicle
        },
        cornering_front: Interval::new(result.theta[0], result.std_errors[0]),
        cornering_rear: Interval::new(result.theta[1], result.std_errors[1]),
        yaw_inertia: options
            .fit_yaw_inertia
            .then(|| Interval::new(result.theta[2], result.std_errors[2])),
        yaw_rate_residual_rms: result.rms[0],
        lateral_residual_rms: result.rms[1],
        samples_used,
        iterations: result.iterations,
        rounds,
    })
}
