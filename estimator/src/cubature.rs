//! The cubature Kalman filter family of SPEC §4.1–4.4: CKF, SRCKF, MCC-CKF,
//! IMCC-CKF, AICKF and IMCC-AICKF, in covariance and in square-root form.
//!
//! One type, [`CubatureFilter`], carries the state and either the covariance
//! P or its lower factor S. Its update rule is the plain Kalman update
//! (SPEC §4.1/4.2) or the iterated maximum-correntropy update (SPEC §4.3),
//! each written out separately for both forms, so that the reductions the
//! tests check (SRCKF = CKF, IMCC with σ → ∞ = CKF) compare independent code.
//! Noise adaptation (SPEC §4.4) is an optional part of the filter.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::adaptation::{KernelHistory, NoiseAdaptation};
use crate::config::{CorrentropyConfig, KernelShape, KernelWidth};
use crate::filter::{CubaturePoints, Filter, FilterError, Measurement, UpdateReport};
use crate::linalg::{
    absorb_columns, cholesky_solve, mahalanobis_squared, right_cholesky_solve, robust_cholesky, solve_lower,
    symmetrised,
};
use crate::model::Model;

/// Whether the filter carries P or its Cholesky factor S.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Form {
    /// Covariance form (SPEC §4.1).
    Covariance,
    /// Square-root form (SPEC §4.2): S with `S·Sᵀ = P`, lower, positive diagonal.
    SquareRoot,
}

/// The measurement update.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum UpdateRule {
    /// The cubature Kalman update (SPEC §4.1, §4.2).
    Kalman,
    /// The iterated maximum-correntropy update (SPEC §4.3).
    Correntropy(CorrentropyConfig),
}

/// A cubature Kalman filter of the SPEC §4 family on a model with `N`
/// states and `M` channels.
///
/// ```
/// use nalgebra::{Matrix3, Vector3};
/// use sideslip_estimator::{CubatureFilter, Filter, Form, Measurement, SingleTrack, UpdateRule, VehicleParams, Controls};
///
/// let model = SingleTrack::new(VehicleParams::default());
/// let mut ckf = CubatureFilter::new(
///     Form::Covariance,
///     UpdateRule::Kalman,
///     Vector3::new(0.0, 0.0, 20.0),
///     Matrix3::from_diagonal(&Vector3::new(1e-4, 2.5e-3, 1e-2)),
///     Matrix3::from_diagonal(&Vector3::new(2.5e-3, 1e-4, 1e-2)),
///     Matrix3::from_diagonal(&Vector3::new(2.5e-5, 2.5e-3, 2.5e-3)),
///     None,
/// ).unwrap();
/// let controls = Controls { steer: 0.01, ax: 0.0 };
/// ckf.predict(&model, &controls, 0.01).unwrap();
/// let z = Measurement::full(Vector3::new(0.05, 0.9, 20.0));
/// let report = ckf.update(&model, &controls, &z, 0.01).unwrap();
/// assert_eq!(report.iterations, 1);
/// assert!(ckf.state()[0] > 0.0);
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CubatureFilter<const N: usize, const M: usize> {
    pub(crate) state: SVector<f64, N>,
    /// P in covariance form, S in square-root form.
    pub(crate) spread: SMatrix<f64, N, N>,
    form: Form,
    rule: UpdateRule,
    /// The current process noise rate Q_rate (adapted or nominal).
    pub(crate) process_noise_rate: SMatrix<f64, N, N>,
    /// The current measurement noise R (adapted or nominal).
    pub(crate) measurement_noise: SMatrix<f64, M, M>,
    nominal_process_noise_rate: SMatrix<f64, N, N>,
    nominal_measurement_noise: SMatrix<f64, M, M>,
    pub(crate) kernel_history: Option<KernelHistory>,
    pub(crate) adaptation: Option<NoiseAdaptation<N, M>>,
    /// How long each channel has been set aside by the robust update
    /// (λ_j ≥ [`SET_ASIDE_INFLATION`] on consecutive updates), s (SPEC §4.7).
    pub(crate) set_aside: SVector<f64, M>,
}

