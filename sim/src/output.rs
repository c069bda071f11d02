//! The output of a simulated vehicle (SPEC §3, §7): [`Run`] and
//! [`SimSample`] in memory, vehicle-id validation, and the sample-log CSV
//! writer (`vehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed`,
//! time in seconds with six decimals, floats printed so that they round-trip;
//! a non-finite value is written as an empty field, i.e. an absent channel).

use crate::error::SimError;
use std::io::{self, Write};

/// The header line of the sample-log CSV with truth columns (SPEC §7).
pub const CSV_HEADER: &str = "vehicle_id,t,steer,ax,yaw_rate,ay,speed,true_yaw_rate,true_beta,true_speed";

/// Longest vehicle id (bytes, SPEC §7).
pub const MAX_VEHICLE_ID_BYTES: usize = 128;

/// Checks a vehicle id: 1–128 bytes of `[A-Za-z0-9._-]` (SPEC §7).
pub fn validate_vehicle_id(id: &str) -> Result<(), SimError> {
    let reason = if id.is_empty() {
        Some("it is empty".to_string())
    } else if id.len() > MAX_VEHICLE_ID_BYTES {
        Some(format!("it is {} bytes long (at most 128)", id.len()))
    } else {
        id.chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
            .map(|c| format!("it contains the character {c:?}"))
    };
    match reason {
        None => Ok(()),
        Some(reason) => Err(SimError::InvalidVehicleId {
            id: id.to_string(),
            reason,
        }),
    }
}

/// One sensor sample with its truth (SPEC §2, §7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSample {
    /// Time since the start of the run (µs); the first sample is at 0.
    pub t_us: i64,
    /// Measured hand-wheel angle δ·steering_ratio (rad).
    pub steer: f64,
    /// Measured longitudinal acceleration `u̇ − v·r` (m/s²).
    pub ax: f64,
    /// Measured yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Measured lateral acceleration: the body-fixed reading
    /// `(v̇ + u·r)·cos φ + g·sin φ` plus bias and noise (m/s², SPEC §5.5, §5.7, §5.9).
    pub ay: f64,
    /// Measured longitudinal speed (m/s).
    pub speed: f64,
    /// True yaw rate r (rad/s).
    pub true_yaw_rate: f64,
    /// True sideslip at the centre of mass β (rad).
    pub true_beta: f64,
    /// True longitudinal speed u (m/s).
    pub true_speed: f64,
}

impl SimSample {
    /// The sample's values after its time, in the CSV's column order (SPEC
    /// §7): steer, ax, yaw_rate, ay, speed, then the three truths.
    pub fn csv_values(&self) -> [f64; 8] {
        [
            self.steer,
            self.ax,
            self.yaw_rate,
            self.ay,
            self.speed,
            self.true_yaw_rate,
            self.true_beta,
            self.true_speed,
        ]
    }
}

/// One vehicle's simulated sample log.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The vehicle id (validated by [`Run::new`]).
    pub vehicle_id: String,
    /// The samples, in time order at the scenario's sample rate.
    pub samples: Vec<SimSample>,
}

impl Run {
    /// A run with a validated vehicle id.
    pub fn new(vehicle_id: &str, samples: Vec<SimSample>) -> Result<Self, SimError> {
        validate_vehicle_id(vehicle_id)?;
        Ok(Self {
            vehicle_id: vehicle_id.to_string(),
            samples,
        })
    }

    /// Writes this run's rows (no header) to `writer`. Fails with
    /// `InvalidInput` if the vehicle id is invalid.
    pub fn write_csv_rows<W: Write>(&self, writer: &mut W) -> io::Result<()> {
        validate_vehicle_id(&self.vehicle_id)
            .map_err(|error| io::Error::new(io::ErrorKind::InvalidInput, error))?;
        for sample in &self.samples {
            write!(writer, "{},{}", self.vehicle_id, format_time_us(sample.t_us))?;
            for value in sample.csv_values() {
                if value.is_finite() {
                    write!(writer, ",{value}")?;
                } else {
                    writer.write_all(b",")?;
                }
            }
            writer.write_all(b"\n")?;
        }
        Ok(())
    }
}

