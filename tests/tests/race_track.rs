//! Regression on the committed race-track log (`data/race-track`, SPEC §6.3):
//! the default filter with the log's committed vehicle config, run causally
//! over the whole log, must keep its β, yaw-rate and speed RMSE (rows with a
//! true speed ≥ 5 m/s) within bounds set from what it measured, and must not
//! diverge. A change to the estimator that makes it worse on a real car fails
//! here.

use std::fs::File;
use std::io::BufReader;
use std::path::PathBuf;

use flate2::read::GzDecoder;
use sideslip_convert::sample_from_wire;
use sideslip_convert::vehicle_config::resolve;
use sideslip_estimator::evaluate::{score_track, Reference, DEFAULT_MIN_SPEED};
use sideslip_estimator::{Tracker, TrackerConfig};
use sideslip_proto::csvlog::SampleLogReader;
use sideslip_proto::VehicleConfig;

// Bounds: the RMSEs measured with the defaults of 2026-12-20 (the Fiala tyre
// at μ 1.5 with the stiffness scale, SPEC §1.6) plus 10 %: `sideslip evaluate
// --input data/race-track/250lm.csv.gz --config F --filter imcc-aickf ckf`
// (debug build of 4c5ea73, F = data/race-track/vehicle.toml plus `tyre =
// "fiala"`, `friction = 1.5`, `augment = "stiffness-scale"`, the defaults
// since) gave β 0.00746 rad, r 0.00131 rad/s, u 0.075 m/s for imcc-aickf, as
// results/defaults.md's addendum on the stiffness scale. (With the linear
// three-state model, the default before: β 0.01884, r 0.00286, u 0.120.)
// Tighten them when the defaults improve.
const MAX_BETA_RMSE: f64 = 0.0082;
const MAX_YAW_RATE_RMSE: f64 = 0.00144;
const MAX_SPEED_RMSE: f64 = 0.083;

fn repository(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

/// The committed `vehicle.toml`, merged onto the defaults as `sideslip
/// batch --config` merges it.
fn tracker_config() -> TrackerConfig {
    let path = repository("data/race-track/vehicle.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut table: toml::Table = toml::from_str(&text).expect("vehicle.toml is TOML");
    table.insert("version".into(), toml::Value::Integer(1));
    let config: VehicleConfig = table.try_into().expect("vehicle.toml is a VehicleConfig");
    resolve(&config, &TrackerConfig::default()).expect("vehicle.toml is valid")
}

#[test]
fn default_filter_on_the_race_track_log_stays_within_its_bounds() {
    let path = repository("data/race-track/250lm.csv.gz");
    let file = File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let reader =
        SampleLogReader::new(BufReader::new(GzDecoder::new(BufReader::new(file)))).expect("a sample log");
    let records: Vec<_> = reader.map(|r| r.expect("every row parses")).collect();
    assert_eq!(records.len(), 55_001);

    let config = tracker_config();
    assert_eq!(
        config.filter.kind,
        TrackerConfig::default().filter.kind,
        "the default filter"
    );
    assert_eq!(config.vehicle.mass, 982.0);
    let mut tracker = Tracker::new(config).expect("a valid config");
    let estimates: Vec<_> = records
        .iter()
        .map(|r| tracker.step(&sample_from_wire(&r.sample)).ok())
        .collect();
    let references: Vec<_> = records
        .iter()
        .map(|r| Reference {
            yaw_rate: r.truth.yaw_rate,
            beta: r.truth.beta,
            speed: r.truth.speed,
        })
        .collect();
    let score = score_track(
        estimates.iter().map(Option::as_ref),
        &references,
        DEFAULT_MIN_SPEED,
    );

    assert_eq!(score.scored, 55_001, "every row is above 5 m/s and accepted");
    assert!(!score.diverged(), "{score:?}");
    let beta = score.beta.value().expect("scored");
    let yaw_rate = score.yaw_rate.value().expect("scored");
    let speed = score.speed.value().expect("scored");
    eprintln!("race track, default filter: β {beta:.5} rad, r {yaw_rate:.5} rad/s, u {speed:.4} m/s");
    assert!(beta <= MAX_BETA_RMSE, "β RMSE {beta} > {MAX_BETA_RMSE}");
    assert!(
        yaw_rate <= MAX_YAW_RATE_RMSE,
        "yaw-rate RMSE {yaw_rate} > {MAX_YAW_RATE_RMSE}"
    );
    assert!(speed <= MAX_SPEED_RMSE, "speed RMSE {speed} > {MAX_SPEED_RMSE}");
    // And better than answering β = 0 on the same rows.
    assert!(beta < score.zero_beta.value().expect("scored"));
}
