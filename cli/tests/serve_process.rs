//! The `sideslip serve` process: the readiness line on stdout, exit code 0
//! after SIGTERM with every tracker checkpointed, and after `kill -9` a
//! restart from the last periodic checkpoint that continues bit for bit.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{Codec, ErrorCode, Estimate, FilterKind, VehicleConfig, VehicleState};

// The service's loopback test helpers, shared with its own tests.
#[allow(dead_code)]
#[path = "../../service/tests/serve/common.rs"]
mod common;

use common::*;

/// A running `sideslip serve` with its stderr lines on a channel.
struct Process {
    child: Child,
    stderr: Receiver<String>,
}

impl Process {
    /// Starts the binary and waits for its readiness line.
    fn start(port: u16, db: &Path) -> Process {
        Self::start_from(Command::new(env!("CARGO_BIN_EXE_sideslip")), port, db)
    }

    /// Starts the binary with SIGXFSZ ignored, so that a file-size limit
    /// set on it later (`prlimit`) makes its writes fail with `EFBIG`
    /// instead of killing it: a real I/O failure of the checkpoint
    /// database, not a mock.
    fn start_ignoring_sigxfsz(port: u16, db: &Path) -> Process {
        let mut command = Command::new("sh");
        command.args([
            "-c",
            "trap '' XFSZ; exec \"$0\" \"$@\"",
            env!("CARGO_BIN_EXE_sideslip"),
        ]);
        Self::start_from(command, port, db)
    }

    fn start_from(mut command: Command, port: u16, db: &Path) -> Process {
        let mut child = command
            .args(["serve", "--listen", &format!("tcp/127.0.0.1:{port}"), "--db"])
            .arg(db)
            .args([
                "--workers",
                "1",
                "--instance",
                "proc-1",
                "--checkpoint-period",
                "0.1",
            ])
            .env("RUST_LOG", "sideslip=debug,zenoh=warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the sideslip binary starts");
        let (tx, stderr) = channel();
        let err = child.stderr.take().expect("stderr");
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let (tx, ready) = channel();
        let out = child.stdout.take().expect("stdout");
        std::thread::spawn(move || {
            let mut lines = BufReader::new(out).lines();
            let _ = tx.send(lines.next().and_then(Result::ok));
            for _ in lines {}
        });
        let line = ready
            .recv_timeout(TIMEOUT)
            .ok()
            .flatten()
            .expect("a readiness line");
        assert!(
            line.starts_with("sideslip: serving instance proc-1 on tcp/127.0.0.1:"),
            "{line}"
        );
        Process { child, stderr }
    }

    /// Waits for a stderr line containing `needle`.
    fn wait_log(&self, needle: &str) {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.stderr.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return,
                Ok(_) => {}
                Err(_) => panic!("timed out waiting for a log line with `{needle}`"),
            }
        }
    }

    /// Waits for the process to exit; its exit code.
    fn wait_exit(&mut self) -> Option<i32> {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                return status.code();
            }
            assert!(Instant::now() < deadline, "the service did not exit");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

