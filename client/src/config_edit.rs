//! Editing a [`VehicleConfig`] by `key=value` settings, as
//! `sideslip-client config set --set filter.max_gap=0.25` does.
//!
//! A key is `section.field` (`vehicle.mass`, `filter.kind`) or a bare
//! field name when it is unambiguous (`mass`, `max_gap`). The value is
//! JSON (`0.25`, `[1e-4, 1e-6, 1e-2]`, `true`,
//! `{"mode": "fixed", "sigma": 3.0}`, `null` to leave the field unset);
//! anything that is not JSON is taken as a string (`ckf`, `per-channel`).
//! Field names and value types are those of the config's JSON form
//! (`docs/PROTOCOL.md` §4.5), checked by the same decoder the service
//! uses, so a typo is an error, never silently ignored.
//!
//! ```
//! use sideslip_client::config_edit::apply_setting;
//! use sideslip_client::VehicleConfig;
//! use sideslip_proto::FilterKind;
//! let mut config = VehicleConfig::default();
//! apply_setting(&mut config, "kind=ckf").unwrap();
//! apply_setting(&mut config, "filter.process_noise=[1e-4, 1e-6, 1e-2]").unwrap();
//! apply_setting(&mut config, "vehicle.mass=1500").unwrap();
//! assert_eq!(config.filter.kind, Some(FilterKind::Ckf));
//! assert_eq!(config.vehicle.mass, Some(1500.0));
//! assert!(apply_setting(&mut config, "filter.max_gapp=1").is_err());
//! ```

use std::fmt;

use serde_json::{Map, Value};
use sideslip_proto::VehicleConfig;

/// The sections of a config, as in its JSON form.
const SECTIONS: [&str; 2] = ["vehicle", "filter"];

/// A `key=value` setting that cannot be applied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EditError {
    /// The setting as given.
    pub setting: String,
    /// What is wrong and what to give instead.
    pub message: String,
}

impl fmt::Display for EditError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "setting `{}`: {}", self.setting, self.message)
    }
}

impl std::error::Error for EditError {}

/// Applies one `key=value` setting to `config` (see the module docs). On an
/// error `config` is unchanged.
pub fn apply_setting(config: &mut VehicleConfig, setting: &str) -> Result<(), EditError> {
    let fail = |message: String| EditError {
        setting: setting.to_owned(),
        message,
    };
    let (key, text) = setting
        .split_once('=')
        .ok_or_else(|| fail("expected key=value, e.g. filter.max_gap=0.25".to_owned()))?;
    let (key, text) = (key.trim(), text.trim());
    let mut json = serde_json::to_value(*config).map_err(|e| fail(format!("cannot edit the config: {e}")))?;
    let root = json
        .as_object_mut()
        .ok_or_else(|| fail("the config is not a JSON object".to_owned()))?;
    let (section, field) = resolve_key(root, key).map_err(fail)?;
    let value = serde_json::from_str::<Value>(text).unwrap_or_else(|_| Value::String(text.to_owned()));
    if let Some(Value::Object(fields)) = root.get_mut(section) {
        fields.insert(field, value);
    }
    *config = serde_json::from_value(json).map_err(|e| {
        fail(format!(
            "invalid value `{text}` for {section}.{}: {e}",
            key.rsplit('.').next().unwrap_or(key)
        ))
    })?;
    Ok(())
}

