//! The `sideslip-client` binary against the fake service (`tests/fake/`):
//! output, exit codes and the replay round trip.

mod fake;

use std::process::Output;

use fake::FakeService;
use sideslip_proto::csvlog::EstimateLogReader;
use sideslip_proto::VehicleState;

/// Runs the binary with `args` (off the async workers) and returns its output.
async fn run(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_sideslip-client"))
            .args(&args)
            .output()
            .expect("run sideslip-client")
    })
    .await
    .expect("the runner thread")
}

fn args(endpoint: &str, rest: &[&str]) -> Vec<String> {
    ["--connect", endpoint, "--timeout", "3"]
        .iter()
        .chain(rest)
        .map(|s| (*s).to_owned())
        .collect()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_prints_json_and_refusals_exit_with_4() {
    let fake = FakeService::start().await;
    let out = run(args(&fake.endpoint, &["--json", "state", "car-1"])).await;
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let state: VehicleState = serde_json::from_slice(&out.stdout).expect("JSON state");
    assert_eq!(state, fake::state_of("car-1"));

    let out = run(args(&fake.endpoint, &["state", "car-404"])).await;
    assert_eq!(out.status.code(), Some(4));
    assert!(stderr(&out).contains("no vehicle `car-404`"), "{}", stderr(&out));

    let out = run(args(
        &fake.endpoint,
        &["config", "set", "car-1", "--set", "max_gap=-1"],
    ))
    .await;
    assert_eq!(out.status.code(), Some(4));
    assert!(stderr(&out).contains("invalid_config"), "{}", stderr(&out));

    let out = run(args(&fake.endpoint, &["config", "set", "car-1", "--kind", "ckf"])).await;
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"kind\": \"ckf\""));
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_service_exits_with_3_and_says_what_to_do() {
    let endpoint = fake::free_endpoint();
    let out = run(vec!["--connect".into(), endpoint.clone(), "status".into()]).await;
    assert_eq!(out.status.code(), Some(3));
    assert!(stderr(&out).contains(&endpoint), "{}", stderr(&out));

    let router = fake::open_router(&endpoint).await;
    let out = run(vec![
        "--connect".into(),
        endpoint.clone(),
        "--timeout".into(),
        "0.3".into(),
        "state".into(),
        "--all".into(),
    ])
    .await;
    assert_eq!(out.status.code(), Some(3));
    assert!(
        stderr(&out).contains("is `sideslip serve` running"),
        "{}",
        stderr(&out)
    );
    let _ = router.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_fast_waits_for_the_estimates_and_writes_them() {
    let fake = FakeService::start().await;
    let dir = std::env::temp_dir().join(format!("sideslip-client-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("log.csv");
    let mut text = String::from("vehicle_id,t,steer,ax,yaw_rate,ay,speed\n");
    for i in 0..40 {
        for vehicle in ["car-a", "car-b", "car-c"] {
            text.push_str(&format!(
                "{vehicle},{}.{:02},0.01,0.1,0.02,,20\n",
                i / 100,
                i % 100
            ));
        }
    }
    text.push_str("car-a,9.0,not-a-number,0,,,\n");
    std::fs::write(&log, text).expect("write log");
    let est = dir.join("est.csv");
    let out = run(args(
        &fake.endpoint,
        &[
            "--json",
            "replay",
            log.to_str().expect("utf-8 path"),
            "--fast",
            "--batch",
            "7",
            "--output",
            est.to_str().expect("utf-8 path"),
        ],
    ))
    .await;
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(summary["samples_sent"], 120);
    assert_eq!(summary["vehicles"], 3);
    assert_eq!(summary["rows_skipped"], 1);
    assert_eq!(summary["returned"]["estimates"], 120);
    let records: Vec<_> = EstimateLogReader::new(std::fs::read(&est).expect("estimate log").as_slice())
        .expect("header")
        .collect::<Result<_, _>>()
        .expect("valid rows");
    assert_eq!(records.len(), 120);
    let car_b: Vec<i64> = records
        .iter()
        .filter(|r| r.vehicle_id.as_str() == "car-b")
        .map(|r| r.estimate.t_us)
        .collect();
    assert_eq!(car_b, (0..40).map(|i| i * 10_000).collect::<Vec<i64>>());
    let _ = std::fs::remove_dir_all(&dir);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_fleet_groups_by_shard_and_collects_the_estimates_from_the_shard_keys() {
    let fake = FakeService::start().await;
    let dir = std::env::temp_dir().join(format!("sideslip-client-cli-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("log.csv");
    let vehicles: Vec<String> = (0..50).map(|k| format!("gw-{k}")).collect();
    let mut text = String::from("vehicle_id,t,steer,ax,yaw_rate,ay,speed\n");
    for i in 0..20 {
        for vehicle in &vehicles {
            text.push_str(&format!(
                "{vehicle},{}.{:02},0.01,0.1,0.02,,20\n",
                i / 100,
                i % 100
            ));
        }
    }
    std::fs::write(&log, text).expect("write log");
    let est = dir.join("est.csv");
    let out = run(args(
        &fake.endpoint,
        &[
            "--json",
            "replay",
            log.to_str().expect("utf-8 path"),
            "--fast",
            "--batch",
            "5",
            "--fleet",
            "--period-ms",
            "5",
            "--max-samples",
            "300",
            "--shard-count",
            &fake::SHARD_COUNT.to_string(),
            "--output",
            est.to_str().expect("utf-8 path"),
        ],
    ))
    .await;
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(summary["samples_sent"], 1000);
    assert_eq!(summary["vehicles"], 50);
    assert_eq!(summary["returned"]["estimates"], 1000);
    // 1000 samples in batches of at most 300 over at most 8 shards: far
    // fewer puts than the 200 per-vehicle batches of 5.
    let puts = summary["batches_sent"].as_u64().expect("a count");
    assert!((4..=200).contains(&puts), "{puts} fleet batches");
    let records: Vec<_> = EstimateLogReader::new(std::fs::read(&est).expect("estimate log").as_slice())
        .expect("header")
        .collect::<Result<_, _>>()
        .expect("valid rows");
    assert_eq!(records.len(), 1000);
    for vehicle in ["gw-0", "gw-49"] {
        let times: Vec<i64> = records
            .iter()
            .filter(|r| r.vehicle_id.as_str() == vehicle)
            .map(|r| r.estimate.t_us)
            .collect();
        assert_eq!(
            times,
            (0..20).map(|i| i * 10_000).collect::<Vec<i64>>(),
            "{vehicle}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_fleet_refuses_a_shard_count_other_than_the_services() {
    let fake = FakeService::start().await;
    let dir = std::env::temp_dir().join(format!("sideslip-client-cli-count-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("log.csv");
    std::fs::write(
        &log,
        "vehicle_id,t,steer,ax,yaw_rate,ay,speed\ngw-1,0.0,0,0,,,20\n",
    )
    .expect("write log");
    let out = run(args(
        &fake.endpoint,
        &[
            "replay",
            log.to_str().expect("utf-8 path"),
            "--fast",
            "--fleet",
            "--shard-count",
            "16",
        ],
    ))
    .await;
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let text = stderr(&out);
    assert!(
        text.contains("instance fake-1 divides the fleet into 8 shards"),
        "{text}"
    );
    assert!(text.contains("give --shard-count 8"), "{text}");
    assert_eq!(
        fake.seen.samples.load(std::sync::atomic::Ordering::SeqCst),
        0,
        "nothing sent"
    );
    let _ = std::fs::remove_dir_all(&dir);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_flags_need_fleet() {
    let out = run(vec![
        "replay".into(),
        "log.csv".into(),
        "--period-ms".into(),
        "5".into(),
    ])
    .await;
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--fleet"), "{}", stderr(&out));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_fleet_prints_one_vehicles_estimates_from_the_shard_keys() {
    use sideslip_client::{Client, ClientConfig, FleetOptions, FleetPublisher, Sample, VehicleId};
    use std::io::Read;
    use std::time::{Duration, Instant};

    let fake = FakeService::start().await;
    let mut watch = std::process::Command::new(env!("CARGO_BIN_EXE_sideslip-client"))
        .args(args(
            &fake.endpoint,
            &[
                "--json",
                "watch",
                "--fleet",
                "gw-1",
                "--count",
                "3",
                "--shard-count",
                "8",
            ],
        ))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start watch");
    let client = Client::connect(ClientConfig {
        endpoints: vec![fake.endpoint.clone()],
        ..ClientConfig::default()
    })
    .await
    .expect("connect");
    let options = FleetOptions {
        shard_count: fake::SHARD_COUNT,
        ..FleetOptions::default()
    };
    let publisher = FleetPublisher::new(&client, options).await.expect("publisher");
    // Publish until the watcher has printed its three estimates (it may
    // subscribe after the first samples went out).
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut t_us = 0;
    while watch.try_wait().expect("poll watch").is_none() {
        assert!(
            Instant::now() < deadline,
            "watch did not print 3 estimates within 20 s"
        );
        for vehicle in ["gw-1", "gw-2"] {
            let sample = Sample {
                t_us,
                steer: 0.0,
                ax: 0.0,
                yaw_rate: Some(0.0),
                ay: None,
                speed: Some(20.0),
            };
            let id = VehicleId::new(vehicle).expect("valid id");
            publisher.add(&id, &[sample]).await.expect("add");
        }
        publisher.flush().await.expect("flush");
        t_us += 10_000;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut stdout = String::new();
    watch
        .stdout
        .take()
        .expect("piped")
        .read_to_string(&mut stdout)
        .expect("read stdout");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    assert!(lines.iter().all(|l| l["vehicle_id"] == "gw-1"), "{stdout}");
    let times: Vec<i64> = lines
        .iter()
        .map(|l| l["estimate"]["t_us"].as_i64().expect("t_us"))
        .collect();
    assert!(
        times.windows(2).all(|w| w[0] + 10_000 == w[1]),
        "in order, none skipped: {times:?}"
    );
    publisher.close().await.expect("close");
    client.close().await.expect("close the client");
    fake.stop().await;
}
