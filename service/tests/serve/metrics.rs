//! The metrics and probes endpoint (`metrics_listen`) over plain TCP on
//! loopback: `/metrics` counts what was sent and times every batch,
//! `/readyz` is 200 once started, a garbage request gets 400 without
//! harming the endpoint, an unknown path 404, and an address in use is a
//! start error that names it.

use std::net::SocketAddr;
use std::time::Duration;

use sideslip_proto::Codec;
use sideslip_service::serve::{ServeError, Server};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::common::*;

/// Sends `request` raw and returns the status code and the body.
async fn http(addr: SocketAddr, request: &[u8]) -> (u16, String) {
    let exchange = async {
        let mut stream = TcpStream::connect(addr).await.expect("connect to the endpoint");
        stream.write_all(request).await.expect("send the request");
        let mut answer = Vec::new();
        stream.read_to_end(&mut answer).await.expect("read the answer");
        answer
    };
    let answer = tokio::time::timeout(TIMEOUT, exchange)
        .await
        .expect("the endpoint answers in time");
    let text = String::from_utf8(answer).expect("a text answer");
    let (head, body) = text.split_once("\r\n\r\n").expect("a complete answer");
    let status = head
        .strip_prefix("HTTP/1.1 ")
        .and_then(|rest| rest.get(..3))
        .and_then(|code| code.parse().ok())
        .unwrap_or_else(|| panic!("a status line: {head}"));
    (status, body.to_owned())
}

/// `GET path`.
async fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    http(
        addr,
        format!("GET {path} HTTP/1.1\r\nHost: test\r\n\r\n").as_bytes(),
    )
    .await
}

/// The value of the series `series` (name and labels) in a scrape.
fn value(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|line| line.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_endpoint_counts_samples_times_batches_and_survives_garbage() {
    let dir = TempDir::new("metrics");
    let port = free_port();
    let config = sideslip_service::serve::ServeConfig {
        metrics_listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        ..server_config(port, &dir.path("state.redb"))
    };
    let server = Server::start(config).await.expect("start");
    let addr = server.metrics_addr().expect("metrics are on");
    assert_ne!(addr.port(), 0, "the bound port is exposed");
    assert_eq!(get(addr, "/readyz").await.0, 200, "ready once started");
    assert_eq!(get(addr, "/livez").await.0, 200);

    let client = Client::connect(port, "test-1").await;
    let fleet = simulated_fleet(2);
    let batch = 50;
    let mut sent = 0;
    let mut batches = 0;
    for (id, samples) in &fleet {
        client.put_all(id, samples, batch, Codec::Postcard).await;
        sent += samples.len();
        batches += samples.len().div_ceil(batch);
    }
    client
        .status_until("every sample received", |s| s.samples_in == sent as u64)
        .await;

    // The workers observe a batch after publishing it: poll until all are in.
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let text = loop {
        let (status, text) = get(addr, "/metrics").await;
        assert_eq!(status, 200, "{text}");
        if value(&text, "sideslip_worker_batch_seconds_count") == Some(batches as f64) {
            break text;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out waiting for {batches} batches to be timed:\n{text}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(
        value(&text, "sideslip_samples_received_total"),
        Some(sent as f64),
        "{text}"
    );
    assert!(
        value(&text, "sideslip_worker_batch_seconds_sum").is_some_and(|s| s > 0.0),
        "{text}"
    );
    assert_eq!(value(&text, "sideslip_vehicles"), Some(2.0), "{text}");
    assert_eq!(
        value(&text, "sideslip_rejected_total{reason=\"out_of_order\"}"),
        Some(0.0),
        "{text}"
    );
    for worker in 0..2 {
        let depth = value(
            &text,
            &format!("sideslip_worker_queue_depth{{worker=\"{worker}\"}}"),
        );
        assert_eq!(depth, Some(0.0), "every batch was taken: {text}");
    }

    let (status, _) = http(addr, b"\x16\x03\x01 garbage \x00\r\n\r\n").await;
    assert_eq!(status, 400);
    let (status, _) = http(addr, b"GET /metrics\r\n\r\n").await;
    assert_eq!(status, 400, "HTTP/0.9 is not served");
    assert_eq!(get(addr, "/livez").await.0, 200, "still answering after garbage");
    assert_eq!(get(addr, "/nothing-here").await.0, 404);

    server.shutdown().await.expect("shutdown");
    assert!(
        TcpStream::connect(addr).await.is_err(),
        "the endpoint is closed after shutdown"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_address_in_use_is_a_start_error_that_names_it() {
    let dir = TempDir::new("metrics-in-use");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a port");
    let addr = taken.local_addr().expect("its address");
    let config = sideslip_service::serve::ServeConfig {
        metrics_listen: Some(addr),
        ..server_config(free_port(), &dir.path("state.redb"))
    };
    match Server::start(config).await {
        Err(error @ ServeError::MetricsBind { .. }) => {
            let text = error.to_string();
            assert!(
                text.contains(&addr.to_string()) && text.contains("--metrics-listen"),
                "{text}"
            );
        }
        Err(other) => panic!("expected a metrics bind error, got: {other}"),
        Ok(server) => {
            server.shutdown().await.expect("shutdown");
            panic!("started on an address in use");
        }
    }
}
