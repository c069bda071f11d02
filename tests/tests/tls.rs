//! Transport security end to end, over loopback: the in-process service and
//! the Rust client over TLS (a sample in, an estimate out), mutual TLS (a
//! client without a certificate is refused, one signed by the CA gets in)
//! and user/password authentication (a wrong password is refused, the right
//! one gets in), and access control by role with the identities taken from
//! the client certificates' common names (a gateway puts only its own
//! vehicles' samples, a backend cannot set a config). The certificates are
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
    let rules = access_control(&sideslip_proto::Keys::default(), &fleet, &roles).expect("the rules");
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
