//! Human-readable renderings of estimates, events, states and statuses, and
//! the JSON-lines form used with `--json`.

use std::fmt::Write as _;

use serde::Serialize;
use sideslip_client::proto::csvlog::micros_to_seconds;
use sideslip_client::proto::flags;
use sideslip_client::{Estimate, Event, EventKind, ServiceStatus, VehicleState};

/// Prints `value` as one line of JSON on stdout.
pub fn print_json_line<T: Serialize>(value: &T) {
    match serde_json::to_string(value) {
        Ok(text) => println!("{text}"),
        Err(e) => eprintln!("sideslip-client: cannot render JSON: {e}"),
    }
}

/// Prints `value` as indented JSON on stdout.
pub fn print_json_pretty<T: Serialize>(value: &T) {
    match serde_json::to_string_pretty(value) {
        Ok(text) => println!("{text}"),
        Err(e) => eprintln!("sideslip-client: cannot render JSON: {e}"),
    }
}

/// The names of the flags set, `|`-separated, or `-`.
pub fn flag_names(bits: u32) -> String {
    let names: Vec<&str> = flags::names(bits).collect();
    let unknown = bits & !flags::KNOWN;
    match (names.is_empty(), unknown) {
        (true, 0) => "-".to_owned(),
        (_, 0) => names.join("|"),
        _ => {
            let mut text = names.join("|");
            if !text.is_empty() {
                text.push('|');
            }
            let _ = write!(text, "{unknown:#x}");
            text
        }
    }
}

/// One line for one estimate, e.g.
/// `car-1 t=1.25 s  β=-0.01234 rad (-0.707°)  r=0.12340 rad/s  u=22.500 m/s  σβ=0.00100  nis=2.10  it=3  PARTIAL_UPDATE`.
pub fn estimate_line(vehicle: &str, e: &Estimate) -> String {
    let sigma_beta = e.covariance[3].max(0.0).sqrt();
    let nis = e.nis.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"));
    format!(
        "{vehicle} t={} s  β={:.5} rad ({:.3}°)  r={:.5} rad/s  u={:.3} m/s  σβ={sigma_beta:.5}  nis={nis}  it={}  {}",
        micros_to_seconds(e.t_us),
        e.beta,
        e.beta.to_degrees(),
        e.yaw_rate,
        e.speed,
        e.iterations,
        flag_names(e.flags)
    )
}

/// The wire name of an event kind, with the reason of a rejection:
/// `sample_rejected(out_of_order)`.
pub fn event_kind_name(kind: &EventKind) -> String {
    match kind {
        EventKind::GapReset => "gap_reset".to_owned(),
        EventKind::CovarianceReset => "covariance_reset".to_owned(),
        EventKind::NonFiniteReset => "non_finite_reset".to_owned(),
        EventKind::SampleRejected { reason } => format!("sample_rejected({reason})"),
        EventKind::VehicleEvicted => "vehicle_evicted".to_owned(),
        EventKind::VehicleRestored => "vehicle_restored".to_owned(),
        EventKind::ConfigChanged => "config_changed".to_owned(),
        EventKind::FilterCreated => "filter_created".to_owned(),
        EventKind::ClockReset => "clock_reset".to_owned(),
        EventKind::BatchesLost => "batches_lost".to_owned(),
    }
}

/// One line for one event, e.g.
/// `car-1 t=1.25 s  EVENT sample_rejected(out_of_order): sample at …`.
pub fn event_line(vehicle: &str, event: &Event) -> String {
    let at = event
        .t_us
        .map_or_else(String::new, |t| format!(" t={} s", micros_to_seconds(t)));
    format!(
        "{vehicle}{at}  EVENT {}: {}",
        event_kind_name(&event.kind),
        event.message
    )
}

/// A table of vehicle states.
pub fn state_table(states: &[VehicleState]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<24} {:<16} {:>10} {:>9} {:>14} {:>11} {:>11} {:>9} {:>9} {:>7}",
        "vehicle",
        "filter",
        "accepted",
        "rejected",
        "t [s]",
        "β [rad]",
        "r [rad/s]",
        "u [m/s]",
        "mean NIS",
        "resets"
    );
    for s in states {
        let (t, beta, r, u) = match &s.last {
            Some(e) => (
                micros_to_seconds(e.t_us),
                format!("{:.5}", e.beta),
                format!("{:.5}", e.yaw_rate),
                format!("{:.3}", e.speed),
            ),
            None => ("-".into(), "-".into(), "-".into(), "-".into()),
        };
        let nis = s
            .health
            .mean_nis
            .map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"));
        let resets = s.health.gap_resets + s.health.covariance_resets + s.health.non_finite_resets;
        let _ = writeln!(
            out,
            "{:<24} {:<16} {:>10} {:>9} {:>14} {:>11} {:>11} {:>9} {:>9} {:>7}",
            s.vehicle_id,
            s.filter.as_str(),
            s.samples_accepted,
            s.samples_rejected,
            t,
            beta,
            r,
            u,
            nis,
            resets
        );
    }
    out
}

