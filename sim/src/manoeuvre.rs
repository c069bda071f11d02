//! The manoeuvres and road conditions of SPEC §5 and the [`Scenario`]
//! that combines them with the vehicle, tyre and driver parameters.
//!
//! Geometry (X forward from the start point, Y left; the vehicle starts at
//! the origin heading along +X at the entry speed):
//!
//! - **Double lane change** (ISO 3888-1): after a lead-in, section 1 (15 m,
//!   lane width 1.1·w + 0.25), section 2 (30 m, lane change), section 3
//!   (25 m, lane width 1.2·w + 0.25), section 4 (25 m, return), section 5
//!   (15 m, lane width 1.3·w + 0.25), then straight; w is the vehicle width.
//!   The lateral offset of 3.5 m is taken between the right-hand cone lines
//!   of sections 1 and 3, so the centre-line offset is
//!   `3.5 + (w₃ − w₁)/2` (3.59 m for w = 1.8 m). The reference path is the
//!   lane centre line with half-cosine transitions over sections 2 and 4.
//! - **Slalom** ("serpentine"): after a lead-in, cones every 18 m; the
//!   reference path `y = A·sin(π·(x − x₀)/s)` passes alternately ±A = ±1.5 m
//!   beside each cone (cones at `x₀ + s/2 + k·s`), faded in over the first
//!   and out over the last half spacing.
//! - **Constant radius**: after a lead-in, a left-hand circle of radius R
//!   (as many laps as the run needs).
//! - **Step steer**: open-loop road-wheel angle step (through the driver's
//!   rate limit) at `step_time_s`, speed held by the PI controller.
//!
//! The PI speed controller holds the entry speed throughout.

use crate::driver::{DriverParams, Steering};
use crate::error::{check_non_negative, check_positive, check_range, SimError};
use crate::path::Path;
use crate::roll::RollParams;
use crate::tyre::TyreShape;
use crate::vehicle::VehicleParams;
use std::fmt;
use std::str::FromStr;

/// Spacing of the points of generated reference paths (m).
const PATH_STEP_M: f64 = 0.25;

/// Road surface, by name (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Road {
    /// Dry asphalt, μ = 0.9 (the default).
    #[default]
    Dry,
    /// Wet asphalt, μ = 0.5.
    Wet,
    /// Packed snow, μ = 0.3.
    Snow,
}

impl Road {
    /// The names accepted by [`FromStr`], also printed by [`fmt::Display`].
    pub const NAMES: &'static [&'static str] = &["dry", "wet", "snow"];

    /// The road's friction coefficient μ.
    pub fn friction(self) -> f64 {
        match self {
            Road::Dry => 0.9,
            Road::Wet => 0.5,
            Road::Snow => 0.3,
        }
    }
}

impl fmt::Display for Road {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Road::Dry => "dry",
            Road::Wet => "wet",
            Road::Snow => "snow",
        })
    }
}

impl FromStr for Road {
    type Err = SimError;
    fn from_str(text: &str) -> Result<Self, SimError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "dry" => Ok(Road::Dry),
            "wet" => Ok(Road::Wet),
            "snow" => Ok(Road::Snow),
            _ => Err(SimError::UnknownName {
                kind: "road",
                given: text.to_string(),
                valid: Self::NAMES,
            }),
        }
    }
}

/// ISO 3888-1 double lane change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DoubleLaneChange {
    /// Entry (and target) speed (m/s). Default 80 km/h.
    pub entry_speed_mps: f64,
    /// Vehicle width w that sets the lane widths (m). Default 1.8.
    pub vehicle_width_m: f64,
    /// Straight before section 1 (m). Default 30.
    pub lead_in_m: f64,
}

impl Default for DoubleLaneChange {
    fn default() -> Self {
        Self {
            entry_speed_mps: 80.0 / 3.6,
            vehicle_width_m: 1.8,
            lead_in_m: 30.0,
        }
    }
}

/// ISO 3888-1 section lengths (m): 1, 2 (change), 3, 4 (return), 5.
pub const ISO_3888_1_SECTIONS_M: [f64; 5] = [15.0, 30.0, 25.0, 25.0, 15.0];