async fn feed(port: u16, id: &str, samples: &[sideslip_proto::Sample]) -> (Vec<Estimate>, VehicleState) {
    let client = Client::connect(port, "proc-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
    client.put_all(id, samples, 50, Codec::Postcard).await;
    let got = estimates.estimates(samples.len()).await;
    let (_, state) = client
        .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{id}/state"), None)
        .await
        .expect("state");
    (got.into_iter().next().map(|(_, e)| e).unwrap_or_default(), state)
}

async fn state(port: u16, id: &str) -> VehicleState {
    let client = Client::connect(port, "proc-1").await;
    client
        .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{id}/state"), None)
        .await
        .expect("state")
        .1
}

#[test]
fn sigterm_and_kill_9_restarts_resume_bit_identically() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let dir = TempDir::new("process");
    let db = dir.path("state.redb");
    let (id, samples) = simulated_fleet(1).remove(0);
    let third = samples.len() / 3;
    let mut got = Vec::new();

    // Run 1, then SIGTERM: exit code 0.
    let port = free_port();
    let mut process = Process::start(port, &db);
    got.extend(runtime.block_on(feed(port, &id, &samples[..third])).0);
    let pid = process.child.id().to_string();
    let killed = Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill -TERM");
    assert!(killed.success());
    assert_eq!(process.wait_exit(), Some(0), "graceful shutdown exits with 0");

    // Run 2 resumes from the shutdown checkpoint; then kill -9 after a
    // periodic checkpoint of the last sample.
    let port = free_port();
    let mut process = Process::start(port, &db);
    let (estimates, state_2) = runtime.block_on(feed(port, &id, &samples[third..2 * third]));
    got.extend(estimates);
    assert_eq!(state_2.samples_accepted, 2 * third as u64);
    let last_t_us = samples[2 * third - 1].t_us;
    process.wait_log(&format!("newest_t_us={last_t_us}"));
    process.child.kill().expect("kill -9");
    process.wait_exit();

    // Run 3: the database opens, the vehicle is where the checkpoint left it.
    let port = free_port();
    let mut process = Process::start(port, &db);
    let restored = runtime.block_on(state(port, &id));
    assert_eq!(restored.samples_accepted, 2 * third as u64);
    assert_eq!(restored.last.map(|e| e.t_us), Some(last_t_us));
    got.extend(runtime.block_on(feed(port, &id, &samples[2 * third..])).0);
    assert_bit_identical(&got, &reference(&samples, TrackerConfig::default()), &id);
    let pid = process.child.id().to_string();
    Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill -INT");
    assert_eq!(process.wait_exit(), Some(0), "SIGINT is graceful too");
}

/// Sets the soft file-size limit of process `pid` (`prlimit`, util-linux).
fn limit_file_size(pid: u32, soft: &str) {
    let status = Command::new("prlimit")
        .args(["--pid", &pid.to_string(), &format!("--fsize={soft}:unlimited")])
        .status()
        .expect("prlimit (util-linux) runs; this test needs it to make the database's writes fail");
    assert!(status.success(), "prlimit --fsize={soft}");
}

#[test]
fn a_config_set_that_cannot_be_persisted_is_refused_and_changes_nothing() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let dir = TempDir::new("persist");
    let db = dir.path("state.redb");
    let key = "sideslip/v1/vehicles/car-p/config";
    let set = |kind: &str| {
        let text = format!(r#"{{"version": 1, "filter": {{"kind": "{kind}"}}}}"#);
        Some((text.into_bytes(), "application/json".to_owned()))
    };
    let kind_of = |config: &VehicleConfig| config.filter.kind.expect("every field set");

    let port = free_port();
    let mut process = Process::start_ignoring_sigxfsz(port, &db);
    let pid = process.child.id();
    runtime.block_on(async {
        let client = Client::connect(port, "proc-1").await;
        let (_, applied) = client
            .query_one::<VehicleConfig>(key, set("ckf"))
            .await
            .expect("a config set while the disk works");
        assert_eq!(kind_of(&applied), FilterKind::Ckf);

        // Every write to a file now fails with EFBIG.
        limit_file_size(pid, "0");
        let err = client
            .query_one::<VehicleConfig>(key, set("ekf"))
            .await
            .expect_err("a config set that cannot be persisted");
        assert_eq!(err.code, ErrorCode::Unavailable);
        assert!(err.message.contains("not applied"), "{}", err.message);
        assert!(err.message.contains("state.redb"), "{}", err.message);
        let (_, current) = client
            .query_one::<VehicleConfig>(key, None)
            .await
            .expect("config get");
        assert_eq!(kind_of(&current), FilterKind::Ckf, "nothing changed");

        // The disk recovers: the store is reopened and the set succeeds.
        limit_file_size(pid, "unlimited");
        let (_, applied) = client
            .query_one::<VehicleConfig>(key, set("ekf"))
            .await
            .expect("a config set after the disk recovered");
        assert_eq!(kind_of(&applied), FilterKind::Ekf);
    });
    // Acknowledged means persisted: it survives kill -9 right after the ack.
    process.child.kill().expect("kill -9");
    process.wait_exit();
    let port = free_port();
    let mut process = Process::start(port, &db);
    runtime.block_on(async {
        let client = Client::connect(port, "proc-1").await;
        let (_, current) = client
            .query_one::<VehicleConfig>(key, None)
            .await
            .expect("config get");
        assert_eq!(kind_of(&current), FilterKind::Ekf);
    });
    process.child.kill().expect("kill -9");
    process.wait_exit();
}