/// A detailed block for one vehicle's state.
pub fn state_detail(s: &VehicleState) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "vehicle {} ({} filter)", s.vehicle_id, s.filter);
    let _ = writeln!(
        out,
        "  samples: {} accepted, {} rejected",
        s.samples_accepted, s.samples_rejected
    );
    match &s.last {
        Some(e) => {
            let _ = writeln!(out, "  last:    {}", estimate_line(&s.vehicle_id, e));
        }
        None => {
            let _ = writeln!(out, "  last:    no estimate yet");
        }
    }
    let h = &s.health;
    let _ = writeln!(
        out,
        "  health:  {} gap resets, {} covariance resets, {} non-finite resets, {} low-speed samples, \
         {} outliers, {} jitter events, adapting: {}, mean NIS: {}",
        h.gap_resets,
        h.covariance_resets,
        h.non_finite_resets,
        h.low_speed_samples,
        h.outliers,
        h.jitter_events,
        if h.adapting { "yes" } else { "no" },
        h.mean_nis.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"))
    );
    out
}

/// Seconds as `1h 02m 03s`, `4m 05s` or `6.2 s`.
pub fn uptime(secs: f64) -> String {
    if !secs.is_finite() || secs < 0.0 {
        return "?".to_owned();
    }
    if secs < 60.0 {
        return format!("{secs:.1} s");
    }
    let total = secs as u64;
    let (h, m, s) = (total / 3600, (total / 60) % 60, total % 60);
    if h > 0 {
        format!("{h}h {m:02}m {s:02}s")
    } else {
        format!("{m}m {s:02}s")
    }
}

/// A block for one instance's status.
pub fn status_block(st: &ServiceStatus) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "instance {} ({}), up {}, {} workers",
        st.instance,
        st.version_string,
        uptime(st.uptime_s),
        st.workers
    );
    let _ = writeln!(
        out,
        "  vehicles: {} in memory, {} checkpointed",
        st.vehicles, st.vehicles_checkpointed
    );
    let _ = writeln!(
        out,
        "  samples in: {}, estimates out: {}, events out: {}",
        st.samples_in, st.estimates_out, st.events_out
    );
    let rejected: Vec<String> = st
        .counters
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(reason, n)| format!("{reason} {n}"))
        .collect();
    if rejected.is_empty() {
        let _ = writeln!(out, "  rejected: none");
    } else {
        let _ = writeln!(
            out,
            "  rejected: {} ({})",
            st.rejected_total(),
            rejected.join(", ")
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_names_lists_known_and_unknown_bits() {
        assert_eq!(flag_names(0), "-");
        assert_eq!(flag_names(672), "PARTIAL_UPDATE|OUTLIER|ADAPTING");
        assert_eq!(flag_names(1 | (1 << 20)), "INITIALISED|0x100000");
        assert_eq!(flag_names(1 << 20), "0x100000");
    }

    #[test]
    fn uptime_reads_naturally() {
        assert_eq!(uptime(6.25), "6.2 s");
        assert_eq!(uptime(245.0), "4m 05s");
        assert_eq!(uptime(3723.0), "1h 02m 03s");
        assert_eq!(uptime(f64::NAN), "?");
    }

    #[test]
    fn estimate_line_shows_the_sideslip_in_degrees_and_flags() {
        let e = Estimate {
            t_us: 1_250_000,
            yaw_rate: 0.1234,
            beta: -0.01234,
            speed: 22.5,
            covariance: [1e-4, 0.0, 0.0, 1e-6, 0.0, 0.01],
            nis: Some(2.1),
            iterations: 3,
            flags: 32,
        };
        let line = estimate_line("car-1", &e);
        assert!(line.starts_with("car-1 t=1.25 s"), "{line}");
        assert!(line.contains("(-0.707°)"), "{line}");
        assert!(line.contains("σβ=0.00100"), "{line}");
        assert!(line.ends_with("PARTIAL_UPDATE"), "{line}");
    }
}
