//! `sideslip-client watch [VEHICLE|--all] [--events]`: prints estimates
//! (and events) as the service publishes them, until Ctrl-C or `--count`.

use clap::Args;
use serde_json::json;
use sideslip_client::{Client, VehicleId};

use crate::failure::Failure;
use crate::output;

/// Arguments of `watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// The vehicle to watch.
    #[arg(
        value_name = "VEHICLE",
        required_unless_present = "all",
        conflicts_with = "all"
    )]
    pub vehicle: Option<VehicleId>,
    /// Watch every vehicle.
    #[arg(long)]
    pub all: bool,
    /// Print events (resets, rejections, config changes, …) too.
    #[arg(long)]
    pub events: bool,
    /// Stop after this many estimates and events.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
}

/// Runs `watch`.
pub async fn run(client: &Client, args: WatchArgs, json: bool) -> Result<(), Failure> {
    let vehicle = args.vehicle.as_ref();
    let estimates = client.subscribe_estimates(vehicle).await?;
    let events = match args.events {
        true => Some(client.subscribe_events(vehicle).await?),
        false => None,
    };
    eprintln!(
        "sideslip-client: watching {} on {}; Ctrl-C to stop",
        vehicle.map_or_else(|| "all vehicles".to_owned(), |v| v.to_string()),
        client.client_config().endpoints.join(", ")
    );
    let mut printed: u64 = 0;
    let reached = |printed: u64| args.count.is_some_and(|n| printed >= n);
    let interrupted = tokio::signal::ctrl_c();
    tokio::pin!(interrupted);
    while !reached(printed) {
        tokio::select! {
            _ = &mut interrupted => return Ok(()),
            received = estimates.recv() => match received {
                None => break,
                Some(Err(e)) => eprintln!("sideslip-client: skipping a message: {e}"),
                Some(Ok((id, batch))) => {
                    for e in &batch.estimates {
                        if reached(printed) {
                            break;
                        }
                        if json {
                            output::print_json_line(&json!({"vehicle_id": id, "estimate": e}));
                        } else {
                            println!("{}", output::estimate_line(id.as_str(), e));
                        }
                        printed += 1;
                    }
                }
            },
            received = async { events.as_ref()?.recv().await }, if events.is_some() => match received {
                None => break,
                Some(Err(e)) => eprintln!("sideslip-client: skipping a message: {e}"),
                Some(Ok((id, event))) => {
                    if json {
                        output::print_json_line(&json!({"vehicle_id": id, "event": event}));
                    } else {
                        println!("{}", output::event_line(id.as_str(), &event));
                    }
                    printed += 1;
                }
            },
        }
    }
    Ok(())
}
