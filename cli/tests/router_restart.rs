//! No lost samples across a router restart (`docs/PROTOCOL.md` §1.1): a
//! `sideslip router` process, `sideslip serve --mode client` connected to
//! it, and two Rust clients of it — a fleet publishing the samples of a few
//! vehicles through advanced publishers, and a backend following every
//! estimate through an advanced subscriber. Mid-stream the router is
//! killed (`kill -9`) and restarted on the same port while the fleet keeps
//! publishing.
//!
//! With a publisher cache that covers the outage, every sample is
//! estimated exactly once and in order: the estimates are bit for bit the
//! in-process tracker's. The same holds with access control on: the router
//! loads the rules `sideslip acl` writes for the fleet and a users file,
//! and the service, the fleet's gateway and the backend log in as their
//! roles (`docs/DEPLOY.md`, "Access control by role"). With a cache of a
//! few batches, the batches that fell out of it are counted
//! (`batches_lost`) and reported as `batches_lost` events, and the
//! estimates that do arrive are still in order without duplicates.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sideslip_client::{Client, ClientConfig, Estimate, Event, EventKind, Sample, Subscription, VehicleId};
use sideslip_estimator::TrackerConfig;
use sideslip_proto::security::Credentials;

// The service's loopback test helpers, shared with its own tests.
#[allow(dead_code)]
#[path = "../../service/tests/serve/common.rs"]
mod common;

// The sideslip child processes, shared with the other multi-process tests
// (each uses part of it).
#[allow(dead_code)]
mod process;

use common::{assert_bit_identical, free_port, reference, simulated_fleet, TempDir, TIMEOUT};
use process::Process;

/// The two tests each run a router, a service and two clients: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Vehicles of the fleet.
const VEHICLES: u64 = 3;
/// Samples per batch.
const BATCH: usize = 2;
/// Time between two rounds of batches (one per vehicle).
const PERIOD: Duration = Duration::from_millis(10);
/// Rounds before the router is killed.
const KILL_AT_ROUND: usize = 80;
/// How long the router stays down.
const DOWN: Duration = Duration::from_millis(400);

impl Process {
    /// `sideslip serve` as a client of the router on `port`, logged in as
    /// `login` (user, password file).
    fn service(port: u16, db: &Path, login: Option<(&str, &Path)>) -> Process {
        let db_arg = db.display().to_string();
        let mut args = vec![
            "serve",
            "--mode",
            "client",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--db",
            &db_arg,
            "--workers",
            "2",
            "--instance",
            "rr-1",
            "--checkpoint-period",
            "1",
        ]
        .into_iter()
        .map(str::to_owned)
        .collect::<Vec<_>>();
        if let Some((user, password_file)) = login {
            args.extend([
                "--user".to_owned(),
                user.to_owned(),
                "--password-file".to_owned(),
                password_file.display().to_string(),
            ]);
        }
        Self::start("service", &args, "sideslip: serving instance rr-1")
    }
}

/// What one run saw.
struct Run {
    /// Per vehicle, the estimates in arrival order.
    estimates: Vec<(VehicleId, Vec<Estimate>)>,
    /// Per vehicle, its samples.
    samples: Vec<(VehicleId, Vec<Sample>)>,
    /// Batches put while the router was down (none of them could be routed).
    put_while_down: usize,
    /// The `batches_lost` events received.
    lost_events: Vec<Event>,
    /// The service's `batches_lost` counter at the end.
    batches_lost: u64,
    /// Estimate batches the backend's advanced subscriber could not recover.
    estimates_missed: u64,
    /// From the restart to the first estimate received after it.
    resumed_after: Duration,
}

/// The router every process goes through, and the logins with access
/// control on.
struct Setup {
    port: u16,
    /// The router's Zenoh config file (rules and users), if secured.
    router_config: Option<PathBuf>,
    /// The fleet's gateway and the backend, if secured.
    logins: Option<(Credentials, Credentials)>,
}

impl Setup {
    fn router(&self) -> Process {
        Process::router(self.port, self.router_config.as_deref())
    }
}

