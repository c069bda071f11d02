//! Pacejka Magic Formula lateral tyre per axle (SPEC §5):
//! `F_y = D·sin(C·atan(Bα − E(Bα − atan Bα)))` with `D = μ·F_z`.
//!
//! **Calibration.** `C` and `E` are shape constants ([`TyreShape`], defaults
//! C = 1.3, E = −1.0: peak at ≈ 10° slip on the front axle, ≈ 6.5° on the
//! rear at the default loads, and the force falls to ≈ 89 % of the peak at
//! large slip). `B` is chosen per axle so that the small-slip cornering
//! stiffness `B·C·D` at the axle's *static* load equals the vehicle's nominal
//! cornering stiffness (the value the estimator uses, SPEC §1).
//!
//! **Friction dependence.** With the default
//! [`StiffnessVsFriction::Constant`] (brush-model behaviour) `B` is computed
//! with the road's own μ, so the small-slip stiffness at static load is the
//! nominal one on every road and only the saturation level `D = μ·F_z` drops
//! on wet or snow. With [`StiffnessVsFriction::ProportionalToFriction`] `B`
//! is computed once with dry μ = 0.9, so the stiffness scales with μ/0.9 as
//! well (a harsher model error for the filter on low-μ roads). In both cases
//! the stiffness at a dynamic load `F_z` is proportional to `F_z`.
//!
//! **Relaxation** (SPEC §5.8). The Magic Formula gives the steady-state
//! force; a real tyre builds its force up over a rolling distance, the
//! relaxation length σ ([`TyreShape::relaxation_length`], default 0.45 m):
//! `dF/dt = (u/σ)·(F_ss(α) − F)`, integrated by the truth model
//! ([`crate::vehicle`]). σ = 0 gives instantaneous forces.

use crate::error::{check_positive, check_range, SimError};
use std::fmt;
use std::str::FromStr;

/// Friction coefficient of the dry road, the reference for
/// [`StiffnessVsFriction::ProportionalToFriction`].
pub const DRY_FRICTION: f64 = 0.9;

/// How the small-slip cornering stiffness depends on the road friction μ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StiffnessVsFriction {
    /// Stiffness independent of μ (brush model): only the peak force scales
    /// with μ. The default.
    #[default]
    Constant,
    /// Stiffness proportional to μ / 0.9 (B fixed at its dry-road value).
    ProportionalToFriction,
}

impl StiffnessVsFriction {
    /// The names accepted by [`FromStr`].
    pub const NAMES: &'static [&'static str] = &["constant", "proportional"];
}

impl fmt::Display for StiffnessVsFriction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StiffnessVsFriction::Constant => "constant",
            StiffnessVsFriction::ProportionalToFriction => "proportional",
        })
    }
}

impl FromStr for StiffnessVsFriction {
    type Err = SimError;
    fn from_str(text: &str) -> Result<Self, SimError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "constant" => Ok(StiffnessVsFriction::Constant),
            "proportional" => Ok(StiffnessVsFriction::ProportionalToFriction),
            _ => Err(SimError::UnknownName {
                kind: "stiffness-vs-friction model",
                given: text.to_string(),
                valid: Self::NAMES,
            }),
        }
    }
}

/// Default tyre relaxation length σ (m): a passenger-car tyre builds its
/// lateral force over roughly half a metre of rolling (0.3–0.6 m is typical).
pub const DEFAULT_RELAXATION_LENGTH: f64 = 0.45;

/// Largest accepted relaxation length (m).
pub const MAX_RELAXATION_LENGTH: f64 = 5.0;

/// Shape constants of the Magic Formula and the relaxation length, shared
/// by both axles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TyreShape {
    /// Shape factor C (dimensionless, 0 < C < 2; the peak exists for C > 1).
    pub shape_factor: f64,
    /// Curvature factor E (dimensionless, E ≤ 1).
    pub curvature_factor: f64,
    /// How the stiffness varies with road friction.
    pub stiffness_vs_friction: StiffnessVsFriction,
    /// Relaxation length σ of the lateral force (m, SPEC §5.8): the force
    /// follows its steady-state value with time constant σ/u. 0 makes the
    /// forces instantaneous. Default [`DEFAULT_RELAXATION_LENGTH`] (0.45 m).
    pub relaxation_length: f64,
}

