//! Codec properties: round-trips of every message in both codecs, every
//! `DecodeError` variant from the input that should produce it, and no
//! panic on arbitrary bytes.

use std::fmt::Debug;

use proptest::prelude::*;
use sideslip_proto::codec::{self, Codec, DecodeError, Encoding, Limits};
use sideslip_proto::{
    golden, ErrorCode, Estimate, EstimateBatch, Event, FilterKind, KernelWidth, Memory, Message,
    RejectReason, Sample, SampleBatch, ServiceStatus, TyreModel, VehicleConfig, VehicleState,
};

fn roundtrip<T: Message + PartialEq + Debug>(value: T) {
    for c in [Codec::Postcard, Codec::Json] {
        let (bytes, enc) = codec::encode_with(&value, c).expect("encodes");
        let back: T = codec::decode(&bytes, &enc).unwrap_or_else(|e| panic!("{c}: {e}"));
        assert_eq!(back, value, "{c} round-trip of {}", T::TYPE_NAME);
    }
}

#[test]
fn every_message_round_trips_in_both_codecs() {
    roundtrip(golden::sample_batch());
    roundtrip(golden::estimate_batch());
    roundtrip(golden::event());
    roundtrip(golden::vehicle_state());
    roundtrip(golden::vehicle_config());
    roundtrip(golden::service_status());
    roundtrip(golden::error_reply());
    roundtrip(VehicleConfig::default());
    roundtrip(SampleBatch::new(vec![]));
}

/// The model extension (tyre law, friction, roll gradient): ordinary
/// `vehicle` fields in JSON, a trailing block in postcard that is absent
/// when unused, so a config without it has the version-1 bytes.
#[test]
fn the_model_extension_is_compatible() {
    let base = golden::vehicle_config();
    let (base_bytes, enc) = codec::encode(&base).unwrap();
    let json = codec::encode_with(&base, Codec::Json).unwrap().0;
    assert!(
        !String::from_utf8(json).unwrap().contains("tyre"),
        "unset: not written"
    );
    let mut extended = base;
    extended.vehicle.tyre = Some(TyreModel::Fiala);
    extended.vehicle.friction = Some(0.9);
    roundtrip(extended);
    extended.vehicle.roll_gradient = Some(0.008);
    roundtrip(extended);
    let (bytes, _) = codec::encode(&extended).unwrap();
    assert_eq!(
        &bytes[..base_bytes.len()],
        &base_bytes[..],
        "the base comes first, unchanged"
    );
    // tyre Some(1), friction Some(0.9), roll_gradient Some(0.008).
    let mut tail = vec![1, 1, 1];
    tail.extend(0.9f64.to_le_bytes());
    tail.push(1);
    tail.extend(0.008f64.to_le_bytes());
    assert_eq!(&bytes[base_bytes.len()..], &tail[..]);
    // An extension cut short is truncated, not silently dropped.
    let cut = &bytes[..bytes.len() - 3];
    assert!(matches!(
        codec::decode::<VehicleConfig>(cut, &enc),
        Err(DecodeError::Truncated { .. })
    ));
    // JSON: the fields of `vehicle`; an unknown tyre is named.
    let cfg: VehicleConfig = codec::decode(
        br#"{"version": 1, "vehicle": {"tyre": "fiala", "friction": 0.8}}"#,
        "application/json",
    )
    .unwrap();
    assert_eq!(
        (cfg.vehicle.tyre, cfg.vehicle.friction),
        (Some(TyreModel::Fiala), Some(0.8))
    );
    let err = codec::decode::<VehicleConfig>(
        br#"{"version": 1, "vehicle": {"tyre": "magic"}}"#,
        "application/json",
    )
    .unwrap_err();
    assert!(err.to_string().contains("magic"), "{err}");
    // Merge and the structure check cover the new fields.
    let mut change = VehicleConfig::default();
    change.vehicle.roll_gradient = Some(f64::NAN);
    assert_eq!(
        change.check_structure().unwrap_err().field,
        "vehicle.roll_gradient"
    );
    change.vehicle.roll_gradient = None;
    change.vehicle.tyre = Some(TyreModel::Linear);
    let merged = change.merged_onto(&extended);
    assert_eq!(merged.vehicle.tyre, Some(TyreModel::Linear));
    assert_eq!(merged.vehicle.friction, Some(0.9));
}

