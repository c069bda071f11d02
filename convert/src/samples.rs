//! Conversions between the simulator's, the estimator's and the wire's
//! sample and estimate types. The field sets are the same (SPEC §2–3,
//! `docs/PROTOCOL.md` §4); only the crates differ.

use sideslip_estimator::{Estimate, Sample};
use sideslip_sim::SimSample;

/// The estimator's sample for a simulated one (non-finite channels absent).
pub fn sample_from_sim(s: &SimSample) -> Sample {
    let present = |v: f64| v.is_finite().then_some(v);
    Sample {
        t_us: s.t_us,
        steer: s.steer,
        ax: s.ax,
        yaw_rate: present(s.yaw_rate),
        ay: present(s.ay),
        speed: present(s.speed),
    }
}

/// The wire's sample for a simulated one (non-finite channels absent), as a
/// vehicle or gateway would publish it.
pub fn wire_sample_from_sim(s: &SimSample) -> sideslip_proto::Sample {
    wire_sample(&sample_from_sim(s))
}

/// The estimator's sample for a wire sample. A non-finite measurement
/// channel becomes absent (`docs/PROTOCOL.md` §4.1); `steer` and `ax` are
/// passed on as they are, for the tracker to reject if they are not finite.
pub fn sample_from_wire(s: &sideslip_proto::Sample) -> Sample {
    let [yaw_rate, ay, speed] = s.valid_channels();
    Sample {
        t_us: s.t_us,
        steer: s.steer,
        ax: s.ax,
        yaw_rate,
        ay,
        speed,
    }
}

/// The wire's sample for an estimator sample.
pub fn wire_sample(s: &Sample) -> sideslip_proto::Sample {
    sideslip_proto::Sample {
        t_us: s.t_us,
        steer: s.steer,
        ax: s.ax,
        yaw_rate: s.yaw_rate,
        ay: s.ay,
        speed: s.speed,
    }
}

/// The wire's estimate for an estimator estimate (the same numbers and flag
/// bits).
pub fn wire_estimate(e: &Estimate) -> sideslip_proto::Estimate {
    sideslip_proto::Estimate {
        t_us: e.t_us,
        yaw_rate: e.yaw_rate,
        beta: e.beta,
        speed: e.speed,
        covariance: e.covariance,
        nis: e.nis,
        iterations: e.iterations,
        flags: e.flags,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_sample_round_trips_and_drops_non_finite_channels() {
        let s = Sample {
            t_us: -5,
            steer: 0.25,
            ax: -1.0,
            yaw_rate: Some(0.1),
            ay: None,
            speed: Some(20.0),
        };
        assert_eq!(sample_from_wire(&wire_sample(&s)), s);
        let mut wire = wire_sample(&s);
        wire.ay = Some(f64::NAN);
        wire.speed = Some(f64::INFINITY);
        let back = sample_from_wire(&wire);
        assert_eq!((back.ay, back.speed), (None, None));
    }
}
