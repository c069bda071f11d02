//! The vehicle configuration of `sideslip batch --config FILE`: a TOML or
//! JSON [`VehicleConfig`] (the wire's, every field optional) merged onto the
//! defaults and turned into the estimator's [`TrackerConfig`].
//!
//! ```toml
//! # version = 1 may be left out
//! [vehicle]
//! mass = 1650.0
//! steering_ratio = 16.0
//!
//! [filter]
//! kind = "imcc-aickf"
//! max_gap = 0.25
//! kernel_width = { mode = "fixed", sigma = 3.0 }
//! ```
//!
//! Fields of [`TrackerConfig`] that [`VehicleConfig`] does not carry
//! (`min_speed`, `integrator`, `measurement_limits`, `input_limits`, the
//! UKF's parameters) keep their defaults.

use std::path::Path;

use sideslip_estimator::{
    FilterKind, KernelShape, KernelWidth as EstKernelWidth, Memory as EstMemory, TrackerConfig,
};
use sideslip_proto::config::{KernelKind, KernelWidth, Memory};
use sideslip_proto::messages::PROTOCOL_VERSION;
use sideslip_proto::{FilterKind as WireFilterKind, VehicleConfig};

/// Reads `path` as TOML (`.toml`) or JSON (`.json`, or any other name whose
/// text starts with `{`) and returns the merged, validated tracker
/// configuration.
pub fn load(path: &Path) -> Result<TrackerConfig, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let json = match path.extension().and_then(|e| e.to_str()) {
        Some("json") => true,
        Some("toml") => false,
        _ => text.trim_start().starts_with('{'),
    };
    let config = parse(&text, json).map_err(|e| format!("{}: {e}", path.display()))?;
    tracker_config(&config).map_err(|e| format!("{}: {e}", path.display()))
}

/// Parses a config file's text; `version` defaults to the current one.
pub fn parse(text: &str, json: bool) -> Result<VehicleConfig, String> {
    let mut value: serde_json::Value = if json {
        serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))?
    } else {
        let table: toml::Table = toml::from_str(text).map_err(|e| format!("not valid TOML: {e}"))?;
        serde_json::to_value(table).map_err(|e| e.to_string())?
    };
    let object = value
        .as_object_mut()
        .ok_or("a vehicle config must be a table (TOML) or an object (JSON)")?;
    object
        .entry("version")
        .or_insert_with(|| serde_json::Value::from(PROTOCOL_VERSION));
    let config: VehicleConfig = serde_json::from_value(value)
        .map_err(|e| format!("{e}; the fields are those of VehicleConfig in docs/PROTOCOL.md"))?;
    config.check_structure().map_err(|e| e.to_string())?;
    Ok(config)
}

