//! What `sideslip batch --identify DIR` writes: for each vehicle whose
//! parameters could be fitted, a vehicle config file `DIR/<vehicle id>.json`,
//! and for every vehicle a row of the table `DIR/identification.csv`.
//!
//! A config file is the wire's [`VehicleConfig`] in its JSON form
//! (`docs/PROTOCOL.md` §4.5), made by the service's own
//! [`to_wire`] from the run's tracker configuration with the fitted vehicle
//! parameters in place: every field is set, so it is the complete
//! configuration the vehicle was re-identified with. It is what
//! `sideslip-client config set VEHICLE FILE.json` sends and what
//! `sideslip batch --config FILE.json` reads.
//!
//! The table has one row per vehicle, in the order of the estimate log:
//!
//! ```text
//! vehicle_id,status,config,rows,samples,samples_used,
//! cornering_front,cornering_front_std_error,cornering_front_lower,cornering_front_upper,
//! cornering_rear,cornering_rear_std_error,cornering_rear_lower,cornering_rear_upper,
//! yaw_inertia,yaw_inertia_std_error,yaw_inertia_lower,yaw_inertia_upper,
//! yaw_rate_residual_rms,lateral_residual_rms,iterations,rounds,message
//! ```
//!
//! `status` is `identified` or why not (`no_excitation`,
//! `not_identifiable`, `non_physical`, `smoother_failed`, `invalid_options`),
//! `config` the file written (empty if none), `rows` the vehicle's rows,
//! `samples` those given to the fit (the first 2^19 at most), `samples_used`
//! those it used; the intervals are 95 %. `yaw_inertia` is the value in the
//! config file: fitted (with its interval) under
//! `--identify-yaw-inertia`, otherwise the configured one (interval empty).
//! `message` says what went wrong, quoted.
//!
//! Under `--partition i/N` with N > 1 the table is
//! `identification-i-of-N.csv`, so that the machines of one fleet can share
//! the directory.

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use sideslip_convert::vehicle_config::to_wire;
use sideslip_estimator::identify::{Identification, IdentifyError, Interval};
use sideslip_estimator::TrackerConfig;
use sideslip_proto::VehicleConfig;

use super::estimate::Identified;
use sideslip_proto::partition::Partition;

/// The header of the identification table.
pub const TABLE_HEADER: &str = "vehicle_id,status,config,rows,samples,samples_used,\
cornering_front,cornering_front_std_error,cornering_front_lower,cornering_front_upper,\
cornering_rear,cornering_rear_std_error,cornering_rear_lower,cornering_rear_upper,\
yaw_inertia,yaw_inertia_std_error,yaw_inertia_lower,yaw_inertia_upper,\
yaw_rate_residual_rms,lateral_residual_rms,iterations,rounds,message";

/// The table's file name in the directory for `partition`.
pub fn table_name(partition: Partition) -> String {
    if partition.count == 1 {
        "identification.csv".to_owned()
    } else {
        format!("identification-{}-of-{}.csv", partition.index, partition.count)
    }
}

/// The `status` of an identification that gave no fit.
pub fn failure_status(error: &IdentifyError) -> &'static str {
    match error {
        IdentifyError::NoExcitation { .. } => "no_excitation",
        IdentifyError::NotIdentifiable => "not_identifiable",
        IdentifyError::NonPhysical { .. } => "non_physical",
        IdentifyError::Smoother(_) => "smoother_failed",
        IdentifyError::Config(_) => "invalid_options",
    }
}

/// Creates the output directory (and its parents) if needed.
pub fn prepare_dir(dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("--identify: cannot create the directory {}: {e}", dir.display()))?;
    if !dir.is_dir() {
        return Err(format!("--identify: {} is not a directory", dir.display()));
    }
    Ok(())
}

/// The vehicle config a fit gives: `config` with the fitted vehicle
/// parameters, every field set (with `--tune`,
/// [`super::tune::fitted_config`] adds the fitted noise).
pub fn fitted_config(config: &TrackerConfig, fit: &Identification) -> VehicleConfig {
    let mut fitted = *config;
    fitted.vehicle = fit.params;
    to_wire(&fitted)
}