impl DoubleLaneChange {
    /// Lane widths of sections 1, 3 and 5 (m): 1.1w+0.25, 1.2w+0.25, 1.3w+0.25.
    pub fn lane_widths(&self) -> [f64; 3] {
        let w = self.vehicle_width_m;
        [1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25]
    }

    /// Centre-line offset of section 3 (m): 3.5 + (w₃ − w₁)/2.
    pub fn centre_offset(&self) -> f64 {
        let [first, third, _] = self.lane_widths();
        3.5 + 0.5 * (third - first)
    }

    /// Start X of each of the five sections and the end of the last (m).
    pub fn section_starts(&self) -> [f64; 6] {
        let mut starts = [self.lead_in_m; 6];
        for i in 0..5 {
            starts[i + 1] = starts[i] + ISO_3888_1_SECTIONS_M[i];
        }
        starts
    }

    /// The reference centre line `y(x)`.
    pub fn centre_line(&self, x: f64) -> f64 {
        let s = self.section_starts();
        let offset = self.centre_offset();
        let half_cosine = |t: f64| 0.5 * (1.0 - (std::f64::consts::PI * t).cos());
        if x <= s[1] {
            0.0
        } else if x < s[2] {
            offset * half_cosine((x - s[1]) / (s[2] - s[1]))
        } else if x <= s[3] {
            offset
        } else if x < s[4] {
            offset * (1.0 - half_cosine((x - s[3]) / (s[4] - s[3])))
        } else {
            0.0
        }
    }
}

/// Slalom ("serpentine").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slalom {
    /// Entry (and target) speed (m/s). Default 60 km/h.
    pub entry_speed_mps: f64,
    /// Distance between cones (m). Default 18.
    pub cone_spacing_m: f64,
    /// Lateral amplitude of the path beside the cones (m). Default 1.5.
    pub amplitude_m: f64,
    /// Number of cones. Default 15.
    pub cone_count: u32,
    /// Straight before the slalom starts (m). Default 30.
    pub lead_in_m: f64,
}

impl Default for Slalom {
    fn default() -> Self {
        Self {
            entry_speed_mps: 60.0 / 3.6,
            cone_spacing_m: 18.0,
            amplitude_m: 1.5,
            cone_count: 15,
            lead_in_m: 30.0,
        }
    }
}

impl Slalom {
    /// X positions of the cones (m).
    pub fn cone_positions(&self) -> Vec<f64> {
        (0..self.cone_count)
            .map(|k| self.lead_in_m + self.cone_spacing_m * (0.5 + f64::from(k)))
            .collect()
    }

    /// The reference path `y(x)`.
    pub fn centre_line(&self, x: f64) -> f64 {
        let start = self.lead_in_m;
        let spacing = self.cone_spacing_m;
        let end = start + spacing * f64::from(self.cone_count);
        if x <= start || x >= end {
            return 0.0;
        }
        let smoothstep = |t: f64| {
            let t = t.clamp(0.0, 1.0);
            t * t * (3.0 - 2.0 * t)
        };
        let fade = smoothstep((x - start) / (0.5 * spacing)).min(smoothstep((end - x) / (0.5 * spacing)));
        self.amplitude_m * fade * (std::f64::consts::PI * (x - start) / spacing).sin()
    }
}

/// Constant-radius turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantRadius {
    /// Entry (and target) speed (m/s). Default 50 km/h.
    pub entry_speed_mps: f64,
    /// Turn radius (m). Default 40.
    pub radius_m: f64,
    /// Straight before the circle (m). Default 20.
    pub lead_in_m: f64,
}

impl Default for ConstantRadius {
    fn default() -> Self {
        Self {
            entry_speed_mps: 50.0 / 3.6,
            radius_m: 40.0,
            lead_in_m: 20.0,
        }
    }
}

/// Open-loop step steer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSteer {
    /// Entry (and target) speed (m/s). Default 80 km/h.
    pub entry_speed_mps: f64,
    /// Road-wheel angle after the step (rad). Default 2°.
    pub road_wheel_angle_rad: f64,
    /// Time of the step (s). Default 1.
    pub step_time_s: f64,
}

