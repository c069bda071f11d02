//! Key expressions: id and prefix validation edge cases, builders, parsing.

use sideslip_proto::keys::{
    parse_key, Channel, GatewayId, IdError, InstanceId, KeyError, KeyTarget, Keys, Prefix, PrefixError,
    ShardChannel, VehicleId,
};
use sideslip_proto::shards::ShardSet;

#[test]
fn vehicle_id_lengths() {
    assert_eq!(VehicleId::new(""), Err(IdError::Empty { what: "vehicle id" }));
    assert!(VehicleId::new("a").is_ok());
    assert_eq!(VehicleId::new("a".repeat(128)).unwrap().as_str().len(), 128);
    assert_eq!(
        VehicleId::new("a".repeat(129)),
        Err(IdError::TooLong {
            what: "vehicle id",
            len: 129
        })
    );
}

#[test]
fn vehicle_id_characters() {
    assert!(VehicleId::new("AZaz09._-").is_ok());
    for (bad, ch, at) in [
        ("*", '*', 0),
        ("**", '*', 0),
        ("a/b", '/', 1),
        ("car 1", ' ', 3),
        ("car$*", '$', 3),
        ("c?x", '?', 1),
        ("c#x", '#', 1),
        ("é", 'é', 0),
        ("a\nb", '\n', 1),
        ("a,b", ',', 1),
    ] {
        let err = VehicleId::new(bad).unwrap_err();
        assert_eq!(
            err,
            IdError::BadChar {
                what: "vehicle id",
                ch,
                at
            },
            "{bad:?}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("1 to 128 bytes of A-Z, a-z, 0-9, '.', '_' or '-'"),
            "{msg}"
        );
    }
    // 128 bytes counted in bytes, not chars: a multi-byte char is rejected anyway.
    let err = "x".parse::<InstanceId>();
    assert!(err.is_ok());
    let err = InstanceId::new("").unwrap_err();
    assert!(err.to_string().contains("instance name"));
}

#[test]
fn vehicle_id_serde_validates() {
    let id: VehicleId = serde_json::from_str("\"car-1\"").unwrap();
    assert_eq!(id.as_str(), "car-1");
    assert!(serde_json::from_str::<VehicleId>("\"car/1\"").is_err());
    assert_eq!(serde_json::to_string(&id).unwrap(), "\"car-1\"");
}

#[test]
fn prefix_validation() {
    assert!(Prefix::new("sideslip").is_ok());
    assert!(Prefix::new("fleet/eu/sideslip").is_ok());
    assert_eq!(Prefix::new(""), Err(PrefixError::Empty));
    for bad in ["/a", "a/", "a//b", "/"] {
        assert!(
            matches!(Prefix::new(bad), Err(PrefixError::EmptyChunk { .. })),
            "{bad}"
        );
    }
    for bad in ["*", "a/**", "a/$*b", "a?b", "a#b"] {
        assert!(
            matches!(Prefix::new(bad), Err(PrefixError::BadChar { .. })),
            "{bad}"
        );
    }
    assert_eq!(Prefix::default().as_str(), "sideslip");
}

#[test]
fn builders() {
    let k = Keys::default();
    let id = VehicleId::new("car-42").unwrap();
    let inst = InstanceId::new("node-1").unwrap();
    assert_eq!(k.samples(&id), "sideslip/v1/vehicles/car-42/samples");
    assert_eq!(k.estimates(&id), "sideslip/v1/vehicles/car-42/estimates");
    assert_eq!(k.events(&id), "sideslip/v1/vehicles/car-42/events");
    assert_eq!(k.state(&id), "sideslip/v1/vehicles/car-42/state");
    assert_eq!(k.config(&id), "sideslip/v1/vehicles/car-42/config");
    assert_eq!(k.all_vehicles(Channel::State), "sideslip/v1/vehicles/*/state");
    assert_eq!(k.status(&inst), "sideslip/v1/service/node-1/status");
    assert_eq!(k.all_status(), "sideslip/v1/service/*/status");
    assert_eq!(k.liveliness(&inst), "sideslip/v1/service/node-1");
    assert_eq!(k.all_liveliness(), "sideslip/v1/service/*");
    let k = Keys::new(Prefix::new("fleet/eu").unwrap());
    assert_eq!(k.samples(&id), "fleet/eu/v1/vehicles/car-42/samples");
}