/// The tracker configuration `config` describes: each field given, the
/// default otherwise. Fails with the first invalid field.
pub fn tracker_config(config: &VehicleConfig) -> Result<TrackerConfig, String> {
    let mut t = TrackerConfig::default();
    let v = &config.vehicle;
    let p = &mut t.vehicle;
    let vehicle_fields = [
        (&mut p.mass, v.mass),
        (&mut p.yaw_inertia, v.yaw_inertia),
        (&mut p.cg_to_front, v.cg_to_front),
        (&mut p.cg_to_rear, v.cg_to_rear),
        (&mut p.cornering_front, v.cornering_front),
        (&mut p.cornering_rear, v.cornering_rear),
        (&mut p.steering_ratio, v.steering_ratio),
    ];
    for (field, given) in vehicle_fields {
        if let Some(x) = given {
            *field = x;
        }
    }
    let f = &config.filter;
    if let Some(kind) = f.kind {
        t.filter.kind = filter_kind(kind);
    }
    set(&mut t.filter.process_noise, f.process_noise);
    set(&mut t.filter.measurement_noise, f.measurement_noise);
    set(&mut t.filter.initial_covariance, f.initial_covariance);
    set(&mut t.initial_speed, f.initial_speed);
    set(&mut t.low_speed, f.low_speed);
    set(&mut t.max_gap, f.max_gap);
    set(&mut t.max_substep, f.max_substep);
    let c = &mut t.filter.correntropy;
    set(&mut c.max_iterations, f.max_iterations);
    set(&mut c.tolerance, f.tolerance);
    set(&mut c.lambda_min, f.lambda_min);
    set(&mut c.lambda_max, f.lambda_max);
    if let Some(kernel) = f.kernel {
        c.kernel = match kernel {
            KernelKind::Joint => KernelShape::Joint,
            KernelKind::PerChannel => KernelShape::PerChannel,
        };
    }
    if let Some(width) = f.kernel_width {
        c.kernel_width = match width {
            KernelWidth::Fixed { sigma } => EstKernelWidth::Fixed { sigma },
            KernelWidth::Adaptive { scale, min_sigma } => EstKernelWidth::Adaptive { scale, min_sigma },
        };
    }
    let a = &mut t.filter.adaptation;
    set(&mut a.adapt_r, f.adapt_r);
    set(&mut a.adapt_q, f.adapt_q);
    set(&mut a.window, f.window);
    set(&mut a.weighted, f.weighted);
    if let Some(memory) = f.memory {
        a.memory = match memory {
            Memory::Window => EstMemory::Window,
            Memory::SageHusa { fading } => EstMemory::SageHusa { fading },
        };
    }
    set(&mut a.r_floor, f.r_floor);
    set(&mut a.r_ceiling, f.r_ceiling);
    set(&mut a.q_floor, f.q_floor);
    set(&mut a.q_ceiling, f.q_ceiling);
    t.validate().map_err(|e| e.to_string())?;
    Ok(t)
}

fn set<T>(field: &mut T, given: Option<T>) {
    if let Some(x) = given {
        *field = x;
    }
}

