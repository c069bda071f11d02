//! Golden vectors: the committed bytes in `proto/vectors/` must be exactly
//! what the reference values of `sideslip_proto::golden` encode to, and must
//! decode back to them. Regenerate with
//! `SIDESLIP_BLESS=1 cargo test -p sideslip-proto --test golden`.

use std::fmt::Debug;
use std::fs;
use std::path::{Path, PathBuf};

use sideslip_proto::codec::{self, Codec};
use sideslip_proto::{golden, Message};

fn vectors_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("vectors")
}

fn blessing() -> bool {
    std::env::var_os("SIDESLIP_BLESS").is_some_and(|v| v == "1")
}

fn json_text<T: Message>(value: &T) -> String {
    let mut s = serde_json::to_string_pretty(value).expect("reference value encodes as JSON");
    s.push('\n');
    s
}

fn check<T: Message + PartialEq + Debug>(value: T) {
    check_named(value, T::TYPE_NAME);
}

/// [`check`] of the vector files `<name>.bin` and `<name>.json`.
fn check_named<T: Message + PartialEq + Debug>(value: T, name: &str) {
    let type_name = T::TYPE_NAME;
    let dir = vectors_dir();
    let bin_path = dir.join(format!("{name}.bin"));
    let json_path = dir.join(format!("{name}.json"));
    let (bin, encoding) = codec::encode(&value).expect("reference value encodes");
    assert_eq!(
        encoding,
        format!("application/x-postcard;sideslip.v1.{type_name}")
    );
    if blessing() {
        fs::create_dir_all(&dir).expect("create vectors dir");
        fs::write(&bin_path, &bin).expect("write .bin");
        fs::write(&json_path, json_text(&value)).expect("write .json");
    }
    let hint = "run `SIDESLIP_BLESS=1 cargo test -p sideslip-proto --test golden` to create it";
    let bin_file = fs::read(&bin_path).unwrap_or_else(|e| panic!("{}: {e}; {hint}", bin_path.display()));
    let json_file = fs::read(&json_path).unwrap_or_else(|e| panic!("{}: {e}; {hint}", json_path.display()));

    // Encoding the reference value gives exactly the committed bytes …
    assert_eq!(
        bin, bin_file,
        "{name}.bin differs from the encoding of golden::{name}"
    );
    // … and the committed JSON (as parsed JSON).
    let ours: serde_json::Value =
        serde_json::from_slice(&Codec::Json.encode(&value).expect("json")).expect("parse ours");
    let theirs: serde_json::Value = serde_json::from_slice(&json_file).expect("vector JSON parses");
    assert_eq!(
        ours, theirs,
        "{name}.json differs from the JSON of golden::{name}"
    );

    // Decoding the files gives the reference value.
    let from_bin: T = codec::decode(&bin_file, &encoding).expect("decode .bin");
    assert_eq!(from_bin, value);
    let from_bare: T =
        codec::decode(&bin_file, "application/x-postcard").expect("decode .bin, bare encoding");
    assert_eq!(from_bare, value);
    let from_json: T = codec::decode(&json_file, "application/json").expect("decode .json");
    assert_eq!(from_json, value);
}

#[test]
fn sample_batch() {
    check(golden::sample_batch());
}

#[test]
fn estimate_batch() {
    check(golden::estimate_batch());
}

#[test]
fn event() {
    check(golden::event());
}

#[test]
fn vehicle_state() {
    check(golden::vehicle_state());
}

#[test]
fn vehicle_config() {
    check(golden::vehicle_config());
}

/// The second `VehicleConfig` vector: both blocks of the model extension.
#[test]
fn vehicle_config_model() {
    check_named(golden::vehicle_config_model(), golden::EXTRA_VECTORS[0]);
}

/// The third `VehicleConfig` vector: only `augment`, set to `ay-bias`
/// (discriminant 2, appended to the enum); the earlier discriminants keep
/// their bytes.
#[test]
fn vehicle_config_ay_bias() {
    check_named(golden::vehicle_config_ay_bias(), golden::EXTRA_VECTORS[1]);
    let (bytes, _) = codec::encode(&golden::vehicle_config_ay_bias()).expect("encodes");
    let (base, _) = codec::encode(&sideslip_proto::VehicleConfig::default()).expect("encodes");
    assert_eq!(&bytes[base.len()..], &[0, 0, 0, 1, 2]);
    for (augment, discriminant) in sideslip_proto::Augmentation::ALL.into_iter().zip(0u8..) {
        let mut config = sideslip_proto::VehicleConfig::default();
        config.vehicle.augment = Some(augment);
        let (bytes, _) = codec::encode(&config).expect("encodes");
        assert_eq!(bytes.last(), Some(&discriminant), "{augment}");
    }
}

