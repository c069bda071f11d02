//! Filter kinds and every tuning option of SPEC §4.3–4.4, each a typed field
//! with a documented default and a validation that says what to change.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// The filters of SPEC §4, named as in configs, on the wire and on every
/// command line.
///
/// ```
/// use sideslip_estimator::FilterKind;
/// let kind: FilterKind = "imcc-aickf".parse().unwrap();
/// assert_eq!(kind, FilterKind::default());
/// assert!("kalman".parse::<FilterKind>().unwrap_err().to_string().contains("imcc-aickf-sqrt"));
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// Cubature Kalman filter (SPEC §4.1).
    Ckf,
    /// Square-root CKF (SPEC §4.2).
    Srckf,
    /// Maximum-correntropy CKF: the IMCC update with one iteration.
    MccCkf,
    /// Iterated maximum-correntropy CKF (SPEC §4.3).
    ImccCkf,
    /// Adaptive iterated CKF: CKF update plus noise adaptation (SPEC §4.4).
    Aickf,
    /// The paper's filter: IMCC update plus noise adaptation.
    #[default]
    ImccAickf,
    /// The paper's filter in square-root form.
    ImccAickfSqrt,
    /// Extended Kalman filter with analytic Jacobians (SPEC §4.5).
    Ekf,
    /// Unscented Kalman filter, scaled unscented transform (SPEC §4.5).
    Ukf,
}

impl FilterKind {
    /// Every kind, in the order of SPEC §4.
    pub const ALL: [FilterKind; 9] = [
        FilterKind::Ckf,
        FilterKind::Srckf,
        FilterKind::MccCkf,
        FilterKind::ImccCkf,
        FilterKind::Aickf,
        FilterKind::ImccAickf,
        FilterKind::ImccAickfSqrt,
        FilterKind::Ekf,
        FilterKind::Ukf,
    ];

    /// The kind's name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FilterKind::Ckf => "ckf",
            FilterKind::Srckf => "srckf",
            FilterKind::MccCkf => "mcc-ckf",
            FilterKind::ImccCkf => "imcc-ckf",
            FilterKind::Aickf => "aickf",
            FilterKind::ImccAickf => "imcc-aickf",
            FilterKind::ImccAickfSqrt => "imcc-aickf-sqrt",
            FilterKind::Ekf => "ekf",
            FilterKind::Ukf => "ukf",
        }
    }
}

impl fmt::Display for FilterKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FilterKind {
    type Err = ConfigError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FilterKind::ALL
            .into_iter()
            .find(|kind| kind.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = FilterKind::ALL.iter().map(|k| k.name()).collect();
                ConfigError::new(
                    "kind",
                    format!("unknown filter kind `{s}`; use one of: {}", names.join(", ")),
                )
            })
    }
}

/// How the correntropy kernel weighs the measurement (SPEC §4.3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelShape {
    /// The paper's form: one kernel on the Mahalanobis norm of the whole
    /// innovation, one inflation λ for all channels, capped per channel by
    /// the channel's own agreement with the model (SPEC §4.7).
    #[default]
    Joint,
    /// One kernel per whitened channel (Chen et al. 2017), so an outlier on
    /// one sensor does not down-weight the others.
    PerChannel,
}

/// The kernel width σ (SPEC §4.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelWidth {
    /// A fixed σ.
    Fixed {
        /// Kernel width σ (dimensionless, on Mahalanobis distances).
        sigma: f64,
    },
    /// `σ_k = max(min_sigma, scale·√median(d_r² over the window))`.
    Adaptive {
        /// The constant c.
        scale: f64,
        /// The floor σ_min.
        min_sigma: f64,
    },
}

/// Default: adaptive, c = 2, σ_min = 1 — chosen by the sweep in
/// `results/sweep.md`. SPEC §4.3 names the paper's fixed σ; the sweep shows
/// a fixed σ locking the filter out of every measurement near the friction
/// limit (wet double lane change: yaw-rate RMSE ten times the CKF's), which
/// the adaptive width, scaled to the recent innovations, avoids.
impl Default for KernelWidth {
    fn default() -> Self {
        KernelWidth::Adaptive {
            scale: 2.0,
            min_sigma: 1.0,
        }
    }
}

