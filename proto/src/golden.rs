//! The reference values of the golden vectors in `proto/vectors/`: one
//! value per top-level message type. `proto/vectors/<Type>.bin` holds its
//! postcard bytes and `<Type>.json` its JSON twin; the test
//! `tests/golden.rs` checks both ways, and `SIDESLIP_BLESS=1 cargo test -p
//! sideslip-proto --test golden` rewrites the files from these values.
//!
//! Clients in other languages decode the files and compare with the values
//! written out in `docs/PROTOCOL.md` (the same as here). The values cover an
//! absent channel, negative numbers (zigzag varints), a non-trivial flags
//! word, every `Option` state and both kinds of tagged enum.

use std::collections::BTreeMap;

use crate::config::{
    Augmentation, FilterConfig, FilterKind, KernelKind, KernelWidth, Memory, TyreModel, VehicleConfig,
    VehicleParamsConfig,
};
use crate::fleet::{FleetEstimateBatch, FleetSampleBatch, ShardMap, VehicleEstimates, VehicleSamples};
use crate::messages::{
    flags, ErrorCode, ErrorReply, Estimate, EstimateBatch, Event, EventKind, FilterHealth, RejectReason,
    Sample, SampleBatch, ServiceStatus, VehicleState, PROTOCOL_VERSION,
};
use crate::shards::ShardRange;

/// Three samples: all channels, `yaw_rate` absent, and no channel at all;
/// the first has a negative time.
pub fn sample_batch() -> SampleBatch {
    SampleBatch {
        version: PROTOCOL_VERSION,
        samples: vec![
            Sample {
                t_us: -250,
                steer: 0.5,
                ax: -0.25,
                yaw_rate: Some(0.125),
                ay: Some(-1.5),
                speed: Some(22.5),
            },
            Sample {
                t_us: 9_750,
                steer: -0.1,
                ax: 0.0,
                yaw_rate: None,
                ay: Some(0.3),
                speed: Some(22.49),
            },
            Sample {
                t_us: 19_750,
                steer: 0.0,
                ax: 1.0,
                yaw_rate: None,
                ay: None,
                speed: None,
            },
        ],
    }
}

/// The first estimate of a track (INITIALISED, no update) and an outlier
/// update (flags `PARTIAL_UPDATE | OUTLIER | ADAPTING` = 672).
pub fn estimate_batch() -> EstimateBatch {
    EstimateBatch {
        version: PROTOCOL_VERSION,
        estimates: vec![
            Estimate {
                t_us: -250,
                yaw_rate: 0.125,
                beta: 0.0,
                speed: 22.5,
                covariance: [0.01, 0.0, 0.0, 0.001, 0.0, 1.0],
                nis: None,
                iterations: 0,
                flags: flags::INITIALISED,
            },
            Estimate {
                t_us: 9_750,
                yaw_rate: 0.1171875,
                beta: -0.0021,
                speed: 22.4921875,
                covariance: [2.5e-5, -1.25e-7, 3e-6, 4e-7, -2e-8, 0.0025],
                nis: Some(7.25),
                iterations: 3,
                flags: flags::PARTIAL_UPDATE | flags::OUTLIER | flags::ADAPTING,
            },
        ],
    }
}

/// A rejection event (a struct variant of [`EventKind`]).
pub fn event() -> Event {
    Event {
        version: PROTOCOL_VERSION,
        vehicle_id: "car-42".to_owned(),
        t_us: Some(9_000),
        kind: EventKind::SampleRejected {
            reason: RejectReason::OutOfOrder,
        },
        message: "sample at t_us=9000 is older than the last accepted one (t_us=9750)".to_owned(),
    }
}

/// A vehicle state with a latest estimate.
pub fn vehicle_state() -> VehicleState {
    VehicleState {
        version: PROTOCOL_VERSION,
        vehicle_id: "car-42".to_owned(),
        last: Some(estimate_batch().estimates[1]),
        samples_accepted: 1_000_000,
        samples_rejected: 3,
        filter: FilterKind::ImccAickf,
        health: FilterHealth {
            gap_resets: 1,
            covariance_resets: 0,
            non_finite_resets: 0,
            low_speed_samples: 150,
            outliers: 42,
            jitter_events: 2,
            adapting: true,
            mean_nis: Some(2.875),
        },
    }
}

