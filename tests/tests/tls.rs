//! Transport security end to end, over loopback: the in-process service and
//! the Rust client over TLS (a sample in, an estimate out), mutual TLS (a
//! client without a certificate is refused, one signed by the CA gets in)
//! and user/password authentication (a wrong password is refused, the right
//! one gets in), and access control by role with the identities taken from
//! the client certificates' common names (a gateway puts only its own
//! vehicles' samples, also inside a shard it shares with another gateway;
//! a backend cannot set a config). The certificates are
//! made at test time (`sideslip_proto::security::throwaway`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use sideslip_client::{Client, ClientConfig, Error};
use sideslip_proto::security::throwaway::{Authority, Pki, Usage};
use sideslip_proto::security::{AuthConfig, Credentials, TlsConfig};
use sideslip_proto::{Sample, VehicleId};
use sideslip_service::serve::{ServeConfig, Server};

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free loopback port");
    listener.local_addr().expect("its address").port()
}

/// A fresh directory for one test's files, removed on drop.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let dir = std::env::temp_dir().join(format!("sideslip-tls-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create the test directory");
        Dir(dir)
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The service on `endpoint` with `tls` and `auth`, its database in `dir`.
async fn serve(dir: &Path, endpoint: &str, tls: TlsConfig, auth: AuthConfig) -> Server {
    let config = ServeConfig {
        listen: vec![endpoint.to_owned()],
        db: dir.join("state.redb"),
        workers: 1,
        instance: Some("tls-test".into()),
        tls,
        auth,
        ..ServeConfig::default()
    };
    Server::start(config).await.expect("the service starts")
}

/// The service's TLS: its certificate and key, and the CA of its clients.
fn service_tls(pki: &Pki, mtls: bool) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(pki.ca.clone()),
        certificate: Some(pki.server.certificate.clone()),
        private_key: Some(pki.server.private_key.clone()),
        mtls,
        ..TlsConfig::default()
    }
}

fn client_config(endpoint: &str, tls: TlsConfig, credentials: Option<Credentials>) -> ClientConfig {
    ClientConfig {
        endpoints: vec![endpoint.to_owned()],
        tls,
        credentials,
        ..ClientConfig::default()
    }
}

/// `n` samples 10 ms apart of a car driving straight at 20 m/s.
fn straight_ahead(n: i64) -> Vec<Sample> {
    (0..n)
        .map(|k| Sample {
            t_us: k * 10_000,
            steer: 0.02,
            ax: 0.1,
            yaw_rate: Some(0.01),
            ay: Some(0.3),
            speed: Some(20.0),
        })
        .collect()
}

/// Publishes a few samples of one car and waits for an estimate of it.
async fn an_estimate_comes_back(client: &Client) {
    let car = VehicleId::new("tls-car").expect("a valid id");
    let estimates = client.subscribe_estimates(Some(&car)).await.expect("subscribed");
    // Let the subscription reach the router before publishing.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let samples = straight_ahead(5);
    client.publish(&car, &samples).await.expect("published");
    let (id, batch) = tokio::time::timeout(Duration::from_secs(20), estimates.recv())
        .await
        .expect("an estimate within 20 s")
        .expect("the subscription is open")
        .expect("a decodable estimate batch");
    assert_eq!(id, car);
    assert!(!batch.estimates.is_empty() && batch.estimates.iter().all(|e| e.beta.is_finite()));
}

