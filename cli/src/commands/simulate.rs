//! `sideslip simulate`: a simulated fleet's sample log with truth columns.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_sim::{fleet_vehicle, simulate_truth, write_csv};

use super::ScenarioArgs;

/// Options of `sideslip simulate`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Number of vehicles; each gets its own sensor noise.
    #[arg(long, default_value_t = 1)]
    pub vehicles: u64,
    /// Vehicle-id prefix; ids are PREFIX-0000, PREFIX-0001, …
    #[arg(long, default_value = "sim")]
    pub id_prefix: String,
    /// Output CSV file ("-" for standard output).
    #[arg(long, default_value = "-")]
    pub out: PathBuf,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    if args.vehicles == 0 {
        return Err("--vehicles must be at least 1".into());
    }
    let (scenario, sensors) = args.scenario.build()?;
    let truth = simulate_truth(&scenario).map_err(|e| e.to_string())?;
    let runs = (0..args.vehicles)
        .map(|k| fleet_vehicle(&truth, &sensors, &args.id_prefix, args.scenario.seed, k))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let sink: Box<dyn Write> = if args.out.as_os_str() == "-" {
        Box::new(std::io::stdout().lock())
    } else {
        let file =
            File::create(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
        Box::new(file)
    };
    let mut out = BufWriter::new(sink);
    write_csv(&mut out, &runs)
        .and_then(|()| out.flush())
        .map_err(|e| format!("cannot write {}: {e}", args.out.display()))?;
    if args.out.as_os_str() != "-" {
        let samples: usize = runs.iter().map(|r| r.samples.len()).sum();
        eprintln!(
            "wrote {} vehicles, {samples} samples to {}",
            runs.len(),
            args.out.display()
        );
    }
    Ok(())
}