/// A partial config: some fields set, the others absent.
pub fn vehicle_config() -> VehicleConfig {
    VehicleConfig {
        version: PROTOCOL_VERSION,
        vehicle: VehicleParamsConfig {
            mass: Some(1500.0),
            yaw_inertia: Some(2500.0),
            cg_to_front: Some(1.2),
            cg_to_rear: Some(1.4),
            cornering_front: None,
            cornering_rear: None,
            steering_ratio: Some(16.0),
            tyre: None,
            friction: None,
            roll_gradient: None,
            augment: None,
        },
        filter: FilterConfig {
            kind: Some(FilterKind::ImccAickfSqrt),
            process_noise: Some([1e-4, 1e-6, 0.01]),
            measurement_noise: Some([2.5e-5, 0.0025, 0.0025]),
            initial_covariance: None,
            initial_speed: None,
            low_speed: Some(2.0),
            max_gap: Some(0.5),
            max_substep: None,
            max_iterations: Some(3),
            tolerance: Some(1e-6),
            lambda_min: None,
            lambda_max: Some(1e8),
            kernel: Some(KernelKind::PerChannel),
            kernel_width: Some(KernelWidth::Adaptive {
                scale: 1.5,
                min_sigma: 1.0,
            }),
            adapt_r: Some(true),
            adapt_q: Some(false),
            window: Some(30),
            weighted: Some(true),
            memory: Some(Memory::SageHusa { fading: 0.97 }),
            r_floor: None,
            r_ceiling: None,
            q_floor: Some([0.0, 0.0, 0.0]),
            q_ceiling: None,
        },
    }
}

/// The named extra vectors: `(file stem, what they show)`. Each is a second
/// reference value of a message type, in `proto/vectors/<stem>.bin` and
/// `.json`, with a hex dump in docs/PROTOCOL.md like the others.
pub const EXTRA_VECTORS: [&str; 2] = ["VehicleConfig.model", "VehicleConfig.ay-bias"];

/// A config that uses the model extension (docs/PROTOCOL.md §4.5): both of
/// its blocks, an absent field in the first (`roll_gradient`) and nothing
/// else set.
pub fn vehicle_config_model() -> VehicleConfig {
    VehicleConfig {
        version: PROTOCOL_VERSION,
        vehicle: VehicleParamsConfig {
            mass: Some(1776.0),
            tyre: Some(TyreModel::Fiala),
            friction: Some(1.5),
            augment: Some(Augmentation::StiffnessScale),
            ..VehicleParamsConfig::default()
        },
        filter: FilterConfig::default(),
    }
}

/// A config that sets only `augment`, to the a_y bias (SPEC §1.7): the
/// model extension's first block written empty (`00 00 00`), then the
/// second with discriminant 2 (`01 02`), the variant appended after
/// `stiffness-scale`.
pub fn vehicle_config_ay_bias() -> VehicleConfig {
    VehicleConfig {
        version: PROTOCOL_VERSION,
        vehicle: VehicleParamsConfig {
            augment: Some(Augmentation::AyBias),
            ..VehicleParamsConfig::default()
        },
        filter: FilterConfig::default(),
    }
}

/// A status with two non-zero reject counters.
pub fn service_status() -> ServiceStatus {
    let mut counters = BTreeMap::new();
    counters.insert(RejectReason::MalformedPayload, 2);
    counters.insert(RejectReason::OutOfOrder, 17);
    ServiceStatus {
        version: PROTOCOL_VERSION,
        instance: "node-1".to_owned(),
        version_string: "sideslip 0.1.0".to_owned(),
        uptime_s: 3600.5,
        vehicles: 12,
        vehicles_checkpointed: 3,
        workers: 2,
        samples_in: 123_456_789,
        estimates_out: 123_456_700,
        events_out: 25,
        counters,
    }
}

/// An error reply to a config set.
pub fn error_reply() -> ErrorReply {
    ErrorReply {
        version: PROTOCOL_VERSION,
        code: ErrorCode::InvalidConfig,
        message: "filter.window must be at least 1; nothing was changed".to_owned(),
    }
}

/// Two vehicles of one shard: `car-42` with the first two samples of
/// [`sample_batch`], `van-7` with its third.
pub fn fleet_sample_batch() -> FleetSampleBatch {
    let mut samples = sample_batch().samples;
    let third = samples.split_off(2);
    FleetSampleBatch {
        version: PROTOCOL_VERSION,
        vehicles: vec![
            VehicleSamples {
                vehicle_id: "car-42".to_owned(),
                samples,
            },
            VehicleSamples {
                vehicle_id: "van-7".to_owned(),
                samples: third,
            },
        ],
    }
}

/// The estimates of [`estimate_batch`] for `car-42`, and none (every
/// sample rejected) for `van-7`.
pub fn fleet_estimate_batch() -> FleetEstimateBatch {
    FleetEstimateBatch {
        version: PROTOCOL_VERSION,
        vehicles: vec![
            VehicleEstimates {
                vehicle_id: "car-42".to_owned(),
                estimates: estimate_batch().estimates,
            },
            VehicleEstimates {
                vehicle_id: "van-7".to_owned(),
                estimates: vec![],
            },
        ],
    }
}

/// Instance `eu-1` of a 256-shard deployment serving shards 0–127 and 200.
pub fn shard_map() -> ShardMap {
    ShardMap {
        version: PROTOCOL_VERSION,
        instance: "eu-1".to_owned(),
        count: 256,
        served: vec![
            ShardRange { first: 0, last: 127 },
            ShardRange {
                first: 200,
                last: 200,
            },
        ],
    }
}
