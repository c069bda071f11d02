//! What `sideslip batch --identify DIR --tune` adds: each vehicle's process
//! and measurement noise fitted to its log by the robust innovation
//! likelihood of SPEC §4.8 ([`sideslip_estimator::tune`]), after its
//! cornering stiffnesses, into the same config file `DIR/<vehicle id>.json`,
//! and a row per vehicle of the table `DIR/tuning.csv`
//! (`tuning-i-of-N.csv` under `--partition i/N`).
//!
//! The noise is fitted with the fitted stiffnesses in place (or the
//! configured ones when the vehicle could not be identified), and the file
//! holds both: the run's configuration with the fitted vehicle parameters,
//! then the fitted noise with the adaptation's bounds moved with it
//! ([`Tuning::apply`]). A vehicle gets a file when either fit succeeded.
//!
//! ```text
//! vehicle_id,status,config,samples,scored_samples,
//! q_yaw_rate,q_sideslip,q_speed,r_yaw_rate,r_lateral_acceleration,r_speed,
//! objective_start,objective,passes,iterations,at_bound,message
//! ```
//!
//! `status` is `tuned`, `budget_exhausted` (a fit, but the pass budget ran
//! out before the simplex converged), or why there is no fit
//! (`no_excitation`, `not_finite`, `invalid_options`); `at_bound` lists the
//! entries that ended on their bound, space-separated (`q_sideslip r_speed`).

use sideslip_convert::vehicle_config::to_wire;
use sideslip_estimator::tune::{TuneError, Tuning};
use sideslip_estimator::TrackerConfig;
use sideslip_proto::VehicleConfig;

use super::estimate::Identified;
use super::identify;
use sideslip_proto::partition::Partition;

/// The header of the tuning table.
pub const TABLE_HEADER: &str = "vehicle_id,status,config,samples,scored_samples,\
q_yaw_rate,q_sideslip,q_speed,r_yaw_rate,r_lateral_acceleration,r_speed,\
objective_start,objective,passes,iterations,at_bound,message";

/// The names of the fitted entries, in [`Tuning::at_bound`] order.
const ENTRIES: [&str; 6] = [
    "q_yaw_rate",
    "q_sideslip",
    "q_speed",
    "r_yaw_rate",
    "r_lateral_acceleration",
    "r_speed",
];

/// The table's file name in the directory for `partition`.
pub fn table_name(partition: Partition) -> String {
    if partition.count == 1 {
        "tuning.csv".to_owned()
    } else {
        format!("tuning-{}-of-{}.csv", partition.index, partition.count)
    }
}

/// The `status` of a tuning.
pub fn status(result: &Result<Tuning, TuneError>) -> &'static str {
    match result {
        Ok(tuning) if tuning.converged => "tuned",
        Ok(_) => "budget_exhausted",
        Err(TuneError::NoExcitation { .. }) => "no_excitation",
        Err(TuneError::NotFinite) => "not_finite",
        Err(TuneError::Config(_)) => "invalid_options",
    }
}

/// The vehicle config of one vehicle's fits: `config` with the fitted
/// vehicle parameters and the fitted noise, whichever exist; `None` when
/// neither does.
pub fn fitted_config(config: &TrackerConfig, identified: &Identified) -> Option<VehicleConfig> {
    let fit = identified.result.as_ref().ok();
    match identified.tuning.as_ref().and_then(|t| t.as_ref().ok()) {
        None => fit.map(|fit| identify::fitted_config(config, fit)),
        Some(tuning) => {
            let mut fitted = *config;
            if let Some(fit) = fit {
                fitted.vehicle = fit.params;
            }
            Some(to_wire(&tuning.apply(&fitted)))
        }
    }
}

/// A CSV field: quoted when it holds a comma, quote or line break.
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

