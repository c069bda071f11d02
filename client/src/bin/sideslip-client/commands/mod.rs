//! One module per subcommand: its arguments and its `run`.

pub mod config;
pub mod replay;
pub mod state;
pub mod status;
pub mod watch;