/// The inflation λ_j at and above which the robust update has set channel
/// j aside (its weight 1/λ_j ≤ 0.1): the level that flags OUTLIER
/// (SPEC §4.7).
pub const SET_ASIDE_INFLATION: f64 = 10.0;

/// The result of an update before it is committed.
struct Posterior<const N: usize, const M: usize> {
    state: SVector<f64, N>,
    spread: SMatrix<f64, N, N>,
    /// The final gain K̄ (for the Q adaptation, SPEC §4.4, P36).
    gain: SMatrix<f64, N, M>,
    /// The first-iteration innovation `v_k = z − ẑ_{k|k−1}`, SPEC §4.4 (P34).
    innovation: SVector<f64, M>,
    /// The final kernel value L_r (the adaptation weight ω).
    weight: f64,
    /// Each channel's inflation λ_j of the last iteration (1 for the
    /// Kalman update), which counts its set-aside time (SPEC §4.7).
    inflations: SVector<f64, M>,
    report: UpdateReport,
}

impl<const N: usize, const M: usize> CubatureFilter<N, M> {
    /// A filter at `state` with covariance `covariance`, process noise rate
    /// `process_noise_rate` (Q_k = Q_rate·dt) and measurement noise R.
    /// Adaptive kernel widths keep their history for the adaptation window,
    /// or 30 samples without adaptation. Fails when a covariance is not
    /// positive definite.
    pub fn new(
        form: Form,
        rule: UpdateRule,
        state: SVector<f64, N>,
        covariance: SMatrix<f64, N, N>,
        process_noise_rate: SMatrix<f64, N, N>,
        measurement_noise: SMatrix<f64, M, M>,
        adaptation: Option<NoiseAdaptation<N, M>>,
    ) -> Result<Self, FilterError> {
        robust_cholesky(&process_noise_rate).ok_or(FilterError::StateCovariance)?;
        robust_cholesky(&measurement_noise).ok_or(FilterError::InnovationCovariance)?;
        let kernel_history = match rule {
            UpdateRule::Correntropy(CorrentropyConfig {
                kernel_width: KernelWidth::Adaptive { .. },
                ..
            }) => Some(KernelHistory::new(
                adaptation.as_ref().map_or(30, |a| a.config.window as usize),
            )),
            _ => None,
        };
        let mut filter = Self {
            state,
            spread: covariance,
            form,
            rule,
            process_noise_rate,
            measurement_noise,
            nominal_process_noise_rate: process_noise_rate,
            nominal_measurement_noise: measurement_noise,
            kernel_history,
            adaptation,
            set_aside: SVector::zeros(),
        };
        filter.set_covariance(covariance)?;
        Ok(filter)
    }

    /// The representation: covariance or square-root form.
    pub fn form(&self) -> Form {
        self.form
    }

    /// The current (possibly adapted) measurement noise R.
    pub fn measurement_noise(&self) -> SMatrix<f64, M, M> {
        self.measurement_noise
    }

    /// The current (possibly adapted) process noise rate Q_rate.
    pub fn process_noise_rate(&self) -> SMatrix<f64, N, N> {
        self.process_noise_rate
    }

    fn set_covariance(&mut self, covariance: SMatrix<f64, N, N>) -> Result<(), FilterError> {
        self.spread = match self.form {
            Form::Covariance => symmetrised(&covariance),
            Form::SquareRoot => {
                robust_cholesky(&covariance)
                    .ok_or(FilterError::StateCovariance)?
                    .lower
            }
        };
        Ok(())
    }

    /// The lower Cholesky factor of the state covariance.
    fn factor(&self) -> Result<(SMatrix<f64, N, N>, bool), FilterError> {
        match self.form {
            Form::SquareRoot => Ok((self.spread, false)),
            Form::Covariance => {
                let f = robust_cholesky(&self.spread).ok_or(FilterError::StateCovariance)?;
                Ok((f.lower, f.jittered))
            }
        }
    }

    /// The kernel width σ for this step (SPEC §4.3).
    fn kernel_sigma(&mut self, config: &CorrentropyConfig) -> f64 {
        match config.kernel_width {
            KernelWidth::Fixed { sigma } => sigma,
            KernelWidth::Adaptive { scale, min_sigma } => {
                let median = self.kernel_history.as_ref().and_then(KernelHistory::median);
                median.map_or(min_sigma, |m| (scale * m.sqrt()).max(min_sigma))
            }
        }
    }

