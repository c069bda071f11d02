//! Admission of a vehicle into memory reports its real cause when it
//! fails: a checkpoint whose config this build refuses is rejected as
//! `invalid_config` naming the field (and a config set repairs it), and the
//! vehicle limit is reported as the limit, for samples and for config sets
//! (`docs/PROTOCOL.md` §8).

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{Codec, ErrorCode, EventKind, RejectReason, Sample, SampleBatch, VehicleConfig};
use sideslip_service::serve::store::{decode_record, encode_record, Store};
use sideslip_service::serve::vehicle::Vehicle;
use sideslip_service::serve::Server;

use crate::common::*;

fn sample(t_us: i64) -> Sample {
    Sample {
        t_us,
        steer: 0.02,
        ax: 0.1,
        yaw_rate: Some(0.01),
        ay: Some(0.3),
        speed: Some(15.0),
    }
}

fn json(text: &str) -> Option<(Vec<u8>, String)> {
    Some((text.as_bytes().to_vec(), "application/json".to_owned()))
}

/// A vehicle whose `max_gap` is `-0.5`: a record as an older build with
/// looser checks could have written, made by replacing the bytes of an
/// unusual valid value in the record.
fn vehicle_with_negative_max_gap() -> Vehicle {
    let marker = 0.432_198_765_432_1_f64;
    let config = TrackerConfig {
        max_gap: marker,
        ..TrackerConfig::default()
    };
    let mut bytes = encode_record(&Vehicle::new(config).expect("valid")).expect("encode");
    let (from, to) = (marker.to_le_bytes(), (-0.5_f64).to_le_bytes());
    let mut replaced = 0;
    for k in 0..bytes.len() - 7 {
        if bytes[k..k + 8] == from {
            bytes[k..k + 8].copy_from_slice(&to);
            replaced += 1;
        }
    }
    assert!(replaced > 0, "the marker is in the record");
    let vehicle = decode_record(&bytes).expect("decode");
    assert_eq!(vehicle.config().max_gap, -0.5);
    assert!(vehicle.config().validate().is_err());
    vehicle
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_checkpoint_with_an_invalid_config_is_refused_naming_the_field_until_a_config_set() {
    let dir = TempDir::new("admission-config");
    let db = dir.path("state.redb");
    {
        let store = Store::open(&db).expect("store");
        store
            .save([("old-1", &vehicle_with_negative_max_gap())])
            .expect("save");
    }
    let port = free_port();
    let server = Server::start(server_config(port, &db)).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut events = client.subscribe("sideslip/v1/vehicles/old-1/events").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/old-1/estimates").await;

    let batch = SampleBatch::new((0..5).map(|k| sample(k * 10_000)).collect());
    client.put_batch("old-1", &batch, Codec::Json).await;
    let refused = events
        .event_where("sample_rejected", |e| {
            matches!(e.kind, EventKind::SampleRejected { .. })
        })
        .await;
    assert_eq!(
        refused.kind,
        EventKind::SampleRejected {
            reason: RejectReason::InvalidConfig
        }
    );
    assert!(
        refused.message.contains("`filter.max_gap`"),
        "{}",
        refused.message
    );
    assert!(
        refused.message.contains("checkpointed config"),
        "{}",
        refused.message
    );
    assert!(!refused.message.contains("max_vehicles"), "{}", refused.message);
    let status = client.status().await;
    assert_eq!(status.counters.get(&RejectReason::InvalidConfig), Some(&5));
    assert_eq!(status.counters.get(&RejectReason::VehicleLimit), None);
    assert_eq!((status.vehicles, status.vehicles_checkpointed), (0, 1));

    // A config set that fixes the field admits it, and its samples run.
    let (_, applied) = client
        .query_one::<VehicleConfig>(
            "sideslip/v1/vehicles/old-1/config",
            json(r#"{"version": 1, "filter": {"max_gap": 0.5}}"#),
        )
        .await
        .expect("config set");
    assert_eq!(applied.filter.max_gap, Some(0.5));
    client.put_batch("old-1", &batch, Codec::Postcard).await;
    assert_eq!(estimates.estimates(5).await[0].1.len(), 5);
    let status = client.status().await;
    assert_eq!((status.vehicles, status.vehicles_checkpointed), (1, 0));
    server.shutdown().await.expect("shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_vehicle_limit_samples_and_config_sets_are_told_the_limit() {
    let dir = TempDir::new("admission-limit");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.max_vehicles = 1;
    config.displace_after = 3600.0;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/first/estimates").await;
    let mut events = client.subscribe("sideslip/v1/vehicles/second/events").await;
    let batch = SampleBatch::new((0..3).map(|k| sample(k * 10_000)).collect());
    client.put_batch("first", &batch, Codec::Postcard).await;
    estimates.estimates(3).await;

    client.put_batch("second", &batch, Codec::Postcard).await;
    let refused = events
        .event_where("sample_rejected", |e| {
            matches!(e.kind, EventKind::SampleRejected { .. })
        })
        .await;
    assert_eq!(
        refused.kind,
        EventKind::SampleRejected {
            reason: RejectReason::VehicleLimit
        }
    );
    assert!(
        refused.message.contains("max_vehicles = 1"),
        "{}",
        refused.message
    );
    assert!(
        refused.message.contains("displace_after = 3600 s"),
        "{}",
        refused.message
    );

    let err = client
        .query_one::<VehicleConfig>(
            "sideslip/v1/vehicles/second/config",
            json(r#"{"version": 1, "filter": {"kind": "ckf"}}"#),
        )
        .await
        .expect_err("no room for a second vehicle");
    assert_eq!(err.code, ErrorCode::Unavailable);
    assert!(err.message.contains("max_vehicles = 1"), "{}", err.message);
    let status = client.status().await;
    assert_eq!(status.counters.get(&RejectReason::VehicleLimit), Some(&4));
    assert_eq!(status.counters.get(&RejectReason::InvalidConfig), None);
    server.shutdown().await.expect("shutdown");
}