fn client_config(port: u16, publisher_cache: usize, credentials: Option<Credentials>) -> ClientConfig {
    ClientConfig {
        endpoints: vec![format!("tcp/127.0.0.1:{port}")],
        query_timeout: Duration::from_secs(5),
        publisher_cache,
        credentials,
        ..ClientConfig::default()
    }
}

/// Streams the fleet through the router of `setup`, killing and
/// restarting the router mid-stream, until every estimate (or, with
/// misses, nothing more) arrived.
async fn stream_across_a_restart(setup: &Setup, router: Process, publisher_cache: usize) -> Run {
    let port = setup.port;
    let (fleet_login, backend_login) = setup.logins.clone().unzip();
    let fleet = Client::connect(client_config(port, publisher_cache, fleet_login))
        .await
        .expect("the fleet connects");
    let backend = Client::connect(client_config(port, 0, backend_login))
        .await
        .expect("the backend connects");
    let estimates = backend
        .subscribe_estimates(None)
        .await
        .expect("subscribed to estimates");
    let events = backend
        .subscribe_events(None)
        .await
        .expect("subscribed to events");
    // Both clients' declarations have reached the service once it answers.
    let deadline = Instant::now() + TIMEOUT;
    while backend.status().await.map_or(true, |s| s.is_empty()) {
        assert!(
            Instant::now() < deadline,
            "the service never answered a status query"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let samples: Vec<(VehicleId, Vec<Sample>)> = simulated_fleet(VEHICLES)
        .into_iter()
        .map(|(id, s)| (id.parse().expect("a valid id"), s))
        .collect();
    let rounds = samples[0].1.len() / BATCH;
    let expected: usize = samples.iter().map(|(_, s)| s.len()).sum();

    let mut got: Vec<(VehicleId, Vec<Estimate>)> =
        samples.iter().map(|(id, _)| (id.clone(), Vec::new())).collect();
    let mut lost_events = Vec::new();
    let mut router = Some(router);
    let mut down_since = None;
    let mut restarted_at = None;
    let mut resumed_after = None;
    let mut put_while_down = 0;
    for round in 0..rounds {
        if round == KILL_AT_ROUND {
            router.take().expect("the router runs").kill();
            down_since = Some(Instant::now());
        }
        if down_since.is_some_and(|t| t.elapsed() >= DOWN) {
            router = Some(setup.router());
            down_since = None;
            restarted_at = Some(Instant::now());
        }
        for (id, s) in &samples {
            fleet
                .publish(id, &s[round * BATCH..(round + 1) * BATCH])
                .await
                .expect("a put succeeds even without a route");
            if down_since.is_some() {
                put_while_down += 1;
            }
        }
        drain(
            &estimates,
            &events,
            &mut got,
            &mut lost_events,
            restarted_at,
            &mut resumed_after,
        );
        tokio::time::sleep(PERIOD).await;
    }
    // Wait for the rest: every estimate, or no more coming for 5 s.
    let mut last_progress = Instant::now();
    let mut count = got.iter().map(|(_, e)| e.len()).sum::<usize>();
    while count < expected && last_progress.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(20)).await;
        drain(
            &estimates,
            &events,
            &mut got,
            &mut lost_events,
            restarted_at,
            &mut resumed_after,
        );
        let now = got.iter().map(|(_, e)| e.len()).sum::<usize>();
        if now > count {
            count = now;
            last_progress = Instant::now();
        }
    }
    // Let late events arrive too.
    tokio::time::sleep(Duration::from_millis(300)).await;
    drain(
        &estimates,
        &events,
        &mut got,
        &mut lost_events,
        restarted_at,
        &mut resumed_after,
    );
    let status = backend.status().await.expect("status");
    assert_eq!(status.len(), 1, "one service instance: {status:?}");
    let run = Run {
        estimates: got,
        samples,
        put_while_down,
        lost_events,
        batches_lost: status[0].batches_lost(),
        estimates_missed: estimates.missed(),
        resumed_after: resumed_after.unwrap_or(Duration::MAX),
    };
    fleet.close().await.expect("fleet closes");
    backend.close().await.expect("backend closes");
    drop(router);
    run
}

