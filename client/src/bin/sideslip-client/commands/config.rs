//! `sideslip-client config get VEHICLE` and
//! `sideslip-client config set VEHICLE (FILE.json | --kind KIND | --set key=value…)`:
//! read a vehicle's effective configuration, or merge a change onto it.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use sideslip_client::config_edit::apply_setting;
use sideslip_client::proto::codec::{self, JSON_ENCODING};
use sideslip_client::proto::FilterKind;
use sideslip_client::{Client, VehicleConfig, VehicleId};

use crate::failure::Failure;
use crate::output;

/// Arguments of `config`.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// Get or set.
    #[command(subcommand)]
    pub action: ConfigAction,
}

/// The `config` subcommands.
#[derive(Debug, Subcommand)]
pub enum ConfigAction {
    /// Print the vehicle's effective configuration (JSON, every field set).
    Get {
        /// The vehicle.
        #[arg(value_name = "VEHICLE")]
        vehicle: VehicleId,
    },
    /// Change the vehicle's configuration; prints the applied one.
    ///
    /// The change is merged onto the current configuration: fields not
    /// given keep their values. The service validates the result and
    /// changes nothing if it is invalid. FILE, --kind and --set combine, in
    /// that order.
    Set(SetArgs),
}

/// Arguments of `config set`.
#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("change").required(true).multiple(true).args(["file", "kind", "set"]))]
pub struct SetArgs {
    /// The vehicle.
    #[arg(value_name = "VEHICLE")]
    pub vehicle: VehicleId,
    /// A (partial) config in JSON, e.g. {"version": 1, "filter": {"kind": "ckf"}}.
    #[arg(value_name = "FILE.json")]
    pub file: Option<PathBuf>,
    /// The filter kind: ckf, srckf, mcc-ckf, imcc-ckf, aickf, imcc-aickf,
    /// imcc-aickf-sqrt, ekf or ukf.
    #[arg(long, value_name = "KIND")]
    pub kind: Option<FilterKind>,
    /// A field to set: `section.field=value` or `field=value`, the value in
    /// JSON (strings may be bare), e.g. --set filter.max_gap=0.25
    /// --set mass=1500 --set 'process_noise=[1e-4,1e-6,1e-2]'. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Runs `config`.
pub async fn run(client: &Client, args: ConfigArgs, json: bool) -> Result<(), Failure> {
    match args.action {
        ConfigAction::Get { vehicle } => {
            let config = client.config(&vehicle).await?;
            print_config(&config, json);
        }
        ConfigAction::Set(set) => {
            let file_text = match &set.file {
                Some(path) => Some(std::fs::read(path).map_err(|e| {
                    Failure::Input(format!("cannot read config file {}: {e}", path.display()))
                })?),
                None => None,
            };
            let change =
                build_change(file_text.as_deref(), set.kind, &set.set).map_err(|e| match &set.file {
                    Some(path) => Failure::Input(format!("{}: {e}", path.display())),
                    None => Failure::Input(e),
                })?;
            let applied = client.set_config(&set.vehicle, &change).await?;
            if !json {
                println!("applied config of {}:", set.vehicle);
            }
            print_config(&applied, json);
        }
    }
    Ok(())
}

fn print_config(config: &VehicleConfig, json: bool) {
    if json {
        output::print_json_line(config);
    } else {
        output::print_json_pretty(config);
    }
}

/// The change to send: the file's config (if any), then the kind, then
/// each `key=value` setting.
fn build_change(
    file_json: Option<&[u8]>,
    kind: Option<FilterKind>,
    settings: &[String],
) -> Result<VehicleConfig, String> {
    let mut config = match file_json {
        Some(bytes) => codec::decode::<VehicleConfig>(bytes, JSON_ENCODING).map_err(|e| e.to_string())?,
        None => VehicleConfig::default(),
    };
    if let Some(kind) = kind {
        config.filter.kind = Some(kind);
    }
    for setting in settings {
        apply_setting(&mut config, setting).map_err(|e| e.to_string())?;
    }
    config.check_structure().map_err(|e| e.to_string())?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::cli::{Cli, Command};

    fn set_args(args: &[&str]) -> Result<SetArgs, clap::Error> {
        let cli = Cli::try_parse_from(["sideslip-client", "config", "set"].iter().chain(args))?;
        match cli.command {
            Command::Config(ConfigArgs {
                action: ConfigAction::Set(set),
            }) => Ok(set),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn set_needs_a_change() {
        let err = set_args(&["car-1"]).unwrap_err();
        assert_eq!(err.exit_code(), 2);
    }

    #[test]
    fn set_parses_kind_and_repeated_settings() {
        let set = set_args(&[
            "car-1",
            "--kind",
            "ckf",
            "--set",
            "max_gap=0.25",
            "--set",
            "mass=1500",
        ])
        .expect("valid");
        assert_eq!(set.vehicle.as_str(), "car-1");
        assert_eq!(set.kind, Some(FilterKind::Ckf));
        let change = build_change(None, set.kind, &set.set).expect("valid change");
        assert_eq!(change.filter.kind, Some(FilterKind::Ckf));
        assert_eq!(change.filter.max_gap, Some(0.25));
        assert_eq!(change.vehicle.mass, Some(1500.0));
        assert_eq!(change.filter.window, None);
    }

    #[test]
    fn set_rejects_an_unknown_kind_as_usage_error() {
        let err = set_args(&["car-1", "--kind", "kalman"]).unwrap_err();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("imcc-aickf"), "{err}");
    }

    #[test]
    fn file_then_kind_then_settings_override_in_order() {
        let file = br#"{"version": 1, "filter": {"kind": "ekf", "max_gap": 1.0, "window": 20}}"#;
        let settings = vec!["max_gap=0.5".to_owned()];
        let change = build_change(Some(file), Some(FilterKind::Ukf), &settings).expect("valid");
        assert_eq!(change.filter.kind, Some(FilterKind::Ukf));
        assert_eq!(change.filter.max_gap, Some(0.5));
        assert_eq!(change.filter.window, Some(20));
    }

    #[test]
    fn bad_files_and_settings_are_reported() {
        let typo = br#"{"version": 1, "filter": {"kindd": "ekf"}}"#;
        let err = build_change(Some(typo), None, &[]).unwrap_err();
        assert!(err.contains("kindd"), "{err}");
        let err = build_change(None, None, &["filter.nope=1".to_owned()]).unwrap_err();
        assert!(err.contains("no field `nope`"), "{err}");
        let err = build_change(Some(b"not json"), None, &[]).unwrap_err();
        assert!(err.contains("VehicleConfig"), "{err}");
    }
}
