//! The lateral force law of an axle's tyres (SPEC §1.4): the linear tyre of
//! the paper, or the Fiala brush tyre that saturates at the road friction
//! μ·F_z, each with its slope ∂F_y/∂α for the EKF's Jacobians.
//!
//! The slip angle α follows the single track's convention (SPEC §1): the
//! force opposes it, `F_y = −C·α` for small α.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::config::ConfigError;

/// Standard gravity g, m/s² (the value the simulator uses).
pub const GRAVITY: f64 = 9.81;

/// Which lateral force law the model's axles follow (SPEC §1.4), named as
/// in configs and on every command line.
///
/// ```
/// use sideslip_estimator::TyreModel;
/// assert_eq!("fiala".parse::<TyreModel>().unwrap(), TyreModel::Fiala);
/// assert!("pacejka".parse::<TyreModel>().unwrap_err().to_string().contains("linear, fiala"));
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TyreModel {
    /// `F_y = −C·α` at any slip: the paper's model, SPEC §1.2 (P1–P5).
    #[default]
    Linear,
    /// The Fiala brush tyre: `−C·α` at small slip, saturating smoothly at
    /// `μ·F_z` (SPEC §1.4).
    Fiala,
}

impl TyreModel {
    /// Every model, in wire order.
    pub const ALL: [TyreModel; 2] = [TyreModel::Linear, TyreModel::Fiala];

    /// The model's name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TyreModel::Linear => "linear",
            TyreModel::Fiala => "fiala",
        }
    }
}

impl fmt::Display for TyreModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TyreModel {
    type Err = ConfigError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TyreModel::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| {
            let names: Vec<&str> = TyreModel::ALL.iter().map(|m| m.name()).collect();
            ConfigError::new(
                "vehicle.tyre",
                format!("unknown tyre model `{s}`; use one of: {}", names.join(", ")),
            )
        })
    }
}

/// Static axle loads `(F_zf, F_zr) = (m·g·b/L, m·g·a/L)`, N, with
/// `L = a + b` (SPEC §1.4).
pub fn static_axle_loads(mass: f64, cg_to_front: f64, cg_to_rear: f64) -> (f64, f64) {
    let weight_per_length = mass * GRAVITY / (cg_to_front + cg_to_rear);
    (weight_per_length * cg_to_rear, weight_per_length * cg_to_front)
}

/// One axle's tyre law with its constants worked out once (SPEC §1.4).
///
/// With `ρ = |α|/α_sl` and the sliding slip `α_sl = 3·μ·F_z/C`, the Fiala
/// force is `F_y = −C·α·(1 − ρ + ρ²/3)` for `ρ < 1` (the printed cubic
/// `−Cα + C²|α|α/(3μF_z) − C³α³/(27μ²F_z²)`) and `−sign(α)·μ·F_z` beyond;
/// its slope is `−C·(1 − ρ)²`, then 0. Force and slope are continuous at
/// `α_sl`.
///
/// ```
/// use sideslip_estimator::tyre::AxleTyre;
/// use sideslip_estimator::TyreModel;
/// let axle = AxleTyre::new(TyreModel::Fiala, 100_000.0, 8_000.0, 0.9);
/// assert!((axle.force(1e-4) + 10.0).abs() < 0.01, "linear at small slip");
/// assert_eq!(axle.force(0.5), -0.9 * 8_000.0, "saturated beyond α_sl");
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxleTyre {
    model: TyreModel,
    /// Cornering stiffness C, N/rad.
    stiffness: f64,
    /// `1/α_sl = C/(3·μ·F_z)`, 1/rad.
    inverse_sliding_slip: f64,
    /// The sliding force μ·F_z, N.
    peak_force: f64,
}

impl AxleTyre {
    /// The axle of cornering stiffness `stiffness` (N/rad) under
    /// `normal_load` (N) on a road of friction `friction`.
    pub fn new(model: TyreModel, stiffness: f64, normal_load: f64, friction: f64) -> Self {
        let peak_force = friction * normal_load;
        Self {
            model,
            stiffness,
            inverse_sliding_slip: stiffness / (3.0 * peak_force),
            peak_force,
        }
    }

    /// The cornering stiffness C, N/rad.
    pub(crate) fn stiffness(&self) -> f64 {
        self.stiffness
    }