/// Connecting fails: the service refuses the session.
async fn refused(config: ClientConfig, what: &str) {
    match Client::connect(config).await {
        Err(Error::Connect { .. }) => {}
        Err(other) => panic!("{what}: expected a refused connection, got {other}"),
        Ok(_) => panic!("{what}: the service let the client in"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_over_tls_answers_a_client_over_tls() {
    let dir = Dir::new("plain");
    let pki = Pki::generate(&dir.0).expect("the test certificates");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let server = serve(&dir.0, &endpoint, service_tls(&pki, false), AuthConfig::default()).await;
    let tls = TlsConfig {
        root_ca_certificate: Some(pki.ca.clone()),
        ..TlsConfig::default()
    };
    let client = Client::connect(client_config(&endpoint, tls, None))
        .await
        .expect("the client connects over TLS");
    an_estimate_comes_back(&client).await;
    client.close().await.expect("closed");
    server.shutdown().await.expect("the service stops");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_refuses_a_client_without_a_certificate_and_admits_one_signed_by_the_ca() {
    let dir = Dir::new("mtls");
    let pki = Pki::generate(&dir.0).expect("the test certificates");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let server = serve(&dir.0, &endpoint, service_tls(&pki, true), AuthConfig::default()).await;
    let ca_only = TlsConfig {
        root_ca_certificate: Some(pki.ca.clone()),
        ..TlsConfig::default()
    };
    refused(
        client_config(&endpoint, ca_only.clone(), None),
        "no client certificate",
    )
    .await;
    // A certificate of another CA is refused by the service. The client
    // trusts both CAs (a bundle), so that its own check lets it through.
    let stranger = Authority::new("stranger CA").expect("a CA");
    let foreign = stranger
        .issue(&dir.0, "foreign", Usage::Client)
        .expect("a certificate");
    let stranger_ca = stranger.write(&dir.0.join("stranger.pem")).expect("the CA file");
    let bundle = dir.0.join("bundle.pem");
    let both = [&pki.ca, &stranger_ca].map(|p| std::fs::read_to_string(p).expect("a CA file"));
    std::fs::write(&bundle, both.concat()).expect("write the bundle");
    let foreign_tls = TlsConfig {
        root_ca_certificate: Some(bundle),
        certificate: Some(foreign.certificate),
        private_key: Some(foreign.private_key),
        ..TlsConfig::default()
    };
    refused(
        client_config(&endpoint, foreign_tls, None),
        "a certificate of another CA",
    )
    .await;
    let with_certificate = TlsConfig {
        certificate: Some(pki.client.certificate.clone()),
        private_key: Some(pki.client.private_key.clone()),
        ..ca_only
    };
    let client = Client::connect(client_config(&endpoint, with_certificate, None))
        .await
        .expect("a client with a certificate signed by the CA connects");
    an_estimate_comes_back(&client).await;
    client.close().await.expect("closed");
    server.shutdown().await.expect("the service stops");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_password_is_refused_and_the_right_one_admitted() {
    let dir = Dir::new("usrpwd");
    let users = dir.0.join("users");
    std::fs::write(&users, "fleet:right-password\nbackend:other\n").expect("write the users file");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let auth = AuthConfig {
        users_file: Some(users),
        ..AuthConfig::default()
    };
    let server = serve(&dir.0, &endpoint, TlsConfig::default(), auth).await;
    let credentials =
        |user: &str, password: &str| Some(Credentials::new(user, password).expect("credentials"));
    refused(
        client_config(&endpoint, TlsConfig::default(), None),
        "no credentials",
    )
    .await;
    refused(
        client_config(&endpoint, TlsConfig::default(), credentials("fleet", "wrong")),
        "a wrong password",
    )
    .await;
    refused(
        client_config(
            &endpoint,
            TlsConfig::default(),
            credentials("nobody", "right-password"),
        ),
        "an unknown user",
    )
    .await;
    let client = Client::connect(client_config(
        &endpoint,
        TlsConfig::default(),
        credentials("fleet", "right-password"),
    ))
    .await
    .expect("the right password gets in");
    an_estimate_comes_back(&client).await;
    client.close().await.expect("closed");
    server.shutdown().await.expect("the service stops");
}

/// Access control by role on mutual-TLS identities (the certificates'
/// common names, `sideslip acl --identity cert-common-name`): the gateway
/// `gw-a` owns `car-1` and not `car-2`; its samples for `car-2` never reach
/// the service while those for `car-1` are estimated, and the backend
/// `backend-1` receives the estimates but its config set is denied.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_identities_get_only_their_roles() {
    use sideslip_service::acl::{access_control, to_json5, Fleet, Roles, SubjectKind};

    let dir = Dir::new("acl");
    let authority = Authority::new("fleet CA").expect("a CA");
    let ca = authority.write(&dir.0.join("fleet-ca.pem")).expect("the CA file");
    let server = authority
        .issue(&dir.0, "service", Usage::Server)
        .expect("a certificate");
    let gateway = authority
        .issue(&dir.0, "gw-a", Usage::Client)
        .expect("a certificate");
    let backend = authority
        .issue(&dir.0, "backend-1", Usage::Client)
        .expect("a certificate");
    let fleet = Fleet::from_csv("vehicle_id,gateway\ncar-1,gw-a\ncar-2,gw-b\n").expect("the fleet");
    let roles = Roles {
        subject: SubjectKind::CertCommonName,
        backends: vec!["backend-1".to_owned()],
        ..Roles::default()
    };
    let rules = access_control(
        &sideslip_proto::Keys::default(),
        &fleet,
        &roles,
        sideslip_proto::DEFAULT_SHARD_COUNT,
    )
    .expect("the rules");
    let acl = dir.0.join("acl.json5");
    std::fs::write(&acl, to_json5("test rules", &rules)).expect("write the rules");

    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let config = ServeConfig {
        listen: vec![endpoint.clone()],
        db: dir.0.join("state.redb"),
        workers: 1,
        instance: Some("acl-test".into()),
        tls: TlsConfig {
            root_ca_certificate: Some(ca.clone()),
            certificate: Some(server.certificate),
            private_key: Some(server.private_key),
            mtls: true,
            ..TlsConfig::default()
        },
        access_control: Some(acl),
        ..ServeConfig::default()
    };
    let service = Server::start(config).await.expect("the service starts");
    let identity = |issued: &sideslip_proto::security::throwaway::Issued| TlsConfig {
        root_ca_certificate: Some(ca.clone()),
        certificate: Some(issued.certificate.clone()),
        private_key: Some(issued.private_key.clone()),
        ..TlsConfig::default()
    };
    let gateway = Client::connect(client_config(&endpoint, identity(&gateway), None))
        .await
        .expect("the gateway connects");
    let backend = Client::connect(client_config(&endpoint, identity(&backend), None))
        .await
        .expect("the backend connects");
    let estimates = backend.subscribe_estimates(None).await.expect("subscribed");
    tokio::time::sleep(Duration::from_millis(300)).await;

    let samples = straight_ahead(20);
    let foreign = VehicleId::new("car-2").expect("a valid id");
    let own = VehicleId::new("car-1").expect("a valid id");
    gateway
        .publish(&foreign, &samples)
        .await
        .expect("a denied put is dropped, not an error");
    gateway.publish(&own, &samples).await.expect("published");
    let mut estimated = 0;
    while estimated < samples.len() {
        let (id, batch) = tokio::time::timeout(Duration::from_secs(20), estimates.recv())
            .await
            .expect("the own vehicle's estimates within 20 s")
            .expect("the subscription is open")
            .expect("a decodable estimate batch");
        assert_eq!(id, own, "only the gateway's own vehicle is estimated");
        estimated += batch.estimates.len();
    }
    assert_eq!(estimated, samples.len());
    assert_eq!(
        service.status().samples_in,
        samples.len() as u64,
        "the foreign vehicle's samples never reached the service"
    );

    let change = sideslip_proto::VehicleConfig::default();
    match backend.set_config(&own, &change).await {
        Ok(config) => panic!("a backend's config set was answered: {config:?}"),
        Err(Error::InvalidInput(e)) => panic!("the change itself was refused, not the backend: {e}"),
        Err(_) => {} // no reply: the router dropped the query
    }
    gateway.close().await.expect("closed");
    backend.close().await.expect("closed");
    service.shutdown().await.expect("the service stops");
}

/// Fleet estimates from `estimates` into `estimated` (per vehicle) until
/// each vehicle of `want` has at least its number.
async fn receive_until(
    estimates: &sideslip_client::FleetSubscriber,
    estimated: &mut std::collections::BTreeMap<VehicleId, usize>,
    want: &[(VehicleId, usize)],
) {
    while want
        .iter()
        .any(|(car, n)| estimated.get(car).copied().unwrap_or(0) < *n)
    {
        let (car, batch) = tokio::time::timeout(Duration::from_secs(20), estimates.recv())
            .await
            .expect("estimates within 20 s")
            .expect("the subscription is open")
            .expect("a decodable fleet estimate batch");
        *estimated.entry(car).or_default() += batch.len();
    }
}

/// Access control on the shard keys (`docs/DEPLOY.md`, "Access control by
/// role"), mutual-TLS identities, 16 shards, the service given the fleet
/// file: `gw-a` owns `car-1` (shard 15) and `car-19` (shard 2), `gw-b` owns
/// `car-2` (shard 2) and `car-3` (shard 5). `gw-a`'s fleet publisher puts on
/// its own keys `…/shards/{s}/samples/gw-a`: `car-1`'s and `car-19`'s samples
/// are estimated and reach the backend's fleet subscriber; its entry for
/// `car-2`, in the same batch on shard 2 which both gateways share, reaches
/// the service and is rejected as `not_owned`, never estimated; its batch
/// for `car-3`, on shard 5 where none of its vehicles is, and its batch on
/// the plain key `…/shards/2/samples` are denied at the router and never
/// counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_a_gateway_puts_only_its_own_vehicles_even_in_a_shared_shard() {
    use sideslip_client::{
        FleetOptions, FleetPublisher, FleetSubscriber, FleetSubscriberOptions, GatewayId, RejectReason,
    };
    use sideslip_service::acl::{access_control, to_json5, Fleet, Roles, SubjectKind};

    const SHARDS: u32 = 16;
    const FLEET: &str = "vehicle_id,gateway\ncar-1,gw-a\ncar-19,gw-a\ncar-2,gw-b\ncar-3,gw-b\n";
    let id = |s: &str| VehicleId::new(s).expect("a valid id");
    let [car_1, car_19, car_2, car_3] = ["car-1", "car-19", "car-2", "car-3"].map(id);
    for (car, shard) in [(&car_1, 15), (&car_19, 2), (&car_2, 2), (&car_3, 5)] {
        assert_eq!(sideslip_client::shard_of(car.as_str(), SHARDS), shard, "{car}");
    }
    let dir = Dir::new("acl-shards");
    let authority = Authority::new("fleet CA").expect("a CA");
    let ca = authority.write(&dir.0.join("fleet-ca.pem")).expect("the CA file");
    let issue = |name: &str, usage| authority.issue(&dir.0, name, usage).expect("a certificate");
    let server = issue("service", Usage::Server);
    let fleet = Fleet::from_csv(FLEET).expect("the fleet");
    let fleet_file = dir.0.join("fleet.csv");
    std::fs::write(&fleet_file, FLEET).expect("write the fleet file");
    let roles = Roles {
        subject: SubjectKind::CertCommonName,
        backends: vec!["backend-1".to_owned()],
        ..Roles::default()
    };
    let rules = access_control(&sideslip_proto::Keys::default(), &fleet, &roles, SHARDS).expect("the rules");
    let acl = dir.0.join("acl.json5");
    std::fs::write(&acl, to_json5("test rules", &rules)).expect("write the rules");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let config = ServeConfig {
        listen: vec![endpoint.clone()],
        db: dir.0.join("state.redb"),
        workers: 1,
        instance: Some("acl-shards".into()),
        shard_count: SHARDS,
        tls: TlsConfig {
            root_ca_certificate: Some(ca.clone()),
            certificate: Some(server.certificate),
            private_key: Some(server.private_key),
            mtls: true,
            ..TlsConfig::default()
        },
        access_control: Some(acl),
        fleet: Some(fleet_file),
        ..ServeConfig::default()
    };
    let service = Server::start(config).await.expect("the service starts");
    let connect = |name: &str| {
        let issued = issue(name, Usage::Client);
        let tls = TlsConfig {
            root_ca_certificate: Some(ca.clone()),
            certificate: Some(issued.certificate),
            private_key: Some(issued.private_key),
            ..TlsConfig::default()
        };
        Client::connect(client_config(&endpoint, tls, None))
    };
    let gateway = connect("gw-a").await.expect("the gateway connects");
    let backend = connect("backend-1").await.expect("the backend connects");
    let shard_maps = gateway
        .shard_maps()
        .await
        .expect("a gateway may read the shard maps");
    assert_eq!(shard_maps.len(), 1);
    assert_eq!(shard_maps[0].count, SHARDS);
    let options = FleetSubscriberOptions {
        shard_count: Some(SHARDS),
        ..FleetSubscriberOptions::default()
    };
    let estimates = FleetSubscriber::new(&backend, options).await.expect("subscribed");
    let options = FleetOptions {
        shard_count: SHARDS,
        gateway: Some(GatewayId::new("gw-a").expect("a gateway id")),
        ..FleetOptions::default()
    };
    let publisher = FleetPublisher::new(&gateway, options.clone())
        .await
        .expect("the fleet publisher");
    let plain = FleetOptions {
        gateway: None,
        ..options
    };
    let plain = FleetPublisher::new(&gateway, plain)
        .await
        .expect("a plain fleet publisher");
    let samples = straight_ahead(40);
    let mut estimated: std::collections::BTreeMap<VehicleId, usize> = Default::default();
    // The route from the gateway to the backend is up once an estimate of
    // car-1 came back (polled: nothing is assumed about propagation).
    let mut put = 0;
    while !estimated.contains_key(&car_1) {
        publisher.add(&car_1, &samples[put..put + 1]).await.expect("add");
        publisher.flush().await.expect("flush");
        put += 1;
        assert!(put < 20, "no estimate of the gateway's own vehicle came back");
        let want = [(car_1.clone(), 1)];
        let _ = tokio::time::timeout(
            Duration::from_millis(300),
            receive_until(&estimates, &mut estimated, &want),
        )
        .await;
    }
    // The denied batches go first on the link; once the own vehicles'
    // estimates are back, they would have been counted had they passed.
    publisher
        .add(&car_3, &samples)
        .await
        .expect("a denied put is dropped, not an error");
    publisher.flush().await.expect("flush");
    plain.add(&car_19, &samples).await.expect("add");
    plain
        .flush()
        .await
        .expect("a denied put is dropped, not an error");
    publisher.add(&car_1, &samples[put..]).await.expect("add");
    publisher.add(&car_2, &samples).await.expect("add");
    publisher.add(&car_19, &samples).await.expect("add");
    publisher.flush().await.expect("flush");
    let want = [&car_1, &car_19].map(|car| (car.clone(), samples.len()));
    receive_until(&estimates, &mut estimated, &want).await;
    let status = service.status();
    assert_eq!(
        status.samples_in,
        3 * samples.len() as u64,
        "car-1's, car-19's and car-2's samples on gw-a's keys reached the service; \
         car-3's and the plain key's did not"
    );
    assert_eq!(
        status.counters.get(&RejectReason::NotOwned),
        Some(&(samples.len() as u64)),
        "car-2's entry in gw-a's batch of shard 2 is not owned"
    );
    assert_eq!(
        status.rejected_total(),
        samples.len() as u64,
        "{:?}",
        status.counters
    );
    assert_eq!(estimated.get(&car_2), None, "car-2 was never estimated");
    assert_eq!(estimated.get(&car_3), None, "car-3 was never estimated");
    for car in [&car_2, &car_3] {
        assert!(
            backend.state(car).await.is_err(),
            "{car} is unknown to the service"
        );
    }
    let stats = publisher.close().await.expect("the publisher closes");
    assert_eq!(stats.samples_put, 4 * samples.len() as u64);
    plain.close().await.expect("the plain publisher closes");
    gateway.close().await.expect("closed");
    backend.close().await.expect("closed");
    service.shutdown().await.expect("the service stops");
}
