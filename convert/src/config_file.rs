//! The vehicle configuration of `sideslip batch --config FILE`: a TOML or
//! JSON [`VehicleConfig`] (the wire's, every field optional) merged onto the
//! defaults and turned into the estimator's [`TrackerConfig`].
//!
//! ```toml
//! # version = 1 may be left out
//! [vehicle]
//! mass = 1650.0
//! steering_ratio = 16.0
//! tyre = "fiala"        # linear (default) or fiala (SPEC §1.4)
//! friction = 0.9        # μ of the Fiala tyre
//! roll_gradient = 0.008 # rad per m/s² (SPEC §1.5); 0 for a levelled sensor
//! augment = "stiffness-scale" # none or stiffness-scale (SPEC §1.6)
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

use crate::vehicle_config::resolve;
use sideslip_estimator::TrackerConfig;
use sideslip_proto::messages::PROTOCOL_VERSION;
use sideslip_proto::VehicleConfig;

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
/// default otherwise; the same merge and validation as a config set on the
/// service ([`resolve`]). Fails with the first invalid field.
pub fn tracker_config(config: &VehicleConfig) -> Result<TrackerConfig, String> {
    resolve(config, &TrackerConfig::default()).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle_config::{kind_from_wire, kind_to_wire, to_wire as vehicle_config};
    use sideslip_estimator::{FilterKind, KernelShape, KernelWidth as EstKernelWidth, Memory as EstMemory};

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
        t.vehicle.tyre = sideslip_estimator::TyreModel::Fiala;
        t.vehicle.friction = 0.85;
        t.vehicle.roll_gradient = 0.007;
        t.vehicle.augment = sideslip_estimator::Augmentation::StiffnessScale;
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
            assert_eq!(kind_from_wire(kind_to_wire(kind)), kind);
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
    fn the_vehicle_table_selects_the_augmentation() {
        for (name, augment) in [
            (
                "stiffness-scale",
                sideslip_estimator::Augmentation::StiffnessScale,
            ),
            ("ay-bias", sideslip_estimator::Augmentation::AyBias),
            ("none", sideslip_estimator::Augmentation::None),
        ] {
            let text = format!("[vehicle]\naugment = \"{name}\"");
            assert_eq!(
                tracker_config(&parse(&text, false).unwrap())
                    .unwrap()
                    .vehicle
                    .augment,
                augment
            );
            let json = format!(r#"{{"vehicle": {{"augment": "{name}"}}}}"#);
            assert_eq!(
                tracker_config(&parse(&json, true).unwrap())
                    .unwrap()
                    .vehicle
                    .augment,
                augment
            );
        }
        let err = parse("[vehicle]\naugment = \"mu\"", false).unwrap_err();
        assert!(err.contains("mu"), "{err}");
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
        let err = parse("[vehicle]\ntyre = \"magic\"", false).unwrap_err();
        assert!(err.contains("magic"), "{err}");
        let err = tracker_config(&parse("[vehicle]\nroll_gradient = 0.2", false).unwrap()).unwrap_err();
        assert!(err.contains("roll_gradient"), "{err}");
    }
}