/// The table row of one vehicle (none without `--tune`); `config` is the
/// file written for it.
pub fn table_row(vehicle: &str, identified: &Identified, config: Option<&str>) -> Option<String> {
    let result = identified.tuning.as_ref()?;
    let head = format!(
        "{},{},{},{}",
        field(vehicle),
        status(result),
        field(config.unwrap_or("")),
        identified.samples
    );
    Some(match result {
        Ok(t) => {
            let bounds: Vec<&str> = ENTRIES
                .iter()
                .zip(t.at_bound)
                .filter_map(|(name, hit)| hit.then_some(*name))
                .collect();
            let [q0, q1, q2] = t.process_noise;
            let [r0, r1, r2] = t.measurement_noise;
            format!(
                "{head},{},{q0},{q1},{q2},{r0},{r1},{r2},{},{},{},{},{},\n",
                t.scored_samples,
                t.objective_start,
                t.objective,
                t.passes,
                t.iterations,
                bounds.join(" ")
            )
        }
        Err(error) => {
            let scored = match error {
                TuneError::NoExcitation { scored, .. } => scored.to_string(),
                _ => String::new(),
            };
            format!("{head},{scored},,,,,,,,,,,,{}\n", field(&error.to_string()))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::{prepare_dir, write_config};
    use sideslip_convert::config_file::{parse, tracker_config};
    use sideslip_estimator::identify::IdentifyError;

    fn tuning() -> Tuning {
        Tuning {
            process_noise: [1e-2, 2e-5, 0.3],
            measurement_noise: [1e-4, 0.25, 0.01],
            objective_start: -1.5,
            objective: -2.25,
            scored_samples: 9000,
            passes: 180,
            iterations: 120,
            converged: true,
            at_bound: [false, true, false, false, false, false],
        }
    }

    fn unidentified(tuning: Option<Result<Tuning, TuneError>>) -> Identified {
        Identified {
            rows: 10_000,
            samples: 10_000,
            result: Err(IdentifyError::NoExcitation {
                excited: 0,
                required: 100,
                threshold: 1.0,
            }),
            tuning,
        }
    }

    #[test]
    fn a_tuned_config_reads_back_with_the_fitted_noise() {
        let dir = std::env::temp_dir().join(format!("sideslip-tune-test-{}", std::process::id()));
        prepare_dir(&dir).unwrap();
        let base = TrackerConfig::default();
        let identified = unidentified(Some(Ok(tuning())));
        let config = fitted_config(&base, &identified).unwrap();
        let name = write_config(&dir, "car-7", &config).unwrap();
        let text = std::fs::read_to_string(dir.join(&name)).unwrap();
        let resolved = tracker_config(&parse(&text, true).unwrap()).unwrap();
        assert_eq!(resolved, tuning().apply(&base));
        assert_eq!(resolved.filter.measurement_noise, tuning().measurement_noise);
        assert_eq!(
            resolved.vehicle, base.vehicle,
            "not identified: configured stiffnesses"
        );
        std::fs::remove_dir_all(&dir).unwrap();
        // Neither fit: no file.
        assert!(fitted_config(&base, &unidentified(Some(Err(TuneError::NotFinite)))).is_none());
    }

    #[test]
    fn table_rows_have_every_column() {
        let columns = TABLE_HEADER.split(',').count();
        let row = table_row("car-7", &unidentified(Some(Ok(tuning()))), Some("car-7.json")).unwrap();
        assert_eq!(row.trim_end().split(',').count(), columns, "{row}");
        assert!(
            row.starts_with("car-7,tuned,car-7.json,10000,9000,0.01,0.00002,0.3,"),
            "{row}"
        );
        assert!(row.trim_end().ends_with(",q_sideslip,"), "{row}");
        let failed = unidentified(Some(Err(TuneError::NoExcitation {
            scored: 12,
            required: 1000,
            min_speed: 5.0,
        })));
        let row = table_row("car-8", &failed, None).unwrap();
        assert!(row.starts_with("car-8,no_excitation,,10000,12,"), "{row}");
        // The message is one quoted field.
        let (before, message) = row.trim_end().split_once(",\"").unwrap();
        assert_eq!(before.split(',').count(), columns - 1, "{row}");
        assert!(message.contains("at least 1000 needed"), "{row}");
        assert!(table_row("car-9", &unidentified(None), None).is_none());
        assert_eq!(table_name("0/1".parse().unwrap()), "tuning.csv");
        assert_eq!(table_name("2/5".parse().unwrap()), "tuning-2-of-5.csv");
    }
}