#[test]
fn every_event_kind_and_reason_round_trips() {
    use sideslip_proto::EventKind::*;
    let mut kinds = vec![
        GapReset,
        CovarianceReset,
        NonFiniteReset,
        VehicleEvicted,
        VehicleRestored,
        ConfigChanged,
        FilterCreated,
        ClockReset,
        BatchesLost,
    ];
    kinds.extend(RejectReason::ALL.map(|reason| SampleRejected { reason }));
    for kind in kinds {
        let mut e = golden::event();
        e.kind = kind;
        e.t_us = None;
        roundtrip(e);
    }
    for kind in FilterKind::ALL {
        let mut s = golden::vehicle_state();
        s.filter = kind;
        s.last = None;
        roundtrip(s);
    }
    for code in ErrorCode::ALL {
        let mut r = golden::error_reply();
        r.code = code;
        roundtrip(r);
    }
}

#[test]
fn enum_wire_names() {
    fn json<T: serde::Serialize>(v: &T) -> String {
        serde_json::to_string(v).unwrap()
    }
    assert_eq!(json(&RejectReason::NonFiniteInput), "\"non_finite_input\"");
    assert_eq!(json(&RejectReason::QueueFull), "\"queue_full\"");
    for r in RejectReason::ALL {
        assert_eq!(json(&r), format!("\"{r}\""));
        assert_eq!(r.as_str().parse::<RejectReason>().unwrap(), r);
    }
    for k in FilterKind::ALL {
        assert_eq!(json(&k), format!("\"{k}\""));
        assert_eq!(k.as_str().parse::<FilterKind>().unwrap(), k);
    }
    for c in ErrorCode::ALL {
        assert_eq!(json(&c), format!("\"{c}\""));
        assert_eq!(c.as_str().parse::<ErrorCode>().unwrap(), c);
    }
    assert_eq!(json(&FilterKind::default()), "\"imcc-aickf\"");
    assert_eq!(json(&FilterKind::MccCkf), "\"mcc-ckf\"");
    assert_eq!(
        json(&KernelWidth::Adaptive {
            scale: 1.5,
            min_sigma: 1.0
        }),
        r#"{"mode":"adaptive","scale":1.5,"min_sigma":1.0}"#
    );
    assert_eq!(
        json(&KernelWidth::Fixed { sigma: 3.0 }),
        r#"{"mode":"fixed","sigma":3.0}"#
    );
    assert_eq!(json(&Memory::Window), r#"{"mode":"window"}"#);
    assert_eq!(
        json(&Memory::SageHusa { fading: 0.97 }),
        r#"{"mode":"sage-husa","fading":0.97}"#
    );
    // postcard: plain enum discriminants.
    assert_eq!(postcard::to_allocvec(&Memory::Window).unwrap(), [0]);
    assert_eq!(
        postcard::to_allocvec(&KernelWidth::Fixed { sigma: 1.0 }).unwrap(),
        [0, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f]
    );
    let ev = golden::event();
    let v: serde_json::Value = serde_json::from_str(&json(&ev)).unwrap();
    assert_eq!(
        v["kind"],
        serde_json::json!({"sample_rejected": {"reason": "out_of_order"}})
    );
}

#[test]
fn json_absent_channels_are_null_or_missing() {
    let text = br#"{"version":1,"samples":[
        {"t_us":5,"steer":0.1,"ax":0.0,"yaw_rate":null},
        {"t_us":6,"steer":0.1,"ax":0.0,"yaw_rate":0.5,"ay":null,"speed":20.0}]}"#;
    let b: SampleBatch = codec::decode(text, "application/json").unwrap();
    assert_eq!(b.samples[0].yaw_rate, None);
    assert_eq!(b.samples[0].ay, None);
    assert_eq!(b.samples[0].speed, None);
    assert_eq!(b.samples[1].yaw_rate, Some(0.5));
    assert_eq!(b.samples[1].speed, Some(20.0));
    // A non-finite channel becomes null in JSON, i.e. absent.
    let mut batch = golden::sample_batch();
    batch.samples[0].ay = Some(f64::NAN);
    let (json, enc) = codec::encode_with(&batch, Codec::Json).unwrap();
    let back: SampleBatch = codec::decode(&json, &enc).unwrap();
    assert_eq!(back.samples[0].ay, None);
}

