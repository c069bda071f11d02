//! The correntropy-weighted full-trajectory Gauss–Newton smoother of one
//! segment: the maximum a posteriori trajectory under the SPEC §1 model with
//! the SPEC §4.3 kernel on the measurement residuals, by iteratively
//! reweighted Gauss–Newton. It minimises
//!
//! ```text
//! J(x) = ‖x_0 − m_0‖²_{P₀⁻¹} + Σ_k ‖x_k − F(x_{k−1}, w_{k−1}, dt_k)‖²_{Q_k⁻¹}
//!        + Σ_k Σ_j ρ_σk(ε_kj²),        ε_k = chol(R)⁻¹·(z_k − h(x_k, w_k))
//! ```
//!
//! with the Welsch loss `ρ_σ(s) = 2σ²(1 − G_σ(s))`, `G_σ(s) = exp(−s/2σ²)`
//! (SPEC §4.3, P23), whose reweighting weight is the kernel itself: `ρ'(s) = G_σ(s)`,
//! clamped to `[1/λ_max, 1/λ_min]` as the filter clamps its inflation λ
//! (SPEC §4.3 step 3). With the joint kernel (the paper's) one weight per
//! sample from `d² = ‖ε_k‖²`; with the per-channel kernel one per whitened
//! channel. The width is the configured fixed σ or the adaptive one,
//! `σ_k = max(σ_min, c·√median d²)` over a window of M samples centred on k
//! (the offline counterpart of the filter's trailing window).
//!
//! Each iteration linearises F and h with their analytic Jacobians, builds
//! the block-tridiagonal SPD normal equations (information matrices by
//! Cholesky solves), and solves them with faer's sparse Cholesky on the
//! cached symbolic analysis of [`super::blocks::Patterns`]; a backtracking
//! line search on J keeps every accepted step a descent. The marginal
//! covariances are the diagonal blocks of the inverse of the final normal
//! matrix, by the block recursion of [`super::blocks::marginal_covariances`].

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::blocks::{marginal_covariances, BlockTridiagonal, Patterns};
use super::{Moments, Observation, SmootherError, Transition};
use crate::config::{CorrentropyConfig, KernelShape, KernelWidth};
use crate::linalg::{cholesky_solve, mahalanobis_squared, robust_cholesky, solve_lower};
use crate::model::Model;

/// Options of the Gauss–Newton smoother.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaussNewtonConfig {
    /// Most reweighted Gauss–Newton iterations per segment (default 10).
    pub max_iterations: u32,
    /// Stop when an iteration lowers the cost by less than this fraction of
    /// it (default 1e-9).
    pub tolerance: f64,
}

impl Default for GaussNewtonConfig {
    fn default() -> Self {
        Self {
            max_iterations: 10,
            tolerance: 1e-9,
        }
    }
}

/// Halvings of the step the line search tries before it gives up.
const LINE_SEARCH_HALVINGS: u32 = 12;

/// The kernel of the smoother's measurement terms (SPEC §4.3), from the
/// tracker's correntropy options and adaptation window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kernel {
    /// Fixed or adaptive width.
    pub width: KernelWidth,
    /// Joint or per-channel kernel.
    pub shape: KernelShape,
    /// The smallest weight, 1/λ_max.
    pub min_weight: f64,
    /// The largest weight, 1/λ_min.
    pub max_weight: f64,
    /// Samples in the adaptive width's median window.
    pub window: usize,
}

impl Kernel {
    /// The kernel the filter with `correntropy` and an adaptation window of
    /// `window` samples uses.
    pub fn new(correntropy: &CorrentropyConfig, window: usize) -> Self {
        Self {
            width: correntropy.kernel_width,
            shape: correntropy.kernel,
            min_weight: 1.0 / correntropy.lambda_max,
            max_weight: 1.0 / correntropy.lambda_min,
            window: window.max(1),
        }
    }

    /// `G_σ(s)` clamped, from the exponent (never an underflowed quotient).
    fn weight(&self, s: f64, sigma: f64) -> f64 {
        let exponent = s / (2.0 * sigma * sigma);
        if exponent >= -self.min_weight.ln() {
            self.min_weight
        } else {
            (-exponent).exp().clamp(self.min_weight, self.max_weight)
        }
    }

