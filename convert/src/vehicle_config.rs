//! The mapping between the wire's per-vehicle configuration
//! ([`sideslip_proto::VehicleConfig`], every field optional, `docs/PROTOCOL.md`
//! §4.5) and the estimator's [`TrackerConfig`] (every field set), and the
//! validation of a config set.
//!
//! A wire config is applied field by field onto a base tracker config; a
//! tracker config maps back to a wire config with every field `Some`. The
//! two directions are inverse (tested below), so a config read back with a
//! config get is exactly the one in force. Tracker options that the wire
//! does not carry (`min_speed`, `integrator`, the plausibility limits, the
//! UKF's parameters) keep the base's values.

use sideslip_estimator as est;
use sideslip_estimator::TrackerConfig;
use sideslip_proto as proto;
use sideslip_proto::VehicleConfig;

/// A config that cannot be applied: the field as named on the wire
/// (`filter.window`, `vehicle.mass`, `filter.process_noise[1]`, …) and what
/// is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidConfig {
    /// The dotted wire name of the first bad field.
    pub field: String,
    /// What is wrong and the allowed range.
    pub message: String,
}

impl std::fmt::Display for InvalidConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "invalid config field `{}`: {}; nothing was changed",
            self.field, self.message
        )
    }
}

impl std::error::Error for InvalidConfig {}

/// The estimator's filter kind for a wire kind (the names are the same).
pub fn kind_from_wire(kind: proto::FilterKind) -> est::FilterKind {
    use proto::FilterKind as W;
    match kind {
        W::Ckf => est::FilterKind::Ckf,
        W::Srckf => est::FilterKind::Srckf,
        W::MccCkf => est::FilterKind::MccCkf,
        W::ImccCkf => est::FilterKind::ImccCkf,
        W::Aickf => est::FilterKind::Aickf,
        W::ImccAickf => est::FilterKind::ImccAickf,
        W::ImccAickfSqrt => est::FilterKind::ImccAickfSqrt,
        W::Ekf => est::FilterKind::Ekf,
        W::Ukf => est::FilterKind::Ukf,
    }
}

/// The wire's filter kind for an estimator kind.
pub fn kind_to_wire(kind: est::FilterKind) -> proto::FilterKind {
    use est::FilterKind as E;
    match kind {
        E::Ckf => proto::FilterKind::Ckf,
        E::Srckf => proto::FilterKind::Srckf,
        E::MccCkf => proto::FilterKind::MccCkf,
        E::ImccCkf => proto::FilterKind::ImccCkf,
        E::Aickf => proto::FilterKind::Aickf,
        E::ImccAickf => proto::FilterKind::ImccAickf,
        E::ImccAickfSqrt => proto::FilterKind::ImccAickfSqrt,
        E::Ekf => proto::FilterKind::Ekf,
        E::Ukf => proto::FilterKind::Ukf,
    }
}

/// The estimator's tyre law for a wire one (the names are the same).
pub fn tyre_from_wire(tyre: proto::TyreModel) -> est::TyreModel {
    match tyre {
        proto::TyreModel::Linear => est::TyreModel::Linear,
        proto::TyreModel::Fiala => est::TyreModel::Fiala,
    }
}

/// The wire's tyre law for an estimator one.
pub fn tyre_to_wire(tyre: est::TyreModel) -> proto::TyreModel {
    match tyre {
        est::TyreModel::Linear => proto::TyreModel::Linear,
        est::TyreModel::Fiala => proto::TyreModel::Fiala,
    }
}

/// The estimator's augmentation for a wire one (the names are the same).
pub fn augment_from_wire(augment: proto::Augmentation) -> est::Augmentation {
    match augment {
        proto::Augmentation::None => est::Augmentation::None,
        proto::Augmentation::StiffnessScale => est::Augmentation::StiffnessScale,
        proto::Augmentation::AyBias => est::Augmentation::AyBias,
    }
}

/// The wire's augmentation for an estimator one.
pub fn augment_to_wire(augment: est::Augmentation) -> proto::Augmentation {
    match augment {
        est::Augmentation::None => proto::Augmentation::None,
        est::Augmentation::StiffnessScale => proto::Augmentation::StiffnessScale,
        est::Augmentation::AyBias => proto::Augmentation::AyBias,
    }
}

fn kernel_from_wire(k: proto::KernelKind) -> est::KernelShape {
    match k {
        proto::KernelKind::Joint => est::KernelShape::Joint,
        proto::KernelKind::PerChannel => est::KernelShape::PerChannel,
    }
}

