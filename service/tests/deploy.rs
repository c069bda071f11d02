//! Every configuration file under `deploy/` is read by the program that
//! reads it in production: the service's TOML by the service's loader, the
//! router's JSON5 by Zenoh's, the example access-control rules by the
//! service's loader (and they are what `sideslip acl` writes for the example
//! fleet). A new config file must be added here.

use std::path::{Path, PathBuf};

use sideslip_proto::Keys;
use sideslip_service::acl::{access_control, Fleet, Roles, SubjectKind};
use sideslip_service::serve::ServeConfig;

/// The repository's `deploy/` directory.
fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

#[test]
fn the_service_config_loads_and_validates() {
    let config = ServeConfig::from_file(&deploy().join("sideslip.toml")).expect("deploy/sideslip.toml loads");
    config.validate().expect("deploy/sideslip.toml is valid");
}

#[test]
fn the_router_config_loads_in_zenoh() {
    zenoh::Config::from_file(deploy().join("zenohd.json5")).expect("deploy/zenohd.json5 is a Zenoh config");
}

/// `deploy/acl.json5` loads into a Zenoh config and is what
/// `sideslip acl --fleet deploy/fleet.csv --service sideslip-service
/// --backend dashboard --operator ops` writes (its comment says so).
#[test]
fn the_example_access_control_loads_and_is_generated_from_the_example_fleet() {
    let path = deploy().join("acl.json5");
    let mut config = zenoh::Config::default();
    sideslip_service::acl::load(&mut config, &path).expect("deploy/acl.json5 loads");
    let text = std::fs::read_to_string(&path).expect("deploy/acl.json5 is readable");
    assert!(text.contains("--service sideslip-service --backend dashboard --operator ops"));
    let body: String = text
        .lines()
        .filter(|l| !l.starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
    let shipped: serde_json::Value = serde_json::from_str(&body).expect("the body is JSON");
    let fleet = std::fs::read_to_string(deploy().join("fleet.csv")).expect("deploy/fleet.csv is readable");
    let fleet = Fleet::from_csv(&fleet).expect("deploy/fleet.csv parses");
    let roles = Roles {
        subject: SubjectKind::Username,
        services: vec!["sideslip-service".into()],
        backends: vec!["dashboard".into()],
        operators: vec!["ops".into()],
    };
    let generated = access_control(
        &Keys::default(),
        &fleet,
        &roles,
        sideslip_proto::DEFAULT_SHARD_COUNT,
    )
    .expect("the rules");
    assert_eq!(
        shipped, generated,
        "regenerate deploy/acl.json5 with the command above"
    );
}

#[test]
fn every_config_file_under_deploy_is_covered() {
    let covered = ["sideslip.toml", "zenohd.json5", "acl.json5"];
    let mut pending = vec![deploy()];
    while let Some(dir) = pending.pop() {
        for entry in std::fs::read_dir(&dir).expect("deploy/ is readable") {
            let path = entry.expect("a directory entry").path();
            if path.is_dir() {
                pending.push(path);
                continue;
            }
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if [".toml", ".json5", ".json"].iter().any(|ext| name.ends_with(ext)) {
                assert!(covered.contains(&name), "{} is parsed by no test", path.display());
            }
        }
    }
}