impl Default for StepSteer {
    fn default() -> Self {
        Self {
            entry_speed_mps: 80.0 / 3.6,
            road_wheel_angle_rad: 2f64.to_radians(),
            step_time_s: 1.0,
        }
    }
}

/// A manoeuvre with its parameters. [`FromStr`] gives the defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Manoeuvre {
    /// ISO 3888-1 double lane change (`double-lane-change`).
    DoubleLaneChange(DoubleLaneChange),
    /// Slalom / serpentine (`slalom`).
    Slalom(Slalom),
    /// Constant-radius turn (`constant-radius`).
    ConstantRadius(ConstantRadius),
    /// Open-loop step steer (`step-steer`).
    StepSteer(StepSteer),
}

impl Default for Manoeuvre {
    fn default() -> Self {
        Manoeuvre::DoubleLaneChange(DoubleLaneChange::default())
    }
}

impl Manoeuvre {
    /// The names accepted by [`FromStr`], also printed by [`fmt::Display`].
    pub const NAMES: &'static [&'static str] =
        &["double-lane-change", "slalom", "constant-radius", "step-steer"];

    /// The command-line name of this manoeuvre.
    pub fn name(&self) -> &'static str {
        match self {
            Manoeuvre::DoubleLaneChange(_) => "double-lane-change",
            Manoeuvre::Slalom(_) => "slalom",
            Manoeuvre::ConstantRadius(_) => "constant-radius",
            Manoeuvre::StepSteer(_) => "step-steer",
        }
    }

    /// Entry (and target) speed (m/s).
    pub fn entry_speed(&self) -> f64 {
        match self {
            Manoeuvre::DoubleLaneChange(m) => m.entry_speed_mps,
            Manoeuvre::Slalom(m) => m.entry_speed_mps,
            Manoeuvre::ConstantRadius(m) => m.entry_speed_mps,
            Manoeuvre::StepSteer(m) => m.entry_speed_mps,
        }
    }

    /// The same manoeuvre with another entry speed (m/s).
    pub fn with_entry_speed(mut self, speed_mps: f64) -> Self {
        match &mut self {
            Manoeuvre::DoubleLaneChange(m) => m.entry_speed_mps = speed_mps,
            Manoeuvre::Slalom(m) => m.entry_speed_mps = speed_mps,
            Manoeuvre::ConstantRadius(m) => m.entry_speed_mps = speed_mps,
            Manoeuvre::StepSteer(m) => m.entry_speed_mps = speed_mps,
        }
        self
    }

    /// Checks the manoeuvre's parameters.
    pub fn validate(&self) -> Result<(), SimError> {
        check_range(
            "manoeuvre.entry_speed_mps",
            self.entry_speed(),
            1e-3,
            150.0,
            "a finite speed > 0 and <= 150 (m/s; 80 km/h = 22.22 m/s)",
        )?;
        match self {
            Manoeuvre::DoubleLaneChange(m) => {
                check_range(
                    "double_lane_change.vehicle_width_m",
                    m.vehicle_width_m,
                    0.5,
                    3.0,
                    "a vehicle width in [0.5, 3] (m)",
                )?;
                check_non_negative(
                    "double_lane_change.lead_in_m",
                    m.lead_in_m,
                    "a finite distance >= 0 (m)",
                )
            }
            Manoeuvre::Slalom(m) => {
                check_positive(
                    "slalom.cone_spacing_m",
                    m.cone_spacing_m,
                    "a finite spacing > 0 (m)",
                )?;
                check_non_negative("slalom.amplitude_m", m.amplitude_m, "a finite amplitude >= 0 (m)")?;
                check_non_negative("slalom.lead_in_m", m.lead_in_m, "a finite distance >= 0 (m)")
            }
            Manoeuvre::ConstantRadius(m) => {
                check_range(
                    "constant_radius.radius_m",
                    m.radius_m,
                    3.0,
                    1e5,
                    "a radius in [3, 100000] (m)",
                )?;
                check_non_negative(
                    "constant_radius.lead_in_m",
                    m.lead_in_m,
                    "a finite distance >= 0 (m)",
                )
            }
            Manoeuvre::StepSteer(m) => {
                check_range(
                    "step_steer.road_wheel_angle_rad",
                    m.road_wheel_angle_rad,
                    -1.0,
                    1.0,
                    "a road-wheel angle in [-1, 1] (rad; 2° = 0.0349)",
                )?;
                check_non_negative("step_steer.step_time_s", m.step_time_s, "a finite time >= 0 (s)")
            }
        }
    }

    /// How the driver steers in this manoeuvre; `path_length` is the
    /// distance the reference path must cover (m).
    pub fn steering(&self, path_length: f64) -> Result<Steering, SimError> {
        let length = path_length.max(10.0);
        let path = match self {
            Manoeuvre::DoubleLaneChange(m) => {
                let m = *m;
                Path::from_graph(length.max(m.section_starts()[5]), PATH_STEP_M, move |x| {
                    m.centre_line(x)
                })
            }
            Manoeuvre::Slalom(m) => {
                let m = *m;
                let end = m.lead_in_m + m.cone_spacing_m * f64::from(m.cone_count);
                Path::from_graph(length.max(end), PATH_STEP_M, move |x| m.centre_line(x))
            }
            Manoeuvre::ConstantRadius(m) => {
                let lead_in = m.lead_in_m;
                let radius = m.radius_m;
                let arc = (length - lead_in).max(PATH_STEP_M);
                let count = (arc / PATH_STEP_M).ceil() as usize;
                let mut points = vec![[0.0, 0.0]];
                points.extend((0..=count).map(|i| {
                    let angle = (i as f64 * PATH_STEP_M).min(arc) / radius;
                    [lead_in + radius * angle.sin(), radius * (1.0 - angle.cos())]
                }));
                Path::from_points(points)
            }
            Manoeuvre::StepSteer(m) => {
                return Ok(Steering::Step {
                    start_s: m.step_time_s,
                    angle_rad: m.road_wheel_angle_rad,
                })
            }
        };
        path.map(Steering::FollowPath).ok_or(SimError::InvalidParameter {
            name: "manoeuvre.path_length",
            value: length,
            expected: "a path of finite positive length (check the manoeuvre geometry)",
        })
    }
}