fn kernel_to_wire(k: est::KernelShape) -> proto::KernelKind {
    match k {
        est::KernelShape::Joint => proto::KernelKind::Joint,
        est::KernelShape::PerChannel => proto::KernelKind::PerChannel,
    }
}

fn width_from_wire(w: proto::KernelWidth) -> est::KernelWidth {
    match w {
        proto::KernelWidth::Fixed { sigma } => est::KernelWidth::Fixed { sigma },
        proto::KernelWidth::Adaptive { scale, min_sigma } => est::KernelWidth::Adaptive { scale, min_sigma },
    }
}

fn width_to_wire(w: est::KernelWidth) -> proto::KernelWidth {
    match w {
        est::KernelWidth::Fixed { sigma } => proto::KernelWidth::Fixed { sigma },
        est::KernelWidth::Adaptive { scale, min_sigma } => proto::KernelWidth::Adaptive { scale, min_sigma },
    }
}

fn memory_from_wire(m: proto::Memory) -> est::Memory {
    match m {
        proto::Memory::Window => est::Memory::Window,
        proto::Memory::SageHusa { fading } => est::Memory::SageHusa { fading },
    }
}

fn memory_to_wire(m: est::Memory) -> proto::Memory {
    match m {
        est::Memory::Window => proto::Memory::Window,
        est::Memory::SageHusa { fading } => proto::Memory::SageHusa { fading },
    }
}

/// `base` with every field that `wire` sets replaced by its value. No
/// validation: see [`resolve`].
pub fn apply(wire: &VehicleConfig, base: &TrackerConfig) -> TrackerConfig {
    let mut t = *base;
    let v = &wire.vehicle;
    let p = &mut t.vehicle;
    for (target, value) in [
        (&mut p.mass, v.mass),
        (&mut p.yaw_inertia, v.yaw_inertia),
        (&mut p.cg_to_front, v.cg_to_front),
        (&mut p.cg_to_rear, v.cg_to_rear),
        (&mut p.cornering_front, v.cornering_front),
        (&mut p.cornering_rear, v.cornering_rear),
        (&mut p.steering_ratio, v.steering_ratio),
        (&mut p.friction, v.friction),
        (&mut p.roll_gradient, v.roll_gradient),
    ] {
        if let Some(value) = value {
            *target = value;
        }
    }
    if let Some(tyre) = v.tyre {
        p.tyre = tyre_from_wire(tyre);
    }
    if let Some(augment) = v.augment {
        p.augment = augment_from_wire(augment);
    }
    let f = &wire.filter;
    let tf = &mut t.filter;
    if let Some(kind) = f.kind {
        tf.kind = kind_from_wire(kind);
    }
    for (target, value) in [
        (&mut tf.process_noise, f.process_noise),
        (&mut tf.measurement_noise, f.measurement_noise),
        (&mut tf.initial_covariance, f.initial_covariance),
        (&mut tf.adaptation.r_floor, f.r_floor),
        (&mut tf.adaptation.r_ceiling, f.r_ceiling),
        (&mut tf.adaptation.q_floor, f.q_floor),
        (&mut tf.adaptation.q_ceiling, f.q_ceiling),
    ] {
        if let Some(value) = value {
            *target = value;
        }
    }
    for (target, value) in [
        (&mut t.initial_speed, f.initial_speed),
        (&mut t.low_speed, f.low_speed),
        (&mut t.max_gap, f.max_gap),
        (&mut t.max_substep, f.max_substep),
        (&mut tf.correntropy.tolerance, f.tolerance),
        (&mut tf.correntropy.lambda_min, f.lambda_min),
        (&mut tf.correntropy.lambda_max, f.lambda_max),
    ] {
        if let Some(value) = value {
            *target = value;
        }
    }
    if let Some(n) = f.max_iterations {
        tf.correntropy.max_iterations = n;
    }
    if let Some(k) = f.kernel {
        tf.correntropy.kernel = kernel_from_wire(k);
    }
    if let Some(w) = f.kernel_width {
        tf.correntropy.kernel_width = width_from_wire(w);
    }
    let a = &mut tf.adaptation;
    if let Some(b) = f.adapt_r {
        a.adapt_r = b;
    }
    if let Some(b) = f.adapt_q {
        a.adapt_q = b;
    }
    if let Some(n) = f.window {
        a.window = n;
    }
    if let Some(b) = f.weighted {
        a.weighted = b;
    }
    if let Some(m) = f.memory {
        a.memory = memory_from_wire(m);
    }
    t
}

