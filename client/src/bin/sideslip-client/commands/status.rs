//! `sideslip-client status`: counters, vehicles, version and uptime of
//! every service instance.

use clap::Args;
use sideslip_client::Client;

use crate::failure::Failure;
use crate::output;

/// Arguments of `status` (only the global flags).
#[derive(Debug, Args)]
pub struct StatusArgs {}

/// Runs `status`.
pub async fn run(client: &Client, _args: StatusArgs, json: bool) -> Result<(), Failure> {
    let statuses = client.status().await?;
    if json {
        output::print_json_pretty(&statuses);
    } else {
        for (i, status) in statuses.iter().enumerate() {
            if i > 0 {
                println!();
            }
            print!("{}", output::status_block(status));
        }
    }
    Ok(())
}