#[test]
fn parse_round_trips_every_key() {
    for prefix in ["sideslip", "fleet/eu/sideslip", "v1", "vehicles"] {
        let keys = Keys::new(Prefix::new(prefix).unwrap());
        // Ids that look like protocol chunks must not confuse the parser.
        for id in ["car-42", "v1", "service", "status", "vehicles", "samples"] {
            let id = VehicleId::new(id).unwrap();
            for ch in Channel::ALL {
                let key = keys.vehicle(&id, ch);
                let p = parse_key(&key).unwrap();
                assert_eq!(p.prefix.as_str(), prefix, "{key}");
                assert_eq!(
                    p.target,
                    KeyTarget::Vehicle {
                        id: id.clone(),
                        channel: ch
                    },
                    "{key}"
                );
                assert_eq!(keys.parse(&key).unwrap(), p.target);
            }
            let inst = InstanceId::new(id.as_str()).unwrap();
            let p = parse_key(&keys.status(&inst)).unwrap();
            assert_eq!(p.prefix.as_str(), prefix);
            assert_eq!(
                p.target,
                KeyTarget::Status {
                    instance: inst.clone()
                }
            );
            let p = parse_key(&keys.liveliness(&inst)).unwrap();
            assert_eq!(p.prefix.as_str(), prefix);
            assert_eq!(
                p.target,
                KeyTarget::Liveliness {
                    instance: inst.clone()
                }
            );
        }
    }
}

#[test]
fn shard_keys_round_trip_and_do_not_shadow_the_others() {
    for prefix in ["sideslip", "fleet/eu/sideslip", "v1", "shards", "service"] {
        let keys = Keys::new(Prefix::new(prefix).unwrap());
        for shard in [0, 7, 255, 65_535] {
            for channel in ShardChannel::ALL {
                let key = keys.shard(shard, channel);
                assert_eq!(
                    keys.parse(&key).unwrap(),
                    KeyTarget::Shard { shard, channel },
                    "{key}"
                );
            }
        }
        // Instance names that look like protocol chunks.
        for name in ["eu-1", "v1", "shards", "service", "status"] {
            let instance = InstanceId::new(name).unwrap();
            let map = keys.shard_map(&instance);
            assert_eq!(
                keys.parse(&map).unwrap(),
                KeyTarget::ShardMap {
                    instance: instance.clone()
                },
                "{map}"
            );
            let set = ShardSet::parse("0-127,200", 256).unwrap();
            let token = keys.shard_token(&instance, &set);
            assert!(token.ends_with("/shards/256/0-127,200"), "{token}");
            assert_eq!(
                keys.parse(&token).unwrap(),
                KeyTarget::ShardToken {
                    instance: instance.clone(),
                    set
                },
                "{token}"
            );
            // The older keys of the same instance still parse as before.
            assert_eq!(
                keys.parse(&keys.liveliness(&instance)).unwrap(),
                KeyTarget::Liveliness {
                    instance: instance.clone()
                }
            );
            assert_eq!(
                keys.parse(&keys.status(&instance)).unwrap(),
                KeyTarget::Status { instance }
            );
        }
        // A vehicle called `shards` is still a vehicle.
        let id = VehicleId::new("shards").unwrap();
        assert_eq!(
            keys.parse(&keys.samples(&id)).unwrap(),
            KeyTarget::Vehicle {
                id,
                channel: Channel::Samples
            }
        );
    }
    assert_eq!(
        Keys::default().all_shards(ShardChannel::Estimates),
        "sideslip/v1/shards/*/estimates"
    );
}

#[test]
fn bad_shard_keys_say_why() {
    for (key, needle) in [
        ("sideslip/v1/shards/07/samples", "leading zeros"),
        ("sideslip/v1/shards/x/samples", "not a shard number"),
        ("sideslip/v1/shards/99999999999/samples", "not a shard number"),
        (
            "sideslip/v1/service/eu-1/shards/256/300",
            "not below the shard count",
        ),
        ("sideslip/v1/service/eu-1/shards/0/all", "out of range"),
    ] {
        let err = parse_key(key).unwrap_err();
        assert!(matches!(err, KeyError::InvalidShard { .. }), "{key}: {err:?}");
        assert!(err.to_string().contains(needle), "{key}: {err}");
    }
    assert!(matches!(
        parse_key("sideslip/v1/shards/3/state"),
        Err(KeyError::UnknownChannel { .. })
    ));
    assert!(matches!(
        parse_key("sideslip/v2/shards/3/samples"),
        Err(KeyError::UnsupportedVersion { .. })
    ));
}

