//! Per-vehicle configuration as it travels on
//! `{prefix}/v1/vehicles/{id}/config` and sits in config files: vehicle
//! parameters and filter settings (SPEC §1, §4).
//!
//! Every field is an `Option`: a partial config (say, only
//! `filter.kind`) is merged onto the defaults by the service, see
//! [`VehicleConfig::merged_onto`]. The names are those of SPEC §4 and of
//! the estimator. This crate only carries the values; range validation is
//! the service's job. [`VehicleConfig::check_structure`] offers the cheap
//! structural check that every number is finite.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::messages::{UnknownName, PROTOCOL_VERSION};

/// The filter kinds (SPEC §4). Wire names are kebab-case and are the same
/// in configs, on the wire and on every command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// `ckf`: cubature Kalman filter (§4.1).
    Ckf,
    /// `srckf`: square-root CKF (§4.2).
    Srckf,
    /// `mcc-ckf`: maximum-correntropy CKF, one iteration (§4.3, J = 1).
    MccCkf,
    /// `imcc-ckf`: iterated maximum-correntropy CKF (§4.3).
    ImccCkf,
    /// `aickf`: CKF update with adaptive noise (§4.4).
    Aickf,
    /// `imcc-aickf`: IMCC update with adaptive noise, covariance form
    /// (§4.3 + §4.4). The default.
    #[default]
    ImccAickf,
    /// `imcc-aickf-sqrt`: IMCC-AICKF in square-root form.
    ImccAickfSqrt,
    /// `ekf`: extended Kalman filter baseline (§4.5).
    Ekf,
    /// `ukf`: unscented Kalman filter baseline (§4.5).
    Ukf,
}

impl FilterKind {
    /// Every kind, in wire (discriminant) order.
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

    /// The kebab-case name, e.g. `"imcc-aickf"`.
    pub const fn as_str(self) -> &'static str {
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
        f.write_str(self.as_str())
    }
}

impl FromStr for FilterKind {
    type Err = UnknownName;
    /// Parses a kebab-case name.
    ///
    /// ```
    /// use sideslip_proto::FilterKind;
    /// assert_eq!("imcc-aickf-sqrt".parse::<FilterKind>().unwrap(), FilterKind::ImccAickfSqrt);
    /// let err = "kalman".parse::<FilterKind>().unwrap_err();
    /// assert!(err.to_string().contains("ckf, srckf"));
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FilterKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownName {
                what: "filter kind",
                given: s.to_owned(),
                allowed: FilterKind::ALL.iter().map(|k| k.as_str()).collect(),
            })
    }
}

/// The axles' lateral force law (SPEC §1.4). Wire names as in configs and on
/// every command line; in postcard discriminant 0 = linear, 1 = fiala.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TyreModel {
    /// `linear`: F_y = −C·α (the paper's model). The default.
    #[default]
    Linear,
    /// `fiala`: the brush tyre that saturates at μ·F_z.
    Fiala,
}

impl TyreModel {
    /// Every model, in wire (discriminant) order.
    pub const ALL: [TyreModel; 2] = [TyreModel::Linear, TyreModel::Fiala];

    /// The kebab-case name, e.g. `"fiala"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            TyreModel::Linear => "linear",
            TyreModel::Fiala => "fiala",
        }
    }
}

impl fmt::Display for TyreModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for TyreModel {
    type Err = UnknownName;
    /// Parses a name.
    ///
    /// ```
    /// use sideslip_proto::TyreModel;
    /// assert_eq!("fiala".parse::<TyreModel>().unwrap(), TyreModel::Fiala);
    /// assert!("pacejka".parse::<TyreModel>().unwrap_err().to_string().contains("linear, fiala"));
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TyreModel::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownName {
                what: "tyre model",
                given: s.to_owned(),
                allowed: TyreModel::ALL.iter().map(|k| k.as_str()).collect(),
            })
    }
}

/// The state the vehicle model adds to `[r, β, u]` (SPEC §1.6, §1.7): one
/// or none. Wire names as in configs and on every command line; in
/// postcard discriminant 0 = none, 1 = stiffness-scale, 2 = ay-bias
/// (appended: the bytes of the first two are unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Augmentation {
    /// `none`: the paper's three states.
    #[default]
    None,
    /// `stiffness-scale`: a fourth state, the log of a factor on both
    /// axles' cornering stiffness, estimated online.
    StiffnessScale,
    /// `ay-bias`: a fourth state, an offset of the lateral accelerometer
    /// (m/s²), estimated online.
    AyBias,
}