    /// The cubature Kalman update in covariance form (SPEC §4.1, P15–P19).
    fn kalman_covariance<Mo: Model<N, M>>(
        &self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
    ) -> Result<Posterior<N, M>, FilterError> {
        let (factor, jittered) = self.factor()?;
        let points = CubaturePoints::new(&self.state, &factor);
        let images = points.map(|x| model.measure(x, input));
        let predicted = images.mean();
        let z_dev = images.centred(&predicted);
        let x_dev = points.deviations(&self.state);
        let innovation_covariance = measurement.mask_square(z_dev.cross(&z_dev) + self.measurement_noise);
        let cross_covariance = measurement.mask_columns(x_dev.cross(&z_dev));
        let innovation = measurement.mask_vector(measurement.values - predicted);
        let innovation_factor =
            robust_cholesky(&innovation_covariance).ok_or(FilterError::InnovationCovariance)?;
        let gain = right_cholesky_solve(&innovation_factor.lower, &cross_covariance);
        let covariance = symmetrised(&(self.spread - gain * innovation_covariance * gain.transpose()));
        Ok(Posterior {
            state: self.state + gain * innovation,
            spread: covariance,
            gain,
            innovation,
            weight: 1.0,
            inflations: SVector::repeat(1.0),
            report: UpdateReport::kalman(
                mahalanobis_squared(&innovation_factor.lower, &innovation),
                jittered || innovation_factor.jittered,
            ),
        })
    }

    /// The cubature Kalman update in square-root form (SPEC §4.2).
    fn kalman_square_root<Mo: Model<N, M>>(
        &self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
    ) -> Result<Posterior<N, M>, FilterError> {
        let factor = self.spread;
        let points = CubaturePoints::new(&self.state, &factor);
        let images = points.map(|x| model.measure(x, input));
        let predicted = images.mean();
        let z_dev = images.centred(&predicted).weighted();
        let z_dev = crate::filter::PointImages {
            plus: measurement.mask_rows(z_dev.plus),
            minus: measurement.mask_rows(z_dev.minus),
        };
        let x_dev = points.deviations(&self.state).weighted();
        let noise = robust_cholesky(&measurement.mask_square(self.measurement_noise))
            .ok_or(FilterError::InnovationCovariance)?;
        let mut innovation_factor = SMatrix::<f64, M, M>::zeros();
        absorb_columns(&mut innovation_factor, &z_dev.plus);
        absorb_columns(&mut innovation_factor, &z_dev.minus);
        absorb_columns(&mut innovation_factor, &noise.lower);
        let cross_covariance = x_dev.plus * z_dev.plus.transpose() + x_dev.minus * z_dev.minus.transpose();
        let gain = right_cholesky_solve(&innovation_factor, &cross_covariance);
        let innovation = measurement.mask_vector(measurement.values - predicted);
        let mut posterior_factor = SMatrix::<f64, N, N>::zeros();
        absorb_columns(&mut posterior_factor, &(x_dev.plus - gain * z_dev.plus));
        absorb_columns(&mut posterior_factor, &(x_dev.minus - gain * z_dev.minus));
        absorb_columns(&mut posterior_factor, &(gain * noise.lower));
        Ok(Posterior {
            state: self.state + gain * innovation,
            spread: posterior_factor,
            gain,
            innovation,
            weight: 1.0,
            inflations: SVector::repeat(1.0),
            report: UpdateReport::kalman(
                mahalanobis_squared(&innovation_factor, &innovation),
                noise.jittered,
            ),
        })
    }

    /// The channels to re-admit on this update (SPEC §4.7): present ones
    /// set aside for `readmit_after` or longer.
    fn readmitted_channels(&self, measurement: &Measurement<M>, config: &CorrentropyConfig) -> [bool; M] {
        std::array::from_fn(|j| measurement.present[j] && self.set_aside[j] >= config.readmit_after)
    }