impl Default for TyreShape {
    fn default() -> Self {
        Self {
            shape_factor: 1.3,
            curvature_factor: -1.0,
            stiffness_vs_friction: StiffnessVsFriction::Constant,
            relaxation_length: DEFAULT_RELAXATION_LENGTH,
        }
    }
}

impl TyreShape {
    /// Checks the ranges (1 < C < 2 so that the curve has a peak, E ≤ 1 and
    /// finite so that it is monotonic up to the peak, 0 ≤ σ ≤ 5 m). That σ
    /// is long enough for the integration step is checked by
    /// [`crate::Scenario::validate`].
    pub fn validate(&self) -> Result<(), SimError> {
        check_range(
            "tyre.shape_factor",
            self.shape_factor,
            1.0 + 1e-9,
            2.0 - 1e-9,
            "a number strictly between 1 and 2 (typical lateral value 1.3)",
        )?;
        check_range(
            "tyre.curvature_factor",
            self.curvature_factor,
            -10.0,
            1.0,
            "a number in [-10, 1] (typical lateral values -2 .. 0.5)",
        )?;
        check_range(
            "tyre.relaxation_length",
            self.relaxation_length,
            0.0,
            MAX_RELAXATION_LENGTH,
            "a finite length in [0, 5] (m; passenger cars 0.3–0.6, 0 = instantaneous forces)",
        )
    }
}

/// The Magic Formula of one axle: `F_y(α, F_z) = μF_z·sin(C·atan(Bα − E(Bα − atan Bα)))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PacejkaAxle {
    /// Stiffness factor B (1/rad).
    pub stiffness_factor: f64,
    /// Shape factor C.
    pub shape_factor: f64,
    /// Curvature factor E.
    pub curvature_factor: f64,
    /// Road friction μ (peak factor D = μ·F_z).
    pub friction: f64,
}

impl PacejkaAxle {
    /// Calibrates B so that `B·C·μ_ref·F_z,static = nominal_stiffness`, with
    /// `μ_ref` the road μ ([`StiffnessVsFriction::Constant`]) or the dry μ
    /// ([`StiffnessVsFriction::ProportionalToFriction`]).
    pub fn calibrate(
        nominal_stiffness: f64,
        static_load: f64,
        friction: f64,
        shape: &TyreShape,
    ) -> Result<Self, SimError> {
        check_positive(
            "tyre.nominal_stiffness",
            nominal_stiffness,
            "a finite cornering stiffness > 0 (N/rad)",
        )?;
        check_positive("tyre.static_load", static_load, "a finite axle load > 0 (N)")?;
        check_positive("road.friction", friction, "a finite friction coefficient > 0")?;
        shape.validate()?;
        let reference_friction = match shape.stiffness_vs_friction {
            StiffnessVsFriction::Constant => friction,
            StiffnessVsFriction::ProportionalToFriction => DRY_FRICTION,
        };
        Ok(Self {
            stiffness_factor: nominal_stiffness / (shape.shape_factor * reference_friction * static_load),
            shape_factor: shape.shape_factor,
            curvature_factor: shape.curvature_factor,
            friction,
        })
    }

    /// Lateral force (N) at slip angle `slip` (rad, positive slip gives a
    /// positive force) and normal load `normal_load` (N; negative loads are
    /// treated as zero: the wheel has lifted).
    pub fn lateral_force(&self, slip: f64, normal_load: f64) -> f64 {
        let peak = self.friction * normal_load.max(0.0);
        let scaled_slip = self.stiffness_factor * slip;
        let argument = scaled_slip - self.curvature_factor * (scaled_slip - scaled_slip.atan());
        peak * (self.shape_factor * argument.atan()).sin()
    }

    /// Small-slip cornering stiffness `B·C·D` (N/rad) at `normal_load`.
    pub fn cornering_stiffness(&self, normal_load: f64) -> f64 {
        self.stiffness_factor * self.shape_factor * self.friction * normal_load.max(0.0)
    }