/// The wire form of a tracker config: every field `Some`.
pub fn to_wire(t: &TrackerConfig) -> VehicleConfig {
    let p = &t.vehicle;
    let f = &t.filter;
    let c = &f.correntropy;
    let a = &f.adaptation;
    VehicleConfig {
        version: proto::PROTOCOL_VERSION,
        vehicle: proto::VehicleParamsConfig {
            mass: Some(p.mass),
            yaw_inertia: Some(p.yaw_inertia),
            cg_to_front: Some(p.cg_to_front),
            cg_to_rear: Some(p.cg_to_rear),
            cornering_front: Some(p.cornering_front),
            cornering_rear: Some(p.cornering_rear),
            steering_ratio: Some(p.steering_ratio),
            tyre: Some(tyre_to_wire(p.tyre)),
            friction: Some(p.friction),
            roll_gradient: Some(p.roll_gradient),
            augment: Some(augment_to_wire(p.augment)),
        },
        filter: proto::FilterConfig {
            kind: Some(kind_to_wire(f.kind)),
            process_noise: Some(f.process_noise),
            measurement_noise: Some(f.measurement_noise),
            initial_covariance: Some(f.initial_covariance),
            initial_speed: Some(t.initial_speed),
            low_speed: Some(t.low_speed),
            max_gap: Some(t.max_gap),
            max_substep: Some(t.max_substep),
            max_iterations: Some(c.max_iterations),
            tolerance: Some(c.tolerance),
            lambda_min: Some(c.lambda_min),
            lambda_max: Some(c.lambda_max),
            kernel: Some(kernel_to_wire(c.kernel)),
            kernel_width: Some(width_to_wire(c.kernel_width)),
            adapt_r: Some(a.adapt_r),
            adapt_q: Some(a.adapt_q),
            window: Some(a.window),
            weighted: Some(a.weighted),
            memory: Some(memory_to_wire(a.memory)),
            r_floor: Some(a.r_floor),
            r_ceiling: Some(a.r_ceiling),
            q_floor: Some(a.q_floor),
            q_ceiling: Some(a.q_ceiling),
        },
    }
}

/// The wire name of an estimator config field: `correntropy.lambda_max` →
/// `filter.lambda_max`, `adaptation.memory.fading` → `filter.memory.fading`,
/// `max_gap` → `filter.max_gap`; `vehicle.*` stays.
pub fn wire_field_name(estimator_field: &str) -> String {
    if estimator_field.starts_with("vehicle.") {
        return estimator_field.to_owned();
    }
    let rest = estimator_field
        .strip_prefix("correntropy.")
        .or_else(|| estimator_field.strip_prefix("adaptation."))
        .unwrap_or(estimator_field);
    format!("filter.{rest}")
}