    /// The Welsch loss `2σ²(1 − G_σ(s))`, exact for large σ (→ s).
    fn loss(s: f64, sigma: f64) -> f64 {
        let two_sigma_squared = 2.0 * sigma * sigma;
        -(-s / two_sigma_squared).exp_m1() * two_sigma_squared
    }

    /// σ_k per node from the squared distances (`None` where a node has no
    /// measurement).
    fn widths(&self, distances: &[Option<f64>]) -> Vec<f64> {
        match self.width {
            KernelWidth::Fixed { sigma } => vec![sigma; distances.len()],
            KernelWidth::Adaptive { scale, min_sigma } => {
                let half = self.window / 2;
                let mut window = Vec::with_capacity(self.window + 1);
                (0..distances.len())
                    .map(|k| {
                        window.clear();
                        let end = (k + half + 1).min(distances.len());
                        window.extend(distances[k.saturating_sub(half)..end].iter().flatten());
                        if window.is_empty() {
                            return min_sigma;
                        }
                        let middle = window.len() / 2;
                        let (_, median, _) = window.select_nth_unstable_by(middle, f64::total_cmp);
                        (scale * median.sqrt()).max(min_sigma)
                    })
                    .collect()
            }
        }
    }
}

/// The solution of one segment.
#[derive(Clone, Debug)]
pub struct Solution<const N: usize> {
    /// The smoothed states and their marginal covariances, per node.
    pub moments: Vec<Moments<N>>,
    /// The smallest kernel weight of each node's channels (1 without a
    /// measurement).
    pub weights: Vec<f64>,
    /// Iterations run.
    pub iterations: u32,
    /// The final cost J.
    pub cost: f64,
}

/// One segment's problem: the prior of node 0, the transitions between
/// nodes and the measurements (none at node 0, whose prior already holds it).
pub struct Segment<'a, I, const N: usize, const M: usize> {
    /// The prior of node 0.
    pub prior: Moments<N>,
    /// `transitions[k]`: node k → k + 1.
    pub transitions: &'a [Transition<I, N>],
    /// `observations[k]`: node k's measurement, if any.
    pub observations: &'a [Option<Observation<I, M>>],
    /// The sample index of node 0, for error messages.
    pub offset: usize,
}

/// Lower Cholesky factors of every noise matrix of a segment, computed once.
struct Factors<const N: usize, const M: usize> {
    prior: SMatrix<f64, N, N>,
    process: Vec<SMatrix<f64, N, N>>,
    measurement: Vec<Option<SMatrix<f64, M, M>>>,
}

/// Whitened measurement residuals of one node at an iterate.
struct Whitened<const M: usize> {
    residual: SVector<f64, M>,
    distance_squared: f64,
}

impl<'a, I: Copy, const N: usize, const M: usize> Segment<'a, I, N, M> {
    fn factors(&self) -> Result<Factors<N, M>, SmootherError> {
        let error = |k: usize| SmootherError::Covariance {
            index: self.offset + k,
        };
        let prior = robust_cholesky(&self.prior.covariance)
            .ok_or_else(|| error(0))?
            .lower;
        let process = self
            .transitions
            .iter()
            .enumerate()
            .map(|(k, t)| {
                robust_cholesky(&t.process_noise)
                    .map(|f| f.lower)
                    .ok_or_else(|| error(k + 1))
            })
            .collect::<Result<_, _>>()?;
        let measurement = self
            .observations
            .iter()
            .enumerate()
            .map(|(k, o)| match o {
                None => Ok(None),
                Some(o) => robust_cholesky(&o.measurement.mask_square(o.noise))
                    .map(|f| Some(f.lower))
                    .ok_or_else(|| error(k)),
            })
            .collect::<Result<_, _>>()?;
        Ok(Factors {
            prior,
            process,
            measurement,
        })
    }

    fn whitened<Mo: Model<N, M, Input = I>>(
        &self,
        model: &Mo,
        factors: &Factors<N, M>,
        states: &[SVector<f64, N>],
    ) -> Vec<Option<Whitened<M>>> {
        self.observations
            .iter()
            .zip(&factors.measurement)
            .zip(states)
            .map(|((o, f), x)| {
                let (o, f) = (o.as_ref()?, f.as_ref()?);
                if o.measurement.count() == 0 {
                    return None;
                }
                let error = o
                    .measurement
                    .mask_vector(o.measurement.values - model.measure(x, &o.input));
                let residual = solve_lower(f, &error);
                Some(Whitened {
                    distance_squared: residual.norm_squared(),
                    residual,
                })
            })
            .collect()
    }

