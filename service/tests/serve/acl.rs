//! Access control by role over real Zenoh sessions on loopback: the
//! embedded router authenticates users (`[auth] users_file`) and enforces
//! the rules `sideslip_service::acl` writes for a fleet. An unauthenticated
//! client cannot open a session and an authenticated one without a role can
//! do nothing; a gateway's samples flow to a backend as estimates, but not
//! for a vehicle it does not own; a backend cannot get or set a config; no
//! one but the service publishes estimates or answers state or estimate
//! recovery queries (with a control run without the rules, where the same
//! forgeries get through). A gateway's publisher cache recovers a batch of
//! its own vehicle after a gap, and a cache that resends the batch as
//! another vehicle's gets nothing through.
//! The same rules on a separate router, with the service as an
//! authenticated client, serve end to end.

use std::path::PathBuf;
use std::time::Duration;

use sideslip_proto::{
    codec, Codec, Estimate, EstimateBatch, FleetSampleBatch, Keys, SampleBatch, VehicleConfig,
    VehicleSamples, VehicleState,
};
use sideslip_service::acl::{access_control, to_json5, Fleet, Roles, SubjectKind};
use sideslip_service::serve::{Mode, ServeConfig, Server};
use zenoh::bytes::Encoding;
use zenoh::query::{ConsolidationMode, QueryTarget, ReplyKeyExpr};
use zenoh::sample::SourceInfo;
use zenoh::session::EntityGlobalId;
use zenoh::{Session, Wait};

use crate::common::*;

/// The users the router accepts: `user:password` lines.
const USERS: &str =
    "gw-a:pw-a\ngw-b:pw-b\ndash:pw-dash\narchive:pw-archive\nops:pw-ops\nnobody:pw-nobody\nsvc:pw-svc\n";
/// car-1 belongs to gw-a, car-2 to gw-b.
const FLEET: &str = "vehicle_id,gateway\ncar-1,gw-a\ncar-2,gw-b\n";
/// Wait for something that must not happen.
const QUIET: Duration = Duration::from_secs(2);

/// The rules for the test fleet; `services` names the service's identity
/// when it is a client of a separate router.
fn rules(dir: &TempDir, services: &[&str]) -> PathBuf {
    let roles = Roles {
        subject: SubjectKind::Username,
        services: services.iter().map(|s| (*s).to_owned()).collect(),
        backends: vec!["dash".into(), "archive".into()],
        operators: vec!["ops".into()],
    };
    let fleet = Fleet::from_csv(FLEET).expect("fleet");
    let acl = access_control(
        &Keys::default(),
        &fleet,
        &roles,
        sideslip_proto::DEFAULT_SHARD_COUNT,
    )
    .expect("rules");
    let path = dir.path("acl.json5");
    std::fs::write(&path, to_json5("test rules", &acl)).expect("write the rules");
    path
}

/// A service on `port` whose router accepts the test users, with the rules
/// at `acl` (none: authentication only).
fn secured(port: u16, dir: &TempDir, acl: Option<PathBuf>) -> ServeConfig {
    let users = dir.path("users");
    std::fs::write(&users, USERS).expect("write the users file");
    let mut config = server_config(port, &dir.path("state.redb"));
    config.auth.users_file = Some(users);
    config.access_control = acl;
    config
}

/// A client session of `port` logged in as `login` (user, password), or
/// anonymous.
async fn open_as(port: u16, login: Option<(&str, &str)>) -> zenoh::Result<Session> {
    let json = |s: &str| serde_json::Value::from(s).to_string();
    let mut config = zenoh::Config::default();
    let mut settings = vec![
        ("mode", json("client")),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ];
    if let Some((user, password)) = login {
        settings.push(("transport/auth/usrpwd/user", json(user)));
        settings.push(("transport/auth/usrpwd/password", json(password)));
    }
    for (key, value) in settings {
        config.insert_json5(key, &value).expect("zenoh setting");
    }
    zenoh::open(config).await
}

