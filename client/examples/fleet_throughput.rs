//! Measures what a gateway pays to forward N vehicles: the same samples put
//! through [`FleetPublisher`] (grouped by shard per tick) and through
//! per-vehicle [`Client::publish`] (one declared publisher per vehicle), to
//! a Zenoh router on a free loopback port whose subscribers count the
//! samples (no service: this measures the client and Zenoh, not the
//! estimator).
//!
//! ```text
//! cargo run --release -p sideslip-client --example fleet_throughput -- 10000 10
//! ```
//!
//! Arguments: vehicles (default 10000), samples per vehicle (default 10),
//! and `--fleet-only` to skip the per-vehicle run (quadratic in the fleet).

use std::net::TcpListener;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use sideslip_client::proto::codec::Limits;
use sideslip_client::{
    Client, ClientConfig, FleetOptions, FleetPublisher, FleetSampleBatch, Sample, SampleBatch, VehicleId,
};

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let mut args = std::env::args().skip(1).filter(|a| a != "--fleet-only");
    let vehicles: usize = args.next().map_or(Ok(10_000), |a| a.parse())?;
    let per_vehicle: usize = args.next().map_or(Ok(10), |a| a.parse())?;
    let fleet_only = std::env::args().any(|a| a == "--fleet-only");
    let total = (vehicles * per_vehicle) as u64;

    let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = open_router(&endpoint).await?;
    let counted = Arc::new(AtomicU64::new(0));
    let count = Arc::clone(&counted);
    let _fleet_intake = router
        .declare_subscriber("sideslip/v1/shards/*/samples")
        .callback(move |s| {
            let encoding = s.encoding().to_string();
            if let Ok(b) = Limits::default().decode::<FleetSampleBatch>(&s.payload().to_bytes(), &encoding) {
                count.fetch_add(b.sample_count() as u64, Ordering::Relaxed);
            }
        })
        .await?;
    let count = Arc::clone(&counted);
    let _vehicle_intake = router
        .declare_subscriber("sideslip/v1/vehicles/*/samples")
        .callback(move |s| {
            let encoding = s.encoding().to_string();
            if let Ok(b) = Limits::default().decode::<SampleBatch>(&s.payload().to_bytes(), &encoding) {
                count.fetch_add(b.samples.len() as u64, Ordering::Relaxed);
            }
        })
        .await?;
    let client = Client::connect(ClientConfig {
        endpoints: vec![endpoint],
        ..ClientConfig::default()
    })
    .await?;
    let ids: Vec<VehicleId> = (0..vehicles)
        .map(|k| VehicleId::new(format!("car-{k}")))
        .collect::<Result<_, _>>()?;
    let sample = Sample {
        t_us: 0,
        steer: 0.01,
        ax: 0.1,
        yaw_rate: Some(0.0),
        ay: Some(0.0),
        speed: Some(20.0),
    };

    let started = Instant::now();
    let publisher = FleetPublisher::new(&client, FleetOptions::default()).await?;
    for _ in 0..per_vehicle {
        for id in &ids {
            publisher.add(id, std::slice::from_ref(&sample)).await?;
        }
    }
    let stats = publisher.close().await?;
    wait_for(&counted, total).await?;
    let secs = started.elapsed().as_secs_f64();
    println!(
        "fleet:       {vehicles} vehicles x {per_vehicle} samples in {secs:.3} s ({:.0} samples/s), {} puts on {} shard keys",
        total as f64 / secs,
        stats.batches_put,
        stats.shards_used
    );

    if !fleet_only {
        counted.store(0, Ordering::Relaxed);
        let batch = vec![sample; per_vehicle];
        let started = Instant::now();
        for id in &ids {
            client.publish(id, &batch).await?;
        }
        wait_for(&counted, total).await?;
        let secs = started.elapsed().as_secs_f64();
        println!(
            "per-vehicle: {vehicles} vehicles x {per_vehicle} samples in {secs:.3} s ({:.0} samples/s), {vehicles} puts on {vehicles} vehicle keys",
            total as f64 / secs
        );
    }
    client.close().await?;
    router.close().await?;
    Ok(())
}

/// Waits until the router counted `total` samples; an error after 10 minutes.
async fn wait_for(counted: &AtomicU64, total: u64) -> Result<(), String> {
    let deadline = Instant::now() + Duration::from_secs(600);
    while counted.load(Ordering::Relaxed) < total {
        if Instant::now() > deadline {
            return Err(format!(
                "only {} of {total} samples arrived",
                counted.load(Ordering::Relaxed)
            ));
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    Ok(())
}

async fn open_router(endpoint: &str) -> zenoh::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"router\"".to_owned()),
        ("listen/endpoints", format!("[\"{endpoint}\"]")),
        ("connect/endpoints", "[]".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value)?;
    }
    zenoh::open(config).await
}
