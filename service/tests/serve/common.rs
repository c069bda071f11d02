//! Shared fixtures of the service tests: free loopback ports, temporary
//! databases, a simulated fleet log, a Zenoh client session with helpers
//! that wait on conditions (a reply, a message) with a timeout, and the
//! in-process reference estimates.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::time::Duration;

use sideslip_convert::{wire_estimate, wire_sample_from_sim};
use sideslip_estimator::{Tracker, TrackerConfig};
use sideslip_proto::{
    codec, Codec, ErrorReply, Estimate, EstimateBatch, Event, Message, Sample, SampleBatch, ServiceStatus,
};
use sideslip_service::serve::ServeConfig;
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver};
use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::Session;

/// Longest wait for any one condition.
pub const TIMEOUT: Duration = Duration::from_secs(30);

/// A free TCP port on 127.0.0.1 (bound, read, released).
pub fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    listener.local_addr().expect("local address").port()
}

/// A directory removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A fresh, empty directory named after the test.
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("sideslip-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create the test directory");
        Self(dir)
    }

    /// A path inside.
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A service config on a free port with its database in `db`.
pub fn server_config(port: u16, db: &Path) -> ServeConfig {
    ServeConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        db: db.to_owned(),
        workers: 2,
        instance: Some("test-1".to_owned()),
        checkpoint_period: 0.2,
        log_interval: 0.0,
        ..ServeConfig::default()
    }
}

/// `vehicles` simulated vehicles (double lane change, contaminated noise,
/// 6 s at 100 Hz), each as its id and wire samples.
pub fn simulated_fleet(vehicles: u64) -> Vec<(String, Vec<Sample>)> {
    let mut scenario = sideslip_sim::Scenario::new(
        "double-lane-change".parse().expect("manoeuvre"),
        "dry".parse().expect("road"),
    );
    scenario.duration_s = 6.0;
    let sensors = sideslip_sim::SensorConfig::new("contaminated".parse().expect("noise"));
    let truth = sideslip_sim::simulate_truth(&scenario).expect("truth");
    (0..vehicles)
        .map(|k| {
            let run = sideslip_sim::fleet_vehicle(&truth, &sensors, "sim", 7, k).expect("vehicle");
            (
                run.vehicle_id.clone(),
                run.samples.iter().map(wire_sample_from_sim).collect(),
            )
        })
        .collect()
}

/// The in-process tracker's estimates for `samples` under `config`, in wire
/// form; rejected samples have none.
pub fn reference(samples: &[Sample], config: TrackerConfig) -> Vec<Estimate> {
    let mut tracker = Tracker::new(config).expect("valid config");
    samples
        .iter()
        .filter_map(|s| {
            let sample = sideslip_convert::sample_from_wire(s);
            tracker.step(&sample).ok().map(|e| wire_estimate(&e))
        })
        .collect()
}

/// Bit-for-bit equality of two estimate lists (their postcard bytes).
pub fn assert_bit_identical(got: &[Estimate], want: &[Estimate], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: number of estimates");
    let bytes = |e: &[Estimate]| postcard::to_allocvec(&EstimateBatch::new(e.to_vec())).expect("encode");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            postcard::to_allocvec(g).ok() == postcard::to_allocvec(w).ok(),
            "{what}: estimate {k} differs:\n got {g:?}\nwant {w:?}"
        );
    }
    assert_eq!(bytes(got), bytes(want), "{what}");
}

/// A message received on a subscription: its key, encoding and payload.
pub struct Received {
    /// The key it was put on.
    pub key: String,
    /// The encoding string.
    pub encoding: String,
    /// The payload bytes.
    pub payload: Vec<u8>,
}

impl Received {
    /// The payload decoded as `T`.
    pub fn decode<T: Message>(&self) -> T {
        codec::decode(&self.payload, &self.encoding)
            .unwrap_or_else(|e| panic!("cannot decode {} on {}: {e}", T::TYPE_NAME, self.key))
    }
}

/// A subscription whose messages arrive on a channel.
pub struct Subscription {
    _subscriber: Subscriber<()>,
    rx: UnboundedReceiver<Received>,
}

impl Subscription {
    /// The next message, or a panic after [`TIMEOUT`].
    pub async fn next(&mut self, what: &str) -> Received {
        tokio::time::timeout(TIMEOUT, self.rx.recv())
            .await
            .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
            .expect("subscription open")
    }

    /// Estimates until `n` have arrived, grouped by key in arrival order.
    pub async fn estimates(&mut self, n: usize) -> Vec<(String, Vec<Estimate>)> {
        let mut got: Vec<(String, Vec<Estimate>)> = Vec::new();
        let mut count = 0;
        while count < n {
            let msg = self.next(&format!("estimates ({count} of {n} so far)")).await;
            let batch: EstimateBatch = msg.decode();
            count += batch.estimates.len();
            match got.iter_mut().find(|(k, _)| *k == msg.key) {
                Some((_, list)) => list.extend(batch.estimates),
                None => got.push((msg.key, batch.estimates)),
            }
        }
        got
    }

    /// Events until one satisfies `pred`; returns it.
    pub async fn event_where(&mut self, what: &str, pred: impl Fn(&Event) -> bool) -> Event {
        loop {
            let event: Event = self.next(what).await.decode();
            if pred(&event) {
                return event;
            }
        }
    }
}