/// A logged-in [`Client`] of the service instance `test-1`.
async fn client_as(port: u16, user: &str, password: &str) -> Client {
    let session = open_as(port, Some((user, password)))
        .await
        .unwrap_or_else(|e| panic!("{user} logs in: {e}"));
    Client {
        session,
        status_key: "sideslip/v1/service/test-1/status".to_owned(),
    }
}

/// Every reply (key, payload) to a get on `selector` sent to all matching
/// queryables, waiting at most [`QUIET`].
async fn every_reply(session: &Session, selector: &str, payload: Option<&str>) -> Vec<(String, Vec<u8>)> {
    let get = session
        .get(selector.to_owned())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(QUIET);
    let get = match payload {
        Some(json) => get.payload(json.to_owned()).encoding(Encoding::APPLICATION_JSON),
        None => get,
    };
    let replies = get.await.expect("get");
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => out.push((
                sample.key_expr().as_str().to_owned(),
                sample.payload().to_bytes().into_owned(),
            )),
            Err(err) => out.push(("(error)".to_owned(), err.payload().to_bytes().into_owned())),
        }
    }
    out
}

/// The first `n` samples of a simulated vehicle.
fn samples(n: usize) -> Vec<sideslip_proto::Sample> {
    let mut fleet = simulated_fleet(1);
    let (_, mut samples) = fleet.remove(0);
    samples.truncate(n);
    samples
}

