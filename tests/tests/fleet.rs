//! End to end over real Zenoh sessions on loopback: the Rust client against
//! the in-process service, with a fleet of 1,000 vehicles publishing at once.
//! Every estimate must arrive, in each vehicle's own sample order, equal to
//! what an in-process `Tracker` gives for the same samples.

use std::collections::HashMap;
use std::time::Duration;

use sideslip_client::{Client, ClientConfig};
use sideslip_convert::sample_from_wire;
use sideslip_estimator::{Tracker, TrackerConfig};
use sideslip_proto::{Sample, VehicleId};
use sideslip_service::serve::{ServeConfig, Server};

const VEHICLES: usize = 1_000;
const SAMPLES: usize = 40;
const PER_BATCH: usize = 10;

/// Sample `k` of vehicle `v`: a gentle slalom whose phase depends on the car.
fn sample(v: usize, k: usize) -> Sample {
    let t = k as f64 * 0.01;
    let phase = v as f64 * 0.1;
    Sample {
        t_us: (k * 10_000) as i64,
        steer: 0.5 * (t * 3.0 + phase).sin(),
        ax: 0.1,
        yaw_rate: Some(0.1 * (t * 3.0 + phase).sin()),
        ay: Some(2.0 * (t * 3.0 + phase).sin()),
        speed: Some(15.0 + v as f64 * 0.01),
    }
}

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free loopback port");
    listener.local_addr().expect("its address").port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_thousand_vehicles_get_every_estimate_in_order() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let db = std::env::temp_dir().join(format!("sideslip-fleet-test-{}.redb", std::process::id()));
    let _ = std::fs::remove_file(&db);
    let config = ServeConfig {
        listen: vec![endpoint.clone()],
        db: db.clone(),
        instance: Some("fleet-test".into()),
        ..ServeConfig::default()
    };
    let server = Server::start(config).await.expect("the service starts");

    let client = Client::connect(ClientConfig {
        endpoints: vec![endpoint],
        ..ClientConfig::default()
    })
    .await
    .expect("the client connects");
    let estimates = client.subscribe_estimates(None).await.expect("subscribed");
    // Let the subscription reach the router before publishing.
    tokio::time::sleep(Duration::from_millis(300)).await;

    let ids: Vec<VehicleId> = (0..VEHICLES)
        .map(|v| VehicleId::new(format!("fleet-{v:04}")).unwrap())
        .collect();
    // Interleave the fleet: batch 0 of every car, then batch 1, …
    for batch in 0..SAMPLES / PER_BATCH {
        for (v, id) in ids.iter().enumerate() {
            let samples: Vec<Sample> = (batch * PER_BATCH..(batch + 1) * PER_BATCH)
                .map(|k| sample(v, k))
                .collect();
            client.publish(id, &samples).await.expect("published");
        }
    }

    let mut received: HashMap<String, Vec<sideslip_proto::Estimate>> = HashMap::new();
    let mut total = 0;
    while total < VEHICLES * SAMPLES {
        let next = tokio::time::timeout(Duration::from_secs(30), estimates.recv())
            .await
            .unwrap_or_else(|_| panic!("only {total} of {} estimates arrived", VEHICLES * SAMPLES));
        let (id, batch) = next
            .expect("the subscription is open")
            .expect("a decodable estimate batch");
        total += batch.estimates.len();
        received
            .entry(id.as_str().to_owned())
            .or_default()
            .extend(batch.estimates);
    }
    assert_eq!(received.len(), VEHICLES, "every vehicle got estimates");

    for (v, id) in ids.iter().enumerate() {
        let got = &received[id.as_str()];
        assert_eq!(got.len(), SAMPLES, "{id}: one estimate per sample");
        assert!(
            got.windows(2).all(|w| w[0].t_us < w[1].t_us),
            "{id}: estimates in sample order"
        );
        let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
        for (k, estimate) in got.iter().enumerate() {
            let s = sample(v, k);
            let expected = tracker.step(&sample_from_wire(&s)).unwrap();
            assert_eq!(estimate.t_us, expected.t_us);
            assert_eq!(
                estimate.beta.to_bits(),
                expected.beta.to_bits(),
                "{id} sample {k}: β bit for bit"
            );
            assert_eq!(estimate.yaw_rate.to_bits(), expected.yaw_rate.to_bits());
            assert_eq!(estimate.speed.to_bits(), expected.speed.to_bits());
        }
    }

    let status = server.status();
    assert_eq!(status.samples_in, (VEHICLES * SAMPLES) as u64);
    assert_eq!(
        status.counters.values().sum::<u64>(),
        0,
        "nothing rejected: {:?}",
        status.counters
    );
    client.close().await.expect("closed");
    server.shutdown().await.expect("graceful shutdown");
    let _ = std::fs::remove_file(&db);
}
