//! One module per `sideslip` subcommand.

pub mod acl;
pub mod batch;
pub mod bench;
pub mod compare;
pub mod demo;
pub mod evaluate;
pub mod experiments;
pub mod repartition;
pub mod router;
pub mod serve;
pub mod simulate;

use clap::Args as ClapArgs;
use sideslip_sim::{Manoeuvre, Road, Scenario, SensorConfig};

/// The scenario options shared by the commands that simulate.
#[derive(ClapArgs, Debug)]
pub struct ScenarioArgs {
    /// Manoeuvre: double-lane-change, slalom, constant-radius or step-steer.
    #[arg(long, default_value = "double-lane-change")]
    pub manoeuvre: String,
    /// Entry speed in km/h (default: the manoeuvre's own, 80 for the double
    /// lane change, 60 for the slalom).
    #[arg(long)]
    pub speed: Option<f64>,
    /// Road: dry (μ 0.9), wet (0.5) or snow (0.3).
    #[arg(long, default_value = "dry")]
    pub road: String,
    /// Road friction μ, overriding --road.
    #[arg(long)]
    pub mu: Option<f64>,
    /// Sensor noise: gaussian, contaminated, student-t, impulsive or wheel-slip.
    #[arg(long, default_value = "contaminated")]
    pub noise: String,
    /// Base seed; every run is reproducible from it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl ScenarioArgs {
    /// The scenario and sensor model these options describe.
    pub fn build(&self) -> Result<(Scenario, SensorConfig), String> {
        let mut manoeuvre: Manoeuvre = self.manoeuvre.parse().map_err(|e| format!("--manoeuvre: {e}"))?;
        if let Some(kmh) = self.speed {
            manoeuvre = manoeuvre.with_entry_speed(kmh / 3.6);
        }
        let road: Road = self.road.parse().map_err(|e| format!("--road: {e}"))?;
        let mut scenario = Scenario::new(manoeuvre, road);
        if let Some(mu) = self.mu {
            scenario = scenario.with_friction(mu);
        }
        scenario.validate().map_err(|e| e.to_string())?;
        let sensors = SensorConfig::new(self.noise.parse().map_err(|e| format!("--noise: {e}"))?);
        sensors.validate().map_err(|e| e.to_string())?;
        Ok((scenario, sensors))
    }
}

/// A free TCP port on the loopback interface.
pub fn free_port() -> Result<u16, String> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|addr| addr.port())
        .map_err(|e| format!("cannot find a free loopback port: {e}"))
}
