//! Feeds a running `sideslip serve` a fleet from outside, for measuring its
//! resident memory per vehicle (docs/PERFORMANCE.md, "Memory per vehicle"):
//! each of N new vehicles gets one `SampleBatch` of S samples (a full
//! 30-sample adaptation window and more) by plain `session.put`, as a
//! simple client would; then it waits until the service's status counts
//! every estimate.
//!
//! ```sh
//! cargo run -p sideslip-service --example feed_fleet -- tcp/127.0.0.1:7447 INSTANCE 5000 40 [FIRST]
//! ```

use std::time::{Duration, Instant};

use sideslip_proto::{codec, Codec, Sample, SampleBatch, ServiceStatus};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

fn usage() -> String {
    "usage: feed_fleet ENDPOINT INSTANCE VEHICLES SAMPLES [FIRST_VEHICLE]".to_owned()
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [endpoint, instance, vehicles, samples, rest @ ..] = args.as_slice() else {
        return Err(usage());
    };
    let number = |s: &str| s.parse::<u64>().map_err(|e| format!("{s}: {e}; {}", usage()));
    let (vehicles, samples) = (number(vehicles)?, number(samples)? as i64);
    let first = rest.first().map_or(Ok(0), |s| number(s))?;
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"client\"".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value).map_err(|e| e.to_string())?;
    }
    let session = zenoh::open(config).await.map_err(|e| e.to_string())?;
    let status_key = format!("sideslip/v1/service/{instance}/status");
    let status = || async {
        let replies = session
            .get(&status_key)
            .timeout(Duration::from_secs(30))
            .await
            .map_err(|e| e.to_string())?;
        let reply = replies.recv_async().await.map_err(|e| e.to_string())?;
        let sample = reply.result().map_err(|e| format!("{e:?}"))?;
        codec::decode::<ServiceStatus>(&sample.payload().to_bytes(), &sample.encoding().to_string())
            .map_err(|e| e.to_string())
    };
    let start_out = status().await?.estimates_out;
    let started = Instant::now();
    // The wall clock in µs, so that the service's clock policy accepts it.
    let now_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_err(|e| e.to_string())?
        .as_micros() as i64;
    let t0 = now_us - samples * 10_000;
    for v in first..first + vehicles {
        let batch = SampleBatch::new(
            (0..samples)
                .map(|k| Sample {
                    t_us: t0 + k * 10_000,
                    steer: 0.3,
                    ax: 0.1,
                    yaw_rate: Some(0.05),
                    ay: Some(1.0 + 0.01 * (k % 7) as f64),
                    speed: Some(20.0),
                })
                .collect(),
        );
        let (bytes, encoding) = codec::encode_with(&batch, Codec::Postcard).map_err(|e| e.to_string())?;
        session
            .put(format!("sideslip/v1/vehicles/veh-{v:06}/samples"), bytes)
            .encoding(Encoding::from(encoding))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| e.to_string())?;
    }
    let want = start_out + vehicles * samples as u64;
    loop {
        let s = status().await?;
        if s.estimates_out >= want {
            println!(
                "{vehicles} vehicles × {samples} samples estimated in {:.1} s; vehicles in memory {}",
                started.elapsed().as_secs_f64(),
                s.vehicles
            );
            break;
        }
        if started.elapsed() > Duration::from_secs(1_800) {
            return Err(format!(
                "only {} of {want} estimates after 30 min",
                s.estimates_out
            ));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    session.close().await.map_err(|e| e.to_string())
}