/// Options of the iterated maximum-correntropy update (SPEC §4.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorrentropyConfig {
    /// Most Gauss–Newton iterations J (default 3; `mcc-ckf` always uses 1).
    pub max_iterations: u32,
    /// Relative step ε that ends the iterations early (default 1e-6).
    pub tolerance: f64,
    /// Lower clamp of the inflation λ (default 1: never trust a measurement
    /// more than its nominal R).
    pub lambda_min: f64,
    /// Upper clamp of λ (default 1e8: a gross outlier is ignored).
    pub lambda_max: f64,
    /// Joint (the paper's) or per-channel (default) kernel.
    pub kernel: KernelShape,
    /// Fixed or adaptive σ.
    pub kernel_width: KernelWidth,
    /// The agreement gate γ of SPEC §4.7. A channel's agreement is its own
    /// normalised innovation squared `a_j = v_j²/(P⁰_zz,jj + R⁰_jj)`, with
    /// the configured (not adapted) R⁰. A channel with `a_j ≤ γ` keeps its
    /// nominal weight λ_min whatever the other channels do; one with
    /// `a_j > γ` is never weighted below what `a_j` alone warrants (its λ is
    /// the kernel's, capped by the kernel of `a_j`). Default 9, a 3σ gate;
    /// 0 keeps only the cap.
    pub agreement_gate: f64,
    /// The longest a channel stays set aside (λ_j ≥ 10 on consecutive
    /// updates) before it is re-admitted with its nominal weight and the
    /// covariance inflated to match its innovation (SPEC §4.7), s (default
    /// 0.5): a bound on the time the filter dead-reckons past a sensor.
    pub readmit_after: f64,
}

impl Default for CorrentropyConfig {
    fn default() -> Self {
        Self {
            max_iterations: 3,
            tolerance: 1e-6,
            lambda_min: 1.0,
            lambda_max: 1e8,
            // Per channel: on the real logs (results/defaults.md) the joint
            // kernel set a good gyro aside whenever a_y disagreed with the
            // model; one kernel per channel keeps the gyro.
            kernel: KernelShape::PerChannel,
            kernel_width: KernelWidth::default(),
            agreement_gate: 9.0,
            readmit_after: 0.5,
        }
    }
}

/// How the adaptation remembers past residuals (SPEC §4.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Memory {
    /// A sliding window of the last `window` samples (SPEC §4.4, the paper's P35).
    #[default]
    Window,
    /// Sage–Husa fading memory: each older sample counts `fading` times
    /// less (typically 0.97).
    SageHusa {
        /// The fading factor b in (0, 1).
        fading: f64,
    },
}

/// Options of the noise adaptation (SPEC §4.4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptationConfig {
    /// Adapt R by SPEC §4.4 (P37). Default off: on the real logs the residual-based R
    /// learned the model error's correlation between the gyro and a_y and
    /// set the gyro aside (yaw-rate RMSE 7× the CKF's on the race track even
    /// with R floored at its nominal value; results/defaults.md). Turn it on
    /// to make `aickf` and `imcc-aickf*` adapt R.
    pub adapt_r: bool,
    /// Keep only the diagonal of the adapted R (default on, SPEC §4.7): the
    /// three sensors' noises are independent, and the cross-correlation of
    /// the post-fit residuals is model error (a linear tyre's a_y
    /// prediction), which a full R would let pull the gyro's estimate
    /// towards a_y. Off gives the paper's full SPEC §4.4 (P37).
    pub diagonal_r: bool,
    /// Adapt Q by SPEC §4.4 (P36). Default off: on independent truth it raised the β
    /// error (SPEC §4.4).
    pub adapt_q: bool,
    /// The window M, samples (default 30). Adaptation starts once this many
    /// samples have been seen, for either memory.
    pub window: u32,
    /// Weight each sample by its final kernel value L_r; false (default) is
    /// the paper's unweighted form, which scored better in the sweep
    /// (`results/sweep.md`) once R has a ceiling.
    pub weighted: bool,
    /// Sliding window (default) or Sage–Husa fading memory.
    pub memory: Memory,
    /// Absolute floors of the diagonal of R, per channel (unit²).
    pub r_floor: [f64; 3],
    /// Absolute ceilings of the diagonal of R, per channel (unit²); default
    /// twice the nominal variances.
    pub r_ceiling: [f64; 3],
    /// Absolute floors of the diagonal of the Q rate, per state (unit²/s).
    pub q_floor: [f64; 3],
    /// Absolute ceilings of the diagonal of the Q rate, per state (unit²/s).
    pub q_ceiling: [f64; 3],
}