/// The section and field a key names, checked against the fields the
/// config's JSON form has.
fn resolve_key(root: &Map<String, Value>, key: &str) -> Result<(&'static str, String), String> {
    let fields_of = |section: &str| -> Vec<String> {
        match root.get(section) {
            Some(Value::Object(fields)) => fields.keys().cloned().collect(),
            _ => Vec::new(),
        }
    };
    let known = |section: &str| -> String { fields_of(section).join(", ") };
    match key.split_once('.') {
        Some((section, field)) => {
            let Some(section) = SECTIONS.into_iter().find(|s| *s == section) else {
                return Err(format!(
                    "unknown section `{section}`; use `vehicle.` or `filter.`"
                ));
            };
            if fields_of(section).iter().any(|f| f == field) {
                Ok((section, field.to_owned()))
            } else {
                Err(format!(
                    "`{section}` has no field `{field}`; its fields are: {}",
                    known(section)
                ))
            }
        }
        None => {
            let matches: Vec<&'static str> = SECTIONS
                .into_iter()
                .filter(|s| fields_of(s).iter().any(|f| f == key))
                .collect();
            match matches.as_slice() {
                [section] => Ok((section, key.to_owned())),
                [] if key == "version" => Err("the version cannot be set".to_owned()),
                [] => Err(format!(
                    "unknown field `{key}`; vehicle fields: {}; filter fields: {}",
                    known("vehicle"),
                    known("filter")
                )),
                _ => Err(format!(
                    "`{key}` is ambiguous; write vehicle.{key} or filter.{key}"
                )),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_proto::{FilterKind, KernelKind, KernelWidth, Memory};

    fn edited(settings: &[&str]) -> Result<VehicleConfig, EditError> {
        let mut config = VehicleConfig::default();
        for s in settings {
            apply_setting(&mut config, s)?;
        }
        Ok(config)
    }

    #[test]
    fn settings_of_every_value_shape_apply() {
        let config = edited(&[
            "filter.kind=imcc-aickf-sqrt",
            "max_gap = 0.25",
            "filter.max_iterations=5",
            "adapt_r=false",
            "kernel=per-channel",
            r#"kernel_width={"mode": "adaptive", "scale": 1.5, "min_sigma": 1.0}"#,
            r#"memory={"mode": "sage-husa", "fading": 0.97}"#,
            "measurement_noise=[1e-4, 0.05, 0.01]",
            "steering_ratio=15.5",
        ])
        .expect("all valid");
        assert_eq!(config.filter.kind, Some(FilterKind::ImccAickfSqrt));
        assert_eq!(config.filter.max_gap, Some(0.25));
        assert_eq!(config.filter.max_iterations, Some(5));
        assert_eq!(config.filter.adapt_r, Some(false));
        assert_eq!(config.filter.kernel, Some(KernelKind::PerChannel));
        assert_eq!(
            config.filter.kernel_width,
            Some(KernelWidth::Adaptive {
                scale: 1.5,
                min_sigma: 1.0
            })
        );
        assert_eq!(config.filter.memory, Some(Memory::SageHusa { fading: 0.97 }));
        assert_eq!(config.filter.measurement_noise, Some([1e-4, 0.05, 0.01]));
        assert_eq!(config.vehicle.steering_ratio, Some(15.5));
        // Untouched fields stay unset, so the service keeps their values.
        assert_eq!(config.vehicle.mass, None);
        assert_eq!(config.filter.window, None);
    }

    #[test]
    fn null_unsets_a_field() {
        let config = edited(&["mass=1500", "vehicle.mass=null"]).expect("valid");
        assert_eq!(config.vehicle.mass, None);
    }

    #[test]
    fn typos_and_bad_values_are_errors_that_leave_the_config_unchanged() {
        let mut config = edited(&["max_gap=0.5"]).expect("valid");
        let before = config;
        for (setting, needle) in [
            ("max_gapp=1", "unknown field `max_gapp`"),
            ("filter.masss=1", "`filter` has no field `masss`"),
            ("filters.kind=ckf", "unknown section `filters`"),
            ("kind=kalman", "invalid value `kalman` for filter.kind"),
            ("max_gap=fast", "invalid value `fast`"),
            ("process_noise=[1, 2]", "invalid value"),
            ("max_iterations=-1", "invalid value"),
            ("max_gap", "expected key=value"),
            ("version=2", "cannot be set"),
        ] {
            let err = apply_setting(&mut config, setting).unwrap_err();
            assert!(err.to_string().contains(needle), "{setting}: {err}");
            assert_eq!(config, before, "{setting} changed the config");
        }
    }

    #[test]
    fn unknown_field_error_lists_the_known_fields() {
        let err = edited(&["bogus=1"]).unwrap_err();
        assert!(err.message.contains("cornering_front"), "{err}");
        assert!(err.message.contains("lambda_max"), "{err}");
    }
}