impl Augmentation {
    /// Every augmentation, in wire (discriminant) order.
    pub const ALL: [Augmentation; 3] = [
        Augmentation::None,
        Augmentation::StiffnessScale,
        Augmentation::AyBias,
    ];

    /// The kebab-case name, e.g. `"stiffness-scale"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Augmentation::None => "none",
            Augmentation::StiffnessScale => "stiffness-scale",
            Augmentation::AyBias => "ay-bias",
        }
    }
}

impl fmt::Display for Augmentation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Augmentation {
    type Err = UnknownName;
    /// Parses a name.
    ///
    /// ```
    /// use sideslip_proto::Augmentation;
    /// assert_eq!("stiffness-scale".parse::<Augmentation>().unwrap(), Augmentation::StiffnessScale);
    /// assert_eq!("ay-bias".parse::<Augmentation>().unwrap(), Augmentation::AyBias);
    /// assert!("mu".parse::<Augmentation>().unwrap_err().to_string().contains("none, stiffness-scale, ay-bias"));
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Augmentation::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownName {
                what: "augmentation",
                given: s.to_owned(),
                allowed: Augmentation::ALL.iter().map(|k| k.as_str()).collect(),
            })
    }
}

/// Which correntropy kernel the IMCC update uses (SPEC §4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelKind {
    /// `joint`: one kernel on the joint Mahalanobis norm (the paper's form).
    Joint,
    /// `per-channel`: a diagonal kernel on the whitened channels.
    PerChannel,
}

/// The kernel width σ (SPEC §4.3).
///
/// In JSON it is tagged by a `mode` field, as in the estimator's config
/// files: `{"mode": "fixed", "sigma": 3.0}` or
/// `{"mode": "adaptive", "scale": 1.5, "min_sigma": 1.0}`. In postcard it is
/// an enum: discriminant 0 = fixed, 1 = adaptive, then the fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KernelWidth {
    /// A constant width.
    Fixed {
        /// σ (dimensionless, on Mahalanobis distances).
        sigma: f64,
    },
    /// `σ_k = max(min_sigma, scale·√median(d_r² over the window))`.
    Adaptive {
        /// The factor c.
        scale: f64,
        /// The lower bound σ_min.
        min_sigma: f64,
    },
}

/// How the adaptive-noise statistics remember the past (SPEC §4.4).
///
/// In JSON `{"mode": "window"}` or `{"mode": "sage-husa", "fading": 0.97}`,
/// as in the estimator's config files. In postcard an enum:
/// discriminant 0 = window, 1 = sage-husa followed by `fading`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Memory {
    /// A sliding window of the last `window` samples.
    Window,
    /// Sage–Husa fading memory.
    SageHusa {
        /// The fading factor b, in (0, 1), e.g. 0.97.
        fading: f64,
    },
}

/// Serde forms of [`KernelWidth`] and [`Memory`]: `mode`-tagged objects for
/// human-readable formats (JSON), plain enums for postcard.
mod tagged {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::{KernelWidth, Memory};

    #[derive(Serialize, Deserialize)]
    #[serde(rename_all = "kebab-case", tag = "mode", deny_unknown_fields)]
    enum KernelWidthJson {
        Fixed { sigma: f64 },
        Adaptive { scale: f64, min_sigma: f64 },
    }

    #[derive(Serialize, Deserialize)]
    #[serde(rename = "KernelWidth", rename_all = "kebab-case")]
    enum KernelWidthBin {
        Fixed { sigma: f64 },
        Adaptive { scale: f64, min_sigma: f64 },
    }

    #[derive(Serialize, Deserialize)]
    #[serde(rename_all = "kebab-case", tag = "mode", deny_unknown_fields)]
    enum MemoryJson {
        Window,
        SageHusa { fading: f64 },
    }

    #[derive(Serialize, Deserialize)]
    #[serde(rename = "Memory", rename_all = "kebab-case")]
    enum MemoryBin {
        Window,
        SageHusa { fading: f64 },
    }