impl Default for AdaptationConfig {
    fn default() -> Self {
        Self {
            adapt_r: false,
            diagonal_r: true,
            adapt_q: false,
            window: 30,
            weighted: false,
            memory: Memory::Window,
            r_floor: [1e-8, 1e-5, 1e-5],
            // Twice the default R: residual-based adaptation under model
            // error otherwise inflates R without bound and the filter stops
            // listening to its sensors (results/sweep.md).
            r_ceiling: [5e-5, 2.0, 5e-3],
            q_floor: [1e-8, 1e-8, 1e-8],
            q_ceiling: [10.0, 10.0, 100.0],
        }
    }
}

/// Parameters of the scaled unscented transform (SPEC §4.5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UnscentedConfig {
    /// Spread α (default 1).
    pub alpha: f64,
    /// Prior-knowledge β (default 2, Gaussian).
    pub beta: f64,
    /// Secondary scaling κ (default 1: all weights positive for n = 3).
    pub kappa: f64,
}

impl Default for UnscentedConfig {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 2.0,
            kappa: 1.0,
        }
    }
}

/// Everything that tunes one filter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// Which filter (default `imcc-aickf`).
    pub kind: FilterKind,
    /// Diagonal of the process noise rate Q_rate for [r, β, u], unit²/s;
    /// `Q_k = Q_rate·dt` (SPEC §3). Default [1e-2, 1e-4, 1e-4]: the yaw
    /// rate and β carry the dynamics the model leaves out (load transfer,
    /// bank, tyre relaxation, drive torque), about 0.1 rad/s and 0.01 rad
    /// per √s; chosen on real logs and the simulator together
    /// (results/defaults.md).
    pub process_noise: [f64; 3],
    /// Diagonal of the measurement noise R for [r, a_y, u], unit². Default
    /// [(0.005 rad/s)², (1 m/s²)², (0.05 m/s)²]: the gyro and speed at
    /// their sensor noise (SPEC §5), a_y at the single track's error on a
    /// real car (about 1 m/s² near the limit), not at the accelerometer's
    /// own noise (results/defaults.md).
    pub measurement_noise: [f64; 3],
    /// Diagonal of P₀ for [r, β, u], unit².
    pub initial_covariance: [f64; 3],
    /// The stiffness-scale state's noise (SPEC §1.6), used only by vehicles
    /// with `augment = "stiffness-scale"`.
    pub augmented: AugmentedNoise,
    /// The IMCC update's options (used by `mcc-ckf`, `imcc-*`).
    pub correntropy: CorrentropyConfig,
    /// The noise adaptation's options (used by `aickf`, `imcc-aickf*`).
    pub adaptation: AdaptationConfig,
    /// The UKF's options.
    pub unscented: UnscentedConfig,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            kind: FilterKind::default(),
            process_noise: [1e-2, 1e-4, 1e-4],
            measurement_noise: [0.005 * 0.005, 1.0, 0.05 * 0.05],
            initial_covariance: [1e-4, 2.5e-3, 1e-2],
            augmented: AugmentedNoise::default(),
            correntropy: CorrentropyConfig::default(),
            adaptation: AdaptationConfig::default(),
            unscented: UnscentedConfig::default(),
        }
    }
}