    /// Per-node, per-channel kernel weights at the residuals `whitened`.
    fn weights(
        &self,
        kernel: &Kernel,
        whitened: &[Option<Whitened<M>>],
        sigmas: &[f64],
    ) -> Vec<SVector<f64, M>> {
        whitened
            .iter()
            .zip(self.observations)
            .zip(sigmas)
            .map(|((w, o), &sigma)| {
                let (Some(w), Some(o)) = (w, o) else {
                    return SVector::repeat(1.0);
                };
                SVector::from_fn(|j, _| {
                    if !o.measurement.present[j] {
                        return 0.0;
                    }
                    let s = match kernel.shape {
                        KernelShape::Joint => w.distance_squared,
                        KernelShape::PerChannel => w.residual[j] * w.residual[j],
                    };
                    kernel.weight(s, sigma)
                })
            })
            .collect()
    }

    /// The cost J at `states` with the widths `sigmas`.
    fn cost<Mo: Model<N, M, Input = I>>(
        &self,
        model: &Mo,
        factors: &Factors<N, M>,
        kernel: &Kernel,
        states: &[SVector<f64, N>],
        sigmas: &[f64],
    ) -> f64 {
        let mut cost = mahalanobis_squared(&factors.prior, &(states[0] - self.prior.mean));
        for (k, t) in self.transitions.iter().enumerate() {
            let error = states[k + 1] - model.transition(&states[k], &t.input, t.dt);
            cost += mahalanobis_squared(&factors.process[k], &error);
        }
        for ((w, o), &sigma) in self
            .whitened(model, factors, states)
            .iter()
            .zip(self.observations)
            .zip(sigmas)
        {
            let (Some(w), Some(o)) = (w, o) else { continue };
            cost += match kernel.shape {
                KernelShape::Joint => Kernel::loss(w.distance_squared, sigma),
                KernelShape::PerChannel => (0..M)
                    .filter(|&j| o.measurement.present[j])
                    .map(|j| Kernel::loss(w.residual[j] * w.residual[j], sigma))
                    .sum(),
            };
        }
        if cost.is_finite() {
            cost
        } else {
            f64::INFINITY
        }
    }

    /// The Gauss–Newton normal equations `H·δ = b` at `states` with the
    /// kernel weights `weights`.
    fn normal_equations<Mo: Model<N, M, Input = I>>(
        &self,
        model: &Mo,
        factors: &Factors<N, M>,
        states: &[SVector<f64, N>],
        weights: &[SVector<f64, M>],
    ) -> (BlockTridiagonal<N>, Vec<SVector<f64, N>>) {
        let t = states.len();
        let identity = SMatrix::<f64, N, N>::identity();
        let mut normal = BlockTridiagonal::<N>::zeros(t);
        let mut rhs = vec![SVector::<f64, N>::zeros(); t];
        // Prior: ‖x_0 − m_0‖²_{P₀⁻¹}.
        normal.diagonal[0] += cholesky_solve(&factors.prior, &identity);
        rhs[0] -= cholesky_solve(&factors.prior, &(states[0] - self.prior.mean));
        // Process: ‖x_{k+1} − F(x_k)‖²_{Q⁻¹}, Jacobian [−F_k, I].
        for (k, transition) in self.transitions.iter().enumerate() {
            let factor = &factors.process[k];
            let jacobian = model.transition_jacobian(&states[k], &transition.input, transition.dt);
            let error = states[k + 1] - model.transition(&states[k], &transition.input, transition.dt);
            let information_jacobian = cholesky_solve(factor, &jacobian);
            let information_error = cholesky_solve(factor, &error);
            normal.diagonal[k + 1] += cholesky_solve(factor, &identity);
            normal.diagonal[k] += jacobian.transpose() * information_jacobian;
            normal.lower[k] -= information_jacobian;
            rhs[k + 1] -= information_error;
            rhs[k] += jacobian.transpose() * information_error;
        }
        // Measurements: Σ_j w_j ε_j², ε = L_R⁻¹(z − h(x)), Jacobian −L_R⁻¹H.
        for (k, (o, f)) in self.observations.iter().zip(&factors.measurement).enumerate() {
            let (Some(o), Some(f)) = (o, f) else { continue };
            if o.measurement.count() == 0 {
                continue;
            }
            let error = o
                .measurement
                .mask_vector(o.measurement.values - model.measure(&states[k], &o.input));
            let jacobian = o
                .measurement
                .mask_rows(model.measurement_jacobian(&states[k], &o.input));
            let whitened_jacobian = solve_lower(f, &jacobian);
            let whitened_error = solve_lower(f, &error);
            let weight = SMatrix::<f64, M, M>::from_diagonal(&weights[k]);
            let weighted_jacobian = weight * whitened_jacobian;
            normal.diagonal[k] += whitened_jacobian.transpose() * weighted_jacobian;
            rhs[k] += weighted_jacobian.transpose() * whitened_error;
        }
        (normal, rhs)
    }

