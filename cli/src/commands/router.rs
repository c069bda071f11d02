//! `sideslip router`: a bare Zenoh router (the same zenoh crate as the
//! service) until SIGINT or SIGTERM, for deployments where the service, the
//! vehicles and the backends are all clients of one router
//! (`docs/DEPLOY.md`, "A separate router"), and for the tests that restart
//! the router under a running service.
//!
//! Options come from Zenoh's defaults, then the `--config` file (Zenoh's
//! JSON5 configuration format), then the flags; the mode is always
//! `router` and multicast scouting always off. When ready it prints exactly
//! one line on stdout, starting with `sideslip: router`.

use std::io::Write;
use std::path::PathBuf;

use clap::Args as ClapArgs;

/// Options of `sideslip router`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Endpoint to listen on (repeatable; default: the config file's
    /// listen/endpoints, or tcp/127.0.0.1:7447 without a file).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh configuration file (JSON5, Zenoh's own format: TLS, access
    /// control, ...); the flags override it, mode and multicast scouting are
    /// forced.
    #[arg(long, value_name = "FILE.json5")]
    pub config: Option<PathBuf>,
}

/// The endpoint a router listens on when neither the flags nor the file say.
const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

impl Args {
    /// The router's Zenoh configuration.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, String> {
        let mut config = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| format!("cannot read the Zenoh config {}: {e}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| format!("invalid Zenoh setting {key} = {value}: {e}"))
        };
        set("mode", "\"router\"".to_owned())?;
        set("scouting/multicast/enabled", "false".to_owned())?;
        let listen = match (&self.listen[..], &self.config) {
            ([], Some(_)) => None,
            ([], None) => Some(vec![DEFAULT_LISTEN.to_owned()]),
            (flags, _) => Some(flags.to_vec()),
        };
        if let Some(listen) = listen {
            let list = serde_json::to_string(&listen).map_err(|e| e.to_string())?;
            set("listen/endpoints", list)?;
        }
        Ok(config)
    }

    /// The endpoints listened on, for the readiness line.
    fn endpoints(config: &zenoh::Config) -> String {
        config
            .get_json("listen/endpoints")
            .unwrap_or_else(|_| "?".to_owned())
    }
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let config = args.zenoh_config()?;
    let endpoints = Args::endpoints(&config);
    let runtime = super::serve::logged_runtime()?;
    runtime.block_on(async {
        let session = zenoh::open(config)
            .await
            .map_err(|e| format!("cannot start a Zenoh router on {endpoints}: {e}"))?;
        {
            let mut out = std::io::stdout().lock();
            writeln!(out, "sideslip: router {} listening on {endpoints}", session.zid())
                .and_then(|()| out.flush())
                .map_err(|e| format!("cannot write the readiness line: {e}"))?;
        }
        let signal = super::serve::terminated().await;
        if let Ok(name) = &signal {
            tracing::info!("{name}: stopping the router");
        }
        let closed = session.close().await.map_err(|e| e.to_string());
        signal.map(|_| ()).and(closed)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(listen: &[&str], config: Option<PathBuf>) -> Args {
        Args {
            listen: listen.iter().map(|s| (*s).to_owned()).collect(),
            config,
        }
    }

    #[test]
    fn flags_file_and_forced_settings() {
        let config = args(&["tcp/127.0.0.1:7999"], None).zenoh_config().expect("valid");
        assert_eq!(config.get_json("mode").ok().as_deref(), Some("\"router\""));
        assert_eq!(
            config.get_json("scouting/multicast/enabled").ok().as_deref(),
            Some("false")
        );
        assert!(Args::endpoints(&config).contains("tcp/127.0.0.1:7999"));
        let config = args(&[], None).zenoh_config().expect("valid");
        assert!(Args::endpoints(&config).contains(DEFAULT_LISTEN));

        let dir = std::env::temp_dir().join(format!("sideslip-router-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let file = dir.join("zenoh.json5");
        std::fs::write(
            &file,
            "{ mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:7555'] }, scouting: { multicast: { enabled: true } } }",
        )
        .expect("write");
        let config = args(&[], Some(file.clone())).zenoh_config().expect("valid");
        assert!(Args::endpoints(&config).contains("7555"), "the file's listeners");
        assert_eq!(config.get_json("mode").ok().as_deref(), Some("\"router\""));
        assert_eq!(
            config.get_json("scouting/multicast/enabled").ok().as_deref(),
            Some("false")
        );
        std::fs::write(&file, "{ not json5").expect("write");
        let err = args(&[], Some(file)).zenoh_config().unwrap_err();
        assert!(err.contains("zenoh.json5"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