    /// The prior spread (P, or S in square-root form) inflated for the
    /// channels in `readmit` (SPEC §4.7): for each, with `g = P_xz e_j`,
    /// `s = P⁰_zz,jj` and `v_j` at the prior,
    /// `P' = P + c·g·gᵀ`, `c = max(0, v_j² − R_jj − s)/s²`, a rank-one
    /// inflation along the state direction the channel observes that
    /// raises its predicted variance `s + R_jj` to `v_j²` and leaves the
    /// other states' spread given that direction unchanged. In square-root
    /// form the column `√c·g` is absorbed into S. `factor` is the prior's.
    fn readmission_spread<Mo: Model<N, M>>(
        &self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        factor: &SMatrix<f64, N, N>,
        nominal_noise: &SMatrix<f64, M, M>,
        readmit: &[bool; M],
    ) -> SMatrix<f64, N, N> {
        let points = CubaturePoints::new(&self.state, factor);
        let images = points.map(|x| model.measure(x, input));
        let predicted = images.mean();
        let z_dev = images.centred(&predicted);
        let x_dev = points.deviations(&self.state);
        let spread_measurement = z_dev.cross(&z_dev);
        let cross_covariance = x_dev.cross(&z_dev);
        let innovation = measurement.values - predicted;
        let mut spread = self.spread;
        for j in (0..M).filter(|j| readmit[*j]) {
            let observed = spread_measurement[(j, j)];
            let excess = innovation[j] * innovation[j] - nominal_noise[(j, j)] - observed;
            if !(observed > 0.0 && excess > 0.0 && excess.is_finite()) {
                continue;
            }
            let column: SVector<f64, N> = cross_covariance.column(j) * (excess.sqrt() / observed);
            match self.form {
                Form::Covariance => spread += column * column.transpose(),
                Form::SquareRoot => absorb_columns(&mut spread, &column),
            }
        }
        match self.form {
            Form::Covariance => symmetrised(&spread),
            Form::SquareRoot => spread,
        }
    }

    /// The set-aside times after a robust update whose final inflations
    /// are `scale` (SPEC §4.7): a present channel with λ_j ≥
    /// [`SET_ASIDE_INFLATION`] adds `dt`, any other present channel starts
    /// again from 0; an absent channel keeps its time.
    fn set_aside_after(
        &self,
        measurement: &Measurement<M>,
        scale: &SVector<f64, M>,
        dt: f64,
    ) -> SVector<f64, M> {
        SVector::from_fn(
            |j, _| match (measurement.present[j], scale[j] >= SET_ASIDE_INFLATION) {
                (false, _) => self.set_aside[j],
                (true, true) => self.set_aside[j] + dt,
                (true, false) => 0.0,
            },
        )
    }

