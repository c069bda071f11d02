//! `sideslip-client state [VEHICLE|--all]`: the latest estimate and filter
//! health of one vehicle, or a table of every vehicle.

use clap::Args;
use sideslip_client::{Client, Error, VehicleId};

use crate::failure::Failure;
use crate::output;

/// Arguments of `state`.
#[derive(Debug, Args)]
pub struct StateArgs {
    /// The vehicle.
    #[arg(
        value_name = "VEHICLE",
        required_unless_present = "all",
        conflicts_with = "all"
    )]
    pub vehicle: Option<VehicleId>,
    /// Every vehicle of every instance.
    #[arg(long)]
    pub all: bool,
}

/// Runs `state`.
pub async fn run(client: &Client, args: StateArgs, json: bool) -> Result<(), Failure> {
    match args.vehicle {
        Some(vehicle) => {
            let state = client.state(&vehicle).await?;
            if json {
                output::print_json_pretty(&state);
            } else {
                print!("{}", output::state_detail(&state));
            }
        }
        None => {
            let states = client.states().await?;
            if states.is_empty() && client.instances().await?.is_empty() {
                // An empty answer from nobody: say so rather than "no vehicles".
                return Err(Error::Timeout {
                    what: "states of all vehicles".to_owned(),
                    endpoints: client.client_config().endpoints.clone(),
                    prefix: client.client_config().prefix.to_string(),
                    timeout: client.client_config().query_timeout,
                }
                .into());
            }
            if json {
                output::print_json_pretty(&states);
            } else if states.is_empty() {
                println!("no vehicles yet");
            } else {
                print!("{}", output::state_table(&states));
            }
        }
    }
    Ok(())
}