    impl Serialize for KernelWidth {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            match (*self, s.is_human_readable()) {
                (KernelWidth::Fixed { sigma }, true) => KernelWidthJson::Fixed { sigma }.serialize(s),
                (KernelWidth::Fixed { sigma }, false) => KernelWidthBin::Fixed { sigma }.serialize(s),
                (KernelWidth::Adaptive { scale, min_sigma }, true) => {
                    KernelWidthJson::Adaptive { scale, min_sigma }.serialize(s)
                }
                (KernelWidth::Adaptive { scale, min_sigma }, false) => {
                    KernelWidthBin::Adaptive { scale, min_sigma }.serialize(s)
                }
            }
        }
    }

    impl<'de> Deserialize<'de> for KernelWidth {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            Ok(if d.is_human_readable() {
                match KernelWidthJson::deserialize(d)? {
                    KernelWidthJson::Fixed { sigma } => KernelWidth::Fixed { sigma },
                    KernelWidthJson::Adaptive { scale, min_sigma } => {
                        KernelWidth::Adaptive { scale, min_sigma }
                    }
                }
            } else {
                match KernelWidthBin::deserialize(d)? {
                    KernelWidthBin::Fixed { sigma } => KernelWidth::Fixed { sigma },
                    KernelWidthBin::Adaptive { scale, min_sigma } => {
                        KernelWidth::Adaptive { scale, min_sigma }
                    }
                }
            })
        }
    }

    impl Serialize for Memory {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            match (*self, s.is_human_readable()) {
                (Memory::Window, true) => MemoryJson::Window.serialize(s),
                (Memory::Window, false) => MemoryBin::Window.serialize(s),
                (Memory::SageHusa { fading }, true) => MemoryJson::SageHusa { fading }.serialize(s),
                (Memory::SageHusa { fading }, false) => MemoryBin::SageHusa { fading }.serialize(s),
            }
        }
    }

    impl<'de> Deserialize<'de> for Memory {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            Ok(if d.is_human_readable() {
                match MemoryJson::deserialize(d)? {
                    MemoryJson::Window => Memory::Window,
                    MemoryJson::SageHusa { fading } => Memory::SageHusa { fading },
                }
            } else {
                match MemoryBin::deserialize(d)? {
                    MemoryBin::Window => Memory::Window,
                    MemoryBin::SageHusa { fading } => Memory::SageHusa { fading },
                }
            })
        }
    }
}

/// Vehicle parameters (SPEC §1). `None` = keep the default.
///
/// The last four fields (the tyre law, the roll term and the augmentation,
/// SPEC §1.4–1.6) are the *model extension*: in JSON they are ordinary
/// fields of `vehicle`, left out when `None`; in postcard they travel after
/// the whole [`VehicleConfig`] (docs/PROTOCOL.md §4.5), so a config that does
/// not set them has the same bytes as before they existed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleParamsConfig {
    /// Mass m, kg.
    pub mass: Option<f64>,
    /// Yaw moment of inertia I_z, kg·m².
    pub yaw_inertia: Option<f64>,
    /// Distance from the centre of mass to the front axle a, m.
    pub cg_to_front: Option<f64>,
    /// Distance from the centre of mass to the rear axle b, m.
    pub cg_to_rear: Option<f64>,
    /// Front axle cornering stiffness c_f > 0, N/rad.
    pub cornering_front: Option<f64>,
    /// Rear axle cornering stiffness c_r > 0, N/rad.
    pub cornering_rear: Option<f64>,
    /// Hand-wheel to road-wheel steering ratio (dimensionless).
    pub steering_ratio: Option<f64>,
    /// The axles' lateral force law, `linear` or `fiala` (model extension).
    pub tyre: Option<TyreModel>,
    /// Road friction μ of the Fiala tyre (model extension).
    pub friction: Option<f64>,
    /// Steady-state roll gradient k_φ, rad per m/s², of the accelerometer's
    /// gravity term (model extension).
    pub roll_gradient: Option<f64>,
    /// The states the model adds to `[r, β, u]`, `none` or
    /// `stiffness-scale` (model extension, SPEC §1.6).
    pub augment: Option<Augmentation>,
}

impl VehicleParamsConfig {
    /// The model extension's first block: the fields it had before
    /// `augment` existed.
    fn extension(&self) -> ModelExtension {
        ModelExtension {
            tyre: self.tyre,
            friction: self.friction,
            roll_gradient: self.roll_gradient,
        }
    }

