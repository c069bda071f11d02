//! The interface every filter shares (predict, update, state), the
//! measurement type with absent channels (SPEC §2), and the cubature-point
//! helpers of SPEC §4.1 (P10)–(P19) the cubature family is built from.

use std::fmt;

use nalgebra::{SMatrix, SVector};

use crate::model::Model;

/// One measurement vector in which any channel may be absent (SPEC §2).
/// An absent channel's value is never read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement<const M: usize> {
    /// Channel values; absent ones are 0.
    pub values: SVector<f64, M>,
    /// Which channels are present.
    pub present: [bool; M],
}

impl<const M: usize> Measurement<M> {
    /// A measurement from optional channels: `None`, NaN and ±∞ are absent.
    #[inline(always)]
    pub fn from_options(channels: [Option<f64>; M]) -> Self {
        let mut values = SVector::<f64, M>::zeros();
        let mut present = [false; M];
        for (i, channel) in channels.iter().enumerate() {
            if let Some(v) = channel.filter(|v| v.is_finite()) {
                values[i] = v;
                present[i] = true;
            }
        }
        Self { values, present }
    }

    /// A measurement with every channel present.
    pub fn full(values: SVector<f64, M>) -> Self {
        Self {
            values,
            present: [true; M],
        }
    }

    /// Number of present channels.
    #[inline(always)]
    pub fn count(&self) -> usize {
        self.present.iter().filter(|p| **p).count()
    }

    /// Whether every channel is present.
    #[inline(always)]
    pub fn is_complete(&self) -> bool {
        self.count() == M
    }

    /// `v` with absent channels set to zero.
    #[inline(always)]
    pub fn mask_vector(&self, mut v: SVector<f64, M>) -> SVector<f64, M> {
        for i in 0..M {
            if !self.present[i] {
                v[i] = 0.0;
            }
        }
        v
    }

    /// A measurement-space matrix with the rows and columns of absent
    /// channels replaced by those of the identity. Used on P_zz and R, it
    /// makes the full-size update algebraically equal to the update with
    /// only the present channels: the gain's columns for absent channels
    /// come out exactly zero.
    #[inline(always)]
    pub fn mask_square(&self, mut m: SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
        for i in 0..M {
            if !self.present[i] {
                for j in 0..M {
                    m[(i, j)] = 0.0;
                    m[(j, i)] = 0.0;
                }
                m[(i, i)] = 1.0;
            }
        }
        m
    }

    /// A matrix with one column per channel, the columns of absent channels
    /// zeroed.
    #[inline(always)]
    pub fn mask_columns<const R: usize>(&self, mut m: SMatrix<f64, R, M>) -> SMatrix<f64, R, M> {
        for i in 0..M {
            if !self.present[i] {
                m.column_mut(i).fill(0.0);
            }
        }
        m
    }

    /// A matrix with one row per channel, the rows of absent channels zeroed.
    #[inline(always)]
    pub fn mask_rows<const C: usize>(&self, mut m: SMatrix<f64, M, C>) -> SMatrix<f64, M, C> {
        for i in 0..M {
            if !self.present[i] {
                m.row_mut(i).fill(0.0);
            }
        }
        m
    }
}

/// What one measurement update did, for the estimate's flags and metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateReport {
    /// Normalised innovation squared `vᵀ·P_zz⁻¹·v` of the prediction, over
    /// the present channels; `None` for a predict-only step.
    pub nis: Option<f64>,
    /// Gauss–Newton iterations run (1 for non-iterated filters, 0 when no
    /// channel was present).
    pub iterations: u8,
    /// The largest kernel inflation λ applied (1 for non-robust filters).
    pub inflation: f64,
    /// Whether a Cholesky needed jitter.
    pub jittered: bool,
    /// Whether noise adaptation changed R or Q.
    pub adapting: bool,
    /// Whether the robust update re-admitted a channel it had set aside
    /// for too long (SPEC §4.7).
    pub readmitted: bool,
}

impl UpdateReport {
    /// The report of a step with no channel present: predict only.
    pub fn predict_only() -> Self {
        Self {
            inflation: 1.0,
            ..Self::default()
        }
    }

    /// The report of a single, non-robust Kalman-type update.
    pub fn kalman(nis: f64, jittered: bool) -> Self {
        Self {
            nis: Some(nis),
            iterations: 1,
            inflation: 1.0,
            jittered,
            adapting: false,
            readmitted: false,
        }
    }
}

/// A filter step that could not be completed: a covariance was not positive
/// definite even after jitter (SPEC §4.6). The filter's state is left as it
/// was before the failing call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilterError {
    /// The state covariance (or its factor) could not be factorised.
    StateCovariance,
    /// The innovation covariance could not be factorised.
    InnovationCovariance,
}

impl fmt::Display for FilterError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FilterError::StateCovariance => f.write_str("state covariance is not positive definite"),
            FilterError::InnovationCovariance => {
                f.write_str("innovation covariance is not positive definite")
            }
        }
    }
}

impl std::error::Error for FilterError {}