impl fmt::Display for Manoeuvre {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Manoeuvre {
    type Err = SimError;
    fn from_str(text: &str) -> Result<Self, SimError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "double-lane-change" => Ok(Manoeuvre::DoubleLaneChange(DoubleLaneChange::default())),
            "slalom" => Ok(Manoeuvre::Slalom(Slalom::default())),
            "constant-radius" => Ok(Manoeuvre::ConstantRadius(ConstantRadius::default())),
            "step-steer" => Ok(Manoeuvre::StepSteer(StepSteer::default())),
            _ => Err(SimError::UnknownName {
                kind: "manoeuvre",
                given: text.to_string(),
                valid: Self::NAMES,
            }),
        }
    }
}

/// Everything that defines a truth run (except the sensor noise).
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The manoeuvre and its parameters.
    pub manoeuvre: Manoeuvre,
    /// Road friction μ (use [`Road::friction`] for the named roads). Default 0.9.
    pub friction: f64,
    /// The vehicle, with its body roll (SPEC §5.7).
    pub vehicle: VehicleParams,
    /// The Magic Formula shape constants and the relaxation length (SPEC §5.8).
    pub tyre: TyreShape,
    /// The driver.
    pub driver: DriverParams,
    /// Length of the run (s). Default 20.
    pub duration_s: f64,
    /// Output sample rate (Hz); must divide 10⁶ so that `t_us` is exact. Default 100.
    pub sample_rate_hz: u32,
    /// RK4 steps per output sample; the integration rate
    /// `sample_rate_hz · substeps` must be ≥ 1000 Hz. Default 10 (1 kHz).
    pub substeps: u32,
}

impl Default for Scenario {
    fn default() -> Self {
        Self::new(Manoeuvre::default(), Road::Dry)
    }
}

impl Scenario {
    /// A scenario with default vehicle, tyre, driver and timing.
    pub fn new(manoeuvre: Manoeuvre, road: Road) -> Self {
        Self {
            manoeuvre,
            friction: road.friction(),
            vehicle: VehicleParams::default(),
            tyre: TyreShape::default(),
            driver: DriverParams::default(),
            duration_s: 20.0,
            sample_rate_hz: 100,
            substeps: 10,
        }
    }