/// The name and text of `vehicle`'s config file: `<vehicle>.json`, the
/// config as pretty JSON.
pub fn config_file(vehicle: &str, config: &VehicleConfig) -> io::Result<(String, String)> {
    let mut text = serde_json::to_string_pretty(config).map_err(io::Error::other)?;
    text.push('\n');
    Ok((format!("{vehicle}.json"), text))
}

/// Writes `vehicle`'s config file into `dir` (through a temporary name, so
/// a file there is always complete) and returns its file name.
pub fn write_config(dir: &Path, vehicle: &str, config: &VehicleConfig) -> io::Result<String> {
    let (name, text) = config_file(vehicle, config)?;
    let staged = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&staged, text)?;
    std::fs::rename(&staged, dir.join(&name))?;
    Ok(name)
}

/// A CSV field: quoted when it holds a comma, quote or line break.
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

/// Four columns of an interval, or four empty ones.
fn interval_columns(interval: Option<&Interval>, estimate: Option<f64>) -> String {
    match (interval, estimate) {
        (Some(i), _) => format!("{},{},{},{}", i.estimate, i.std_error, i.lower, i.upper),
        (None, Some(value)) => format!("{value},,,"),
        (None, None) => ",,,".to_owned(),
    }
}

/// The table row of one vehicle; `config` is the file written for it.
pub fn table_row(vehicle: &str, identified: &Identified, config: Option<&str>) -> String {
    let status = match &identified.result {
        Ok(_) => "identified",
        Err(error) => failure_status(error),
    };
    let head = format!(
        "{},{status},{},{},{}",
        field(vehicle),
        field(config.unwrap_or("")),
        identified.rows,
        identified.samples
    );
    match &identified.result {
        Ok(fit) => format!(
            "{head},{},{},{},{},{},{},{},{},\n",
            fit.samples_used,
            interval_columns(Some(&fit.cornering_front), None),
            interval_columns(Some(&fit.cornering_rear), None),
            interval_columns(fit.yaw_inertia.as_ref(), Some(fit.params.yaw_inertia)),
            fit.yaw_rate_residual_rms,
            fit.lateral_residual_rms,
            fit.iterations,
            fit.rounds,
        ),
        Err(error) => format!(
            "{head},,{},{},{},,,,,{}\n",
            interval_columns(None, None),
            interval_columns(None, None),
            interval_columns(None, None),
            field(&error.to_string()),
        ),
    }
}

/// One bucket's table rows, in a part file until the parts are joined, or
/// in memory (the Arrow path, [`crate::arrow`]).
pub enum TablePart {
    /// Rows in a part file.
    File {
        /// The part file.
        path: PathBuf,
        /// Its writer.
        out: BufWriter<File>,
    },
    /// Rows in memory.
    Memory(String),
}

impl TablePart {
    /// Creates the part file at `path`.
    pub fn create(path: &Path) -> io::Result<TablePart> {
        Ok(TablePart::File {
            path: path.to_owned(),
            out: BufWriter::new(File::create(path)?),
        })
    }

    /// Appends one row (from [`table_row`]).
    pub fn write(&mut self, row: &str) -> io::Result<()> {
        match self {
            TablePart::File { out, .. } => out.write_all(row.as_bytes()),
            TablePart::Memory(text) => {
                text.push_str(row);
                Ok(())
            }
        }
    }

    /// Flushes the part and returns its path (fails for rows in memory).
    pub fn finish(self) -> io::Result<PathBuf> {
        match self {
            TablePart::File { path, mut out } => {
                out.flush()?;
                Ok(path)
            }
            TablePart::Memory(_) => Err(io::Error::other("a table in memory has no part file")),
        }
    }

    /// The rows in memory (empty for a part file).
    pub fn into_text(self) -> String {
        match self {
            TablePart::File { .. } => String::new(),
            TablePart::Memory(text) => text,
        }
    }
}