#[test]
fn parse_errors() {
    for foreign in [
        "",
        "a",
        "a/b/c",
        "sideslip/v1",
        "sideslip/v1/vehicles",
        "sideslip/v1/vehicles/car",
        "v1/vehicles/car/samples",
        "v1/service/x",
        "sideslip/x1/vehicles/car/samples",
    ] {
        assert!(
            matches!(parse_key(foreign), Err(KeyError::Foreign { .. })),
            "{foreign:?}: {:?}",
            parse_key(foreign)
        );
    }
    assert!(matches!(
        parse_key("sideslip/v2/vehicles/car/samples"),
        Err(KeyError::UnsupportedVersion { found, .. }) if found == "v2"
    ));
    assert!(matches!(
        parse_key("sideslip/v1/vehicles/car/telemetry"),
        Err(KeyError::UnknownChannel { found, .. }) if found == "telemetry"
    ));
    assert!(matches!(
        parse_key("sideslip/v1/vehicles/*/state"),
        Err(KeyError::InvalidId {
            error: IdError::BadChar { ch: '*', .. },
            ..
        })
    ));
    assert!(matches!(
        parse_key("sideslip/v1/vehicles//state"),
        Err(KeyError::InvalidId {
            error: IdError::Empty { .. },
            ..
        })
    ));
    assert!(matches!(
        parse_key("a/*/v1/vehicles/car/state"),
        Err(KeyError::InvalidPrefix { .. })
    ));
    assert!(matches!(
        parse_key("/v1/service/x"),
        Err(KeyError::InvalidPrefix { .. })
    ));
    let keys = Keys::default();
    let e = keys.parse("other/v1/vehicles/car/samples").unwrap_err();
    assert!(matches!(e, KeyError::ForeignPrefix { .. }));
    assert!(e.to_string().contains("`sideslip`"), "{e}");
    let e = parse_key("x/y").unwrap_err();
    assert!(e.to_string().contains("{prefix}/v1/vehicles/{id}/"), "{e}");
}

#[test]
fn gateway_shard_keys_round_trip_and_do_not_shadow_the_others() {
    for prefix in ["sideslip", "fleet/eu/sideslip", "v1", "shards", "samples"] {
        let keys = Keys::new(Prefix::new(prefix).unwrap());
        // Gateway ids that look like protocol chunks.
        for name in ["gw-a", "samples", "shards", "v1", "status", "estimates", "7"] {
            let gateway = GatewayId::new(name).unwrap();
            for shard in [0, 7, 65_535] {
                let key = keys.shard_samples(shard, Some(&gateway));
                assert_eq!(key, format!("{prefix}/v1/shards/{shard}/samples/{name}"));
                assert_eq!(
                    keys.parse(&key).unwrap(),
                    KeyTarget::GatewaySamples {
                        shard,
                        gateway: gateway.clone()
                    },
                    "{key}"
                );
                let plain = keys.shard_samples(shard, None);
                assert_eq!(plain, keys.shard(shard, ShardChannel::Samples));
                assert_eq!(
                    keys.parse(&plain).unwrap(),
                    KeyTarget::Shard {
                        shard,
                        channel: ShardChannel::Samples
                    }
                );
            }
        }
        // A vehicle called `samples` is still a vehicle, an instance called
        // `samples` still an instance.
        let id = VehicleId::new("samples").unwrap();
        assert!(matches!(
            keys.parse(&keys.samples(&id)).unwrap(),
            KeyTarget::Vehicle { .. }
        ));
        let instance = InstanceId::new("samples").unwrap();
        assert!(matches!(
            keys.parse(&keys.status(&instance)).unwrap(),
            KeyTarget::Status { .. }
        ));
    }
    assert_eq!(
        Keys::default().shard_intake(None),
        "sideslip/v1/shards/*/samples/**"
    );
    assert_eq!(
        Keys::default().shard_intake(Some(9)),
        "sideslip/v1/shards/9/samples/**"
    );
}

#[test]
fn bad_gateway_shard_keys_say_why() {
    let err = parse_key("sideslip/v1/shards/07/samples/gw-a").unwrap_err();
    assert!(matches!(err, KeyError::InvalidShard { .. }), "{err:?}");
    assert!(err.to_string().contains("leading zeros"), "{err}");
    let err = parse_key("sideslip/v1/shards/3/samples/gw+a").unwrap_err();
    assert!(matches!(err, KeyError::InvalidId { .. }), "{err:?}");
    assert!(err.to_string().contains("gateway id has '+' at byte 2"), "{err}");
    let long = format!("sideslip/v1/shards/3/samples/{}", "g".repeat(129));
    assert!(matches!(parse_key(&long), Err(KeyError::InvalidId { .. })));
    assert!(matches!(
        parse_key("sideslip/v2/shards/3/samples/gw-a"),
        Err(KeyError::UnsupportedVersion { .. })
    ));
    // Only samples have a per-gateway form; deeper keys are no sideslip keys.
    for foreign in [
        "sideslip/v1/shards/3/estimates/gw-a",
        "sideslip/v1/shards/3/samples/gw-a/extra",
    ] {
        assert!(
            matches!(parse_key(foreign), Err(KeyError::Foreign { .. })),
            "{foreign}: {:?}",
            parse_key(foreign)
        );
    }
}