/// A config written by the build before `augment` existed (the model
/// extension's first block only) still decodes, and a config that sets
/// none of the extension has the bytes of the version-1 base.
#[test]
fn configs_of_earlier_builds_decode() {
    let mut first_block_only = golden::vehicle_config_model();
    first_block_only.vehicle.augment = None;
    let (bytes, encoding) = codec::encode(&first_block_only).expect("encodes");
    let (with_block, _) = codec::encode(&golden::vehicle_config_model()).expect("encodes");
    // The second block is one option byte and the discriminant, at the end.
    assert_eq!(with_block.len(), bytes.len() + 2);
    assert_eq!(&with_block[..bytes.len()], &bytes[..]);
    let decoded: sideslip_proto::VehicleConfig = codec::decode(&bytes, &encoding).expect("decodes");
    assert_eq!(decoded, first_block_only);
    // Only `augment` set: the first block is written empty, then the second.
    let mut only_augment = sideslip_proto::VehicleConfig::default();
    only_augment.vehicle.augment = Some(sideslip_proto::Augmentation::None);
    let (bytes, encoding) = codec::encode(&only_augment).expect("encodes");
    let (base, _) = codec::encode(&sideslip_proto::VehicleConfig::default()).expect("encodes");
    assert_eq!(&bytes[base.len()..], &[0, 0, 0, 1, 0]);
    assert_eq!(
        codec::decode::<sideslip_proto::VehicleConfig>(&bytes, &encoding).unwrap(),
        only_augment
    );
    // A second block cut short is an error, not a silently different model.
    assert!(codec::decode::<sideslip_proto::VehicleConfig>(&bytes[..bytes.len() - 1], &encoding).is_err());
}

#[test]
fn service_status() {
    check(golden::service_status());
}

#[test]
fn error_reply() {
    check(golden::error_reply());
}

#[test]
fn fleet_sample_batch() {
    check(golden::fleet_sample_batch());
}

#[test]
fn fleet_estimate_batch() {
    check(golden::fleet_estimate_batch());
}

#[test]
fn shard_map() {
    check(golden::shard_map());
}

#[test]
fn every_message_type_has_vectors() {
    for name in sideslip_proto::MESSAGE_TYPES
        .into_iter()
        .chain(golden::EXTRA_VECTORS)
    {
        for ext in ["bin", "json"] {
            let p = vectors_dir().join(format!("{name}.{ext}"));
            assert!(p.is_file(), "missing golden vector {}", p.display());
        }
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes
        .chunks(16)
        .map(|row| {
            row.iter()
                .map(|b| format!("{b:02x}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every message type has a hex dump in docs/PROTOCOL.md (after the
/// marker `<!-- golden-hex: <Type> -->`), and it is its golden vector.
#[test]
fn protocol_doc_hex_dumps_match_the_vectors() {
    let doc_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/PROTOCOL.md");
    let doc = fs::read_to_string(&doc_path).expect("docs/PROTOCOL.md exists");
    for name in sideslip_proto::MESSAGE_TYPES
        .into_iter()
        .chain(golden::EXTRA_VECTORS)
    {
        let marker = format!("<!-- golden-hex: {name} -->");
        let start = doc
            .find(&marker)
            .unwrap_or_else(|| panic!("docs/PROTOCOL.md has no hex dump of {name} (marker `{marker}`)"))
            + marker.len();
        let block = &doc[start..];
        let open = block
            .find("```text\n")
            .unwrap_or_else(|| panic!("a ```text block follows the {name} marker"))
            + "```text\n".len();
        let close = block[open..].find("```").expect("block closes") + open;
        let in_doc = block[open..close].trim();
        let bin = fs::read(vectors_dir().join(format!("{name}.bin"))).expect("the golden vector exists");
        assert_eq!(
            in_doc,
            hex(&bin),
            "update the hex dump of {name} in docs/PROTOCOL.md"
        );
    }
}