    /// The iterated maximum-correntropy update of SPEC §4.3 (P20–P33), in
    /// the filter's form, with the agreement gate and the re-admission of
    /// SPEC §4.7.
    fn correntropy<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        config: &CorrentropyConfig,
    ) -> Result<Posterior<N, M>, FilterError> {
        let (factor, mut jittered) = self.factor()?;
        let prior = self.state;
        let nominal_noise = measurement.mask_square(self.measurement_noise);
        let noise = robust_cholesky(&nominal_noise).ok_or(FilterError::InnovationCovariance)?;
        jittered |= noise.jittered;
        let readmit = self.readmitted_channels(measurement, config);
        let readmitted = readmit.contains(&true);
        // The prior spread of this update: P (S), or inflated on re-admission.
        let (prior_spread, factor) = if readmitted {
            let spread =
                self.readmission_spread(model, input, measurement, &factor, &nominal_noise, &readmit);
            match self.form {
                Form::SquareRoot => (spread, spread),
                Form::Covariance => {
                    let f = robust_cholesky(&spread).ok_or(FilterError::StateCovariance)?;
                    jittered |= f.jittered;
                    (spread, f.lower)
                }
            }
        } else {
            (self.spread, factor)
        };
        let sigma = self.kernel_sigma(config);
        let two_sigma_squared = 2.0 * sigma * sigma;
        let log_lambda_max = config.lambda_max.ln();
        let inflation = |distance_squared: f64, prior_distance_squared: f64| {
            // λ = L_q/L_r from the exponent, clamped (SPEC §4.3 step 3).
            let exponent = (distance_squared - prior_distance_squared) / two_sigma_squared;
            if exponent >= log_lambda_max {
                config.lambda_max
            } else {
                exponent.exp().clamp(config.lambda_min, config.lambda_max)
            }
        };

        let mut iterate = prior;
        let mut first_innovation = SVector::<f64, M>::zeros();
        let mut nis = 0.0;
        let mut iterations = 0;
        let mut gain = SMatrix::<f64, N, M>::zeros();
        let mut cross_covariance = SMatrix::<f64, N, M>::zeros();
        let mut spread_measurement = SMatrix::<f64, M, M>::zeros();
        let mut z_dev = crate::filter::PointImages::<M, N> {
            plus: SMatrix::zeros(),
            minus: SMatrix::zeros(),
        };
        let mut weight = 1.0;
        let mut largest_inflation = 1.0;
        let mut scale = SVector::<f64, M>::repeat(1.0);
        let max_iterations = config.max_iterations.max(1);
        for it in 1..=max_iterations {
            iterations = it;
            // Step 1: points around the iterate, P⁰_zz (no R), P_xz, H.
            let points = CubaturePoints::new(&iterate, &factor);
            let images = points.map(|x| model.measure(x, input));
            let predicted = images.mean();
            let centred = images.centred(&predicted);
            z_dev = crate::filter::PointImages {
                plus: measurement.mask_rows(centred.plus),
                minus: measurement.mask_rows(centred.minus),
            };
            let x_dev = points.deviations(&iterate);
            spread_measurement = z_dev.cross(&z_dev);
            cross_covariance = x_dev.cross(&z_dev);
            let pseudo_observation = cholesky_solve(&factor, &cross_covariance).transpose();
            let innovation = measurement.mask_vector(measurement.values - predicted);

            // Step 2: kernel distances at the iterate.
            let whitened = solve_lower(&noise.lower, &innovation);
            let distance_squared = whitened.norm_squared();
            let prior_distance_squared = mahalanobis_squared(&factor, &(iterate - prior));
            weight = (-distance_squared / two_sigma_squared).exp();

            // Step 3: inflation λ, one for all channels or one per channel,
            // capped by the channel's own agreement with the model; λ_min
            // for a channel that agrees or is re-admitted (SPEC §4.7).
            largest_inflation = 1.0_f64;
            for j in 0..M {
                let kernel_distance = match config.kernel {
                    KernelShape::Joint => distance_squared,
                    KernelShape::PerChannel => whitened[j] * whitened[j],
                };
                let agreement = innovation[j] * innovation[j]
                    / (spread_measurement[(j, j)] + self.nominal_measurement_noise[(j, j)]);
                let lambda = if agreement > config.agreement_gate && !readmit[j] {
                    inflation(kernel_distance, prior_distance_squared)
                        .min(inflation(agreement, prior_distance_squared))
                } else {
                    config.lambda_min
                };
                scale[j] = lambda;
                if measurement.present[j] {
                    largest_inflation = largest_inflation.max(lambda);
                }
            }
            let inflated_noise_factor =
                noise.lower * SMatrix::<f64, M, M>::from_diagonal(&scale.map(f64::sqrt));

            if it == 1 {
                first_innovation = innovation;
                let nominal = robust_cholesky(&(spread_measurement + nominal_noise))
                    .ok_or(FilterError::InnovationCovariance)?;
                nis = mahalanobis_squared(&nominal.lower, &innovation);
                if let Some(history) = self.kernel_history.as_mut() {
                    history.push(distance_squared);
                }
            }

            // Step 4: the gain K̄ = P_xz·(P⁰_zz + λR)⁻¹.
            gain = match self.form {
                Form::Covariance => {
                    let total =
                        spread_measurement + inflated_noise_factor * inflated_noise_factor.transpose();
                    let f = robust_cholesky(&total).ok_or(FilterError::InnovationCovariance)?;
                    jittered |= f.jittered;
                    right_cholesky_solve(&f.lower, &cross_covariance)
                }
                Form::SquareRoot => {
                    let weighted = z_dev.weighted();
                    let mut total = SMatrix::<f64, M, M>::zeros();
                    absorb_columns(&mut total, &weighted.plus);
                    absorb_columns(&mut total, &weighted.minus);
                    absorb_columns(&mut total, &inflated_noise_factor);
                    right_cholesky_solve(&total, &cross_covariance)
                }
            };

            // SPEC §4.3 step 5: the Gauss–Newton state (P25).
            let next = prior + gain * (innovation - pseudo_observation * (prior - iterate));
            // Step 6: stop on a small relative step.
            let step = (next - iterate).norm();
            let converged = step <= config.tolerance * iterate.norm().max(1.0);
            iterate = next;
            if converged {
                break;
            }
        }

        // The covariance with the final K̄ and the nominal R, SPEC §4.3 (P31, any gain).
        let spread = match self.form {
            Form::Covariance => symmetrised(
                &(prior_spread - gain * cross_covariance.transpose() - cross_covariance * gain.transpose()
                    + gain * (spread_measurement + nominal_noise) * gain.transpose()),
            ),
            Form::SquareRoot => {
                let weighted_z = z_dev.weighted();
                let scale = 1.0 / ((2 * N) as f64).sqrt() * (N as f64).sqrt();
                let weighted_x_plus = factor * scale;
                let mut s = SMatrix::<f64, N, N>::zeros();
                absorb_columns(&mut s, &(weighted_x_plus - gain * weighted_z.plus));
                absorb_columns(&mut s, &(-weighted_x_plus - gain * weighted_z.minus));
                absorb_columns(&mut s, &(gain * noise.lower));
                s
            }
        };
        Ok(Posterior {
            state: iterate,
            spread,
            gain,
            innovation: first_innovation,
            weight,
            inflations: scale,
            report: UpdateReport {
                nis: Some(nis),
                iterations: iterations.min(u32::from(u8::MAX)) as u8,
                inflation: largest_inflation,
                jittered,
                adapting: false,
                readmitted,
            },
        })
    }

    /// Feeds a committed update to the noise adaptation (SPEC §4.4) and
    /// applies the adapted R and Q. Returns whether they were adapted.
    fn adapt<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        posterior: &Posterior<N, M>,
        dt: f64,
    ) -> bool {
        let Some(adaptation) = self.adaptation.as_mut() else {
            return false;
        };
        if adaptation.paused() || !measurement.is_complete() {
            return false;
        }
        let factor = match self.form {
            Form::SquareRoot => posterior.spread,
            Form::Covariance => match robust_cholesky(&posterior.spread) {
                Some(f) => f.lower,
                None => return false,
            },
        };
        let points = CubaturePoints::new(&posterior.state, &factor);
        let images = points.map(|x| model.measure(x, input));
        let fitted = images.mean();
        let deviations = images.centred(&fitted);
        let fitted_spread = deviations.cross(&deviations);
        let residual = measurement.values - fitted;
        if !(residual.iter().all(|v| v.is_finite()) && posterior.innovation.iter().all(|v| v.is_finite())) {
            return false;
        }
        adaptation.observe(posterior.innovation, residual, posterior.weight);
        let Some((innovation_spread, residual_spread)) = adaptation.estimates() else {
            return false;
        };
        let config = adaptation.config;
        if config.adapt_r {
            // SPEC §4.4 (P37): R_{k+1} = E^ε_k + P⁺_zz, its diagonal only unless
            // `diagonal_r` is off (SPEC §4.7).
            let mut candidate = residual_spread + fitted_spread;
            if config.diagonal_r {
                candidate = SMatrix::from_diagonal(&candidate.diagonal());
            }
            if let Some(r) = adaptation.r_bounds.apply(&candidate) {
                self.measurement_noise = r;
            }
        }
        if config.adapt_q && dt > 0.0 {
            // SPEC §4.4 (P36): Q_{k+1} = K̄·E^v·K̄ᵀ, stored as a rate.
            let q = posterior.gain * innovation_spread * posterior.gain.transpose() / dt;
            if let Some(q) = adaptation.q_bounds.apply(&q) {
                self.process_noise_rate = q;
            }
        }
        config.adapt_r || config.adapt_q
    }
}

