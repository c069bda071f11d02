//! The service over real Zenoh sessions on loopback: estimates equal the
//! in-process tracker's bit for bit, config get/set and validation, every
//! kind of bad input counted by reason while other vehicles are served,
//! admission failures reported by their real cause, config sets persisted
//! before they are acknowledged, a clock policy that locks no vehicle out,
//! restarts that resume from the checkpoint bit-identically, estimates
//! that a recovery query gets resent, the metrics and probes endpoint, and
//! access control by role (users and the rules of `sideslip acl`). The
//! `sideslip serve` process itself is tested in the `sideslip` crate
//! (`cli/tests/serve_process.rs`).

mod acl;
mod admission;
mod augment;
mod clock;
mod common;
mod config;
mod estimates;
mod eviction;
mod fleet;
mod inputs;
mod metrics;
mod overload;
mod recovery;
mod restart;