/// Waits until the service has published `n` estimates in all.
async fn estimates_out(server: &Server, n: u64) {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while server.status().estimates_out < n {
        assert!(tokio::time::Instant::now() < deadline, "{:#?}", server.status());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unauthenticated_client_is_refused_and_a_user_without_a_role_can_do_nothing() {
    let dir = TempDir::new("acl-refused");
    let port = free_port();
    let server = Server::start(secured(port, &dir, Some(rules(&dir, &[]))))
        .await
        .expect("start");

    let started = std::time::Instant::now();
    let anonymous = open_as(port, None).await;
    assert!(
        anonymous.is_err(),
        "a client without credentials opened a session"
    );
    let wrong = open_as(port, Some(("dash", "not-the-password"))).await;
    assert!(wrong.is_err(), "a wrong password opened a session");
    let unknown = open_as(port, Some(("mallory", "pw-dash"))).await;
    assert!(unknown.is_err(), "an unknown user opened a session");
    eprintln!("three refusals in {:?}", started.elapsed());

    // A user in the users file but in no role: it may log in, and nothing
    // it does is let through.
    let nobody = client_as(port, "nobody", "pw-nobody").await;
    nobody.put_all("car-1", &samples(20), 10, Codec::Postcard).await;
    assert!(every_reply(&nobody.session, &nobody.status_key, None)
        .await
        .is_empty());
    assert!(
        every_reply(&nobody.session, "sideslip/v1/vehicles/car-1/state", None)
            .await
            .is_empty()
    );
    let dash = client_as(port, "dash", "pw-dash").await;
    let status = dash.status().await;
    assert_eq!(
        status.samples_in, 0,
        "the role-less user's samples reached the service"
    );
    assert_eq!(status.estimates_out, 0);
    server.shutdown().await.expect("shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_feeds_its_own_vehicles_and_only_those_and_a_backend_cannot_touch_configs() {
    let dir = TempDir::new("acl-gateway");
    let port = free_port();
    let server = Server::start(secured(port, &dir, Some(rules(&dir, &[]))))
        .await
        .expect("start");
    let dash = client_as(port, "dash", "pw-dash").await;
    let mut estimates = dash.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let gw_a = client_as(port, "gw-a", "pw-a").await;
    let gw_b = client_as(port, "gw-b", "pw-b").await;
    let samples = samples(60);

    // gw-a speaks for car-2 (gw-b's) first, then for its own car-1 on the
    // same link: once car-1's estimates are out, the forbidden batch, had
    // it passed, would have been counted.
    gw_a.put_all("car-2", &samples, 20, Codec::Postcard).await;
    gw_a.put_all("car-1", &samples, 20, Codec::Postcard).await;
    let got = estimates.estimates(samples.len()).await;
    assert_eq!(got.len(), 1, "estimates of one vehicle");
    assert_eq!(got[0].0, "sideslip/v1/vehicles/car-1/estimates");
    assert_eq!(got[0].1.len(), samples.len());
    let status = dash.status().await;
    assert_eq!(
        status.samples_in,
        samples.len() as u64,
        "only car-1's samples arrived"
    );
    let car_2 = every_reply(&dash.session, "sideslip/v1/vehicles/car-2/state", None).await;
    assert_eq!(car_2.len(), 1, "one state reply");
    assert_eq!(car_2[0].0, "(error)", "car-2 is unknown to the service");

    // car-2's own gateway is served.
    gw_b.put_all("car-2", &samples, 20, Codec::Postcard).await;
    let got = estimates.estimates(samples.len()).await;
    assert_eq!(got[0].0, "sideslip/v1/vehicles/car-2/estimates");
    assert_eq!(dash.status().await.samples_in, 2 * samples.len() as u64);

    // A backend gets no answer to a config get or set, and the set changes
    // nothing; an operator gets and sets.
    let key = "sideslip/v1/vehicles/car-1/config";
    let set = r#"{"version": 1, "filter": {"max_gap": 0.25}}"#;
    let asked = std::time::Instant::now();
    assert!(
        every_reply(&dash.session, key, None).await.is_empty(),
        "backend config get"
    );
    eprintln!("denied config get ended after {:?}", asked.elapsed());
    assert!(
        every_reply(&dash.session, key, Some(set)).await.is_empty(),
        "backend config set"
    );
    let ops = client_as(port, "ops", "pw-ops").await;
    let (_, before) = ops
        .query_one::<VehicleConfig>(key, None)
        .await
        .expect("operator config get");
    assert_eq!(
        before.filter.max_gap,
        Some(0.5),
        "the backend's set was not applied"
    );
    let (_, after) = ops
        .query_one::<VehicleConfig>(key, Some((set.as_bytes().to_vec(), "application/json".into())))
        .await
        .expect("operator config set");
    assert_eq!(after.filter.max_gap, Some(0.25));
    server.shutdown().await.expect("shutdown");
}

/// What got through of the forgeries of a backend (`archive`) and a
/// gateway (`gw-a`): forged estimates a backend subscriber received,
/// forged replies to its state query, and forged estimates resent to its
/// recovery query (what an advanced subscriber asks after a gap).
struct Forged {
    estimates: usize,
    replies: usize,
    resent: usize,
    real_estimates: usize,
    real_replies: usize,
    real_resent: usize,
}

/// A forged estimate: yaw rate 123 rad/s.
fn forged_batch() -> (Vec<u8>, String) {
    let estimate = Estimate {
        t_us: 1,
        yaw_rate: 123.0,
        beta: 0.0,
        speed: 1.0,
        covariance: [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
        nis: None,
        iterations: 0,
        flags: 0,
    };
    codec::encode(&EstimateBatch::new(vec![estimate])).expect("encode")
}

async fn forge(acl: bool, name: &str) -> Forged {
    let dir = TempDir::new(name);
    let port = free_port();
    let rules = acl.then(|| rules(&dir, &[]));
    let server = Server::start(secured(port, &dir, rules)).await.expect("start");
    let dash = client_as(port, "dash", "pw-dash").await;
    let mut estimates = dash.subscribe("sideslip/v1/vehicles/car-1/estimates").await;
    let archive = client_as(port, "archive", "pw-archive").await;
    let gw_a = client_as(port, "gw-a", "pw-a").await;

    // The source id of car-1's estimates, for the recovery query below.
    let (_sources, source_rx) = sources_of(&dash.session, "sideslip/v1/vehicles/car-1/estimates").await;

    // Queryables that answer car-1's state with a forged payload, and
    // estimate caches that resend a forged batch on car-1's estimates key.
    let mut fakes = Vec::new();
    for forger in [&archive, &gw_a] {
        let fake = forger
            .session
            .declare_queryable("sideslip/v1/vehicles/car-1/state")
            .callback(|query| {
                let _ = query
                    .reply(query.key_expr().clone(), b"forged".to_vec())
                    .encoding(Encoding::APPLICATION_JSON)
                    .wait();
            })
            .await
            .expect("declare");
        fakes.push(fake);
        let fake_cache = forger
            .session
            .declare_queryable("sideslip/v1/vehicles/car-1/estimates/@adv/pub/*/*/_")
            .callback(|query| {
                let (bytes, encoding) = forged_batch();
                let _ = query
                    .reply("sideslip/v1/vehicles/car-1/estimates", bytes)
                    .encoding(Encoding::from(encoding))
                    .wait();
            })
            .await
            .expect("declare");
        fakes.push(fake_cache);
    }
    let (bytes, encoding) = forged_batch();
    for forger in [&archive, &gw_a] {
        forger
            .put_raw(
                "sideslip/v1/vehicles/car-1/estimates",
                bytes.clone(),
                Some(&encoding),
            )
            .await;
    }
    archive.status().await;
    // Then the real thing, after the forgeries on the same links.
    let samples = samples(30);
    gw_a.put_all("car-1", &samples, 10, Codec::Postcard).await;
    estimates_out(&server, samples.len() as u64).await;

    let mut forged = Forged {
        estimates: 0,
        replies: 0,
        resent: 0,
        real_estimates: 0,
        real_replies: 0,
        real_resent: 0,
    };
    while forged.real_estimates < samples.len() {
        let batch: EstimateBatch = estimates.next("estimates").await.decode();
        for e in batch.estimates {
            if e.yaw_rate == 123.0 {
                forged.estimates += 1;
            } else {
                forged.real_estimates += 1;
            }
        }
    }
    for (_, payload) in every_reply(&dash.session, "sideslip/v1/vehicles/car-1/state", None).await {
        if payload == b"forged" {
            forged.replies += 1;
        } else {
            let state: VehicleState =
                codec::decode(&payload, "application/x-postcard;sideslip.v1.VehicleState")
                    .expect("the service's state reply");
            assert_eq!(state.samples_accepted, samples.len() as u64);
            forged.real_replies += 1;
        }
    }
    let source = source_rx
        .recv_timeout(TIMEOUT)
        .expect("a sequenced estimate batch");
    for batch in resent_estimates(&dash.session, "car-1", source).await {
        if batch.estimates.iter().any(|e| e.yaw_rate == 123.0) {
            forged.resent += 1;
        } else {
            forged.real_resent += 1;
        }
    }
    drop(fakes);
    server.shutdown().await.expect("shutdown");
    forged
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_service_publishes_estimates_and_answers_state_and_recovery_queries() {
    let with = forge(true, "acl-forge").await;
    assert_eq!(with.estimates, 0, "forged estimates reached the backend");
    assert_eq!(with.replies, 0, "forged state replies reached the backend");
    assert_eq!(with.resent, 0, "forged resent estimates reached the backend");
    assert_eq!(with.real_estimates, 30);
    assert_eq!(with.real_replies, 1);
    assert_eq!(with.real_resent, 3, "the service resends car-1's three batches");
    // Control: the same identities without the rules, and the forgeries
    // get through (two forgers each).
    let without = forge(false, "acl-forge-control").await;
    assert_eq!(without.estimates, 2, "control: forged estimates");
    assert_eq!(without.replies, 2, "control: forged replies");
    assert_eq!(without.resent, 2, "control: forged resent estimates");
    assert_eq!(without.real_replies, 1);
    assert_eq!(without.real_resent, 3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn behind_a_separate_router_the_service_is_an_authenticated_client() {
    let dir = TempDir::new("acl-zenohd");
    let users = dir.path("users");
    std::fs::write(&users, USERS).expect("users");
    let acl = rules(&dir, &["svc"]);
    // The router, as zenohd would run with the generated section.
    let router_port = free_port();
    let mut router = sideslip_service::zenoh_config::router(&[format!("tcp/127.0.0.1:{router_port}")])
        .expect("router config");
    router
        .insert_json5(
            "transport/auth/usrpwd/dictionary_file",
            &serde_json::Value::from(users.to_string_lossy().as_ref()).to_string(),
        )
        .expect("users");
    sideslip_service::acl::load(&mut router, &acl).expect("load the rules");
    let router = zenoh::open(router).await.expect("router");

    let password = dir.path("svc.password");
    std::fs::write(&password, "pw-svc\n").expect("password");
    let mut config = server_config(free_port(), &dir.path("state.redb"));
    config.mode = Mode::Client;
    config.connect = vec![format!("tcp/127.0.0.1:{router_port}")];
    config.auth.user = Some("svc".into());
    config.auth.password_file = Some(password);
    let server = Server::start(config).await.expect("the service connects");

    let dash = client_as(router_port, "dash", "pw-dash").await;
    dash.wait_for_service().await;
    let mut estimates = dash.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let (_sources, source_rx) = sources_of(&dash.session, "sideslip/v1/vehicles/car-1/estimates").await;
    let gw_a = client_as(router_port, "gw-a", "pw-a").await;
    let samples = samples(40);
    gw_a.put_all("car-2", &samples, 20, Codec::Postcard).await;
    gw_a.put_all("car-1", &samples, 20, Codec::Postcard).await;
    let got = estimates.estimates(samples.len()).await;
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].0, "sideslip/v1/vehicles/car-1/estimates");
    assert_eq!(dash.status().await.samples_in, samples.len() as u64);
    let (_, state) = dash
        .query_one::<VehicleState>("sideslip/v1/vehicles/car-1/state", None)
        .await
        .expect("state");
    assert_eq!(state.samples_accepted, samples.len() as u64);
    // The service, a client of the router, answers a backend's recovery
    // query for car-1's estimates: its two batches, as sent.
    let source = source_rx
        .recv_timeout(TIMEOUT)
        .expect("a sequenced estimate batch");
    let resent = resent_estimates(&dash.session, "car-1", source).await;
    let resent: Vec<Estimate> = resent.into_iter().flat_map(|b| b.estimates).collect();
    assert_eq!(resent.len(), got[0].1.len(), "estimates resent");
    assert!(resent == got[0].1, "the resent estimates are the ones sent");
    server.shutdown().await.expect("shutdown");
    router.close().await.expect("close the router");
}

/// The estimate batches resent (every reply kept) to a recovery query of
/// `session` for batches 0 on of `source` on `vehicle`'s estimates key:
/// what a backend's advanced subscriber asks after a gap.
async fn resent_estimates(session: &Session, vehicle: &str, source: EntityGlobalId) -> Vec<EstimateBatch> {
    let recovery = format!(
        "sideslip/v1/vehicles/{vehicle}/estimates/@adv/*/{}/{}/**?_sn=0..",
        source.zid().into_keyexpr(),
        source.eid()
    );
    let replies = session
        .get(recovery)
        .accept_replies(ReplyKeyExpr::Any)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(QUIET)
        .await
        .expect("get");
    let mut batches = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let sample = reply.result().expect("a resent batch, not an error");
        let batch = codec::decode(&sample.payload().to_bytes(), &sample.encoding().to_string())
            .expect("an estimate batch");
        batches.push(batch);
    }
    batches
}

/// A subscriber of `session` that sends the source id of each sequenced
/// message on `key` to the returned channel.
async fn sources_of(
    session: &Session,
    key: &str,
) -> (
    zenoh::pubsub::Subscriber<()>,
    std::sync::mpsc::Receiver<EntityGlobalId>,
) {
    let (tx, rx) = std::sync::mpsc::channel();
    let subscriber = session
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            if let Some(info) = sample.source_info() {
                let _ = tx.send(*info.source_id());
            }
        })
        .await
        .expect("subscriber");
    (subscriber, rx)
}

/// A sequenced publication of `vehicle`'s `batches` by gateway `gw`, done
/// by hand as zenoh-ext's advanced publisher does it (`docs/PROTOCOL.md`
/// §1.1): batches 0 and 2 are put with their source id and sequence
/// number, batch 1 is held back and only resent, from a cache queryable on
/// `vehicle`'s `…/samples/@adv/pub/{zid}/{eid}/_`, when the service asks
/// after the gap. The cache resends it on `resend_as`'s samples key:
/// `vehicle` itself (what a real cache does) or another vehicle (a
/// forgery). Returns the cache queryable (undeclared on drop).
async fn publish_with_a_gap(
    gw: &Client,
    eid: u32,
    vehicle: &str,
    resend_as: &str,
    batches: &[Vec<sideslip_proto::Sample>; 3],
) -> zenoh::query::Queryable<()> {
    let encoded = batches.each_ref().map(|samples| {
        codec::encode_with(&SampleBatch::new(samples.clone()), Codec::Postcard).expect("encode")
    });
    let key = |id: &str| format!("sideslip/v1/vehicles/{id}/samples");
    sequenced_with_a_gap(gw, eid, &key(vehicle), &key(resend_as), encoded).await
}

/// The sequenced publication of [`publish_with_a_gap`] of three `encoded`
/// payloads (bytes, encoding) on `key`, the cache on
/// `{key}/@adv/pub/{zid}/{eid}/_` resending batch 1 on `resend_key`.
async fn sequenced_with_a_gap(
    gw: &Client,
    eid: u32,
    key: &str,
    resend_key: &str,
    encoded: [(Vec<u8>, String); 3],
) -> zenoh::query::Queryable<()> {
    let source = EntityGlobalId::new(gw.session.zid(), eid);
    let cache_key = format!("{key}/@adv/pub/{}/{eid}/_", gw.session.zid().into_keyexpr());
    let (held_back, encoding) = encoded[1].clone();
    let resend_key = resend_key.to_owned();
    let cache = gw
        .session
        .declare_queryable(cache_key)
        .callback(move |query| {
            let _ = query
                .reply(resend_key.clone(), held_back.clone())
                .encoding(Encoding::from(encoding.clone()))
                .source_info(SourceInfo::new(source, 1))
                .wait();
        })
        .await
        .expect("the cache queryable");
    // The declaration and the puts go over the one link in order: the
    // router knows the cache before the gap that makes the service ask.
    for sn in [0, 2] {
        let (bytes, encoding) = encoded[sn as usize].clone();
        gw.session
            .put(key.to_owned(), bytes)
            .encoding(Encoding::from(encoding))
            .source_info(SourceInfo::new(source, sn))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put");
    }
    cache
}

/// Three consecutive batches of `size` samples from `from` on.
fn three_batches(
    samples: &[sideslip_proto::Sample],
    from: usize,
    size: usize,
) -> [Vec<sideslip_proto::Sample>; 3] {
    let batch = |k: usize| samples[from + k * size..from + (k + 1) * size].to_vec();
    [batch(0), batch(1), batch(2)]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_s_cache_recovers_its_own_vehicles_batches_and_never_another_s() {
    let dir = TempDir::new("acl-recovery");
    let port = free_port();
    let server = Server::start(secured(port, &dir, Some(rules(&dir, &[]))))
        .await
        .expect("start");
    let dash = client_as(port, "dash", "pw-dash").await;
    let gw_a = client_as(port, "gw-a", "pw-a").await;
    let gw_b = client_as(port, "gw-b", "pw-b").await;
    let samples = samples(30);

    // gw-a's cache answers the service's recovery query for its own car-1
    // with a batch for car-2 (gw-b's): the reply is dropped at the router,
    // so the batch is lost and counted, and car-2 stays unknown.
    let forged = publish_with_a_gap(&gw_a, 7, "car-1", "car-2", &three_batches(&samples, 0, 10)).await;
    let status = dash
        .status_until("the forged batch lost or taken", |s| {
            s.batches_lost() >= 1 || s.samples_in >= 30
        })
        .await;
    assert_eq!(status.samples_in, 20, "batches 0 and 2 of car-1 only");
    assert_eq!(status.batches_lost(), 1, "the forged batch 1 is lost");
    let car_2 = every_reply(&dash.session, "sideslip/v1/vehicles/car-2/state", None).await;
    assert_eq!(car_2.len(), 1, "one state reply");
    assert_eq!(car_2[0].0, "(error)", "car-2 is unknown to the service");
    drop(forged);

    // gw-b's cache resends its own car-2's batch: recovered, and the three
    // batches are estimated once each, in order.
    let mut estimates = dash.subscribe("sideslip/v1/vehicles/car-2/estimates").await;
    let _cache = publish_with_a_gap(&gw_b, 8, "car-2", "car-2", &three_batches(&samples, 0, 10)).await;
    let got = estimates.estimates(samples.len()).await;
    assert_eq!(got.len(), 1);
    assert_bit_identical(
        &got[0].1,
        &reference(&samples, sideslip_estimator::TrackerConfig::default()),
        "car-2",
    );
    let status = dash.status().await;
    assert_eq!(status.batches_lost(), 1, "nothing more was lost");
    assert_eq!(status.samples_in, 50);
    server.shutdown().await.expect("shutdown");
}

/// Recovery on a gateway's own shard key (`docs/PROTOCOL.md` §1.1, §15)
/// under the rules: `gw-a`'s fleet batches of `car-1` on
/// `…/shards/{s}/samples/gw-a` with a gap are recovered from its cache by the
/// service's intake on `…/shards/*/samples/**` and estimated once each, in
/// order; a cache of `gw-a` that resends the batch on `gw-b`'s key of the
/// same shard gets nothing through (counted in `batches_lost`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gateway_s_fleet_batches_are_recovered_on_its_own_shard_key_and_only_there() {
    let dir = TempDir::new("acl-fleet-recovery");
    let port = free_port();
    let mut config = secured(port, &dir, Some(rules(&dir, &[])));
    let fleet = dir.path("fleet.csv");
    std::fs::write(&fleet, FLEET).expect("write the fleet file");
    config.fleet = Some(fleet);
    let server = Server::start(config).await.expect("start");
    let dash = client_as(port, "dash", "pw-dash").await;
    let gw_a = client_as(port, "gw-a", "pw-a").await;
    let samples = samples(60);
    let shard = sideslip_proto::shard_of("car-1", sideslip_proto::DEFAULT_SHARD_COUNT);
    let key = |gateway: &str| format!("sideslip/v1/shards/{shard}/samples/{gateway}");
    let fleet_batches = |from: usize| {
        three_batches(&samples, from, 10).map(|batch| {
            let entry = VehicleSamples {
                vehicle_id: "car-1".to_owned(),
                samples: batch,
            };
            codec::encode_with(&FleetSampleBatch::new(vec![entry]), Codec::Postcard).expect("encode")
        })
    };
    let mut estimates = dash.subscribe("sideslip/v1/shards/*/estimates").await;

    let forged = sequenced_with_a_gap(&gw_a, 9, &key("gw-a"), &key("gw-b"), fleet_batches(0)).await;
    let status = dash
        .status_until("the forged batch lost or taken", |s| {
            s.batches_lost() >= 1 || s.samples_in >= 30
        })
        .await;
    assert_eq!(status.samples_in, 20, "batches 0 and 2 only");
    assert_eq!(status.batches_lost(), 1, "the batch resent on gw-b's key is lost");
    drop(forged);

    let _cache = sequenced_with_a_gap(&gw_a, 10, &key("gw-a"), &key("gw-a"), fleet_batches(30)).await;
    let mut got = Vec::new();
    while got.len() < 50 {
        let batch: sideslip_proto::FleetEstimateBatch =
            estimates.next("fleet estimates of car-1").await.decode();
        for entry in batch.vehicles {
            assert_eq!(entry.vehicle_id, "car-1");
            got.extend(entry.estimates);
        }
    }
    // What went in: batches 0 and 2 of the first round, then 3, 4, 5.
    let fed: Vec<_> = [&samples[0..10], &samples[20..60]].concat();
    assert_bit_identical(
        &got,
        &reference(&fed, sideslip_estimator::TrackerConfig::default()),
        "car-1",
    );
    let status = dash.status().await;
    assert_eq!(
        status.batches_lost(),
        1,
        "the gap of the second round was recovered"
    );
    assert_eq!(status.samples_in, 50);
    assert_eq!(status.rejected_total(), 0, "{:?}", status.counters);
    server.shutdown().await.expect("shutdown");
}
