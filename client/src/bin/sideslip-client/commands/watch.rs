//! `sideslip-client watch [VEHICLE|--all] [--events] [--fleet]`: prints
//! estimates (and events) as the service publishes them, until Ctrl-C or
//! `--count`; with `--fleet`, those of vehicles on the shard keys.

use clap::Args;
use serde_json::json;
use sideslip_client::{
    Client, Estimate, Event, FleetEvents, FleetSubscriber, FleetSubscriberOptions, ShardSet, Subscription,
    VehicleId, DEFAULT_SHARD_COUNT,
};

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
    /// Watch vehicles that publish on the shard keys (through a fleet
    /// gateway, e.g. `replay --fleet`): the fleet estimate batches of the
    /// vehicle's shard, or of --shards, or of every shard.
    #[arg(long)]
    pub fleet: bool,
    /// With --fleet: only these shards, e.g. `0-127`, `3,7` or `1/2`.
    #[arg(long, value_name = "SET", requires = "fleet")]
    pub shards: Option<String>,
    /// With --fleet: the deployment's number of shards (the service's).
    #[arg(long, value_name = "S", default_value_t = DEFAULT_SHARD_COUNT, requires = "fleet",
          value_parser = clap::value_parser!(u32).range(1..))]
    pub shard_count: u32,
}

/// The estimates and events to print: per-vehicle keys or shard keys.
enum Streams {
    Vehicles {
        estimates: Subscription<sideslip_client::EstimateBatch>,
        events: Option<Subscription<Event>>,
    },
    Fleet {
        estimates: FleetSubscriber,
        events: Option<FleetEvents>,
        vehicle: Option<VehicleId>,
    },
}

impl Streams {
    async fn open(client: &Client, args: &WatchArgs) -> Result<Streams, Failure> {
        let vehicle = args.vehicle.as_ref();
        if !args.fleet {
            return Ok(Streams::Vehicles {
                estimates: client.subscribe_estimates(vehicle).await?,
                events: match args.events {
                    true => Some(client.subscribe_events(vehicle).await?),
                    false => None,
                },
            });
        }
        let shards = match &args.shards {
            Some(text) => {
                Some(ShardSet::parse(text, args.shard_count).map_err(|e| Failure::Input(e.to_string()))?)
            }
            None => None,
        };
        let options = FleetSubscriberOptions {
            shard_count: Some(args.shard_count),
            shards,
            vehicles: vehicle.map(|v| vec![v.clone()]),
        };
        Ok(Streams::Fleet {
            estimates: FleetSubscriber::new(client, options).await?,
            events: match args.events {
                true => Some(FleetEvents::new(client).await?),
                false => None,
            },
            vehicle: vehicle.cloned(),
        })
    }

    fn has_events(&self) -> bool {
        matches!(
            self,
            Streams::Vehicles { events: Some(_), .. } | Streams::Fleet { events: Some(_), .. }
        )
    }

    async fn estimates(&self) -> Option<sideslip_client::Result<(VehicleId, Vec<Estimate>)>> {
        match self {
            Streams::Vehicles { estimates, .. } => {
                Some(estimates.recv().await?.map(|(id, batch)| (id, batch.estimates)))
            }
            Streams::Fleet { estimates, .. } => estimates.recv().await,
        }
    }

    /// The next event (of the watched vehicle, if one is); never returns without one.
    async fn events(&self) -> Option<sideslip_client::Result<(VehicleId, Event)>> {
        match self {
            Streams::Vehicles { events, .. } => events.as_ref()?.recv().await,
            Streams::Fleet { events, vehicle, .. } => loop {
                let received = events.as_ref()?.recv().await?;
                match (&received, vehicle) {
                    (Ok((id, _)), Some(wanted)) if id != wanted => continue,
                    _ => return Some(received),
                }
            },
        }
    }
}

/// Runs `watch`.
pub async fn run(client: &Client, args: WatchArgs, json: bool) -> Result<(), Failure> {
    let vehicle = args.vehicle.as_ref();
    let streams = Streams::open(client, &args).await?;
    eprintln!(
        "sideslip-client: watching {}{} on {}; Ctrl-C to stop",
        vehicle.map_or_else(|| "all vehicles".to_owned(), |v| v.to_string()),
        if args.fleet { " on the shard keys" } else { "" },
        client.client_config().endpoints.join(", ")
    );
    let mut printed: u64 = 0;
    let reached = |printed: u64| args.count.is_some_and(|n| printed >= n);
    let interrupted = tokio::signal::ctrl_c();
    tokio::pin!(interrupted);
    while !reached(printed) {
        tokio::select! {
            _ = &mut interrupted => return Ok(()),
            received = streams.estimates() => match received {
                None => break,
                Some(Err(e)) => eprintln!("sideslip-client: skipping a message: {e}"),
                Some(Ok((id, estimates))) => {
                    for e in &estimates {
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
            received = streams.events(), if streams.has_events() => match received {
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
