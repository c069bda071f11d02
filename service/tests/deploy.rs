//! Every configuration file under `deploy/` is read by the program that
//! reads it in production: the service's TOML by the service's loader, the
//! router's JSON5 by Zenoh's. A new config file must be added here.

use std::path::{Path, PathBuf};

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

#[test]
fn every_config_file_under_deploy_is_covered() {
    let covered = ["sideslip.toml", "zenohd.json5"];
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