    /// The model extension's second block.
    fn augmentation_block(&self) -> AugmentationBlock {
        AugmentationBlock {
            augment: self.augment,
        }
    }
}

/// The first block of the model extension of a [`VehicleConfig`] in
/// postcard: written after `filter` when any field of the extension is set
/// (docs/PROTOCOL.md §4.5).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct ModelExtension {
    tyre: Option<TyreModel>,
    friction: Option<f64>,
    roll_gradient: Option<f64>,
}

impl ModelExtension {
    fn is_empty(&self) -> bool {
        *self == ModelExtension::default()
    }
}

/// The second block of the model extension: written after the first when
/// `augment` is set, read when bytes remain after the first (a config of
/// the build before it ends after the first block).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct AugmentationBlock {
    augment: Option<Augmentation>,
}

impl AugmentationBlock {
    fn is_empty(&self) -> bool {
        *self == AugmentationBlock::default()
    }
}

/// Filter settings (SPEC §3, §4). `None` = keep the default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// The filter kind; default `imcc-aickf`.
    pub kind: Option<FilterKind>,
    /// Diagonal of the process-noise rate Q_rate for `[r, β, u]`,
    /// ((rad/s)²/s, rad²/s, (m/s)²/s); `Q_k = Q_rate·dt`.
    pub process_noise: Option<[f64; 3]>,
    /// Diagonal of the measurement noise R for `[r_m, a_y,m, u_m]`,
    /// ((rad/s)², (m/s²)², (m/s)²).
    pub measurement_noise: Option<[f64; 3]>,
    /// Diagonal of the initial covariance P₀ for `[r, β, u]`.
    pub initial_covariance: Option<[f64; 3]>,
    /// Initial speed when the first sample has no speed channel, m/s.
    pub initial_speed: Option<f64>,
    /// Speed below which the filter is in low-speed mode, m/s.
    pub low_speed: Option<f64>,
    /// Largest gap between samples before a re-initialisation, s.
    pub max_gap: Option<f64>,
    /// Largest Euler sub-step of the prediction, s.
    pub max_substep: Option<f64>,
    /// Maximum IMCC iterations J.
    pub max_iterations: Option<u32>,
    /// IMCC stopping tolerance ε (relative).
    pub tolerance: Option<f64>,
    /// Lower clamp of the R inflation λ.
    pub lambda_min: Option<f64>,
    /// Upper clamp of the R inflation λ.
    pub lambda_max: Option<f64>,
    /// Joint or per-channel kernel.
    pub kernel: Option<KernelKind>,
    /// Kernel width, fixed or adaptive.
    pub kernel_width: Option<KernelWidth>,
    /// Adapt R (SPEC §4.4, P37).
    pub adapt_r: Option<bool>,
    /// Adapt Q (SPEC §4.4, P36).
    pub adapt_q: Option<bool>,
    /// Adaptation window M, samples.
    pub window: Option<u32>,
    /// Weight the adaptation statistics by correntropy (`true`) or
    /// uniformly as in the paper (`false`).
    pub weighted: Option<bool>,
    /// Window or Sage–Husa fading memory.
    pub memory: Option<Memory>,
    /// Floors of the adapted R diagonal (units of R).
    pub r_floor: Option<[f64; 3]>,
    /// Ceilings of the adapted R diagonal (units of R).
    pub r_ceiling: Option<[f64; 3]>,
    /// Floors of the adapted Q_rate diagonal (units of Q_rate).
    pub q_floor: Option<[f64; 3]>,
    /// Ceilings of the adapted Q_rate diagonal (units of Q_rate).
    pub q_ceiling: Option<[f64; 3]>,
}

/// A vehicle's configuration: the payload of a config-set query on
/// `{prefix}/v1/vehicles/{id}/config` and of its reply (then fully
/// resolved: every field `Some`).
///
/// ```
/// use sideslip_proto::{codec, FilterKind, VehicleConfig};
/// let cfg: VehicleConfig = codec::decode(
///     br#"{"version": 1, "filter": {"kind": "ckf", "max_gap": 0.25}}"#,
///     "application/json",
/// ).unwrap();
/// assert_eq!(cfg.filter.kind, Some(FilterKind::Ckf));
/// assert_eq!(cfg.vehicle.mass, None);
/// ```
///
/// Encode and decode it with [`crate::codec`], which reads the postcard
/// model extension; serde's postcard form alone carries the version-1 base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleConfig {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// Vehicle parameters (may be omitted in JSON).
    pub vehicle: VehicleParamsConfig,
    /// Filter settings (may be omitted in JSON).
    pub filter: FilterConfig,
}