    /// Slip angle (rad) at which the force peaks: `C·atan(x − E(x − atan x)) = π/2`
    /// solved for `x = Bα` by bisection.
    pub fn peak_slip(&self) -> f64 {
        let target = (std::f64::consts::FRAC_PI_2 / self.shape_factor).tan();
        let argument = |x: f64| x - self.curvature_factor * (x - x.atan());
        let (mut low, mut high) = (0.0_f64, 1.0_f64);
        while argument(high) < target && high < 1e6 {
            high *= 2.0;
        }
        for _ in 0..100 {
            let mid = 0.5 * (low + high);
            if argument(mid) < target {
                low = mid;
            } else {
                high = mid;
            }
        }
        0.5 * (low + high) / self.stiffness_factor
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRONT_LOAD: f64 = 1500.0 * 9.81 * 1.6 / 2.8;

    #[test]
    fn slope_at_zero_equals_nominal_stiffness_on_every_road() {
        for friction in [0.9, 0.5, 0.3] {
            let axle =
                PacejkaAxle::calibrate(100_000.0, FRONT_LOAD, friction, &TyreShape::default()).unwrap();
            let step = 1e-7;
            let slope =
                (axle.lateral_force(step, FRONT_LOAD) - axle.lateral_force(-step, FRONT_LOAD)) / (2.0 * step);
            assert!(
                (slope / 100_000.0 - 1.0).abs() < 1e-6,
                "mu {friction}: slope {slope}"
            );
            assert!((axle.cornering_stiffness(FRONT_LOAD) / 100_000.0 - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn proportional_model_scales_stiffness_with_friction() {
        let shape = TyreShape {
            stiffness_vs_friction: StiffnessVsFriction::ProportionalToFriction,
            ..TyreShape::default()
        };
        let snow = PacejkaAxle::calibrate(100_000.0, FRONT_LOAD, 0.3, &shape).unwrap();
        let ratio = snow.cornering_stiffness(FRONT_LOAD) / 100_000.0;
        assert!((ratio - 0.3 / 0.9).abs() < 1e-12, "ratio {ratio}");
    }

    #[test]
    fn force_saturates_at_friction_limit_and_is_odd() {
        let axle = PacejkaAxle::calibrate(100_000.0, FRONT_LOAD, 0.9, &TyreShape::default()).unwrap();
        let peak_slip = axle.peak_slip();
        let peak = axle.lateral_force(peak_slip, FRONT_LOAD);
        assert!((peak / (0.9 * FRONT_LOAD) - 1.0).abs() < 1e-9);
        assert!(axle.lateral_force(peak_slip * 0.9, FRONT_LOAD) < peak);
        assert!(axle.lateral_force(peak_slip * 1.1, FRONT_LOAD) < peak);
        assert!(peak_slip > 0.1 && peak_slip < 0.25, "peak slip {peak_slip}");
        for slip in [0.01, 0.1, 0.5] {
            let left = axle.lateral_force(slip, FRONT_LOAD);
            assert_eq!(left, -axle.lateral_force(-slip, FRONT_LOAD));
        }
        assert_eq!(axle.lateral_force(0.1, -5.0), 0.0);
    }

    #[test]
    fn invalid_shape_and_friction_are_rejected() {
        let bad = TyreShape {
            shape_factor: 2.5,
            ..TyreShape::default()
        };
        assert!(PacejkaAxle::calibrate(1e5, FRONT_LOAD, 0.9, &bad).is_err());
        assert!(PacejkaAxle::calibrate(1e5, FRONT_LOAD, 0.0, &TyreShape::default()).is_err());
        assert!(PacejkaAxle::calibrate(1e5, FRONT_LOAD, f64::NAN, &TyreShape::default()).is_err());
        for relaxation_length in [-0.1, f64::NAN, 6.0] {
            let bad = TyreShape {
                relaxation_length,
                ..TyreShape::default()
            };
            let error = bad.validate().unwrap_err().to_string();
            assert!(error.contains("tyre.relaxation_length"), "{error}");
        }
        let error = "bogus".parse::<StiffnessVsFriction>().unwrap_err();
        assert!(error.to_string().contains("constant, proportional"));
    }
}
