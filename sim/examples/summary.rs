//! Prints, for every manoeuvre on every road, the peaks of the truth run
//! (|β|, |a_y|, |r|, |φ|, path deviation, speed range), and optionally
//! writes one run as a sample-log CSV:
//!
//! `cargo run -p sideslip-sim --example summary [ideal] [manoeuvre road noise seed > run.csv]`
//!
//! `ideal` switches off roll, tyre relaxation and the a_y bias (SPEC §5.10).

use sideslip_sim::{simulate, simulate_truth, write_csv, Manoeuvre, Road, Scenario, SensorConfig};

fn main() {
    if let Err(error) = run() {
        eprintln!("error: {error}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let ideal = args.first().is_some_and(|first| first == "ideal");
    if ideal {
        args.remove(0);
    }
    let configure = |scenario: Scenario| if ideal { scenario.ideal() } else { scenario };
    if let [manoeuvre, road, noise, seed] = args.as_slice() {
        let scenario = configure(Scenario::new(manoeuvre.parse()?, road.parse()?));
        let sensors = SensorConfig::new(noise.parse()?);
        let sensors = if ideal { sensors.ideal() } else { sensors };
        let run = simulate(&scenario, &sensors, "sim-1", seed.parse()?)?;
        write_csv(&mut std::io::stdout().lock(), &[run])?;
        return Ok(());
    }
    println!("manoeuvre          road  max|beta|  max|ay|  max|r|  max|roll|deg  max|dev|  speed min..max");
    for name in Manoeuvre::NAMES {
        for road in [Road::Dry, Road::Wet, Road::Snow] {
            let scenario = configure(Scenario::new(name.parse()?, road));
            let truth = simulate_truth(&scenario)?;
            let max_yaw_rate = truth
                .samples
                .iter()
                .map(|s| s.state.yaw_rate.abs())
                .fold(0.0, f64::max);
            let (low, high) = truth.samples.iter().fold((f64::MAX, f64::MIN), |(l, h), s| {
                (l.min(s.state.speed), h.max(s.state.speed))
            });
            println!(
                "{name:<18} {road:<5} {:>8.4}  {:>7.3}  {:>6.3}  {:>12.2}  {:>7.3}  {low:.2}..{high:.2}",
                truth.max_abs_sideslip(),
                truth.max_abs_ay(),
                max_yaw_rate,
                truth.max_abs_roll_angle().to_degrees(),
                truth.max_abs_lateral_deviation(),
            );
        }
    }
    Ok(())
}