/// Formats microseconds as seconds with exactly six decimals (`12.340000`,
/// `-0.000001`).
pub fn format_time_us(t_us: i64) -> String {
    let sign = if t_us < 0 { "-" } else { "" };
    let magnitude = t_us.unsigned_abs();
    format!("{sign}{}.{:06}", magnitude / 1_000_000, magnitude % 1_000_000)
}

/// Writes the header line to `writer`.
pub fn write_csv_header<W: Write>(writer: &mut W) -> io::Result<()> {
    writer.write_all(CSV_HEADER.as_bytes())?;
    writer.write_all(b"\n")
}

/// Writes a complete sample-log CSV (header, then every run's rows in order).
pub fn write_csv<W: Write>(writer: &mut W, runs: &[Run]) -> io::Result<()> {
    write_csv_header(writer)?;
    for run in runs {
        run.write_csv_rows(writer)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_us: i64) -> SimSample {
        SimSample {
            t_us,
            steer: 0.1,
            ax: -0.25,
            yaw_rate: 1.0 / 3.0,
            ay: 2.5e-10,
            speed: 80.0 / 3.6,
            true_yaw_rate: 0.3,
            true_beta: -0.01,
            true_speed: 22.0,
        }
    }

    #[test]
    fn vehicle_ids_are_validated() {
        for good in ["a", "car-1", "EU_fleet.42", &"x".repeat(128)] {
            assert!(validate_vehicle_id(good).is_ok(), "{good}");
        }
        for bad in ["", "car 1", "car/1", "car*", "é", &"x".repeat(129)] {
            let error = validate_vehicle_id(bad).unwrap_err().to_string();
            assert!(error.contains("[A-Za-z0-9._-]"), "{error}");
        }
        assert!(Run::new("bad id", Vec::new()).is_err());
    }

    #[test]
    fn csv_header_and_rows_round_trip() {
        let run = Run::new("car-1", vec![sample(0), sample(10_000), sample(1_234_567_890)]).unwrap();
        let mut bytes = Vec::new();
        write_csv(&mut bytes, std::slice::from_ref(&run)).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], CSV_HEADER);
        assert_eq!(lines.len(), 4);
        assert!(lines[1].starts_with("car-1,0.000000,0.1,-0.25,"));
        assert!(lines[2].starts_with("car-1,0.010000,"));
        assert!(lines[3].starts_with("car-1,1234.567890,"));
        let fields: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(fields.len(), 10);
        let parsed: Vec<f64> = fields[2..].iter().map(|f| f.parse().unwrap()).collect();
        let original = run.samples[0];
        assert_eq!(
            parsed,
            vec![
                original.steer,
                original.ax,
                original.yaw_rate,
                original.ay,
                original.speed,
                original.true_yaw_rate,
                original.true_beta,
                original.true_speed
            ]
        );
    }

    #[test]
    fn non_finite_values_are_written_as_absent_and_bad_ids_refused() {
        let mut broken = sample(0);
        broken.yaw_rate = f64::NAN;
        let run = Run::new("v", vec![broken]).unwrap();
        let mut bytes = Vec::new();
        run.write_csv_rows(&mut bytes).unwrap();
        let line = String::from_utf8(bytes).unwrap();
        assert_eq!(line.split(',').nth(4), Some(""));
        let invalid = Run {
            vehicle_id: "no spaces".into(),
            samples: vec![sample(0)],
        };
        let error = invalid.write_csv_rows(&mut Vec::new()).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn time_formatting() {
        assert_eq!(format_time_us(0), "0.000000");
        assert_eq!(format_time_us(19_990_000), "19.990000");
        assert_eq!(format_time_us(-1), "-0.000001");
        assert_eq!(format_time_us(1), "0.000001");
    }
}