    /// The same scenario with another friction coefficient.
    pub fn with_friction(mut self, friction: f64) -> Self {
        self.friction = friction;
        self
    }

    /// The same scenario on a named road.
    pub fn with_road(self, road: Road) -> Self {
        self.with_friction(road.friction())
    }

    /// The same scenario with a rigid body (no roll, SPEC §5.7) and
    /// instantaneous tyre forces (relaxation length 0, SPEC §5.8): the
    /// simulator as it was before those effects, kinder than a real car.
    /// Together with [`crate::SensorConfig::ideal`] it reproduces that
    /// simulator's output bit for bit (SPEC §5.10).
    pub fn ideal(mut self) -> Self {
        self.vehicle.roll = RollParams::rigid();
        self.tyre.relaxation_length = 0.0;
        self
    }

    /// The integration step `1 / (sample_rate_hz · substeps)` (s).
    pub fn integration_step_s(&self) -> f64 {
        1.0 / (f64::from(self.sample_rate_hz) * f64::from(self.substeps))
    }

    /// Number of output samples: `round(duration · rate)`.
    pub fn sample_count(&self) -> usize {
        (self.duration_s * f64::from(self.sample_rate_hz)).round() as usize
    }

    /// Sample period in microseconds.
    pub fn sample_period_us(&self) -> i64 {
        1_000_000 / i64::from(self.sample_rate_hz.max(1))
    }

    /// Checks everything (vehicle, tyre, driver, manoeuvre, friction,
    /// timing, and that the relaxation and roll are slow enough for the
    /// integration step).
    pub fn validate(&self) -> Result<(), SimError> {
        self.vehicle.validate()?;
        self.tyre.validate()?;
        self.driver.validate()?;
        self.manoeuvre.validate()?;
        check_range(
            "scenario.friction",
            self.friction,
            1e-3,
            2.0,
            "a friction coefficient > 0 and <= 2 (dry 0.9, wet 0.5, snow 0.3)",
        )?;
        check_range(
            "scenario.duration_s",
            self.duration_s,
            1e-3,
            86_400.0,
            "a finite duration > 0 and <= 86400 (s)",
        )?;
        let rate = self.sample_rate_hz;
        if rate == 0 || 1_000_000 % rate != 0 {
            return Err(SimError::InvalidParameter {
                name: "scenario.sample_rate_hz",
                value: f64::from(rate),
                expected: "a rate that divides 1000000 exactly (e.g. 50, 100, 200, 1000 Hz)",
            });
        }
        if self.substeps == 0 || u64::from(rate) * u64::from(self.substeps) < 1000 {
            return Err(SimError::InvalidParameter {
                name: "scenario.substeps",
                value: f64::from(self.substeps),
                expected: "a count with sample_rate_hz * substeps >= 1000 (RK4 at >= 1 kHz)",
            });
        }
        if self.sample_count() == 0 {
            return Err(SimError::InvalidParameter {
                name: "scenario.duration_s",
                value: self.duration_s,
                expected: "a duration of at least one sample period",
            });
        }
        self.validate_fast_modes()
    }

