//! Conversions between the simulator's, the estimator's and the wire's
//! sample types.

use sideslip_estimator::Sample;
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
