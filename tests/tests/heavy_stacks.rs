//! Each library crate of ours pulls in at most one of the heavy stacks
//! (Zenoh, faer, Parquet, plotters) with its default features, as
//! `cargo tree -p CRATE -e normal` shows; only the `sideslip` binary joins
//! them. A dependency that crosses this line fails here, with the crate
//! that brought it in.

use std::process::Command;

/// The heavy stacks, by the package that marks each.
const STACKS: [&str; 4] = ["zenoh", "faer", "parquet", "plotters"];

/// The normal dependencies of `package` (default features), one name each.
fn dependencies(package: &str) -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree", "--locked", "-e", "normal", "--prefix", "none", "--format", "{p}", "-p", package,
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|line| line.split_whitespace().next().map(str::to_owned))
        .collect()
}

#[test]
fn each_library_crate_pulls_in_at_most_one_heavy_stack() {
    let expected: [(&str, &[&str]); 9] = [
        ("sideslip-proto", &[]),
        ("sideslip-estimator", &["faer"]),
        ("sideslip-sim", &[]),
        ("sideslip-convert", &[]),
        ("sideslip-service", &["zenoh"]),
        ("sideslip-batch", &["faer"]),
        ("sideslip-experiments", &["faer"]),
        ("sideslip-plot", &["plotters"]),
        ("sideslip-client", &["zenoh"]),
    ];
    for (package, stacks) in expected {
        let names = dependencies(package);
        assert_eq!(names.first().map(String::as_str), Some(package), "{names:?}");
        let found: Vec<&str> = STACKS
            .into_iter()
            .filter(|stack| names.iter().any(|n| n == stack))
            .collect();
        assert_eq!(found, stacks, "{package} pulls in {found:?}");
    }
}

#[test]
fn the_binary_s_default_build_has_neither_parquet_nor_plotters() {
    let names = dependencies("sideslip");
    for absent in ["parquet", "plotters"] {
        assert!(
            !names.iter().any(|n| n == absent),
            "sideslip's default build has {absent}"
        );
    }
    for present in ["zenoh", "faer"] {
        assert!(
            names.iter().any(|n| n == present),
            "sideslip's default build lacks {present}"
        );
    }
}