/// Joins `parts` in order under `header` (this table's [`TABLE_HEADER`],
/// or the tuning table's) into `path` (through a temporary name beside
/// it), removing each part once copied.
pub fn join_table(parts: &[PathBuf], path: &Path, header: &str) -> Result<(), String> {
    let fail = |e: io::Error| format!("cannot write {}: {e}", path.display());
    let staged = path.with_extension(format!("csv.tmp-{}", std::process::id()));
    let mut out = BufWriter::new(File::create(&staged).map_err(fail)?);
    writeln!(out, "{header}").map_err(fail)?;
    for part in parts {
        let mut reader = BufReader::new(File::open(part).map_err(fail)?);
        loop {
            let buf = reader.fill_buf().map_err(fail)?;
            if buf.is_empty() {
                break;
            }
            out.write_all(buf).map_err(fail)?;
            let n = buf.len();
            reader.consume(n);
        }
        drop(reader);
        std::fs::remove_file(part).map_err(fail)?;
    }
    out.flush().map_err(fail)?;
    drop(out);
    std::fs::rename(&staged, path).map_err(fail)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_convert::config_file::{parse, tracker_config};
    use sideslip_estimator::VehicleParams;

    fn fit() -> Identification {
        let params = VehicleParams {
            cornering_front: 81_234.5,
            cornering_rear: 97_000.25,
            ..VehicleParams::default()
        };
        let interval = |estimate: f64| Interval {
            estimate,
            std_error: estimate * 1e-3,
            lower: estimate * 0.998,
            upper: estimate * 1.002,
        };
        Identification {
            params,
            cornering_front: interval(params.cornering_front),
            cornering_rear: interval(params.cornering_rear),
            yaw_inertia: None,
            yaw_rate_residual_rms: 0.001,
            lateral_residual_rms: 0.05,
            samples_used: 2900,
            iterations: 6,
            rounds: 3,
        }
    }

    #[test]
    fn a_written_config_reads_back_as_the_fitted_tracker_config() {
        let dir = std::env::temp_dir().join(format!("sideslip-identify-test-{}", std::process::id()));
        prepare_dir(&dir).unwrap();
        let base = TrackerConfig::with_kind(sideslip_estimator::FilterKind::Ckf);
        let fit = fit();
        let name = write_config(&dir, "car-7", &fitted_config(&base, &fit)).unwrap();
        assert_eq!(name, "car-7.json");
        let text = std::fs::read_to_string(dir.join(&name)).unwrap();
        let resolved = tracker_config(&parse(&text, true).unwrap()).unwrap();
        assert_eq!(resolved.vehicle, fit.params);
        assert_eq!(resolved.filter, base.filter);
        // The client decodes it with the wire's JSON codec.
        let wire: VehicleConfig =
            sideslip_proto::codec::decode(text.as_bytes(), sideslip_proto::codec::JSON_ENCODING).unwrap();
        assert_eq!(wire, fitted_config(&base, &fit));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn table_rows_have_every_column() {
        let columns = TABLE_HEADER.split(',').count();
        let ok = Identified {
            rows: 3000,
            samples: 3000,
            result: Ok(fit()),
            tuning: None,
        };
        let row = table_row("car-7", &ok, Some("car-7.json"));
        assert_eq!(row.trim_end().split(',').count(), columns, "{row}");
        assert!(
            row.starts_with("car-7,identified,car-7.json,3000,3000,2900,81234.5,"),
            "{row}"
        );
        let failed = Identified {
            rows: 5,
            samples: 5,
            result: Err(IdentifyError::NoExcitation {
                excited: 0,
                required: 100,
                threshold: 1.0,
            }),
            tuning: None,
        };
        let row = table_row("car-8", &failed, None);
        assert!(row.starts_with("car-8,no_excitation,,5,5,,"), "{row}");
        // The message is one quoted field.
        let (before, message) = row.trim_end().split_once(",\"").unwrap();
        assert_eq!(before.split(',').count(), columns - 1, "{row}");
        assert!(message.contains("at least 100 needed"), "{row}");
        assert_eq!(table_name("0/1".parse().unwrap()), "identification.csv");
        assert_eq!(table_name("2/5".parse().unwrap()), "identification-2-of-5.csv");
    }
}
