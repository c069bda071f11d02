//! `sideslip acl`: writes the Zenoh `access_control` section of a fleet —
//! each gateway may put samples only for the vehicles it owns in
//! `FLEET.csv`, on their own keys and on its own shard keys
//! `…/shards/{s}/samples/{gateway}` of their shards (`--shard-count`), and
//! the service, backend and operator identities get their
//! roles' rights (`docs/DEPLOY.md`, "Access control by role"). The rules
//! themselves are `sideslip_service::acl`.

use std::path::PathBuf;

use clap::Args as ClapArgs;
use sideslip_proto::{Keys, Prefix};
use sideslip_service::acl::{access_control, to_json5, Fleet, Roles, SubjectKind};

/// What `sideslip acl --help` says after the flags.
const FLEET_FORMAT: &str = "\
FLEET.csv has the header `vehicle_id,gateway` and one vehicle a line: the vehicle id and \
the identity (user name, or certificate common name with --identity cert-common-name) of \
the gateway that publishes its samples; a vehicle that publishes for itself names its own \
identity. A gateway's identity is also its gateway id in its shard keys \
PREFIX/v1/shards/{s}/samples/GATEWAY, the only shard keys it may put on (not the plain \
PREFIX/v1/shards/{s}/samples), so it is 1 to 128 bytes of A-Z a-z 0-9 . _ -. Lines starting \
with # are skipped. Load the output with `sideslip serve --access-control FILE` (embedded \
router) or as the access_control section of zenohd's config (the service then connects as \
one of the --service identities), and give the service the same fleet file (`sideslip serve \
--fleet FLEET.csv`): it rejects a gateway's entries for vehicles it does not own as not_owned.";

/// Options of `sideslip acl`.
#[derive(ClapArgs, Debug)]
#[command(after_long_help = FLEET_FORMAT)]
pub struct Args {
    /// The fleet file: vehicle_id,gateway lines.
    #[arg(long, value_name = "FLEET.csv")]
    pub fleet: PathBuf,
    /// Key prefix of every key (default sideslip).
    #[arg(long, default_value = sideslip_proto::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Identity of a service instance that connects to a separate router
    /// (repeatable; not needed for the embedded router).
    #[arg(long, value_name = "NAME")]
    pub service: Vec<String>,
    /// Identity of a backend: subscribes to estimates and events, queries state and status (repeatable).
    #[arg(long, value_name = "NAME")]
    pub backend: Vec<String>,
    /// Identity of an operator: a backend's rights and config get and set (repeatable).
    #[arg(long, value_name = "NAME")]
    pub operator: Vec<String>,
    /// The deployment's shard count S (`sideslip serve --shard-count`): a
    /// gateway may put on its own shard key PREFIX/v1/shards/{s}/samples/GATEWAY
    /// of the shards its vehicles hash to, fnv1a64(id) mod S.
    #[arg(long, value_name = "S", default_value_t = sideslip_proto::DEFAULT_SHARD_COUNT)]
    pub shard_count: u32,
    /// What the identities are: username (user/password authentication) or
    /// cert-common-name (mutual TLS).
    #[arg(long, value_name = "KIND", default_value = "username")]
    pub identity: String,
    /// Output JSON5 file ("-" for standard output).
    #[arg(long, default_value = "-")]
    pub out: PathBuf,
}

/// The command that writes the same file (without `--out`).
fn command_line(args: &Args) -> String {
    let mut line = format!("sideslip acl --fleet {}", args.fleet.display());
    if args.prefix != sideslip_proto::keys::DEFAULT_PREFIX {
        line.push_str(&format!(" --prefix {}", args.prefix));
    }
    for (flag, names) in [
        ("service", &args.service),
        ("backend", &args.backend),
        ("operator", &args.operator),
    ] {
        for name in names {
            line.push_str(&format!(" --{flag} {name}"));
        }
    }
    if args.shard_count != sideslip_proto::DEFAULT_SHARD_COUNT {
        line.push_str(&format!(" --shard-count {}", args.shard_count));
    }
    if args.identity != "username" {
        line.push_str(&format!(" --identity {}", args.identity));
    }
    line
}