    /// Runs the reweighted Gauss–Newton iterations from `initial`.
    pub fn solve<Mo: Model<N, M, Input = I>>(
        &self,
        model: &Mo,
        kernel: &Kernel,
        config: &GaussNewtonConfig,
        patterns: &mut Patterns,
        initial: Vec<SVector<f64, N>>,
    ) -> Result<Solution<N>, SmootherError> {
        let t = initial.len();
        debug_assert_eq!(self.transitions.len() + 1, t);
        debug_assert_eq!(self.observations.len(), t);
        let factors = self.factors()?;
        let pattern = patterns.get(t, N).map_err(|e| SmootherError::System {
            index: self.offset,
            error: e,
        })?;
        let system_error = |error| SmootherError::System {
            index: self.offset,
            error,
        };
        let mut states = initial;
        let mut values = Vec::new();
        let mut iterations = 0;
        let distances = |whitened: &[Option<Whitened<M>>]| -> Vec<Option<f64>> {
            whitened
                .iter()
                .map(|w| w.as_ref().map(|w| w.distance_squared))
                .collect()
        };
        let mut whitened = self.whitened(model, &factors, &states);
        let mut sigmas = kernel.widths(&distances(&whitened));
        let mut weights = self.weights(kernel, &whitened, &sigmas);
        let mut cost = self.cost(model, &factors, kernel, &states, &sigmas);
        while iterations < config.max_iterations {
            iterations += 1;
            let (normal, mut step) = self.normal_equations(model, &factors, &states, &weights);
            pattern
                .solve(&normal, &mut step, &mut values)
                .map_err(system_error)?;
            // Backtracking line search on J with the widths held.
            let mut scale = 1.0;
            let mut accepted = None;
            for _ in 0..=LINE_SEARCH_HALVINGS {
                let trial: Vec<SVector<f64, N>> =
                    states.iter().zip(&step).map(|(x, d)| x + d * scale).collect();
                let trial_cost = self.cost(model, &factors, kernel, &trial, &sigmas);
                if trial_cost <= cost {
                    accepted = Some((trial, trial_cost));
                    break;
                }
                scale *= 0.5;
            }
            let Some((next, next_cost)) = accepted else {
                break;
            };
            let decrease = cost - next_cost;
            states = next;
            whitened = self.whitened(model, &factors, &states);
            sigmas = kernel.widths(&distances(&whitened));
            weights = self.weights(kernel, &whitened, &sigmas);
            cost = self.cost(model, &factors, kernel, &states, &sigmas);
            if decrease <= config.tolerance * cost.max(f64::MIN_POSITIVE) {
                break;
            }
        }
        let (normal, _) = self.normal_equations(model, &factors, &states, &weights);
        let covariances = marginal_covariances(&normal).map_err(system_error)?;
        let node_weights = weights
            .iter()
            .zip(self.observations)
            .map(|(w, o)| match o {
                Some(o) if o.measurement.count() > 0 => (0..M)
                    .filter(|&j| o.measurement.present[j])
                    .map(|j| w[j])
                    .fold(1.0, f64::min),
                _ => 1.0,
            })
            .collect();
        Ok(Solution {
            moments: states
                .into_iter()
                .zip(covariances)
                .map(|(mean, covariance)| Moments { mean, covariance })
                .collect(),
            weights: node_weights,
            iterations,
            cost,
        })
    }
}