/// Applies the (possibly partial) wire config `change` onto `current` and
/// validates the result with the estimator's [`TrackerConfig::validate`]
/// (and a trial construction of the filter). Returns the complete new
/// config, or the first bad field by its wire name with the allowed range.
pub fn resolve(change: &VehicleConfig, current: &TrackerConfig) -> Result<TrackerConfig, InvalidConfig> {
    change.check_structure().map_err(|e| InvalidConfig {
        field: e.field,
        message: e.message,
    })?;
    let applied = apply(change, current);
    let invalid = |e: est::ConfigError| InvalidConfig {
        field: wire_field_name(&e.field),
        message: e.message,
    };
    applied.validate().map_err(invalid)?;
    est::Tracker::new(applied).map_err(invalid)?;
    Ok(applied)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn non_default() -> TrackerConfig {
        let mut t = TrackerConfig::with_kind(est::FilterKind::ImccAickfSqrt);
        t.vehicle.mass = 1800.0;
        t.vehicle.steering_ratio = 1.0;
        t.vehicle.tyre = est::TyreModel::Fiala;
        t.vehicle.friction = 0.7;
        t.vehicle.roll_gradient = 0.008;
        t.vehicle.augment = est::Augmentation::StiffnessScale;
        t.filter.process_noise = [1e-3, 2e-6, 3e-4];
        t.filter.correntropy.kernel = est::KernelShape::PerChannel;
        t.filter.correntropy.kernel_width = est::KernelWidth::Fixed { sigma: 2.5 };
        t.filter.correntropy.max_iterations = 5;
        t.filter.adaptation.memory = est::Memory::SageHusa { fading: 0.97 };
        t.filter.adaptation.window = 50;
        t.filter.adaptation.adapt_q = true;
        t.max_gap = 0.25;
        t.low_speed = 1.5;
        t
    }

    #[test]
    fn tracker_config_round_trips_through_the_wire() {
        for t in [TrackerConfig::default(), non_default()] {
            let wire = to_wire(&t);
            assert!(wire.vehicle.is_complete());
            assert_eq!(apply(&wire, &TrackerConfig::default()), t);
            assert_eq!(to_wire(&apply(&wire, &TrackerConfig::default())), wire);
            let (bytes, encoding) = proto::codec::encode(&wire).unwrap();
            assert_eq!(
                proto::codec::decode::<VehicleConfig>(&bytes, &encoding).unwrap(),
                wire
            );
        }
    }

    #[test]
    fn an_empty_config_changes_nothing_and_a_partial_one_only_its_fields() {
        let base = non_default();
        assert_eq!(apply(&VehicleConfig::default(), &base), base);
        let mut change = VehicleConfig::default();
        change.filter.kind = Some(proto::FilterKind::Ckf);
        change.filter.window = Some(12);
        let applied = resolve(&change, &base).unwrap();
        assert_eq!(applied.filter.kind, est::FilterKind::Ckf);
        assert_eq!(applied.filter.adaptation.window, 12);
        assert_eq!(applied.vehicle, base.vehicle);
        assert_eq!(applied.max_gap, base.max_gap);
    }

    #[test]
    fn kinds_map_by_name() {
        for kind in est::FilterKind::ALL {
            assert_eq!(kind_to_wire(kind).as_str(), kind.name());
            assert_eq!(kind_from_wire(kind_to_wire(kind)), kind);
        }
        for tyre in est::TyreModel::ALL {
            assert_eq!(tyre_to_wire(tyre).as_str(), tyre.name());
            assert_eq!(tyre_from_wire(tyre_to_wire(tyre)), tyre);
        }
        for augment in est::Augmentation::ALL {
            assert_eq!(augment_to_wire(augment).as_str(), augment.name());
            assert_eq!(augment_from_wire(augment_to_wire(augment)), augment);
        }
    }

    #[test]
    fn augment_selects_the_model_in_both_directions() {
        let base = TrackerConfig::default();
        let mut change = VehicleConfig::default();
        change.vehicle.augment = Some(proto::Augmentation::StiffnessScale);
        let augmented = resolve(&change, &base).unwrap();
        assert_eq!(augmented.vehicle.augment, est::Augmentation::StiffnessScale);
        assert!(matches!(
            est::Tracker::new(augmented).unwrap().filter(),
            est::TrackerFilter::Augmented(_)
        ));
        change.vehicle.augment = Some(proto::Augmentation::AyBias);
        let biased = resolve(&change, &augmented).unwrap();
        assert_eq!(biased.vehicle.augment, est::Augmentation::AyBias);
        assert!(matches!(
            est::Tracker::new(biased).unwrap().filter(),
            est::TrackerFilter::AyBias(_)
        ));
        change.vehicle.augment = Some(proto::Augmentation::None);
        let plain = resolve(&change, &augmented).unwrap();
        assert_eq!(plain.vehicle.augment, est::Augmentation::None);
        assert!(matches!(
            est::Tracker::new(plain).unwrap().filter(),
            est::TrackerFilter::Plain(_)
        ));
        // A change that leaves `augment` out keeps the vehicle's.
        let mut other = VehicleConfig::default();
        other.filter.kind = Some(proto::FilterKind::Ckf);
        assert_eq!(
            resolve(&other, &augmented).unwrap().vehicle.augment,
            est::Augmentation::StiffnessScale
        );
    }

    #[test]
    fn invalid_configs_name_the_wire_field_and_range() {
        let base = TrackerConfig::default();
        let mut change = VehicleConfig::default();
        change.filter.window = Some(1);
        let e = resolve(&change, &base).unwrap_err();
        assert_eq!(e.field, "filter.window");
        assert!(e.message.contains("between 2 and 10000"), "{e}");
        let mut change = VehicleConfig::default();
        change.vehicle.mass = Some(-5.0);
        assert_eq!(resolve(&change, &base).unwrap_err().field, "vehicle.mass");
        let mut change = VehicleConfig::default();
        change.filter.lambda_min = Some(0.5);
        assert_eq!(resolve(&change, &base).unwrap_err().field, "filter.lambda_min");
        let mut change = VehicleConfig::default();
        change.filter.max_gap = Some(f64::NAN);
        assert_eq!(resolve(&change, &base).unwrap_err().field, "filter.max_gap");
        let mut change = VehicleConfig::default();
        change.filter.r_ceiling = Some([1e-12, 1.0, 1.0]);
        assert_eq!(resolve(&change, &base).unwrap_err().field, "filter.r_ceiling[0]");
    }
}