/// Takes every queued estimate batch and `batches_lost` event.
fn drain(
    estimates: &Subscription<sideslip_client::EstimateBatch>,
    events: &Subscription<Event>,
    got: &mut [(VehicleId, Vec<Estimate>)],
    lost_events: &mut Vec<Event>,
    restarted_at: Option<Instant>,
    resumed_after: &mut Option<Duration>,
) {
    while let Some(message) = estimates.try_recv() {
        let (id, batch) = message.expect("an estimate batch");
        if let (Some(t), None) = (restarted_at, *resumed_after) {
            *resumed_after = Some(t.elapsed());
        }
        let list = got.iter_mut().find(|(v, _)| *v == id).expect("a fleet vehicle");
        list.1.extend(batch.estimates);
    }
    while let Some(message) = events.try_recv() {
        let (_, event) = message.expect("an event");
        if event.kind == EventKind::BatchesLost {
            lost_events.push(event);
        }
    }
}

/// Runs `test` against a router and a service of `setup`'s kind.
fn with_router_and_service(secured: bool, test: impl FnOnce(&Setup, Process) -> Run) -> Run {
    let _one = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = TempDir::new(&format!("router-restart-{}", free_port()));
    let mut setup = Setup {
        port: free_port(),
        router_config: None,
        logins: None,
    };
    let service_login = secured.then(|| secure(&mut setup, &dir));
    let router = setup.router();
    let login = service_login
        .as_ref()
        .map(|(user, file)| (user.as_str(), file.as_path()));
    let service = Process::service(setup.port, &dir.path("state.redb"), login);
    let run = test(&setup, router);
    service.kill();
    run
}