    /// `1/α_sl`, 1/rad, as [`Self::force`] uses it.
    pub(crate) fn inverse_sliding_slip(&self) -> f64 {
        self.inverse_sliding_slip
    }

    /// The sliding force μ·F_z, N.
    pub(crate) fn peak_force(&self) -> f64 {
        self.peak_force
    }

    /// The lateral force F_y(α), N.
    #[inline]
    pub fn force(&self, slip: f64) -> f64 {
        match self.model {
            TyreModel::Linear => -self.stiffness * slip,
            TyreModel::Fiala => {
                let ratio = slip.abs() * self.inverse_sliding_slip;
                if ratio < 1.0 {
                    -self.stiffness * slip * (1.0 - ratio + ratio * ratio / 3.0)
                } else {
                    -self.peak_force * slip.signum()
                }
            }
        }
    }

    /// The force and its slope `(F_y(α), ∂F_y/∂α)`.
    #[inline]
    pub fn force_and_slope(&self, slip: f64) -> (f64, f64) {
        match self.model {
            TyreModel::Linear => (-self.stiffness * slip, -self.stiffness),
            TyreModel::Fiala => {
                let ratio = slip.abs() * self.inverse_sliding_slip;
                if ratio < 1.0 {
                    let margin = 1.0 - ratio;
                    (
                        -self.stiffness * slip * (1.0 - ratio + ratio * ratio / 3.0),
                        -self.stiffness * margin * margin,
                    )
                } else {
                    (-self.peak_force * slip.signum(), 0.0)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fiala() -> AxleTyre {
        AxleTyre::new(TyreModel::Fiala, 80_000.0, 7_000.0, 0.8)
    }

    #[test]
    fn fiala_matches_the_printed_cubic_and_saturates() {
        let (c, fz, mu): (f64, f64, f64) = (80_000.0, 7_000.0, 0.8);
        let axle = fiala();
        let sliding = 3.0 * mu * fz / c;
        for slip in [-0.2, -0.05, -1e-3, 0.0, 2e-3, 0.03, 0.99 * sliding, sliding, 0.3] {
            let printed = if slip.abs() < sliding {
                -c * slip + c * c / (3.0 * mu * fz) * slip.abs() * slip
                    - c.powi(3) / (27.0 * mu * mu * fz * fz) * slip.powi(3)
            } else {
                -mu * fz * slip.signum()
            };
            assert!((axle.force(slip) - printed).abs() < 1e-9 * fz, "α = {slip}");
            assert_eq!(axle.force_and_slope(slip).0, axle.force(slip));
        }
        // Continuous at α_sl, never beyond μ·F_z.
        assert!((axle.force(sliding * (1.0 - 1e-9)) + mu * fz).abs() < 1e-6);
        for k in -100..=100 {
            assert!(axle.force(f64::from(k) * 0.01).abs() <= mu * fz * (1.0 + 1e-12));
        }
    }

    #[test]
    fn slopes_match_finite_differences() {
        for axle in [fiala(), AxleTyre::new(TyreModel::Linear, 80_000.0, 7_000.0, 0.8)] {
            for slip in [-0.3, -0.08, -0.01, 0.004, 0.05, 0.09, 0.5] {
                let h = 1e-7;
                let numeric = (axle.force(slip + h) - axle.force(slip - h)) / (2.0 * h);
                let (_, slope) = axle.force_and_slope(slip);
                assert!(
                    (slope - numeric).abs() < 1e-4 * 80_000.0,
                    "α = {slip}: {slope} vs {numeric}"
                );
            }
        }
    }

    #[test]
    fn linear_is_the_paper_law_exactly() {
        let axle = AxleTyre::new(TyreModel::Linear, 120_000.0, 1.0, 1.0);
        for slip in [-0.7, 0.0, 0.01, 3.0] {
            assert_eq!(axle.force(slip), -120_000.0 * slip);
        }
    }

    #[test]
    fn static_loads_sum_to_the_weight() {
        let (front, rear) = static_axle_loads(1500.0, 1.2, 1.6);
        assert!((front + rear - 1500.0 * GRAVITY).abs() < 1e-9);
        assert!(
            (front * 1.2 - rear * 1.6).abs() < 1e-9,
            "moments balance about the CG"
        );
    }
}