#[test]
fn partial_config_json_and_unknown_fields() {
    let cfg: VehicleConfig = codec::decode(
        br#"{"version":1,"filter":{"kind":"ckf","kernel_width":{"mode":"fixed","sigma":2.5},"memory":{"mode":"window"}}}"#,
        "application/json",
    )
    .unwrap();
    assert_eq!(cfg.filter.kind, Some(FilterKind::Ckf));
    assert_eq!(cfg.filter.kernel_width, Some(KernelWidth::Fixed { sigma: 2.5 }));
    assert_eq!(cfg.filter.memory, Some(Memory::Window));
    assert_eq!(cfg.vehicle, Default::default());
    let err = codec::decode::<VehicleConfig>(
        br#"{"version":1,"filter":{"proces_noise":[1,2,3]}}"#,
        "application/json",
    )
    .unwrap_err();
    assert!(matches!(err, DecodeError::Malformed { .. }));
    assert!(err.to_string().contains("proces_noise"), "{err}");
    let err =
        codec::decode::<VehicleConfig>(br#"{"version":1,"filter":{"kind":"kalman"}}"#, "application/json")
            .unwrap_err();
    assert!(err.to_string().contains("imcc-aickf-sqrt"), "{err}");
    let err = codec::decode::<VehicleConfig>(
        br#"{"version":1,"filter":{"kernel_width":{"mode":"fixed","sigma":1,"extra":2}}}"#,
        "application/json",
    )
    .unwrap_err();
    assert!(matches!(err, DecodeError::Malformed { .. }), "{err}");
}

#[test]
fn config_structure_check_and_merge() {
    let mut cfg = golden::vehicle_config();
    assert_eq!(cfg.check_structure(), Ok(()));
    cfg.vehicle.mass = Some(f64::INFINITY);
    assert_eq!(cfg.check_structure().unwrap_err().field, "vehicle.mass");
    let mut cfg = golden::vehicle_config();
    cfg.filter.memory = Some(Memory::SageHusa { fading: f64::NAN });
    assert_eq!(
        cfg.check_structure().unwrap_err().field,
        "filter.memory.sage-husa.fading"
    );
    let mut cfg = golden::vehicle_config();
    cfg.version = 2;
    assert_eq!(cfg.check_structure().unwrap_err().field, "version");

    let base = golden::vehicle_config();
    let mut change = VehicleConfig::default();
    change.vehicle.cornering_front = Some(80_000.0);
    change.vehicle.mass = Some(1600.0);
    let merged = change.merged_onto(&base);
    assert_eq!(merged.vehicle.mass, Some(1600.0));
    assert_eq!(merged.vehicle.cornering_front, Some(80_000.0));
    assert_eq!(merged.vehicle.cg_to_front, base.vehicle.cg_to_front);
    assert_eq!(merged.filter, base.filter);
    assert_eq!(VehicleConfig::default().merged_onto(&base), base);
    assert!(!base.vehicle.is_complete());
}

// --- every DecodeError variant ------------------------------------------

const PC: &str = "application/x-postcard;sideslip.v1.SampleBatch";

#[test]
fn malformed() {
    let (mut bytes, _) = codec::encode(&golden::sample_batch()).unwrap();
    // Layout: [version 01][len 03][t_us: -250 → zigzag 499 → 2 bytes]
    // [steer 8][ax 8][yaw_rate Option tag]…: corrupt that tag.
    let tag_at = 1 + 1 + 2 + 8 + 8;
    assert_eq!(bytes[tag_at], 1, "layout assumption");
    bytes[tag_at] = 2;
    let e = codec::decode::<SampleBatch>(&bytes, PC).unwrap_err();
    assert!(matches!(e, DecodeError::Malformed { .. }), "{e:?}");
    assert_eq!(e.reject_reason(), RejectReason::MalformedPayload);

    // Trailing bytes.
    let (mut bytes, _) = codec::encode(&golden::sample_batch()).unwrap();
    bytes.push(0);
    let e = codec::decode::<SampleBatch>(&bytes, PC).unwrap_err();
    assert!(
        matches!(&e, DecodeError::Malformed { detail, .. } if detail.contains("trailing")),
        "{e:?}"
    );

    // Bad UTF-8 in a string.
    let bytes = [1u8, 0, 2, 0xff, 0xfe];
    let e = codec::decode::<sideslip_proto::ErrorReply>(&bytes, "application/x-postcard").unwrap_err();
    assert!(matches!(e, DecodeError::Malformed { .. }), "{e:?}");

    // Bad enum discriminant (ErrorCode 200).
    let bytes = [1u8, 200, 1, 0];
    let e = codec::decode::<sideslip_proto::ErrorReply>(&bytes, "application/x-postcard").unwrap_err();
    assert!(matches!(e, DecodeError::Malformed { .. }), "{e:?}");

    // JSON: wrong type, not JSON, trailing garbage, missing field.
    for text in [
        &br#"{"version":1,"samples":"x"}"#[..],
        b"hello",
        br#"{"version":1,"samples":[]} x"#,
        br#"{"version":1}"#,
        br#"{"version":"1","samples":[]}"#,
        br#"{"version":1,"samples":[{"t_us":1,"steer":null,"ax":0}]}"#,
    ] {
        let e = codec::decode::<SampleBatch>(text, "application/json").unwrap_err();
        assert!(
            matches!(e, DecodeError::Malformed { .. }),
            "{}: {e:?}",
            String::from_utf8_lossy(text)
        );
    }
}

/// JSON must be UTF-8 everywhere, also inside a string the decoder would
/// otherwise skip; a multi-byte character cut off at the end is truncated.
#[test]
fn json_that_is_not_utf8_is_refused() {
    let latin1_in_an_ignored_field = b"{\"version\":1,\"samples\":[],\"note\":\"caf\xe9\"}";
    let e = codec::decode::<SampleBatch>(latin1_in_an_ignored_field, "application/json").unwrap_err();
    assert!(
        matches!(&e, DecodeError::Malformed { detail, .. } if detail.contains("not UTF-8") && detail.contains("0xe9")),
        "{e:?}"
    );
    assert_eq!(e.reject_reason(), RejectReason::MalformedPayload);
    let cut_character = b"{\"version\":1,\"samples\":[]} \xc3";
    let e = codec::decode::<SampleBatch>(cut_character, "application/json").unwrap_err();
    assert!(matches!(e, DecodeError::Truncated { .. }), "{e:?}");
    // The same field in UTF-8 is fine (unknown fields of a SampleBatch are ignored).
    let utf8 = "{\"version\":1,\"samples\":[],\"note\":\"café\"}";
    assert!(codec::decode::<SampleBatch>(utf8.as_bytes(), "application/json").is_ok());
}

/// What docs/PROTOCOL.md §5 says of non-minimal varints: decoders accept
/// them (as postcard does), so a value has one canonical encoding only on
/// the writing side.
#[test]
fn non_minimal_varints_are_read_as_their_value() {
    // version 1 as `81 00`, an empty Vec's length 0 as `80 00`.
    let batch: SampleBatch = codec::decode(&[0x81, 0x00, 0x80, 0x00], PC).unwrap();
    assert_eq!(batch, SampleBatch::new(vec![]));
    // Our encoder writes them minimally.
    assert_eq!(codec::encode(&batch).unwrap().0, [0x01, 0x00]);
}

#[test]
fn truncated() {
    let (bytes, _) = codec::encode(&golden::sample_batch()).unwrap();
    for cut in 0..bytes.len() {
        let e = codec::decode::<SampleBatch>(&bytes[..cut], PC).unwrap_err();
        assert_eq!(
            e,
            DecodeError::Truncated {
                type_name: "SampleBatch",
                len: cut
            },
            "cut at {cut}"
        );
        assert_eq!(e.reject_reason(), RejectReason::Truncated);
    }
    let (json, _) = codec::encode_with(&golden::sample_batch(), Codec::Json).unwrap();
    for cut in [0, 1, 10, json.len() / 2, json.len() - 1] {
        let e = codec::decode::<SampleBatch>(&json[..cut], "application/json").unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { .. }), "cut at {cut}: {e:?}");
    }
    // A huge claimed length does not allocate it: it runs out of input.
    let bytes = [1u8, 0xff, 0xff, 0xff, 0xff, 0x0f, 0];
    let e = codec::decode::<SampleBatch>(&bytes, PC).unwrap_err();
    assert!(matches!(e, DecodeError::Truncated { .. }), "{e:?}");
}