    /// The tyre relaxation (rate u/σ, with margin 2 on the entry speed) and
    /// the roll mode must each be resolved by the RK4 step: rate·dt ≤ 1.
    fn validate_fast_modes(&self) -> Result<(), SimError> {
        let dt = self.integration_step_s();
        let relaxation = self.tyre.relaxation_length;
        if relaxation > 0.0 && 2.0 * self.manoeuvre.entry_speed() * dt > relaxation {
            return Err(SimError::InvalidParameter {
                name: "tyre.relaxation_length",
                value: relaxation,
                expected: "0 or at least 2·entry speed·integration step (m), so that RK4 resolves                            the force lag σ/u; raise substeps or lengthen the relaxation",
            });
        }
        let roll = &self.vehicle.roll;
        if !roll.is_rigid() && roll.fastest_rate() * dt > 1.0 {
            return Err(SimError::InvalidParameter {
                name: "vehicle.roll.roll_inertia",
                value: roll.roll_inertia,
                expected: "a roll inertia for which (c_φ/I_φ + √((k_φ − m_s·g·h')/I_φ))·dt <= 1,                            so that RK4 resolves the roll mode; raise substeps or the inertia",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_errors_list_valid_names() {
        for name in Manoeuvre::NAMES {
            let manoeuvre: Manoeuvre = name.parse().unwrap();
            assert_eq!(manoeuvre.to_string(), *name);
        }
        for name in Road::NAMES {
            let road: Road = name.parse().unwrap();
            assert_eq!(road.to_string(), *name);
        }
        let error = "lane-change".parse::<Manoeuvre>().unwrap_err().to_string();
        assert!(error.contains("double-lane-change, slalom, constant-radius, step-steer"));
        let error = "ice".parse::<Road>().unwrap_err().to_string();
        assert!(error.contains("dry, wet, snow"), "{error}");
        assert_eq!("Snow".parse::<Road>().unwrap().friction(), 0.3);
    }

    #[test]
    fn double_lane_change_geometry() {
        let dlc = DoubleLaneChange::default();
        let [first, third, fifth] = dlc.lane_widths();
        assert!((first - 2.23).abs() < 1e-12);
        assert!((third - 2.41).abs() < 1e-12);
        assert!((fifth - 2.59).abs() < 1e-12);
        assert!((dlc.centre_offset() - 3.59).abs() < 1e-12);
        let starts = dlc.section_starts();
        assert_eq!(starts, [30.0, 45.0, 75.0, 100.0, 125.0, 140.0]);
        assert_eq!(dlc.centre_line(40.0), 0.0);
        assert!((dlc.centre_line(80.0) - 3.59).abs() < 1e-12);
        assert!((dlc.centre_line(60.0) - 1.795).abs() < 1e-9);
        assert_eq!(dlc.centre_line(130.0), 0.0);
    }

    #[test]
    fn slalom_passes_cones_at_full_amplitude_alternately() {
        let slalom = Slalom::default();
        let cones = slalom.cone_positions();
        assert_eq!(cones.len(), 15);
        for (k, x) in cones.iter().enumerate() {
            let expected = if k % 2 == 0 { 1.5 } else { -1.5 };
            assert!((slalom.centre_line(*x) - expected).abs() < 1e-9, "cone {k}");
        }
        assert_eq!(slalom.centre_line(10.0), 0.0);
    }

    #[test]
    fn scenario_validation_rejects_bad_values() {
        assert!(Scenario::default().validate().is_ok());
        let bad = Scenario::default().with_friction(0.0);
        assert!(bad.validate().unwrap_err().to_string().contains("friction"));
        let bad = Scenario {
            manoeuvre: Manoeuvre::default().with_entry_speed(-3.0),
            ..Scenario::default()
        };
        assert!(bad.validate().is_err());
        let bad = Scenario {
            sample_rate_hz: 3,
            ..Scenario::default()
        };
        assert!(bad.validate().is_err());
        let bad = Scenario {
            substeps: 2,
            ..Scenario::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("1000"));
        let bad = Scenario {
            duration_s: f64::NAN,
            ..Scenario::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn relaxation_and_roll_must_be_resolved_by_the_step() {
        // 80 km/h at 1 kHz: σ must be at least 2·22.2·0.001 ≈ 0.044 m.
        let mut scenario = Scenario::default();
        scenario.tyre.relaxation_length = 0.03;
        let error = scenario.validate().unwrap_err().to_string();
        assert!(error.contains("tyre.relaxation_length"), "{error}");
        scenario.substeps = 20;
        assert!(scenario.validate().is_ok());
        let mut scenario = Scenario::default();
        scenario.vehicle.roll.roll_inertia = 0.5;
        let error = scenario.validate().unwrap_err().to_string();
        assert!(error.contains("vehicle.roll.roll_inertia"), "{error}");
        // A rigid body has no roll mode to resolve; σ = 0 has no lag.
        let ideal = Scenario {
            vehicle: VehicleParams {
                roll: RollParams {
                    roll_inertia: 0.5,
                    ..RollParams::rigid()
                },
                ..VehicleParams::default()
            },
            ..Scenario::default().ideal()
        };
        assert!(ideal.validate().is_ok());
        assert_eq!(ideal.tyre.relaxation_length, 0.0);
    }
}