impl<const N: usize, const M: usize> Filter<N, M> for CubatureFilter<N, M> {
    /// The cubature time update, SPEC §4.1 (P10–P14), with the centred covariance; in
    /// square-root form `S⁻ = tria([X*_c, S_Q])`.
    fn predict<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        dt: f64,
    ) -> Result<bool, FilterError> {
        let (factor, jittered) = self.factor()?;
        let points = CubaturePoints::new(&self.state, &factor);
        let images = points.map(|x| model.transition(x, input, dt));
        let mean = images.mean();
        let deviations = images.centred(&mean);
        let process_noise = self.process_noise_rate * dt;
        let spread = match self.form {
            Form::Covariance => symmetrised(&(deviations.cross(&deviations) + process_noise)),
            Form::SquareRoot => {
                let noise = robust_cholesky(&process_noise).ok_or(FilterError::StateCovariance)?;
                let weighted = deviations.weighted();
                let mut s = SMatrix::<f64, N, N>::zeros();
                absorb_columns(&mut s, &weighted.plus);
                absorb_columns(&mut s, &weighted.minus);
                absorb_columns(&mut s, &noise.lower);
                s
            }
        };
        self.state = mean;
        self.spread = spread;
        Ok(jittered)
    }

    fn update<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        if measurement.count() == 0 {
            return Ok(UpdateReport::predict_only());
        }
        let posterior = match (self.rule, self.form) {
            (UpdateRule::Kalman, Form::Covariance) => self.kalman_covariance(model, input, measurement)?,
            (UpdateRule::Kalman, Form::SquareRoot) => self.kalman_square_root(model, input, measurement)?,
            (UpdateRule::Correntropy(config), _) => self.correntropy(model, input, measurement, &config)?,
        };
        let adapting = self.adapt(model, input, measurement, &posterior, dt);
        self.state = posterior.state;
        self.spread = posterior.spread;
        if let UpdateRule::Correntropy(_) = self.rule {
            self.set_aside = self.set_aside_after(measurement, &posterior.inflations, dt);
        }
        Ok(UpdateReport {
            adapting,
            ..posterior.report
        })
    }

    fn state(&self) -> SVector<f64, N> {
        self.state
    }

    fn covariance(&self) -> SMatrix<f64, N, N> {
        match self.form {
            Form::Covariance => self.spread,
            Form::SquareRoot => self.spread * self.spread.transpose(),
        }
    }

    fn reset(&mut self, state: SVector<f64, N>, covariance: SMatrix<f64, N, N>) {
        self.state = state;
        self.set_aside = SVector::zeros();
        self.process_noise_rate = self.nominal_process_noise_rate;
        self.measurement_noise = self.nominal_measurement_noise;
        if let Some(a) = self.adaptation.as_mut() {
            a.clear();
        }
        if let Some(h) = self.kernel_history.as_mut() {
            h.clear();
        }
        self.reset_covariance(covariance);
    }

    fn set_state(&mut self, state: SVector<f64, N>) {
        self.state = state;
    }

    fn reset_covariance(&mut self, covariance: SMatrix<f64, N, N>) {
        if self.set_covariance(covariance).is_err() {
            // P₀ is validated positive definite; a caller passing anything
            // else gets the identity rather than a broken filter.
            self.spread = SMatrix::identity();
        }
    }

    fn set_adaptation_paused(&mut self, paused: bool) {
        if let Some(a) = self.adaptation.as_mut() {
            a.set_paused(paused);
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};

    use super::*;
    use crate::vehicle::{Controls, SingleTrack, VehicleParams, SPEED, YAW_RATE};

    /// A filter at `state` with a converged (small) covariance, the
    /// nominal noise and the given IMCC options.
    fn filter(form: Form, config: CorrentropyConfig, state: Vector3<f64>) -> CubatureFilter<3, 3> {
        let defaults = crate::config::FilterConfig::default();
        let diagonal = |d: [f64; 3]| Matrix3::from_diagonal(&Vector3::from(d));
        CubatureFilter::new(
            form,
            UpdateRule::Correntropy(config),
            state,
            diagonal([1e-6, 1e-6, 1e-4]),
            diagonal(defaults.process_noise),
            diagonal(defaults.measurement_noise),
            None,
        )
        .unwrap()
    }

    /// SPEC §4.7: with a_y 60σ off and the gyro and wheel speed exactly on
    /// the model, the gyro and the speed keep the nominal weight λ_min on
    /// the first update while a_y is set aside, for both kernel shapes and
    /// widths and both forms (the joint kernel alone would give the gyro
    /// a_y's λ).
    #[test]
    fn a_channel_that_agrees_keeps_its_nominal_weight() {
        let model = SingleTrack::new(VehicleParams::default());
        let controls = Controls { steer: 0.02, ax: 0.0 };
        let state = Vector3::new(0.1, 0.01, 20.0);
        let mut z = model.measure(&state, &controls);
        let lateral_sigma = crate::config::FilterConfig::default().measurement_noise[1].sqrt();
        z[1] += 60.0 * lateral_sigma;
        let measurement = Measurement::full(z);
        for form in [Form::Covariance, Form::SquareRoot] {
            for kernel in [KernelShape::Joint, KernelShape::PerChannel] {
                for kernel_width in [KernelWidth::Fixed { sigma: 2.0 }, KernelWidth::default()] {
                    let config = CorrentropyConfig {
                        kernel,
                        kernel_width,
                        ..CorrentropyConfig::default()
                    };
                    let mut f = filter(form, config, state);
                    let posterior = f.correntropy(&model, &controls, &measurement, &config).unwrap();
                    let label = format!("{form:?}, {kernel:?}, {kernel_width:?}");
                    assert_eq!(posterior.inflations[YAW_RATE], config.lambda_min, "{label}");
                    assert_eq!(posterior.inflations[SPEED], config.lambda_min, "{label}");
                    assert!(posterior.inflations[1] >= SET_ASIDE_INFLATION, "{label}");
                    let set_aside = f.set_aside_after(&measurement, &posterior.inflations, 0.01);
                    assert_eq!(set_aside, Vector3::new(0.0, 0.01, 0.0), "{label}");
                }
            }
        }
    }

    /// SPEC §4.7: a channel set aside for `readmit_after` takes λ_min, and
    /// the inflated prior makes its predicted variance match its
    /// innovation, so the update takes most of the innovation at once.
    #[test]
    fn readmission_inflates_the_prior_along_the_channel() {
        let model = SingleTrack::new(VehicleParams::default());
        let controls = Controls { steer: 0.02, ax: 0.0 };
        let state = Vector3::new(0.1, 0.01, 20.0);
        let mut z = model.measure(&state, &controls);
        z[SPEED] += 3.0;
        let measurement = Measurement::full(z);
        for form in [Form::Covariance, Form::SquareRoot] {
            let config = CorrentropyConfig {
                kernel_width: KernelWidth::Fixed { sigma: 2.0 },
                ..CorrentropyConfig::default()
            };
            let mut set_aside = filter(form, config, state);
            let posterior = set_aside
                .correntropy(&model, &controls, &measurement, &config)
                .unwrap();
            assert!(posterior.inflations[SPEED] >= SET_ASIDE_INFLATION);
            assert!(!posterior.report.readmitted);
            assert!(
                (posterior.state[SPEED] - state[SPEED]).abs() < 0.01,
                "set aside: barely moved"
            );

            let mut due = filter(form, config, state);
            due.set_aside[SPEED] = config.readmit_after;
            let posterior = due.correntropy(&model, &controls, &measurement, &config).unwrap();
            assert!(posterior.report.readmitted);
            assert_eq!(posterior.inflations[SPEED], config.lambda_min);
            assert_eq!(
                due.set_aside_after(&measurement, &posterior.inflations, 0.01)[SPEED],
                0.0
            );
            let moved = posterior.state[SPEED] - state[SPEED];
            assert!(moved > 0.9 * 3.0 && moved < 3.0, "{form:?}: moved {moved}");
            let covariance = match form {
                Form::Covariance => posterior.spread,
                Form::SquareRoot => posterior.spread * posterior.spread.transpose(),
            };
            assert!(
                crate::linalg::cholesky(&covariance).is_some(),
                "{form:?}: P⁺ stays SPD"
            );
        }
    }
}