impl VehicleConfig {
    /// Reads a postcard `VehicleConfig` from the front of `bytes`: the base,
    /// then the model extension's first block if bytes remain, then its
    /// second block if bytes still remain (docs/PROTOCOL.md §4.5). A
    /// `VehicleConfig` is always a whole message, never embedded in another,
    /// so "bytes remain" is unambiguous.
    pub(crate) fn take_postcard(bytes: &[u8]) -> postcard::Result<(Self, &[u8])> {
        let (mut config, rest) = postcard::take_from_bytes::<VehicleConfig>(bytes)?;
        if rest.is_empty() {
            return Ok((config, rest));
        }
        let (extension, rest) = postcard::take_from_bytes::<ModelExtension>(rest)?;
        let v = &mut config.vehicle;
        (v.tyre, v.friction, v.roll_gradient) = (extension.tyre, extension.friction, extension.roll_gradient);
        if rest.is_empty() {
            return Ok((config, rest));
        }
        let (block, rest) = postcard::take_from_bytes::<AugmentationBlock>(rest)?;
        config.vehicle.augment = block.augment;
        Ok((config, rest))
    }
}

/// The serde forms of [`VehicleParamsConfig`] and [`VehicleConfig`]: in
/// JSON every field by name (the model extension's left out when `None`);
/// in postcard the version-1 fields in order, then the model extension
/// when it is not empty.
mod extended {
    use serde::ser::SerializeStruct;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::{Augmentation, FilterConfig, TyreModel, VehicleConfig, VehicleParamsConfig};

    #[derive(Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    #[derive(Default)]
    struct ParamsJson {
        mass: Option<f64>,
        yaw_inertia: Option<f64>,
        cg_to_front: Option<f64>,
        cg_to_rear: Option<f64>,
        cornering_front: Option<f64>,
        cornering_rear: Option<f64>,
        steering_ratio: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        tyre: Option<TyreModel>,
        #[serde(skip_serializing_if = "Option::is_none")]
        friction: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        roll_gradient: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        augment: Option<Augmentation>,
    }

    #[derive(Serialize, Deserialize)]
    #[serde(rename = "VehicleParamsConfig")]
    struct ParamsBin {
        mass: Option<f64>,
        yaw_inertia: Option<f64>,
        cg_to_front: Option<f64>,
        cg_to_rear: Option<f64>,
        cornering_front: Option<f64>,
        cornering_rear: Option<f64>,
        steering_ratio: Option<f64>,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields, rename = "VehicleConfig")]
    struct ConfigForm {
        version: u16,
        #[serde(default)]
        vehicle: VehicleParamsConfig,
        #[serde(default)]
        filter: FilterConfig,
    }

    impl Serialize for VehicleParamsConfig {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let v = *self;
            if s.is_human_readable() {
                ParamsJson {
                    mass: v.mass,
                    yaw_inertia: v.yaw_inertia,
                    cg_to_front: v.cg_to_front,
                    cg_to_rear: v.cg_to_rear,
                    cornering_front: v.cornering_front,
                    cornering_rear: v.cornering_rear,
                    steering_ratio: v.steering_ratio,
                    tyre: v.tyre,
                    friction: v.friction,
                    roll_gradient: v.roll_gradient,
                    augment: v.augment,
                }
                .serialize(s)
            } else {
                ParamsBin {
                    mass: v.mass,
                    yaw_inertia: v.yaw_inertia,
                    cg_to_front: v.cg_to_front,
                    cg_to_rear: v.cg_to_rear,
                    cornering_front: v.cornering_front,
                    cornering_rear: v.cornering_rear,
                    steering_ratio: v.steering_ratio,
                }
                .serialize(s)
            }
        }
    }

    impl<'de> Deserialize<'de> for VehicleParamsConfig {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            Ok(if d.is_human_readable() {
                let p = ParamsJson::deserialize(d)?;
                VehicleParamsConfig {
                    mass: p.mass,
                    yaw_inertia: p.yaw_inertia,
                    cg_to_front: p.cg_to_front,
                    cg_to_rear: p.cg_to_rear,
                    cornering_front: p.cornering_front,
                    cornering_rear: p.cornering_rear,
                    steering_ratio: p.steering_ratio,
                    tyre: p.tyre,
                    friction: p.friction,
                    roll_gradient: p.roll_gradient,
                    augment: p.augment,
                }
            } else {
                let p = ParamsBin::deserialize(d)?;
                VehicleParamsConfig {
                    mass: p.mass,
                    yaw_inertia: p.yaw_inertia,
                    cg_to_front: p.cg_to_front,
                    cg_to_rear: p.cg_to_rear,
                    cornering_front: p.cornering_front,
                    cornering_rear: p.cornering_rear,
                    steering_ratio: p.steering_ratio,
                    ..VehicleParamsConfig::default()
                }
            })
        }
    }

    impl Serialize for VehicleConfig {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let extension = self.vehicle.extension();
            let block = self.vehicle.augmentation_block();
            let binary = !s.is_human_readable();
            let second_block = binary && !block.is_empty();
            let first_block = second_block || (binary && !extension.is_empty());
            let fields = 3 + usize::from(first_block) + usize::from(second_block);
            let mut out = s.serialize_struct("VehicleConfig", fields)?;
            out.serialize_field("version", &self.version)?;
            out.serialize_field("vehicle", &self.vehicle)?;
            out.serialize_field("filter", &self.filter)?;
            if first_block {
                out.serialize_field("model", &extension)?;
            }
            if second_block {
                out.serialize_field("augmentation", &block)?;
            }
            out.end()
        }
    }

    impl<'de> Deserialize<'de> for VehicleConfig {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let c = ConfigForm::deserialize(d)?;
            Ok(VehicleConfig {
                version: c.version,
                vehicle: c.vehicle,
                filter: c.filter,
            })
        }
    }
}