/// The estimator's kind of a wire kind (the two enums share their names).
pub fn filter_kind(kind: WireFilterKind) -> FilterKind {
    FilterKind::ALL
        .into_iter()
        .find(|k| k.name() == kind.as_str())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_estimator::VehicleParams;
    use sideslip_proto::config::{FilterConfig, VehicleParamsConfig};

    /// The fully resolved [`VehicleConfig`] of `t` (every field `Some`): the
    /// inverse of [`tracker_config`] on the fields a `VehicleConfig` carries.
    fn vehicle_config(t: &TrackerConfig) -> VehicleConfig {
        let VehicleParams {
            mass,
            yaw_inertia,
            cg_to_front,
            cg_to_rear,
            cornering_front,
            cornering_rear,
            steering_ratio,
        } = t.vehicle;
        let c = &t.filter.correntropy;
        let a = &t.filter.adaptation;
        VehicleConfig {
            version: PROTOCOL_VERSION,
            vehicle: VehicleParamsConfig {
                mass: Some(mass),
                yaw_inertia: Some(yaw_inertia),
                cg_to_front: Some(cg_to_front),
                cg_to_rear: Some(cg_to_rear),
                cornering_front: Some(cornering_front),
                cornering_rear: Some(cornering_rear),
                steering_ratio: Some(steering_ratio),
            },
            filter: FilterConfig {
                kind: Some(wire_filter_kind(t.filter.kind)),
                process_noise: Some(t.filter.process_noise),
                measurement_noise: Some(t.filter.measurement_noise),
                initial_covariance: Some(t.filter.initial_covariance),
                initial_speed: Some(t.initial_speed),
                low_speed: Some(t.low_speed),
                max_gap: Some(t.max_gap),
                max_substep: Some(t.max_substep),
                max_iterations: Some(c.max_iterations),
                tolerance: Some(c.tolerance),
                lambda_min: Some(c.lambda_min),
                lambda_max: Some(c.lambda_max),
                kernel: Some(match c.kernel {
                    KernelShape::Joint => KernelKind::Joint,
                    KernelShape::PerChannel => KernelKind::PerChannel,
                }),
                kernel_width: Some(match c.kernel_width {
                    EstKernelWidth::Fixed { sigma } => KernelWidth::Fixed { sigma },
                    EstKernelWidth::Adaptive { scale, min_sigma } => {
                        KernelWidth::Adaptive { scale, min_sigma }
                    }
                }),
                adapt_r: Some(a.adapt_r),
                adapt_q: Some(a.adapt_q),
                window: Some(a.window),
                weighted: Some(a.weighted),
                memory: Some(match a.memory {
                    EstMemory::Window => Memory::Window,
                    EstMemory::SageHusa { fading } => Memory::SageHusa { fading },
                }),
                r_floor: Some(a.r_floor),
                r_ceiling: Some(a.r_ceiling),
                q_floor: Some(a.q_floor),
                q_ceiling: Some(a.q_ceiling),
            },
        }
    }

    fn wire_filter_kind(kind: FilterKind) -> WireFilterKind {
        WireFilterKind::ALL
            .into_iter()
            .find(|k| k.as_str() == kind.name())
            .unwrap_or_default()
    }

    #[test]
    fn empty_config_gives_the_defaults() {
        for (text, json) in [("", false), ("{}", true), ("version = 1", false)] {
            let config = parse(text, json).unwrap();
            assert_eq!(tracker_config(&config).unwrap(), TrackerConfig::default());
        }
    }

    #[test]
    fn default_tracker_config_round_trips_through_vehicle_config() {
        let t = TrackerConfig::default();
        let v = vehicle_config(&t);
        assert!(v.vehicle.is_complete());
        assert_eq!(tracker_config(&v).unwrap(), t);
    }

    #[test]
    fn every_field_round_trips() {
        let mut t = TrackerConfig::with_kind(FilterKind::ImccAickfSqrt);
        t.vehicle.mass = 1720.0;
        t.vehicle.steering_ratio = 16.5;
        t.filter.process_noise = [1e-3, 2e-6, 3e-4];
        t.initial_speed = 12.0;
        t.max_gap = 0.25;
        t.filter.correntropy.max_iterations = 5;
        t.filter.correntropy.kernel = KernelShape::PerChannel;
        t.filter.correntropy.kernel_width = EstKernelWidth::Fixed { sigma: 3.0 };
        t.filter.adaptation.memory = EstMemory::SageHusa { fading: 0.97 };
        t.filter.adaptation.adapt_q = true;
        t.filter.adaptation.window = 40;
        let v = vehicle_config(&t);
        assert_eq!(tracker_config(&v).unwrap(), t);
        // Through both file formats too.
        let json = serde_json::to_string(&v).unwrap();
        assert_eq!(tracker_config(&parse(&json, true).unwrap()).unwrap(), t);
        let toml_text = toml::to_string(&v).unwrap();
        assert_eq!(tracker_config(&parse(&toml_text, false).unwrap()).unwrap(), t);
        for kind in FilterKind::ALL {
            assert_eq!(filter_kind(wire_filter_kind(kind)), kind);
        }
    }

    #[test]
    fn a_partial_toml_config_is_merged_onto_the_defaults() {
        let text = r#"
            [vehicle]
            mass = 1650.0
            [filter]
            kind = "ckf"
            max_gap = 0.25
            kernel_width = { mode = "fixed", sigma = 3.0 }
        "#;
        let t = tracker_config(&parse(text, false).unwrap()).unwrap();
        let mut expected = TrackerConfig::with_kind(FilterKind::Ckf);
        expected.vehicle.mass = 1650.0;
        expected.max_gap = 0.25;
        expected.filter.correntropy.kernel_width = EstKernelWidth::Fixed { sigma: 3.0 };
        assert_eq!(t, expected);
    }

    #[test]
    fn bad_configs_name_the_problem() {
        let err = parse(r#"{"filter": {"kind": "kalman"}}"#, true).unwrap_err();
        assert!(err.contains("kalman"), "{err}");
        let err = parse("[filter]\nmax_gapp = 1.0", false).unwrap_err();
        assert!(err.contains("max_gapp"), "{err}");
        let err = tracker_config(&parse("[vehicle]\nmass = -3.0", false).unwrap()).unwrap_err();
        assert!(err.contains("mass"), "{err}");
        let err = parse("version = 7", false).unwrap_err();
        assert!(err.contains("version 7"), "{err}");
    }
}