/// The file's text for these options.
pub fn generate(args: &Args) -> Result<String, String> {
    let prefix = Prefix::new(args.prefix.clone()).map_err(|e| format!("--prefix: {e}"))?;
    let subject: SubjectKind = args.identity.parse().map_err(|e| format!("--identity: {e}"))?;
    let text = std::fs::read_to_string(&args.fleet)
        .map_err(|e| format!("cannot read the fleet file {}: {e}", args.fleet.display()))?;
    let fleet = Fleet::from_csv(&text).map_err(|e| format!("{}: {e}", args.fleet.display()))?;
    let roles = Roles {
        subject,
        services: args.service.clone(),
        backends: args.backend.clone(),
        operators: args.operator.clone(),
    };
    let acl =
        access_control(&Keys::new(prefix), &fleet, &roles, args.shard_count).map_err(|e| e.to_string())?;
    let header = format!(
        "Zenoh access_control section written by\n  {}\n\
         {} gateways, {} vehicles, {} shards; {} service, {} backend and {} operator identities ({}).\n\
         docs/DEPLOY.md, \"Access control by role\", explains every rule.",
        command_line(args),
        fleet.gateways().count(),
        fleet.vehicles(),
        args.shard_count,
        roles.services.len(),
        roles.backends.len(),
        roles.operators.len(),
        subject.field(),
    );
    Ok(to_json5(&header, &acl))
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let text = generate(args)?;
    if args.out.as_os_str() == "-" {
        print!("{text}");
        return Ok(());
    }
    std::fs::write(&args.out, text).map_err(|e| format!("cannot write {}: {e}", args.out.display()))?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Args as _;

    use super::*;

    fn args(argv: &[&str]) -> Args {
        let matches = Args::augment_args(clap::Command::new("acl"))
            .try_get_matches_from(argv)
            .expect("the flags parse");
        <Args as clap::FromArgMatches>::from_arg_matches(&matches).expect("the flags convert")
    }

    #[test]
    fn the_command_writes_a_section_zenoh_accepts() {
        let dir = std::env::temp_dir().join(format!("sideslip-acl-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let fleet = dir.join("fleet.csv");
        std::fs::write(&fleet, "vehicle_id,gateway\ncar-1,gw-1\ncar-2,gw-1\ncar-3,gw-2\n").expect("write");
        let fleet = fleet.to_string_lossy().into_owned();
        let out = dir.join("acl.json5");
        let out_arg = out.to_string_lossy().into_owned();
        let a = args(&[
            "acl",
            "--fleet",
            &fleet,
            "--backend",
            "dash",
            "--operator",
            "ops",
            "--service",
            "svc",
            "--out",
            &out_arg,
        ]);
        run(&a).expect("the command runs");
        let text = std::fs::read_to_string(&out).expect("the output");
        assert!(text.contains("2 gateways, 3 vehicles"), "{text}");
        assert!(text.contains("--backend dash --operator ops"), "{text}");
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &text)
            .expect("Zenoh accepts it");

        // The gateways' shard keys follow --shard-count.
        let sharded = generate(&args(&["acl", "--fleet", &fleet, "--shard-count", "16"])).expect("16 shards");
        assert!(sharded.contains("--shard-count 16"), "{sharded}");
        assert!(sharded.contains("3 vehicles, 16 shards"), "{sharded}");
        // car-3's gateway gw-2 puts on its own key of car-3's shard, never
        // on the plain shard key.
        let shard = sideslip_proto::shard_of("car-3", 16);
        assert!(
            sharded.contains(&format!("\"sideslip/v1/shards/{shard}/samples/gw-2\"")),
            "{sharded}"
        );
        assert!(
            !sharded.contains(&format!("\"sideslip/v1/shards/{shard}/samples\"")),
            "{sharded}"
        );
        let zero = args(&["acl", "--fleet", &fleet, "--shard-count", "0"]);
        assert!(generate(&zero).unwrap_err().contains("shard count 0"));

        let bad = args(&["acl", "--fleet", &fleet, "--identity", "cn"]);
        assert!(generate(&bad).unwrap_err().contains("--identity"));
        let twice = args(&["acl", "--fleet", &fleet, "--backend", "gw-1"]);
        assert!(generate(&twice)
            .unwrap_err()
            .contains("both a gateway and a backend"));
        let missing = args(&["acl", "--fleet", "/nonexistent/fleet.csv"]);
        assert!(generate(&missing)
            .unwrap_err()
            .contains("cannot read the fleet file"));
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