impl Default for VehicleConfig {
    /// An empty (all-`None`) version-1 config.
    fn default() -> Self {
        Self {
            version: PROTOCOL_VERSION,
            vehicle: VehicleParamsConfig::default(),
            filter: FilterConfig::default(),
        }
    }
}

/// A structural problem in a [`VehicleConfig`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The dotted path of the field, e.g. `"filter.process_noise[1]"`.
    pub field: String,
    /// What is wrong and what is expected.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "config field `{}`: {}", self.field, self.message)
    }
}

impl std::error::Error for ConfigError {}

fn check_num(field: &str, v: Option<f64>) -> Result<(), ConfigError> {
    match v {
        Some(x) if !x.is_finite() => Err(ConfigError {
            field: field.to_owned(),
            message: format!("{x} is not a finite number; give a finite value or leave it out"),
        }),
        _ => Ok(()),
    }
}

fn check_arr(field: &str, v: Option<[f64; 3]>) -> Result<(), ConfigError> {
    if let Some(a) = v {
        for (i, x) in a.iter().enumerate() {
            check_num(&format!("{field}[{i}]"), Some(*x))?;
        }
    }
    Ok(())
}

/// `merged!(self, base; a, b, c)` builds a struct whose fields are
/// `self.a.or(base.a)`, ….
macro_rules! merged {
    ($ty:ident, $over:expr, $base:expr; $($f:ident),* $(,)?) => {
        $ty { $($f: $over.$f.or($base.$f)),* }
    };
}

impl VehicleParamsConfig {
    /// Each field of `self` if set, otherwise the field of `base`.
    pub fn merged_onto(&self, base: &VehicleParamsConfig) -> VehicleParamsConfig {
        merged!(VehicleParamsConfig, self, base;
            mass, yaw_inertia, cg_to_front, cg_to_rear, cornering_front,
            cornering_rear, steering_ratio, tyre, friction, roll_gradient, augment)
    }

    /// Whether every field is set.
    pub fn is_complete(&self) -> bool {
        self.fields().iter().all(|(_, v)| v.is_some()) && self.tyre.is_some() && self.augment.is_some()
    }

