//! The comparison baselines of SPEC §4.5: the extended Kalman filter with
//! the model's analytic Jacobians, and the unscented Kalman filter with the
//! scaled unscented transform. Same interface as the cubature family.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::config::UnscentedConfig;
use crate::filter::{CubaturePoints, Filter, FilterError, Measurement, UpdateReport};
use crate::linalg::{mahalanobis_squared, right_cholesky_solve, robust_cholesky, symmetrised};
use crate::model::Model;

/// The extended Kalman filter (SPEC §4.5) with a Joseph-form covariance
/// update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExtendedKalmanFilter<const N: usize, const M: usize> {
    state: SVector<f64, N>,
    covariance: SMatrix<f64, N, N>,
    process_noise_rate: SMatrix<f64, N, N>,
    measurement_noise: SMatrix<f64, M, M>,
}

impl<const N: usize, const M: usize> ExtendedKalmanFilter<N, M> {
    /// An EKF at `state` with covariance `covariance`, process noise rate and R.
    pub fn new(
        state: SVector<f64, N>,
        covariance: SMatrix<f64, N, N>,
        process_noise_rate: SMatrix<f64, N, N>,
        measurement_noise: SMatrix<f64, M, M>,
    ) -> Self {
        Self {
            state,
            covariance: symmetrised(&covariance),
            process_noise_rate,
            measurement_noise,
        }
    }
}

impl<const N: usize, const M: usize> Filter<N, M> for ExtendedKalmanFilter<N, M> {
    fn predict<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        dt: f64,
    ) -> Result<bool, FilterError> {
        let jacobian = model.transition_jacobian(&self.state, input, dt);
        self.state = model.transition(&self.state, input, dt);
        self.covariance =
            symmetrised(&(jacobian * self.covariance * jacobian.transpose() + self.process_noise_rate * dt));
        Ok(false)
    }

    fn update<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        _dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        if measurement.count() == 0 {
            return Ok(UpdateReport::predict_only());
        }
        let observation = measurement.mask_rows(model.measurement_jacobian(&self.state, input));
        let innovation = measurement.mask_vector(measurement.values - model.measure(&self.state, input));
        let noise = measurement.mask_square(self.measurement_noise);
        let cross = self.covariance * observation.transpose();
        let innovation_covariance = measurement.mask_square(observation * cross + self.measurement_noise);
        let factor = robust_cholesky(&innovation_covariance).ok_or(FilterError::InnovationCovariance)?;
        let gain = right_cholesky_solve(&factor.lower, &cross);
        let joseph = SMatrix::<f64, N, N>::identity() - gain * observation;
        self.state += gain * innovation;
        self.covariance =
            symmetrised(&(joseph * self.covariance * joseph.transpose() + gain * noise * gain.transpose()));
        Ok(UpdateReport::kalman(
            mahalanobis_squared(&factor.lower, &innovation),
            factor.jittered,
        ))
    }

    fn state(&self) -> SVector<f64, N> {
        self.state
    }

    fn covariance(&self) -> SMatrix<f64, N, N> {
        self.covariance
    }

    fn reset(&mut self, state: SVector<f64, N>, covariance: SMatrix<f64, N, N>) {
        self.state = state;
        self.reset_covariance(covariance);
    }

    fn set_state(&mut self, state: SVector<f64, N>) {
        self.state = state;
    }

    fn reset_covariance(&mut self, covariance: SMatrix<f64, N, N>) {
        self.covariance = symmetrised(&covariance);
    }
}

/// Weights of the scaled unscented transform for `n` states.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct UnscentedWeights {
    /// Mean weight of the centre point.
    mean_centre: f64,
    /// Covariance weight of the centre point.
    covariance_centre: f64,
    /// Weight of each of the 2n outer points (mean and covariance).
    outer: f64,
    /// `√(n + λ)/√n`: the outer points' spread relative to the cubature rule.
    spread_ratio: f64,
}

impl UnscentedWeights {
    fn new(n: usize, params: &UnscentedConfig) -> Self {
        let n = n as f64;
        let lambda = params.alpha * params.alpha * (n + params.kappa) - n;
        let c = n + lambda;
        Self {
            mean_centre: lambda / c,
            covariance_centre: lambda / c + 1.0 - params.alpha * params.alpha + params.beta,
            outer: 1.0 / (2.0 * c),
            spread_ratio: (c / n).sqrt(),
        }
    }
}