/// Access control for `setup`: the rules `sideslip acl` writes for the
/// simulated fleet (one gateway, `fleet`, owns every vehicle; `svc` is the
/// service, `backend` a backend) and a users file, in the router's Zenoh
/// config, as docs/DEPLOY.md says to run zenohd. Returns the service's
/// user and password file.
fn secure(setup: &mut Setup, dir: &TempDir) -> (String, PathBuf) {
    let mut fleet_csv = "vehicle_id,gateway\n".to_owned();
    for (id, _) in simulated_fleet(VEHICLES) {
        fleet_csv.push_str(&format!("{id},fleet\n"));
    }
    let fleet_file = dir.path("fleet.csv");
    std::fs::write(&fleet_file, fleet_csv).expect("write the fleet file");
    let acl = dir.path("acl.json5");
    let status = Command::new(env!("CARGO_BIN_EXE_sideslip"))
        .args(["acl", "--fleet"])
        .arg(&fleet_file)
        .args(["--service", "svc", "--backend", "backend", "--out"])
        .arg(&acl)
        .status()
        .expect("sideslip acl runs");
    assert!(status.success(), "sideslip acl: {status}");
    let users = dir.path("users");
    std::fs::write(&users, "fleet:pw-fleet\nbackend:pw-backend\nsvc:pw-svc\n").expect("write the users");
    let rules = std::fs::read_to_string(&acl).expect("the rules");
    let config = format!(
        "{{\n  access_control: {rules},\n  transport: {{ auth: {{ usrpwd: {{ dictionary_file: {} }} }} }},\n}}\n",
        serde_json::Value::from(users.display().to_string())
    );
    let router_config = dir.path("router.json5");
    std::fs::write(&router_config, config).expect("write the router config");
    let password = dir.path("svc.password");
    std::fs::write(&password, "pw-svc\n").expect("write the password");
    setup.router_config = Some(router_config);
    let login = |user: &str, password: &str| Credentials::new(user, password).expect("valid credentials");
    setup.logins = Some((login("fleet", "pw-fleet"), login("backend", "pw-backend")));
    ("svc".to_owned(), password)
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

#[test]
fn a_router_restart_loses_no_sample_the_publisher_still_caches() {
    let runtime = runtime();
    // 4096 batches per vehicle: far more than the outage's (about 40 each).
    let run = with_router_and_service(false, |setup, router| {
        runtime.block_on(stream_across_a_restart(setup, router, 4096))
    });
    eprintln!(
        "router restart, cache 4096: {} batches put while the router was down, estimates resumed {:?} after the restart, \
         {} batches lost, {} estimate batches missed",
        run.put_while_down, run.resumed_after, run.batches_lost, run.estimates_missed
    );
    assert_every_sample_estimated_once_in_order(&run);
}

#[test]
fn with_access_control_a_router_restart_loses_no_sample_either() {
    let runtime = runtime();
    let run = with_router_and_service(true, |setup, router| {
        // The rules and the users are on: no session without a login.
        let anonymous = runtime.block_on(Client::connect(client_config(setup.port, 0, None)));
        assert!(anonymous.is_err(), "an anonymous client connected");
        runtime.block_on(stream_across_a_restart(setup, router, 4096))
    });
    eprintln!(
        "router restart with access control, cache 4096: {} batches put while the router was down, \
         estimates resumed {:?} after the restart, {} batches lost, {} estimate batches missed",
        run.put_while_down, run.resumed_after, run.batches_lost, run.estimates_missed
    );
    assert_every_sample_estimated_once_in_order(&run);
}

/// Every sample estimated exactly once and in order, nothing lost.
fn assert_every_sample_estimated_once_in_order(run: &Run) {
    assert!(
        run.put_while_down >= VEHICLES as usize,
        "the fleet published while the router was down"
    );
    for ((id, samples), (got_id, estimates)) in run.samples.iter().zip(&run.estimates) {
        assert_eq!(id, got_id);
        // Exactly once and in order: the in-process tracker's estimates.
        assert_bit_identical(
            estimates,
            &reference(samples, TrackerConfig::default()),
            id.as_str(),
        );
    }
    assert_eq!(run.batches_lost, 0, "nothing was lost for good");
    assert!(run.lost_events.is_empty(), "{:?}", run.lost_events);
    assert_eq!(run.estimates_missed, 0);
}

#[test]
fn batches_that_fell_out_of_a_small_cache_are_counted_and_reported() {
    let runtime = runtime();
    let run = with_router_and_service(false, |setup, router| {
        runtime.block_on(stream_across_a_restart(setup, router, 4))
    });
    let received: usize = run.estimates.iter().map(|(_, e)| e.len()).sum();
    let sent: usize = run.samples.iter().map(|(_, s)| s.len()).sum();
    eprintln!(
        "router restart, cache 4: {} batches put while the router was down, {} batches lost (counter), \
         {} batches_lost events, {received} of {sent} samples estimated, estimates resumed {:?} after the restart",
        run.put_while_down,
        run.batches_lost,
        run.lost_events.len(),
        run.resumed_after
    );
    assert!(run.batches_lost > 0, "a 4-batch cache cannot cover the outage");
    // Each event says how many batches it reports; together, the counter.
    let in_events: u64 = run
        .lost_events
        .iter()
        .map(|e| {
            let n = e
                .message
                .split_whitespace()
                .next()
                .and_then(|n| n.parse::<u64>().ok());
            n.unwrap_or_else(|| panic!("no count in `{}`", e.message))
        })
        .sum();
    assert_eq!(in_events, run.batches_lost, "the events report every lost batch");
    let reported: Vec<&str> = run.lost_events.iter().map(|e| e.vehicle_id.as_str()).collect();
    for (id, estimates) in &run.estimates {
        // In order, none twice, whatever was lost.
        assert!(
            estimates.windows(2).all(|w| w[0].t_us < w[1].t_us),
            "{id}: estimates out of order or repeated"
        );
        if estimates.len() < BATCH * (run.samples[0].1.len() / BATCH) {
            assert!(
                reported.contains(&id.as_str()),
                "{id} lost samples without an event"
            );
        }
    }
    assert!(received < sent);
}