    fn fields(&self) -> [(&'static str, Option<f64>); 9] {
        [
            ("mass", self.mass),
            ("yaw_inertia", self.yaw_inertia),
            ("cg_to_front", self.cg_to_front),
            ("cg_to_rear", self.cg_to_rear),
            ("cornering_front", self.cornering_front),
            ("cornering_rear", self.cornering_rear),
            ("steering_ratio", self.steering_ratio),
            ("friction", self.friction),
            ("roll_gradient", self.roll_gradient),
        ]
    }
}

impl FilterConfig {
    /// Each field of `self` if set, otherwise the field of `base`.
    pub fn merged_onto(&self, base: &FilterConfig) -> FilterConfig {
        merged!(FilterConfig, self, base;
            kind, process_noise, measurement_noise, initial_covariance,
            initial_speed, low_speed, max_gap, max_substep, max_iterations,
            tolerance, lambda_min, lambda_max, kernel, kernel_width, adapt_r,
            adapt_q, window, weighted, memory, r_floor, r_ceiling, q_floor,
            q_ceiling)
    }

    fn scalars(&self) -> [(&'static str, Option<f64>); 7] {
        [
            ("initial_speed", self.initial_speed),
            ("low_speed", self.low_speed),
            ("max_gap", self.max_gap),
            ("max_substep", self.max_substep),
            ("tolerance", self.tolerance),
            ("lambda_min", self.lambda_min),
            ("lambda_max", self.lambda_max),
        ]
    }

    fn arrays(&self) -> [(&'static str, Option<[f64; 3]>); 7] {
        [
            ("process_noise", self.process_noise),
            ("measurement_noise", self.measurement_noise),
            ("initial_covariance", self.initial_covariance),
            ("r_floor", self.r_floor),
            ("r_ceiling", self.r_ceiling),
            ("q_floor", self.q_floor),
            ("q_ceiling", self.q_ceiling),
        ]
    }
}

impl VehicleConfig {
    /// Each field of `self` if set, otherwise the field of `base`: how a
    /// partial config is applied onto the current (or default) one. The
    /// version is `self`'s.
    ///
    /// ```
    /// use sideslip_proto::{FilterKind, VehicleConfig};
    /// let mut base = VehicleConfig::default();
    /// base.filter.kind = Some(FilterKind::ImccAickf);
    /// base.filter.window = Some(30);
    /// let mut change = VehicleConfig::default();
    /// change.filter.kind = Some(FilterKind::Ckf);
    /// let applied = change.merged_onto(&base);
    /// assert_eq!(applied.filter.kind, Some(FilterKind::Ckf));
    /// assert_eq!(applied.filter.window, Some(30));
    /// ```
    pub fn merged_onto(&self, base: &VehicleConfig) -> VehicleConfig {
        VehicleConfig {
            version: self.version,
            vehicle: self.vehicle.merged_onto(&base.vehicle),
            filter: self.filter.merged_onto(&base.filter),
        }
    }

    /// The structural check: the version is supported and every number
    /// present is finite. It does not check ranges (that is the service's
    /// validation).
    ///
    /// ```
    /// use sideslip_proto::VehicleConfig;
    /// let mut cfg = VehicleConfig::default();
    /// cfg.filter.process_noise = Some([1e-4, f64::NAN, 1e-2]);
    /// let err = cfg.check_structure().unwrap_err();
    /// assert_eq!(err.field, "filter.process_noise[1]");
    /// ```
    pub fn check_structure(&self) -> Result<(), ConfigError> {
        if self.version != PROTOCOL_VERSION {
            return Err(ConfigError {
                field: "version".to_owned(),
                message: format!(
                    "version {} is not supported; this build speaks version {PROTOCOL_VERSION}",
                    self.version
                ),
            });
        }
        for (name, v) in self.vehicle.fields() {
            check_num(&format!("vehicle.{name}"), v)?;
        }
        for (name, v) in self.filter.scalars() {
            check_num(&format!("filter.{name}"), v)?;
        }
        for (name, v) in self.filter.arrays() {
            check_arr(&format!("filter.{name}"), v)?;
        }
        match self.filter.kernel_width {
            Some(KernelWidth::Fixed { sigma }) => check_num("filter.kernel_width.fixed.sigma", Some(sigma))?,
            Some(KernelWidth::Adaptive { scale, min_sigma }) => {
                check_num("filter.kernel_width.adaptive.scale", Some(scale))?;
                check_num("filter.kernel_width.adaptive.min_sigma", Some(min_sigma))?;
            }
            None => {}
        }
        if let Some(Memory::SageHusa { fading }) = self.filter.memory {
            check_num("filter.memory.sage-husa.fading", Some(fading))?;
        }
        Ok(())
    }
}