#[test]
fn oversized_is_checked_before_decoding() {
    let limits = Limits {
        max_payload: 16,
        ..Limits::default()
    };
    let garbage = vec![0xffu8; 17];
    let e = limits
        .decode::<SampleBatch>(&garbage, "not even an encoding")
        .unwrap_err();
    assert_eq!(e, DecodeError::Oversized { len: 17, max: 16 });
    assert_eq!(e.reject_reason(), RejectReason::Oversized);
    assert!(limits
        .decode::<sideslip_proto::ErrorReply>(&[1, 0, 0], "application/x-postcard")
        .is_ok());
    // Default limit: 1 MiB.
    let e = codec::decode::<SampleBatch>(&vec![0u8; (1 << 20) + 1], PC).unwrap_err();
    assert!(matches!(e, DecodeError::Oversized { .. }));
}

#[test]
fn batch_too_long() {
    let limits = Limits {
        max_batch: 2,
        ..Limits::default()
    };
    let batch = golden::sample_batch();
    for c in [Codec::Postcard, Codec::Json] {
        let (bytes, enc) = codec::encode_with(&batch, c).unwrap();
        let e = limits.decode::<SampleBatch>(&bytes, &enc).unwrap_err();
        assert_eq!(
            e,
            DecodeError::BatchTooLong {
                type_name: "SampleBatch",
                len: 3,
                max: 2
            }
        );
        assert_eq!(e.reject_reason(), RejectReason::Oversized);
    }
    let (bytes, enc) = codec::encode(&golden::estimate_batch()).unwrap();
    assert!(limits.decode::<EstimateBatch>(&bytes, &enc).is_ok());
}