/// The interface of every filter in the family: the same predict/update
/// cycle on a [`Model`] with `N` states and `M` channels.
pub trait Filter<const N: usize, const M: usize> {
    /// Time update over `dt` seconds with the previous sample's inputs.
    /// Returns whether a Cholesky needed jitter.
    fn predict<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        dt: f64,
    ) -> Result<bool, FilterError>;

    /// Measurement update with the current sample's inputs. `dt` is the
    /// interval just predicted over (the adaptive filters store Q as a rate).
    fn update<Mo: Model<N, M>>(
        &mut self,
        model: &Mo,
        input: &Mo::Input,
        measurement: &Measurement<M>,
        dt: f64,
    ) -> Result<UpdateReport, FilterError>;

    /// The state estimate.
    fn state(&self) -> SVector<f64, N>;

    /// The state covariance.
    fn covariance(&self) -> SMatrix<f64, N, N>;

    /// Restarts from `state` and `covariance`, forgetting any adaptation.
    fn reset(&mut self, state: SVector<f64, N>, covariance: SMatrix<f64, N, N>);

    /// Replaces the covariance only (SPEC §4.6 COV_RESET), keeping the state
    /// and the adapted noise.
    fn reset_covariance(&mut self, covariance: SMatrix<f64, N, N>);

    /// Replaces the state only, keeping the covariance and adapted noise.
    fn set_state(&mut self, state: SVector<f64, N>);

    /// Pauses or resumes noise adaptation (low-speed mode, SPEC §4.6).
    fn set_adaptation_paused(&mut self, _paused: bool) {}
}

/// The 2n cubature points `x ± √n·S·e_j`, SPEC §4 (P10–P11), stored as two matrices
/// whose columns are the `+` and `−` points.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CubaturePoints<const N: usize> {
    pub plus: SMatrix<f64, N, N>,
    pub minus: SMatrix<f64, N, N>,
}

impl<const N: usize> CubaturePoints<N> {
    /// Points around `mean` with the lower factor `factor` of the covariance.
    #[inline(always)]
    pub fn new(mean: &SVector<f64, N>, factor: &SMatrix<f64, N, N>) -> Self {
        let spread = factor * (N as f64).sqrt();
        let mut plus = spread;
        let mut minus = -spread;
        for j in 0..N {
            let mut p = plus.column_mut(j);
            p += mean;
            let mut m = minus.column_mut(j);
            m += mean;
        }
        Self { plus, minus }
    }

    /// Each point mapped through `g`.
    #[inline(always)]
    pub fn map<const R: usize>(&self, g: impl Fn(&SVector<f64, N>) -> SVector<f64, R>) -> PointImages<R, N> {
        let mut plus = SMatrix::<f64, R, N>::zeros();
        let mut minus = SMatrix::<f64, R, N>::zeros();
        for j in 0..N {
            plus.set_column(j, &g(&self.plus.column(j).into_owned()));
            minus.set_column(j, &g(&self.minus.column(j).into_owned()));
        }
        PointImages { plus, minus }
    }

    /// The points' deviations from `centre`.
    #[inline(always)]
    pub fn deviations(&self, centre: &SVector<f64, N>) -> PointImages<N, N> {
        PointImages {
            plus: subtract_columns(&self.plus, centre),
            minus: subtract_columns(&self.minus, centre),
        }
    }
}

/// Images of the 2n cubature points (in an R-dimensional space), or their
/// deviations from a mean.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PointImages<const R: usize, const N: usize> {
    pub plus: SMatrix<f64, R, N>,
    pub minus: SMatrix<f64, R, N>,
}

impl<const R: usize, const N: usize> PointImages<R, N> {
    /// The equal-weight mean, SPEC §4.1 (P13, P17).
    #[inline(always)]
    pub fn mean(&self) -> SVector<f64, R> {
        let mut sum = SVector::<f64, R>::zeros();
        for j in 0..N {
            sum += self.plus.column(j);
            sum += self.minus.column(j);
        }
        sum * (1.0 / (2 * N) as f64)
    }

    /// Deviations from `centre`.
    #[inline(always)]
    pub fn centred(&self, centre: &SVector<f64, R>) -> PointImages<R, N> {
        PointImages {
            plus: subtract_columns(&self.plus, centre),
            minus: subtract_columns(&self.minus, centre),
        }
    }

    /// `(1/2n)·Σ a_i·b_iᵀ` over the points: the centred covariance form of
    /// SPEC §4.1 when `self` and `other` are deviations.
    #[inline(always)]
    pub fn cross<const C: usize>(&self, other: &PointImages<C, N>) -> SMatrix<f64, R, C> {
        (self.plus * other.plus.transpose() + self.minus * other.minus.transpose()) * (1.0 / (2 * N) as f64)
    }

    /// The deviations scaled by `1/√(2n)`, the weighted-deviation blocks of
    /// the square-root filters (SPEC §4.2), as `(plus, minus)`.
    #[inline(always)]
    pub fn weighted(&self) -> PointImages<R, N> {
        let w = 1.0 / ((2 * N) as f64).sqrt();
        PointImages {
            plus: self.plus * w,
            minus: self.minus * w,
        }
    }
}

fn subtract_columns<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    v: &SVector<f64, R>,
) -> SMatrix<f64, R, C> {
    let mut out = *m;
    for j in 0..C {
        let mut col = out.column_mut(j);
        col -= v;
    }
    out
}