/// The unscented Kalman filter (SPEC §4.5): scaled unscented transform,
/// sigma points regenerated from P⁻ for the update, centred covariances.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnscentedKalmanFilter<const N: usize, const M: usize> {
    state: SVector<f64, N>,
    covariance: SMatrix<f64, N, N>,
    process_noise_rate: SMatrix<f64, N, N>,
    measurement_noise: SMatrix<f64, M, M>,
    weights: UnscentedWeights,
}

impl<const N: usize, const M: usize> UnscentedKalmanFilter<N, M> {
    /// A UKF at `state` with covariance, process noise rate, R and the
    /// transform's parameters.
    pub fn new(
        state: SVector<f64, N>,
        covariance: SMatrix<f64, N, N>,
        process_noise_rate: SMatrix<f64, N, N>,
        measurement_noise: SMatrix<f64, M, M>,
        params: &UnscentedConfig,
    ) -> Self {
        Self {
            state,
            covariance: symmetrised(&covariance),
            process_noise_rate,
            measurement_noise,
            weights: UnscentedWeights::new(N, params),
        }
    }

    /// The sigma points of `(state, covariance)`: the centre and the outer
    /// points `x ± √(n+λ)·S·e_j`.
    fn sigma_points(&self) -> Result<(CubaturePoints<N>, bool), FilterError> {
        let factor = robust_cholesky(&self.covariance).ok_or(FilterError::StateCovariance)?;
        Ok((
            CubaturePoints::new(&self.state, &(factor.lower * self.weights.spread_ratio)),
            factor.jittered,
        ))
    }
}

impl<const N: usize, const M: usize> Filter<N, M> for UnscentedKalmanFilter<N, M> {
    fn predict<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        dt: f64,
    ) -> Result<bool, FilterError> {
        let w = self.weights;
        let (points, jittered) = self.sigma_points()?;
        let centre = model.transition(&self.state, input, dt);
        let images = points.map(|x| model.transition(x, input, dt));
        let outer_total = 2.0 * N as f64 * w.outer;
        let mean = centre * w.mean_centre + images.mean() * outer_total;
        let deviations = images.centred(&mean);
        let centre_deviation = centre - mean;
        self.covariance = symmetrised(
            &(deviations.cross(&deviations) * outer_total
                + centre_deviation * centre_deviation.transpose() * w.covariance_centre
                + self.process_noise_rate * dt),
        );
        self.state = mean;
        Ok(jittered)
    }

    fn update<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        _dt: f64,
    ) -> Result<UpdateReport, FilterError> {
        if measurement.count() == 0 {
            return Ok(UpdateReport::predict_only());
        }
        let w = self.weights;
        let (points, jittered) = self.sigma_points()?;
        let outer_total = 2.0 * N as f64 * w.outer;
        let centre = model.measure(&self.state, input);
        let images = points.map(|x| model.measure(x, input));
        let predicted = centre * w.mean_centre + images.mean() * outer_total;
        let z_dev = images.centred(&predicted);
        let x_dev = points.deviations(&self.state);
        let centre_deviation = centre - predicted;
        let innovation_covariance = measurement.mask_square(
            z_dev.cross(&z_dev) * outer_total
                + centre_deviation * centre_deviation.transpose() * w.covariance_centre
                + self.measurement_noise,
        );
        // The centre point has no state deviation, so it adds nothing to P_xz.
        let cross = measurement.mask_columns(x_dev.cross(&z_dev) * outer_total);
        let innovation = measurement.mask_vector(measurement.values - predicted);
        let factor = robust_cholesky(&innovation_covariance).ok_or(FilterError::InnovationCovariance)?;
        let gain = right_cholesky_solve(&factor.lower, &cross);
        self.state += gain * innovation;
        self.covariance = symmetrised(&(self.covariance - gain * innovation_covariance * gain.transpose()));
        Ok(UpdateReport::kalman(
            mahalanobis_squared(&factor.lower, &innovation),
            jittered || factor.jittered,
        ))
    }

    fn state(&self) -> SVector<f64, N> {
        self.state
    }

    fn covariance(&self) -> SMatrix<f64, N, N> {
        self.covariance
    }

    fn reset(&mut self, state: SVector<f64, N>, covariance: SMatrix<f64, N, N>) {
        self.state = state;
        self.reset_covariance(covariance);
    }

    fn set_state(&mut self, state: SVector<f64, N>) {
        self.state = state;
    }

    fn reset_covariance(&mut self, covariance: SMatrix<f64, N, N>) {
        self.covariance = symmetrised(&covariance);
    }
}