/// A client of the service under test.
pub struct Client {
    /// The Zenoh session (client mode, loopback, multicast off).
    pub session: Session,
    /// The instance's status key.
    pub status_key: String,
}

/// One reply: the key and payload, or the error reply.
pub type ReplyOf<T> = Result<(String, T), ErrorReply>;

impl Client {
    /// Connects to the service on `port` and waits until its status
    /// queryable answers.
    pub async fn connect(port: u16, instance: &str) -> Client {
        let mut config = zenoh::Config::default();
        for (key, value) in [
            ("mode", "\"client\"".to_owned()),
            ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
            ("scouting/multicast/enabled", "false".to_owned()),
        ] {
            config.insert_json5(key, &value).expect("zenoh setting");
        }
        let session = zenoh::open(config).await.expect("client session");
        let client = Client {
            session,
            status_key: format!("sideslip/v1/service/{instance}/status"),
        };
        client.status().await;
        client
    }

    /// The status (a round trip: declarations made before it are known to
    /// the service's router once it returns).
    pub async fn status(&self) -> ServiceStatus {
        let mut replies = self.query::<ServiceStatus>(&self.status_key, None).await;
        assert_eq!(replies.len(), 1, "one status reply");
        replies.remove(0).expect("status reply").1
    }

    /// Waits until the service's status queryable is known where this
    /// client is connected (polling): a service that is itself a client of
    /// a router declares its queryables to that router asynchronously.
    pub async fn wait_for_service(&self) -> ServiceStatus {
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        loop {
            let mut replies = self.query::<ServiceStatus>(&self.status_key, None).await;
            if let Some(reply) = replies.pop() {
                return reply.expect("status reply").1;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "the service's status queryable never reached the router"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Waits until the status satisfies `pred` (polling status queries).
    pub async fn status_until(&self, what: &str, pred: impl Fn(&ServiceStatus) -> bool) -> ServiceStatus {
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        loop {
            let status = self.status().await;
            if pred(&status) {
                return status;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "timed out waiting for {what}: {status:#?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Subscribes to `key_expr` and makes sure the service's router knows.
    pub async fn subscribe(&self, key_expr: &str) -> Subscription {
        let (tx, rx) = unbounded_channel();
        let subscriber = self
            .session
            .declare_subscriber(key_expr.to_owned())
            .callback(move |sample| {
                let _ = tx.send(Received {
                    key: sample.key_expr().as_str().to_owned(),
                    encoding: sample.encoding().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                });
            })
            .await
            .expect("subscriber");
        self.status().await;
        Subscription {
            _subscriber: subscriber,
            rx,
        }
    }

    /// Puts raw bytes on `key` with `encoding` (none = Zenoh's default).
    pub async fn put_raw(&self, key: &str, payload: Vec<u8>, encoding: Option<&str>) {
        let put = self
            .session
            .put(key.to_owned(), payload)
            .congestion_control(CongestionControl::Block);
        let put = match encoding {
            Some(e) => put.encoding(Encoding::from(e.to_owned())),
            None => put,
        };
        put.await.expect("put");
    }

    /// Puts `batch` for vehicle `id` in `codec`.
    pub async fn put_batch(&self, id: &str, batch: &SampleBatch, codec: Codec) {
        let (bytes, encoding) = codec::encode_with(batch, codec).expect("encode");
        self.put_raw(
            &format!("sideslip/v1/vehicles/{id}/samples"),
            bytes,
            Some(&encoding),
        )
        .await;
    }

    /// Puts `samples` for `id` in batches of `size`.
    pub async fn put_all(&self, id: &str, samples: &[Sample], size: usize, codec: Codec) {
        for chunk in samples.chunks(size) {
            self.put_batch(id, &SampleBatch::new(chunk.to_vec()), codec).await;
        }
    }

    /// Every reply to a get on `selector` (with an optional payload and its
    /// encoding), decoded.
    pub async fn query<T: Message>(
        &self,
        selector: &str,
        payload: Option<(Vec<u8>, String)>,
    ) -> Vec<ReplyOf<T>> {
        let get = self.session.get(selector.to_owned()).timeout(TIMEOUT);
        let get = match payload {
            Some((bytes, encoding)) => get.payload(bytes).encoding(Encoding::from(encoding)),
            None => get,
        };
        let replies = get.await.expect("get");
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            out.push(match reply.result() {
                Ok(sample) => {
                    let bytes = sample.payload().to_bytes();
                    let value: T = codec::decode(&bytes, &sample.encoding().to_string())
                        .unwrap_or_else(|e| panic!("reply to {selector}: {e}"));
                    Ok((sample.key_expr().as_str().to_owned(), value))
                }
                Err(err) => {
                    let bytes = err.payload().to_bytes();
                    Err(codec::decode::<ErrorReply>(&bytes, &err.encoding().to_string())
                        .unwrap_or_else(|e| panic!("error reply to {selector}: {e}")))
                }
            });
        }
        out
    }

    /// The single reply to a get.
    pub async fn query_one<T: Message>(
        &self,
        selector: &str,
        payload: Option<(Vec<u8>, String)>,
    ) -> ReplyOf<T> {
        let mut replies = self.query::<T>(selector, payload).await;
        assert_eq!(replies.len(), 1, "exactly one reply to {selector}");
        replies.remove(0)
    }
}