/// The random walk of the log stiffness scale ζ (SPEC §1.6).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentedNoise {
    /// Q rate of ζ, 1/s (default 1e-5).
    pub process_noise: f64,
    /// Prior variance of ζ, which every reset restores (default 0.09).
    pub initial_variance: f64,
}

/// Default: Q rate 1e-5/s (the scale drifts about 0.3 % per √s: it follows
/// tyres and roads over minutes, not manoeuvres), prior variance 0.09 (σ of
/// ζ 0.3, the scale within 0.74–1.35 at 1σ); chosen on both real data sets
/// and the simulator (results/defaults.md, addendum on the stiffness scale).
impl Default for AugmentedNoise {
    fn default() -> Self {
        Self {
            process_noise: 1e-5,
            initial_variance: 0.09,
        }
    }
}

/// A configuration value that cannot be used, with the field's name and
/// what to do about it.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    /// The field, as named in configs (`correntropy.lambda_max`, …).
    pub field: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl ConfigError {
    /// A new error for `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "invalid `{}`: {}", self.field, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// `Ok` when `value` is finite and strictly positive.
pub(crate) fn positive(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            field,
            format!("{value} must be a finite number greater than zero"),
        ))
    }
}

fn positive_all(field: &str, values: &[f64; 3]) -> Result<(), ConfigError> {
    for (i, v) in values.iter().enumerate() {
        positive(&format!("{field}[{i}]"), *v)?;
    }
    Ok(())
}

