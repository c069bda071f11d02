//! The estimator and the wire protocol agree on the names and bits they
//! share: flag bits and filter-kind names.

use sideslip_estimator as estimator;
use sideslip_proto as proto;

#[test]
fn flag_bits_match_the_wire() {
    let pairs = [
        (estimator::flags::INITIALISED, proto::messages::flags::INITIALISED),
        (estimator::flags::GAP_RESET, proto::messages::flags::GAP_RESET),
        (estimator::flags::LOW_SPEED, proto::messages::flags::LOW_SPEED),
        (estimator::flags::COV_RESET, proto::messages::flags::COV_RESET),
        (
            estimator::flags::NONFINITE_RESET,
            proto::messages::flags::NONFINITE_RESET,
        ),
        (
            estimator::flags::PARTIAL_UPDATE,
            proto::messages::flags::PARTIAL_UPDATE,
        ),
        (
            estimator::flags::PREDICT_ONLY,
            proto::messages::flags::PREDICT_ONLY,
        ),
        (estimator::flags::OUTLIER, proto::messages::flags::OUTLIER),
        (estimator::flags::JITTER, proto::messages::flags::JITTER),
        (estimator::flags::ADAPTING, proto::messages::flags::ADAPTING),
        (estimator::flags::IMPLAUSIBLE, proto::messages::flags::IMPLAUSIBLE),
        (estimator::flags::READMITTED, proto::messages::flags::READMITTED),
    ];
    for (ours, wire) in pairs {
        assert_eq!(ours, wire);
    }
    assert_eq!(pairs.len(), proto::messages::flags::ALL.len());
}

#[test]
fn filter_kind_names_match_the_wire() {
    for kind in estimator::FilterKind::ALL {
        let json = format!("\"{}\"", kind.name());
        let wire: proto::config::FilterKind = serde_json::from_str(&json).expect("the wire knows every kind");
        assert_eq!(serde_json::to_string(&wire).unwrap(), json);
    }
}
