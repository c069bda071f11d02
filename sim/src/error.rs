//! The typed error of the simulator (SPEC §5, §7): every invalid
//! configuration, unknown name or bad vehicle id is reported through
//! [`SimError`], whose message says what was wrong and what to do about it.
//! Nothing in this crate panics on user input.

use std::fmt;

/// Everything that can go wrong when configuring or running the simulator.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    /// A numeric configuration value is out of its valid range (or NaN/±Inf).
    InvalidParameter {
        /// Dotted name of the parameter, e.g. `vehicle.mass`.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// What a valid value looks like, e.g. `a finite number > 0 (kg)`.
        expected: &'static str,
    },
    /// A name on a command line or in a config (manoeuvre, road, noise model)
    /// is not one of the known names.
    UnknownName {
        /// What kind of name was expected, e.g. `noise model`.
        kind: &'static str,
        /// The rejected input.
        given: String,
        /// The valid names.
        valid: &'static [&'static str],
    },
    /// A vehicle id violates SPEC §7 (1–128 bytes of `[A-Za-z0-9._-]`).
    InvalidVehicleId {
        /// The rejected id.
        id: String,
        /// Why it was rejected.
        reason: String,
    },
    /// The truth simulation produced a non-finite state. This should not
    /// happen with validated inputs; it is reported rather than emitted as NaN.
    NonFiniteState {
        /// Simulation time at which the state became non-finite (s).
        time_s: f64,
    },
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::InvalidParameter {
                name,
                value,
                expected,
            } => write!(
                f,
                "invalid value {value} for `{name}`: expected {expected}; fix the configuration"
            ),
            SimError::UnknownName { kind, given, valid } => write!(
                f,
                "unknown {kind} `{given}`; valid names are: {}",
                valid.join(", ")
            ),
            SimError::InvalidVehicleId { id, reason } => write!(
                f,
                "invalid vehicle id {id:?}: {reason}; a vehicle id must be 1–128 bytes of [A-Za-z0-9._-]"
            ),
            SimError::NonFiniteState { time_s } => write!(
                f,
                "the truth simulation became non-finite at t = {time_s} s; \
                 check the vehicle, tyre and driver parameters (this is a bug if they are the defaults)"
            ),
        }
    }
}

impl std::error::Error for SimError {}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn check_positive(name: &'static str, value: f64, expected: &'static str) -> Result<(), SimError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidParameter {
            name,
            value,
            expected,
        })
    }
}

/// Checks that `value` is finite and non-negative.
pub(crate) fn check_non_negative(
    name: &'static str,
    value: f64,
    expected: &'static str,
) -> Result<(), SimError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidParameter {
            name,
            value,
            expected,
        })
    }
}

/// Checks that `value` is finite and lies in `[low, high]`.
pub(crate) fn check_range(
    name: &'static str,
    value: f64,
    low: f64,
    high: f64,
    expected: &'static str,
) -> Result<(), SimError> {
    if value.is_finite() && (low..=high).contains(&value) {
        Ok(())
    } else {
        Err(SimError::InvalidParameter {
            name,
            value,
            expected,
        })
    }
}