impl FilterConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive_all("process_noise", &self.process_noise)?;
        positive_all("measurement_noise", &self.measurement_noise)?;
        positive_all("initial_covariance", &self.initial_covariance)?;
        positive("augmented.process_noise", self.augmented.process_noise)?;
        positive("augmented.initial_variance", self.augmented.initial_variance)?;
        let c = &self.correntropy;
        if !(1..=50).contains(&c.max_iterations) {
            return Err(ConfigError::new(
                "correntropy.max_iterations",
                format!("{} must be between 1 and 50", c.max_iterations),
            ));
        }
        positive("correntropy.tolerance", c.tolerance)?;
        if !(c.lambda_min.is_finite() && c.lambda_min >= 1.0) {
            return Err(ConfigError::new(
                "correntropy.lambda_min",
                format!(
                    "{} must be at least 1 (a measurement is never trusted more than its R)",
                    c.lambda_min
                ),
            ));
        }
        if !(c.lambda_max.is_finite() && c.lambda_max >= c.lambda_min) {
            return Err(ConfigError::new(
                "correntropy.lambda_max",
                format!(
                    "{} must be finite and at least lambda_min = {}",
                    c.lambda_max, c.lambda_min
                ),
            ));
        }
        match c.kernel_width {
            KernelWidth::Fixed { sigma } => positive("correntropy.kernel_width.sigma", sigma)?,
            KernelWidth::Adaptive { scale, min_sigma } => {
                positive("correntropy.kernel_width.scale", scale)?;
                positive("correntropy.kernel_width.min_sigma", min_sigma)?;
            }
        }
        if !(c.agreement_gate.is_finite() && c.agreement_gate >= 0.0) {
            return Err(ConfigError::new(
                "correntropy.agreement_gate",
                format!(
                    "{} must be a finite number ≥ 0 (a normalised innovation squared; 9 is a 3σ gate, 0 turns the gate off)",
                    c.agreement_gate
                ),
            ));
        }
        if !(c.readmit_after.is_finite() && c.readmit_after > 0.0 && c.readmit_after <= 3600.0) {
            return Err(ConfigError::new(
                "correntropy.readmit_after",
                format!(
                    "{} must be a time in seconds, greater than 0 and at most 3600 (default 0.5)",
                    c.readmit_after
                ),
            ));
        }
        let a = &self.adaptation;
        if !(2..=10_000).contains(&a.window) {
            return Err(ConfigError::new(
                "adaptation.window",
                format!("{} must be between 2 and 10000 samples", a.window),
            ));
        }
        if let Memory::SageHusa { fading } = a.memory {
            if !(fading > 0.0 && fading < 1.0) {
                return Err(ConfigError::new(
                    "adaptation.memory.fading",
                    format!("{fading} must be strictly between 0 and 1 (0.97 is typical)"),
                ));
            }
        }
        for (name, floor, ceiling) in [
            ("adaptation.r_floor", &a.r_floor, &a.r_ceiling),
            ("adaptation.q_floor", &a.q_floor, &a.q_ceiling),
        ] {
            positive_all(name, floor)?;
            for i in 0..3 {
                if !(ceiling[i].is_finite() && ceiling[i] >= floor[i]) {
                    return Err(ConfigError::new(
                        name.replace("floor", "ceiling") + &format!("[{i}]"),
                        format!(
                            "{} must be finite and at least the floor {}",
                            ceiling[i], floor[i]
                        ),
                    ));
                }
            }
        }
        let u = &self.unscented;
        positive("unscented.alpha", u.alpha)?;
        if !(u.beta.is_finite() && u.beta >= 0.0) {
            return Err(ConfigError::new(
                "unscented.beta",
                format!("{} must be finite and ≥ 0", u.beta),
            ));
        }
        if !(u.kappa.is_finite() && 3.0 + u.kappa > 0.0 && u.alpha * u.alpha * (3.0 + u.kappa) > 0.0) {
            return Err(ConfigError::new(
                "unscented.kappa",
                format!("{} must be finite and > −3", u.kappa),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_kinds_round_trip() {
        FilterConfig::default().validate().unwrap();
        for kind in FilterKind::ALL {
            assert_eq!(kind.name().parse::<FilterKind>().unwrap(), kind);
            let json = format!("\"{}\"", kind.name());
            let via_serde: FilterKind = serde_json_like(&json);
            assert_eq!(via_serde, kind);
        }
    }

    /// serde's kebab-case names must equal `name()`: checked through the
    /// postcard-independent `serde::de::value` deserializer.
    fn serde_json_like(quoted: &str) -> FilterKind {
        use serde::de::{value::StrDeserializer, IntoDeserializer};
        let name = quoted.trim_matches('"');
        let de: StrDeserializer<'_, serde::de::value::Error> = name.into_deserializer();
        FilterKind::deserialize(de).unwrap()
    }

    #[test]
    fn validation_names_the_field() {
        let mut c = FilterConfig::default();
        c.correntropy.lambda_min = 0.5;
        assert_eq!(c.validate().unwrap_err().field, "correntropy.lambda_min");
        let mut c = FilterConfig::default();
        c.measurement_noise[1] = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "measurement_noise[1]");
        let mut c = FilterConfig::default();
        c.adaptation.memory = Memory::SageHusa { fading: 1.0 };
        assert_eq!(c.validate().unwrap_err().field, "adaptation.memory.fading");
        let mut c = FilterConfig::default();
        c.adaptation.r_ceiling[2] = 1e-9;
        assert_eq!(c.validate().unwrap_err().field, "adaptation.r_ceiling[2]");
        let mut c = FilterConfig::default();
        c.correntropy.max_iterations = 0;
        assert!(c.validate().unwrap_err().to_string().contains("between 1 and 50"));
        for readmit_after in [0.0, -1.0, f64::INFINITY, f64::NAN] {
            let mut c = FilterConfig::default();
            c.correntropy.readmit_after = readmit_after;
            assert_eq!(c.validate().unwrap_err().field, "correntropy.readmit_after");
        }
        for gate in [-1.0, f64::INFINITY, f64::NAN] {
            let mut c = FilterConfig::default();
            c.correntropy.agreement_gate = gate;
            assert_eq!(c.validate().unwrap_err().field, "correntropy.agreement_gate");
        }
        let mut c = FilterConfig::default();
        c.correntropy.agreement_gate = 0.0;
        c.validate().unwrap();
    }
}
