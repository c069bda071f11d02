//! The sideslip estimation service as a library: the Zenoh service
//! ([`serve`]), the Zenoh session configuration it builds
//! ([`zenoh_config`]) and the access-control rules by role ([`acl`]).
//!
//! The `sideslip` binary's `serve` command is a thin shell around
//! [`serve::Server`]; `sideslip demo`, the load benchmark and the tests run
//! the same server in-process:
//!
//! ```no_run
//! use sideslip_service::serve::{ServeConfig, Server};
//! # async fn run() -> Result<(), Box<dyn std::error::Error>> {
//! let mut config = ServeConfig::default();
//! config.listen = vec!["tcp/127.0.0.1:7448".into()];
//! config.db = std::env::temp_dir().join("sideslip-example.redb");
//! let server = Server::start(config).await?; // ready: subscriber, queryables, token declared
//! println!("{} samples in so far", server.status().samples_in);
//! server.shutdown().await?; // drain, publish, checkpoint, close
//! # Ok(()) }
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod acl;
pub mod serve;
pub mod zenoh_config;
