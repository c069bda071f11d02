//! The demo's simulated fleet: per car its manoeuvre and its samples with
//! truth, car `i` driving `MANOEUVRES[i % 4]` with its own sensor noise.

use sideslip_sim::{fleet_vehicle, simulate_truth, Manoeuvre, NoiseModel, Road, Run, Scenario, SensorConfig};

use super::Args;

/// The four manoeuvres the fleet drives, car `i` driving `MANOEUVRES[i % 4]`.
pub const MANOEUVRES: [&str; 4] = ["double-lane-change", "slalom", "constant-radius", "step-steer"];

/// The simulated fleet.
pub struct Fleet {
    /// Per car, its samples with truth.
    pub runs: Vec<Run>,
    /// Per car, its index into [`MANOEUVRES`].
    pub manoeuvre_of: Vec<usize>,
    /// The sample period, µs.
    pub period_us: i64,
}

impl Fleet {
    /// Simulates the fleet `args` describe.
    pub fn simulate(args: &Args) -> Result<Self, String> {
        let noise: NoiseModel = args.noise.parse().map_err(|e| format!("--noise: {e}"))?;
        let sensors = SensorConfig::new(noise);
        let mut truths = Vec::new();
        for name in MANOEUVRES {
            let mut manoeuvre: Manoeuvre = name.parse().map_err(|e| format!("{e}"))?;
            if name == "slalom" {
                // Within the tyres' grip, as in the experiments.
                manoeuvre = manoeuvre.with_entry_speed(sideslip_experiments::SLALOM_SPEED);
            }
            let mut scenario = Scenario::new(manoeuvre, Road::Dry);
            scenario.duration_s = args.duration;
            scenario.sample_rate_hz = args.rate;
            scenario.validate().map_err(|e| e.to_string())?;
            truths.push(simulate_truth(&scenario).map_err(|e| e.to_string())?);
        }
        let mut runs = Vec::with_capacity(args.vehicles);
        let mut manoeuvre_of = Vec::with_capacity(args.vehicles);
        for index in 0..args.vehicles {
            let which = index % MANOEUVRES.len();
            let run = fleet_vehicle(&truths[which], &sensors, "demo", args.seed, index as u64)
                .map_err(|e| e.to_string())?;
            runs.push(run);
            manoeuvre_of.push(which);
        }
        Ok(Self {
            runs,
            manoeuvre_of,
            period_us: 1_000_000 / i64::from(args.rate),
        })
    }

    /// The most samples of any car.
    pub fn steps(&self) -> usize {
        self.runs.iter().map(|r| r.samples.len()).max().unwrap_or(0)
    }
}