#[test]
fn wrong_encoding() {
    let (bytes, _) = codec::encode(&golden::sample_batch()).unwrap();
    for enc in [
        "",
        "text/plain",
        "zenoh/bytes",
        "application/x-postcard;sideslip.v1.EstimateBatch",
        "application/x-postcard;sideslip.v2.SampleBatch",
        "application/x-postcard;other.schema",
        "application/json;sideslip.v1.Event",
    ] {
        let e = codec::decode::<SampleBatch>(&bytes, enc).unwrap_err();
        assert!(matches!(e, DecodeError::WrongEncoding { .. }), "{enc:?}: {e:?}");
        assert_eq!(e.reject_reason(), RejectReason::WrongEncoding);
        assert!(
            e.to_string()
                .contains("application/x-postcard;sideslip.v1.SampleBatch"),
            "{e}"
        );
    }
    // Accepted spellings.
    for enc in [
        "application/x-postcard",
        "application/x-postcard;sideslip.v1.SampleBatch",
        " Application/X-Postcard ; sideslip.v1.SampleBatch ",
    ] {
        assert!(codec::decode::<SampleBatch>(&bytes, enc).is_ok(), "{enc:?}");
    }
    let (json, _) = codec::encode_with(&golden::sample_batch(), Codec::Json).unwrap();
    for enc in [
        "application/json",
        "application/json;charset=utf-8",
        "application/json;sideslip.v1.SampleBatch",
    ] {
        assert!(codec::decode::<SampleBatch>(&json, enc).is_ok(), "{enc:?}");
    }
    assert_eq!(
        Encoding::parse("application/json").unwrap(),
        Encoding {
            codec: Codec::Json,
            type_name: None
        }
    );
    assert_eq!(Codec::from_parameter("JSON"), Some(Codec::Json));
    assert_eq!(Codec::from_parameter("postcard"), Some(Codec::Postcard));
    assert_eq!(Codec::from_parameter("xml"), None);
}

