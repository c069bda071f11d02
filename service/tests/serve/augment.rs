//! The stiffness-scale model in the service (SPEC §1.6): the service's
//! `[vehicle]` defaults select it, a config set switches a live vehicle
//! between the 4-state and the 3-state tracker and back, state queries
//! answer for both, and an augmented vehicle's checkpoint resumes bit for
//! bit after a restart.

use sideslip_convert::vehicle_config::to_wire;
use sideslip_estimator::{Augmentation, TrackerConfig};
use sideslip_proto::{Codec, Estimate, VehicleConfig, VehicleState};
use sideslip_service::serve::Server;

use crate::common::*;

fn json(text: &str) -> Option<(Vec<u8>, String)> {
    Some((text.as_bytes().to_vec(), "application/json".to_owned()))
}

/// The tracker config with `augment`, the rest the estimator's defaults.
fn with_augment(augment: Augmentation) -> TrackerConfig {
    let mut config = TrackerConfig::default();
    config.vehicle.augment = augment;
    config
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn augment_switches_a_live_vehicle_and_survives_a_restart() {
    let dir = TempDir::new("augment");
    let db = dir.path("state.redb");
    let (id, samples) = simulated_fleet(1).remove(0);
    let quarter = samples.len() / 4;
    let config_key = format!("sideslip/v1/vehicles/{id}/config");
    let state_key = format!("sideslip/v1/vehicles/{id}/state");
    let augmented = with_augment(Augmentation::StiffnessScale);
    let plain = with_augment(Augmentation::None);
    let mut service_config = server_config(free_port(), &db);
    service_config.vehicle.augment = Some(sideslip_proto::Augmentation::StiffnessScale);

    // The `[vehicle]` defaults select the augmented model.
    let server = Server::start(service_config.clone()).await.expect("start");
    let client = Client::connect(free_port_of(&service_config), "test-1").await;
    let (_, current) = client
        .query_one::<VehicleConfig>(&config_key, None)
        .await
        .expect("config get");
    assert_eq!(current, to_wire(&augmented));
    let mut estimates = client
        .subscribe(&format!("sideslip/v1/vehicles/{id}/estimates"))
        .await;
    let first = samples[..quarter].to_vec();
    client.put_all(&id, &first, 25, Codec::Postcard).await;
    let got: Vec<Estimate> = estimates.estimates(first.len()).await.remove(0).1;
    assert_bit_identical(&got, &reference(&first, augmented), "4 states from the defaults");
    let (_, state) = client
        .query_one::<VehicleState>(&state_key, None)
        .await
        .expect("state");
    assert_eq!(state.samples_accepted, quarter as u64);
    assert_eq!(state.last, got.last().copied());

    // A config set takes the live vehicle to 3 states: a new filter.
    let (_, applied) = client
        .query_one::<VehicleConfig>(
            &config_key,
            json(r#"{"version": 1, "vehicle": {"augment": "none"}}"#),
        )
        .await
        .expect("config set");
    assert_eq!(applied, to_wire(&plain));
    let second = samples[quarter..2 * quarter].to_vec();
    client.put_all(&id, &second, 25, Codec::Postcard).await;
    let got: Vec<Estimate> = estimates.estimates(second.len()).await.remove(0).1;
    assert_bit_identical(&got, &reference(&second, plain), "3 states after the set");

    // And back to 4, in postcard; then half of the rest before a restart.
    let mut back = VehicleConfig::default();
    back.vehicle.augment = Some(sideslip_proto::Augmentation::StiffnessScale);
    let (bytes, encoding) = sideslip_proto::codec::encode(&back).expect("encode");
    let (_, applied) = client
        .query_one::<VehicleConfig>(&config_key, Some((bytes, encoding)))
        .await
        .expect("config set");
    assert_eq!(applied, to_wire(&augmented));
    let third = samples[2 * quarter..3 * quarter].to_vec();
    client.put_all(&id, &third, 25, Codec::Postcard).await;
    let mut got: Vec<Estimate> = estimates.estimates(third.len()).await.remove(0).1;
    let (_, before) = client
        .query_one::<VehicleState>(&state_key, None)
        .await
        .expect("state");
    server.shutdown().await.expect("shutdown");
    drop(client);

    // The restored vehicle is the augmented one, where it was.
    let port = free_port();
    service_config.listen = vec![format!("tcp/127.0.0.1:{port}")];
    let server = Server::start(service_config).await.expect("restart");
    let client = Client::connect(port, "test-1").await;
    let (_, restored) = client
        .query_one::<VehicleState>(&state_key, None)
        .await
        .expect("state");
    assert_eq!(restored, before);
    let (_, current) = client
        .query_one::<VehicleConfig>(&config_key, None)
        .await
        .expect("config get");
    assert_eq!(current, to_wire(&augmented));
    let mut estimates = client
        .subscribe(&format!("sideslip/v1/vehicles/{id}/estimates"))
        .await;
    let rest = samples[3 * quarter..].to_vec();
    client.put_all(&id, &rest, 25, Codec::Postcard).await;
    got.extend(estimates.estimates(rest.len()).await.remove(0).1);
    assert_bit_identical(
        &got,
        &reference(&samples[2 * quarter..], augmented),
        "4 states across the restart",
    );
    server.shutdown().await.expect("shutdown");
}

/// The port a service config listens on.
fn free_port_of(config: &sideslip_service::serve::ServeConfig) -> u16 {
    config.listen[0]
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .expect("a tcp/127.0.0.1:PORT endpoint")
}