#[test]
fn unsupported_version() {
    let mut batch = golden::sample_batch();
    for v in [0u16, 2, 300, u16::MAX] {
        batch.version = v;
        for c in [Codec::Postcard, Codec::Json] {
            let (bytes, enc) = codec::encode_with(&batch, c).unwrap();
            let e = codec::decode::<SampleBatch>(&bytes, &enc).unwrap_err();
            assert_eq!(
                e,
                DecodeError::UnsupportedVersion {
                    type_name: "SampleBatch",
                    found: v
                }
            );
            assert_eq!(e.reject_reason(), RejectReason::UnsupportedVersion);
        }
    }
    // A version-2 body with another layout is still reported as a version
    // problem, not as malformed.
    let e = codec::decode::<SampleBatch>(&[2, 0xff, 0xff], PC).unwrap_err();
    assert!(matches!(e, DecodeError::UnsupportedVersion { found: 2, .. }));
    let e = codec::decode::<SampleBatch>(br#"{"version":2,"points":{}}"#, "application/json").unwrap_err();
    assert!(matches!(e, DecodeError::UnsupportedVersion { found: 2, .. }));
    let reply = e.to_error_reply();
    assert_eq!(reply.code, ErrorCode::UnsupportedVersion);
    assert!(reply.message.contains("version 2"));
}

#[test]
fn sample_helpers() {
    let s = Sample {
        t_us: 0,
        steer: f64::NAN,
        ax: 0.0,
        yaw_rate: Some(f64::INFINITY),
        ay: Some(1.0),
        speed: None,
    };
    assert_eq!(s.non_finite_input(), Some("steer"));
    assert_eq!(s.valid_channels(), [None, Some(1.0), None]);
    let s = Sample {
        steer: 0.0,
        ax: f64::NEG_INFINITY,
        ..s
    };
    assert_eq!(s.non_finite_input(), Some("ax"));
    let e = golden::estimate_batch().estimates[1];
    let m = e.covariance_matrix();
    assert_eq!(m[0][1], m[1][0]);
    assert_eq!(m[1][2], e.covariance[4]);
    assert_eq!(golden::service_status().rejected_total(), 19);
    assert_eq!(
        sideslip_proto::flags::names(e.flags).collect::<Vec<_>>(),
        ["PARTIAL_UPDATE", "OUTLIER", "ADAPTING"]
    );
}

#[test]
fn flag_bits_are_fixed() {
    use sideslip_proto::flags::*;
    let expect = [
        INITIALISED,
        GAP_RESET,
        LOW_SPEED,
        COV_RESET,
        NONFINITE_RESET,
        PARTIAL_UPDATE,
        PREDICT_ONLY,
        OUTLIER,
        JITTER,
        ADAPTING,
        IMPLAUSIBLE,
        READMITTED,
    ];
    for (bit, (value, _)) in ALL.iter().enumerate() {
        assert_eq!(*value, 1 << bit);
        assert_eq!(expect[bit], 1 << bit);
    }
    assert_eq!(KNOWN, ALL.iter().fold(0, |a, (b, _)| a | b));
}

// --- randomised ----------------------------------------------------------

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |x| x.is_finite()),
        -1e3..1e3f64,
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(5e-324),
    ]
}

prop_compose! {
    fn sample()(t_us in any::<i64>(), steer in finite(), ax in finite(),
                yaw_rate in proptest::option::of(finite()), ay in proptest::option::of(finite()),
                speed in proptest::option::of(finite())) -> Sample {
        Sample { t_us, steer, ax, yaw_rate, ay, speed }
    }
}

prop_compose! {
    fn estimate()(t_us in any::<i64>(), x in proptest::array::uniform3(finite()),
                  covariance in proptest::array::uniform6(finite()),
                  nis in proptest::option::of(finite()), iterations in any::<u8>(),
                  flags in any::<u32>()) -> Estimate {
        Estimate { t_us, yaw_rate: x[0], beta: x[1], speed: x[2], covariance, nis, iterations, flags }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_sample_batches_round_trip(samples in proptest::collection::vec(sample(), 0..20)) {
        let batch = SampleBatch::new(samples);
        for c in [Codec::Postcard, Codec::Json] {
            let (bytes, enc) = codec::encode_with(&batch, c).unwrap();
            let back: SampleBatch = codec::decode(&bytes, &enc).unwrap();
            // Bit-exact, including -0.0.
            prop_assert_eq!(back.samples.len(), batch.samples.len());
            for (a, b) in back.samples.iter().zip(&batch.samples) {
                prop_assert_eq!(a.steer.to_bits(), b.steer.to_bits());
                prop_assert_eq!(a, b);
            }
        }
    }

    #[test]
    fn random_estimate_batches_round_trip(estimates in proptest::collection::vec(estimate(), 0..20)) {
        let batch = EstimateBatch::new(estimates);
        for c in [Codec::Postcard, Codec::Json] {
            let (bytes, enc) = codec::encode_with(&batch, c).unwrap();
            let back: EstimateBatch = codec::decode(&bytes, &enc).unwrap();
            prop_assert_eq!(&back, &batch);
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        for enc in ["application/x-postcard", "application/json"] {
            let _ = codec::decode::<SampleBatch>(&bytes, enc);
            let _ = codec::decode::<EstimateBatch>(&bytes, enc);
            let _ = codec::decode::<Event>(&bytes, enc);
            let _ = codec::decode::<VehicleState>(&bytes, enc);
            let _ = codec::decode::<VehicleConfig>(&bytes, enc);
            let _ = codec::decode::<ServiceStatus>(&bytes, enc);
            let _ = codec::decode::<sideslip_proto::ErrorReply>(&bytes, enc);
        }
    }

    #[test]
    fn mutated_golden_bytes_never_panic(pos in 0usize..400, byte in any::<u8>()) {
        let (mut bytes, enc) = codec::encode(&golden::vehicle_state()).unwrap();
        let i = pos % bytes.len();
        bytes[i] = byte;
        let _ = codec::decode::<VehicleState>(&bytes, &enc);
        let (mut bytes, enc) = codec::encode(&golden::vehicle_config()).unwrap();
        let i = pos % bytes.len();
        bytes[i] = byte;
        let _ = codec::decode::<VehicleConfig>(&bytes, &enc);
    }
}
