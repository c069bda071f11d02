//! Access control by role (`docs/DEPLOY.md`, "Access control by role";
//! the keys of `docs/PROTOCOL.md` §2): the `access_control` section of the
//! Zenoh config of the router every session goes through, generated for a
//! fleet.
//!
//! Zenoh's rules name key expressions, not "the vehicles of this
//! identity", so the one role that depends on data — a gateway may put
//! samples for the vehicles it owns, and no others — is written out per
//! gateway from the fleet file ([`Fleet`], `FLEET.csv`): its vehicles' own
//! keys, and on the shard keys only its own key of each of its shards,
//! `…/shards/{s}/samples/{gateway}` (never the plain `…/shards/{s}/samples`,
//! which names no gateway). What a batch on its key carries is checked by
//! the service against the same fleet file (`sideslip serve --fleet`,
//! [`Fleet::owner`]). The other roles are
//! the same rules whatever the fleet: the service publishes estimates and
//! events and answers queries, backends subscribe to estimates and events
//! and query state and status, operators do what backends do and set
//! configs. Everything else is denied (`default_permission: "deny"`).
//!
//! Recovery (`docs/PROTOCOL.md` §1.1) has rules of its own, on the `@adv`
//! keys zenoh-ext 1.10's advanced publisher and subscriber use: a gateway
//! declares the cache queryables and puts the heartbeats of its own
//! vehicles' publishers and resends only their samples; the service asks
//! those caches, and alone answers the backends' recovery queries for
//! estimates.
//!
//! The text is pure data and lives here, beside [`crate::zenoh_config`],
//! because the test of its form is Zenoh's own parser; `sideslip acl`
//! writes it and `sideslip serve --access-control` loads it.
//!
//! ```
//! use sideslip_proto::{Keys, DEFAULT_SHARD_COUNT};
//! use sideslip_service::acl::{access_control, Fleet, Roles, SubjectKind};
//! let fleet = Fleet::from_csv("vehicle_id,gateway\ncar-1,gw-north\ncar-2,gw-north\n").unwrap();
//! let roles = Roles {
//!     subject: SubjectKind::Username,
//!     services: vec!["sideslip-service".into()],
//!     backends: vec!["dashboard".into()],
//!     operators: vec![],
//! };
//! let acl = access_control(&Keys::default(), &fleet, &roles, DEFAULT_SHARD_COUNT).unwrap();
//! let text = serde_json::to_string(&acl).unwrap();
//! assert!(text.contains("sideslip/v1/vehicles/car-2/samples"));
//! // On the shard keys, only the gateway's own key of its vehicles' shards.
//! let shard = sideslip_proto::shard_of("car-1", DEFAULT_SHARD_COUNT);
//! assert!(text.contains(&format!("sideslip/v1/shards/{shard}/samples/gw-north\"")));
//! assert!(!text.contains(&format!("sideslip/v1/shards/{shard}/samples\"")));
//! let mut config = zenoh::Config::default();
//! config.insert_json5("access_control", &text).unwrap();
//! ```

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde_json::{json, Value};
use sideslip_proto::shards::{shard_of, DEFAULT_SHARD_COUNT, MAX_SHARD_COUNT};
use sideslip_proto::{Channel, GatewayId, Keys, ShardChannel, VehicleId};

use crate::serve::ServeConfigError;

/// Which authenticated property of a link an identity is: a user/password
/// user name or the common name of a client certificate (mutual TLS).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SubjectKind {
    /// `transport/auth/usrpwd` user names (ACL subject field `usernames`).
    #[default]
    Username,
    /// TLS client certificate common names (`cert_common_names`; needs
    /// `transport/link/tls/enable_mtls` on the router).
    CertCommonName,
}

impl SubjectKind {
    /// The ACL subject field: `usernames` or `cert_common_names`.
    pub const fn field(self) -> &'static str {
        match self {
            SubjectKind::Username => "usernames",
            SubjectKind::CertCommonName => "cert_common_names",
        }
    }
}

impl FromStr for SubjectKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "username" => Ok(SubjectKind::Username),
            "cert-common-name" => Ok(SubjectKind::CertCommonName),
            other => Err(format!(
                "unknown identity kind `{other}`; use username or cert-common-name"
            )),
        }
    }
}

/// Checks an identity (a user name or certificate common name): 1 to 256
/// characters, no surrounding spaces, no control characters, no `,` or `"`
/// (the fleet file is plain CSV) and no `:` (Zenoh's user/password
/// dictionary is `user:password` lines).
pub fn check_identity(identity: &str) -> Result<(), String> {
    if identity.is_empty() || identity.chars().count() > 256 {
        return Err(format!("identity `{identity}` must be 1 to 256 characters long"));
    }
    if identity.trim() != identity {
        return Err(format!("identity `{identity}` has leading or trailing spaces"));
    }
    if let Some(ch) = identity
        .chars()
        .find(|c| c.is_control() || matches!(c, ',' | '"' | ':'))
    {
        return Err(format!(
            "identity `{identity}` contains {ch:?}; control characters, ',', '\"' and ':' are not allowed"
        ));
    }
    Ok(())
}

/// A line of the fleet file that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong and what is expected.
    pub message: String,
}

impl fmt::Display for FleetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "fleet file line {}: {}", self.line, self.message)
    }
}

impl std::error::Error for FleetError {}

/// The fleet file's header line.
pub const FLEET_HEADER: &str = "vehicle_id,gateway";

/// Which gateway identity owns which vehicles: the contents of `FLEET.csv`.
///
/// The file is CSV with the header `vehicle_id,gateway` and one vehicle a
/// line: its id (`docs/PROTOCOL.md` §2) and the identity (user name or
/// certificate common name) of the gateway that publishes its samples, which
/// is also its [`GatewayId`] in its shard keys
/// (`…/shards/{s}/samples/{gateway}`), so it follows the rules of a vehicle
/// id: 1 to 128 bytes of `A-Z a-z 0-9 . _ -`. A vehicle that publishes for
/// itself names its own identity. Each vehicle has exactly one owner; a
/// gateway owns any number. Blank lines and lines starting with `#` are
/// skipped; fields are trimmed.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Fleet {
    gateways: BTreeMap<GatewayId, BTreeSet<VehicleId>>,
    owners: HashMap<VehicleId, GatewayId>,
}

impl Fleet {
    /// Parses the fleet file's text; the error names the line.
    pub fn from_csv(text: &str) -> Result<Fleet, FleetError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(n, l)| (n + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let error = |line, message: String| FleetError { line, message };
        match lines.next() {
            Some((_, header)) if header.split(',').map(str::trim).eq(FLEET_HEADER.split(',')) => {}
            Some((line, header)) => {
                return Err(error(
                    line,
                    format!("header `{header}` should be `{FLEET_HEADER}`"),
                ))
            }
            None => {
                return Err(error(
                    1,
                    format!("empty file; expected the header `{FLEET_HEADER}`"),
                ))
            }
        }
        let mut fleet = Fleet::default();
        let mut line_of: HashMap<VehicleId, usize> = HashMap::new();
        for (line, text) in lines {
            let fields: Vec<&str> = text.split(',').map(str::trim).collect();
            let [vehicle, gateway] = fields[..] else {
                return Err(error(
                    line,
                    format!("`{text}` has {} fields; write vehicle_id,gateway", fields.len()),
                ));
            };
            let id = VehicleId::new(vehicle).map_err(|e| error(line, e.to_string()))?;
            let gateway = GatewayId::new(gateway).map_err(|e| error(line, e.to_string()))?;
            if let (Some(other), Some(first)) = (fleet.owners.get(&id), line_of.get(&id)) {
                return Err(error(
                    line,
                    format!("vehicle `{id}` is already owned by `{other}` (line {first}); a vehicle has one gateway"),
                ));
            }
            line_of.insert(id.clone(), line);
            fleet.owners.insert(id.clone(), gateway.clone());
            fleet.gateways.entry(gateway).or_default().insert(id);
        }
        Ok(fleet)
    }

    /// Reads and parses the fleet file at `path` for the option `option`
    /// (`fleet` of `sideslip serve`); the error names the option, the file
    /// and the line.
    pub fn from_file(option: &'static str, path: &Path) -> Result<Fleet, ServeConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ServeConfigError::caused_by(
                option,
                format!("cannot read the fleet file {}", path.display()),
                e,
            )
        })?;
        Fleet::from_csv(&text)
            .map_err(|e| ServeConfigError::caused_by(option, format!("in {}", path.display()), e))
    }

    /// Each gateway identity with the vehicles it owns, by identity.
    pub fn gateways(&self) -> impl Iterator<Item = (&GatewayId, &BTreeSet<VehicleId>)> {
        self.gateways.iter()
    }

    /// The gateway that owns `vehicle`, if the fleet lists it.
    pub fn owner(&self, vehicle: &VehicleId) -> Option<&GatewayId> {
        self.owners.get(vehicle)
    }

    /// The number of vehicles.
    pub fn vehicles(&self) -> usize {
        self.gateways.values().map(BTreeSet::len).sum()
    }
}

/// The identities of the roles that do not depend on the fleet.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Roles {
    /// What the identities are (user names or certificate common names).
    pub subject: SubjectKind,
    /// The service instances' identities: publish estimates and events,
    /// declare the state, config and status queryables and reply, hold the
    /// liveliness token, recover samples from the gateways' caches and
    /// answer the recovery of estimates. Needed when the service is a
    /// client of a separate router; the embedded router's own session is
    /// not subject to the ACL.
    pub services: Vec<String>,
    /// Backends: subscribe to estimates and events (and ask the service
    /// for lost estimate batches), query state and status, watch the
    /// services' liveliness.
    pub backends: Vec<String>,
    /// Operators: a backend's rights and config queries (get and set).
    pub operators: Vec<String>,
}

/// Why the roles cannot be written as rules.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RolesError(pub String);

impl fmt::Display for RolesError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for RolesError {}

/// One ACL rule: allow `messages` in `flow` on `key_exprs`, seen from the
/// remote session's link (`ingress` is what it sends, `egress` what the
/// router sends it).
fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: &[String]) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    })
}

/// One rule of `role`, with id `{role}-{name}`.
fn role_rule(role: &str, name: &str, flow: &str, messages: &[&str], key_exprs: &[String]) -> (String, Value) {
    let id = format!("{role}-{name}");
    let value = rule(&id, flow, messages, key_exprs);
    (id, value)
}

/// The key of the cache queryable and the heartbeats of a zenoh-ext 1.10
/// advanced publisher on `key`, for any session and entity:
/// `{key}/@adv/pub/{zid}/{eid}/_` (`advanced_publisher.rs`: the suffix
/// `@adv / pub / zid / eid / _` without metadata). The service's estimates
/// recovery queryable (`serve/recovery.rs`) uses the same form.
fn publisher_cache(key: &str) -> String {
    format!("{key}/@adv/pub/*/*/_")
}

/// The recovery queries of a zenoh-ext 1.10 advanced subscriber on `key`:
/// `{key}/@adv/*/{zid}/{eid}/**` after a sequence gap, or the
/// publisher's heartbeat key itself (`advanced_subscriber.rs`).
fn recovery_queries(key: &str) -> String {
    format!("{key}/@adv/*/*/*/**")
}

/// The heartbeat subscription of a zenoh-ext 1.10 advanced subscriber on
/// `key` (`RecoveryConfig::heartbeat`): `{key}/@adv/pub/**`.
fn heartbeats(key: &str) -> String {
    format!("{key}/@adv/pub/**")
}

/// The rules of the fleet-independent roles (and the rules every gateway
/// shares), by role: `(rule id, rule)`. The `@adv` rules are what the
/// recovery of `docs/PROTOCOL.md` §1.1 needs, and no more: gateways'
/// advanced publishers answer the service's advanced subscriber from their
/// sample caches, the service answers backends' advanced subscribers from
/// its estimate cache.
///
/// Every data key has its shard-key twin (`docs/PROTOCOL.md` §15): samples
/// on the service's shard intake `…/shards/*/samples/**` (the plain shard
/// key and every gateway's `…/shards/{s}/samples/{gateway}`) beside
/// `…/vehicles/*/samples` (with the same recovery rules: a gateway's fleet
/// publishers are advanced publishers),
/// estimates and events on `…/shards/*/estimates` and `…/shards/*/events`,
/// the shard maps `…/service/*/shards` beside the status and the shard
/// tokens `…/service/*/shards/**` beside the liveliness tokens. Estimates on
/// shard keys carry no sequence numbers, so they have no recovery rules.
fn role_rules(keys: &Keys) -> BTreeMap<&'static str, Vec<(String, Value)>> {
    let all = |channel: Channel| keys.all_vehicles(channel);
    let shards = |channel: ShardChannel| keys.all_shards(channel);
    let published = [
        all(Channel::Estimates),
        all(Channel::Events),
        shards(ShardChannel::Estimates),
        shards(ShardChannel::Events),
    ];
    let shard_maps = [shard_maps(keys)];
    let queried = [
        all(Channel::State),
        all(Channel::Config),
        keys.all_status(),
        shard_maps[0].clone(),
    ];
    let read = [all(Channel::State), keys.all_status(), shard_maps[0].clone()];
    let config = [all(Channel::Config)];
    let liveliness = [keys.all_liveliness(), keys.all_shard_tokens()];
    // The service's intakes: `…/shards/*/samples/**` covers the plain shard
    // key and every gateway's (and a per-shard intake `…/shards/{s}/samples/**`).
    let samples = [all(Channel::Samples), keys.shard_intake(None)];
    let estimates = [all(Channel::Estimates)];
    let sample_caches = samples.each_ref().map(|k| publisher_cache(k));
    let sample_recovery = samples.each_ref().map(|k| recovery_queries(k));
    let sample_heartbeats = samples.each_ref().map(|k| heartbeats(k));
    let estimate_caches = [publisher_cache(&estimates[0])];
    let estimate_recovery = [recovery_queries(&estimates[0])];
    let service = |name, flow, messages: &[&str], key_exprs: &[String]| {
        role_rule("service", name, flow, messages, key_exprs)
    };
    let backend = |name, flow, messages: &[&str], key_exprs: &[String]| {
        role_rule("backend", name, flow, messages, key_exprs)
    };
    let gateway = |name, flow, messages: &[&str], key_exprs: &[String]| {
        role_rule("gateway", name, flow, messages, key_exprs)
    };
    let mut roles = BTreeMap::new();
    roles.insert(
        "service",
        vec![
            service("subscribe-samples", "ingress", &["declare_subscriber"], &samples),
            service("receive-samples", "egress", &["put"], &samples),
            service("publish", "ingress", &["put"], &published),
            service("see-subscribers", "egress", &["declare_subscriber"], &published),
            service("answer", "ingress", &["declare_queryable", "reply"], &queried),
            service("receive-queries", "egress", &["query"], &queried),
            service("liveliness", "ingress", &["liveliness_token"], &liveliness),
            service(
                "subscribe-heartbeats",
                "ingress",
                &["declare_subscriber"],
                &sample_heartbeats,
            ),
            service("receive-heartbeats", "egress", &["put"], &sample_caches),
            service("recover-samples", "ingress", &["query"], &sample_recovery),
            service(
                "see-sample-caches",
                "egress",
                &["declare_queryable"],
                &sample_caches,
            ),
            service("receive-resent-samples", "egress", &["reply"], &samples),
            service(
                "answer-recovery",
                "ingress",
                &["declare_queryable"],
                &estimate_caches,
            ),
            service(
                "receive-recovery-queries",
                "egress",
                &["query"],
                &estimate_recovery,
            ),
            service("resend-estimates", "ingress", &["reply"], &estimates),
        ],
    );
    roles.insert(
        "backend",
        vec![
            backend("subscribe", "ingress", &["declare_subscriber"], &published),
            backend("receive", "egress", &["put"], &published),
            backend("query", "ingress", &["query"], &read),
            backend(
                "receive-replies",
                "egress",
                &["reply", "declare_queryable"],
                &read,
            ),
            backend(
                "watch-services",
                "ingress",
                &["declare_liveliness_subscriber", "liveliness_query"],
                &liveliness,
            ),
            backend("see-services", "egress", &["liveliness_token"], &liveliness),
            backend("recover-estimates", "ingress", &["query"], &estimate_recovery),
            backend(
                "see-estimate-caches",
                "egress",
                &["declare_queryable"],
                &estimate_caches,
            ),
            backend("receive-resent-estimates", "egress", &["reply"], &estimates),
        ],
    );
    roles.insert(
        "operator",
        vec![
            role_rule("operator", "query-config", "ingress", &["query"], &config),
            role_rule(
                "operator",
                "receive-config",
                "egress",
                &["reply", "declare_queryable"],
                &config,
            ),
        ],
    );
    roles.insert(
        "gateway",
        vec![
            gateway(
                "see-intake",
                "egress",
                &["declare_subscriber"],
                &[samples.as_slice(), sample_heartbeats.as_slice()].concat(),
            ),
            gateway("receive-recovery-queries", "egress", &["query"], &sample_recovery),
            gateway("read-shard-maps", "ingress", &["query"], &shard_maps),
            gateway(
                "receive-shard-maps",
                "egress",
                &["reply", "declare_queryable"],
                &shard_maps,
            ),
        ],
    );
    roles
}

/// `{prefix}/v1/service/*/shards`: every instance's shard-map queryable.
fn shard_maps(keys: &Keys) -> String {
    format!("{}/v1/service/*/shards", keys.prefix())
}

/// The shards of `vehicles` among `shard_count`, ascending.
pub fn shards_of(vehicles: &BTreeSet<VehicleId>, shard_count: u32) -> BTreeSet<u32> {
    vehicles
        .iter()
        .map(|v| shard_of(v.as_str(), shard_count))
        .collect()
}

/// The rules of gateway `gateway` for its own `vehicles`: put their
/// samples and their publishers' heartbeats, declare their publishers'
/// cache queryables, and resend their samples from those caches — on the
/// vehicles' own keys and on the gateway's own shard key
/// `…/shards/{s}/samples/{gateway}` of each shard they hash to (`shard_of`
/// among `shard_count`); not on the plain `…/shards/{s}/samples`.
fn gateway_rules(
    keys: &Keys,
    gateway: &GatewayId,
    vehicles: &BTreeSet<VehicleId>,
    shard_count: u32,
) -> Vec<(String, Value)> {
    let own = vehicles.iter().map(|v| keys.samples(v));
    let shards = shards_of(vehicles, shard_count)
        .into_iter()
        .map(|s| keys.shard_samples(s, Some(gateway)));
    let samples: Vec<String> = own.chain(shards).collect();
    let caches: Vec<String> = samples.iter().map(|k| publisher_cache(k)).collect();
    let puts: Vec<String> = samples.iter().chain(&caches).cloned().collect();
    let name = format!("gateway-{gateway}");
    vec![
        role_rule(&name, "samples", "ingress", &["put"], &puts),
        role_rule(&name, "caches", "ingress", &["declare_queryable"], &caches),
        role_rule(&name, "resend", "ingress", &["reply"], &samples),
    ]
}

/// The `access_control` section for `fleet` and `roles` under `keys`'
/// prefix: enabled, default deny, one subject and policy per role and per
/// gateway. Fails if an identity is invalid or has two roles.
pub fn access_control(
    keys: &Keys,
    fleet: &Fleet,
    roles: &Roles,
    shard_count: u32,
) -> Result<Value, RolesError> {
    if !(1..=MAX_SHARD_COUNT).contains(&shard_count) {
        return Err(RolesError(format!(
            "shard count {shard_count} is out of range: give 1 to {MAX_SHARD_COUNT}, the deployment's (default {DEFAULT_SHARD_COUNT})"
        )));
    }
    let mut role_of: BTreeMap<&str, &str> = BTreeMap::new();
    let gateways = fleet.gateways().map(|(g, _)| ("gateway", g.as_str()));
    let others = [
        ("service", &roles.services),
        ("backend", &roles.backends),
        ("operator", &roles.operators),
    ];
    let listed = others
        .iter()
        .flat_map(|(role, ids)| ids.iter().map(move |id| (*role, id.as_str())));
    for (role, identity) in gateways.chain(listed) {
        check_identity(identity).map_err(RolesError)?;
        if let Some(other) = role_of.insert(identity, role) {
            return Err(RolesError(format!(
                "identity `{identity}` is both a {other} and a {role}; give each identity one role"
            )));
        }
    }

    let field = roles.subject.field();
    let table = role_rules(keys);
    let mut rules: Vec<Value> = Vec::new();
    let mut subjects: Vec<Value> = Vec::new();
    let mut policies: Vec<Value> = Vec::new();
    let mut emitted: BTreeSet<&str> = BTreeSet::new();
    let mut grant = |role: &'static str, rules: &mut Vec<Value>| -> Vec<String> {
        let list = &table[role];
        if emitted.insert(role) {
            rules.extend(list.iter().map(|(_, v)| v.clone()));
        }
        list.iter().map(|(id, _)| id.clone()).collect()
    };

    for (role, identities, with) in [
        ("service", &roles.services, &[][..]),
        ("backend", &roles.backends, &[][..]),
        ("operator", &roles.operators, &["backend"][..]),
    ] {
        if identities.is_empty() {
            continue;
        }
        let mut ids = grant(role, &mut rules);
        for extra in with {
            ids.extend(grant(extra, &mut rules));
        }
        let subject = format!("{role}s");
        subjects.push(json!({ "id": subject, field: identities }));
        policies.push(json!({ "id": subject, "rules": ids, "subjects": [subject] }));
    }
    for (gateway, vehicles) in fleet.gateways() {
        let mut ids = grant("gateway", &mut rules);
        let id = format!("gateway-{gateway}");
        for (own, value) in gateway_rules(keys, gateway, vehicles, shard_count) {
            rules.push(value);
            ids.push(own);
        }
        subjects.push(json!({ "id": id, field: [gateway.as_str()] }));
        policies.push(json!({ "id": id, "rules": ids, "subjects": [id] }));
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

/// Reads the `access_control` file at `path` (a JSON5 object, as
/// [`to_json5`] writes it) into the session configuration `zenoh`. The
/// error names the option and the file, and says what Zenoh refused.
pub fn load(zenoh: &mut zenoh::Config, path: &Path) -> Result<(), ServeConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ServeConfigError::caused_by(
            "access_control",
            format!("cannot read {}; write one with `sideslip acl`", path.display()),
            e,
        )
    })?;
    zenoh.insert_json5("access_control", &text).map_err(|e| {
        ServeConfigError::new(
            "access_control",
            format!(
                "{} is not a Zenoh access_control section: {e}; docs/DEPLOY.md, \"Access control by role\", shows its form",
                path.display()
            ),
        )
    })
}

/// The section as a JSON5 file: `header` as `//` comment lines, then the
/// value (JSON is JSON5).
pub fn to_json5(header: &str, access_control: &Value) -> String {
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("// ");
        text.push_str(line);
        text.push('\n');
    }
    // A `Value` always serialises.
    text.push_str(&serde_json::to_string_pretty(access_control).unwrap_or_default());
    text.push('\n');
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_proto::Prefix;

    const FLEET: &str = "# the test fleet\nvehicle_id,gateway\ncar-1, gw-a\ncar-2,gw-a\n\ntruck-9,gw-b\n";

    fn roles() -> Roles {
        Roles {
            subject: SubjectKind::Username,
            services: vec!["svc".into()],
            backends: vec!["dash".into(), "archive".into()],
            operators: vec!["ops".into()],
        }
    }

    /// The rules of `policy` (by policy id) and their key expressions for
    /// `message` in `flow`.
    fn allowed(acl: &Value, policy: &str, flow: &str, message: &str) -> BTreeSet<String> {
        let policy = acl["policies"]
            .as_array()
            .and_then(|p| p.iter().find(|p| p["id"] == policy))
            .unwrap_or_else(|| panic!("policy {policy}"));
        let ids: Vec<&Value> = policy["rules"].as_array().expect("rule ids").iter().collect();
        let mut keys = BTreeSet::new();
        for rule in acl["rules"].as_array().expect("rules") {
            if ids.contains(&&rule["id"])
                && rule["flows"].as_array().is_some_and(|f| f.contains(&json!(flow)))
                && rule["messages"]
                    .as_array()
                    .is_some_and(|m| m.contains(&json!(message)))
            {
                for k in rule["key_exprs"].as_array().expect("keys") {
                    keys.insert(k.as_str().expect("a key").to_owned());
                }
            }
        }
        keys
    }

    fn set(keys: &[&str]) -> BTreeSet<String> {
        keys.iter().map(|k| (*k).to_owned()).collect()
    }

    #[test]
    fn the_fleet_file_maps_each_vehicle_to_one_gateway() {
        let fleet = Fleet::from_csv(FLEET).expect("the fleet parses");
        assert_eq!(fleet.vehicles(), 3);
        let gateways: Vec<(&str, Vec<&str>)> = fleet
            .gateways()
            .map(|(g, v)| (g.as_str(), v.iter().map(VehicleId::as_str).collect()))
            .collect();
        assert_eq!(
            gateways,
            [("gw-a", vec!["car-1", "car-2"]), ("gw-b", vec!["truck-9"])]
        );
    }

    #[test]
    fn a_bad_fleet_file_names_the_line() {
        let cases = [
            ("", 1, "expected the header"),
            ("id,owner\n", 1, "should be `vehicle_id,gateway`"),
            ("vehicle_id,gateway\ncar-1\n", 2, "has 1 fields"),
            ("vehicle_id,gateway\ncar/1,gw\n", 2, "'/'"),
            ("vehicle_id,gateway\ncar-1,\n", 2, "empty gateway id"),
            (
                "vehicle_id,gateway\ncar-1,gw:x\n",
                2,
                "gateway id has ':' at byte 2",
            ),
            (
                "vehicle_id,gateway\ncar-1,gw a\n",
                2,
                "gateway id has ' ' at byte 2",
            ),
            (
                "vehicle_id,gateway\ncar-1,gw-a\n# c\ncar-1,gw-b\n",
                4,
                "already owned by `gw-a` (line 2)",
            ),
        ];
        for (text, line, needle) in cases {
            let err = Fleet::from_csv(text).expect_err(text);
            assert_eq!(err.line, line, "{text:?}: {err}");
            assert!(err.to_string().contains(needle), "{text:?}: {err}");
        }
    }

    #[test]
    fn each_gateway_may_put_only_its_own_vehicles_samples() {
        // 16 shards: car-1 in shard 15, car-2 (gw-a's) and truck-9 (gw-b's)
        // both in shard 2: each gateway may put on its own key of shard 2,
        // neither on the plain shard key (docs/DEPLOY.md).
        const SHARDS: u32 = 16;
        let fleet = Fleet::from_csv(FLEET).expect("fleet");
        let acl = access_control(&Keys::default(), &fleet, &roles(), SHARDS).expect("acl");
        assert_eq!(acl["enabled"], true);
        assert_eq!(acl["default_permission"], "deny");
        let owner = |id: &str| {
            let id = VehicleId::new(id).expect("an id");
            fleet.owner(&id).expect("an owner").to_string()
        };
        let car = |id: &str| format!("sideslip/v1/vehicles/{id}/samples");
        let shard = |id: &str| {
            format!(
                "sideslip/v1/shards/{}/samples/{}",
                shard_of(id, SHARDS),
                owner(id)
            )
        };
        let cache = |key: String| format!("{key}/@adv/pub/*/*/_");
        let own = |ids: &[&str], f: &dyn Fn(&str) -> String| -> BTreeSet<String> {
            ids.iter().map(|id| f(id)).collect()
        };
        let keys = |ids: &[&str]| -> BTreeSet<String> {
            let mut keys = own(ids, &car);
            keys.extend(own(ids, &shard));
            keys
        };
        let caches = |ids: &[&str]| -> BTreeSet<String> { keys(ids).into_iter().map(cache).collect() };
        assert_eq!(
            [shard("car-1"), shard("car-2"), shard("truck-9")],
            [
                "sideslip/v1/shards/15/samples/gw-a",
                "sideslip/v1/shards/2/samples/gw-a",
                "sideslip/v1/shards/2/samples/gw-b"
            ]
        );
        for gateway in ["gateway-gw-a", "gateway-gw-b"] {
            for message in ["put", "declare_queryable", "reply"] {
                assert!(
                    !allowed(&acl, gateway, "ingress", message)
                        .iter()
                        .any(|k| k.starts_with("sideslip/v1/shards/") && !k.contains("/samples/gw-")),
                    "{gateway} {message}: nothing on the plain shard key"
                );
            }
        }
        let mut puts = keys(&["car-1", "car-2"]);
        puts.extend(caches(&["car-1", "car-2"]));
        assert_eq!(allowed(&acl, "gateway-gw-a", "ingress", "put"), puts);
        assert_eq!(
            allowed(&acl, "gateway-gw-a", "ingress", "declare_queryable"),
            caches(&["car-1", "car-2"]),
            "a cache queryable for its own vehicles and shards only"
        );
        assert_eq!(
            allowed(&acl, "gateway-gw-a", "ingress", "reply"),
            keys(&["car-1", "car-2"]),
            "it resends its own vehicles' and shards' samples only"
        );
        let mut puts = keys(&["truck-9"]);
        puts.extend(caches(&["truck-9"]));
        assert_eq!(allowed(&acl, "gateway-gw-b", "ingress", "put"), puts);
        assert_eq!(
            allowed(&acl, "gateway-gw-a", "ingress", "query"),
            set(&["sideslip/v1/service/*/shards"]),
            "it may read the shard maps, to check its shard count"
        );
        for message in [
            "declare_subscriber",
            "delete",
            "liveliness_token",
            "liveliness_query",
            "declare_liveliness_subscriber",
        ] {
            assert!(
                allowed(&acl, "gateway-gw-a", "ingress", message).is_empty(),
                "{message}"
            );
        }
        assert!(allowed(&acl, "gateway-gw-a", "egress", "put").is_empty());
        assert_eq!(
            allowed(&acl, "gateway-gw-a", "egress", "reply"),
            set(&["sideslip/v1/service/*/shards"])
        );
        assert_eq!(
            allowed(&acl, "gateway-gw-a", "egress", "query"),
            set(&[
                "sideslip/v1/vehicles/*/samples/@adv/*/*/*/**",
                "sideslip/v1/shards/*/samples/**/@adv/*/*/*/**"
            ]),
            "the service's recovery queries reach it"
        );
        let subject = acl["subjects"]
            .as_array()
            .and_then(|s| s.iter().find(|s| s["id"] == "gateway-gw-a"))
            .expect("the gateway's subject");
        assert_eq!(subject["usernames"], json!(["gw-a"]));
    }

    #[test]
    fn only_the_service_resends_estimates_and_it_recovers_samples() {
        let acl =
            access_control(&Keys::default(), &Fleet::default(), &roles(), DEFAULT_SHARD_COUNT).expect("acl");
        let v = "sideslip/v1/vehicles/*";
        assert_eq!(
            allowed(&acl, "services", "ingress", "declare_queryable"),
            set(&[
                &format!("{v}/state"),
                &format!("{v}/config"),
                "sideslip/v1/service/*/status",
                "sideslip/v1/service/*/shards",
                &format!("{v}/estimates/@adv/pub/*/*/_"),
            ])
        );
        assert!(allowed(&acl, "services", "ingress", "reply").contains(&format!("{v}/estimates")));
        assert_eq!(
            allowed(&acl, "services", "ingress", "query"),
            set(&[
                &format!("{v}/samples/@adv/*/*/*/**"),
                "sideslip/v1/shards/*/samples/**/@adv/*/*/*/**"
            ])
        );
        assert_eq!(
            allowed(&acl, "services", "egress", "reply"),
            set(&[&format!("{v}/samples"), "sideslip/v1/shards/*/samples/**"])
        );
        for role in ["backends", "operators"] {
            assert!(allowed(&acl, role, "ingress", "query").contains(&format!("{v}/estimates/@adv/*/*/*/**")));
            assert!(
                allowed(&acl, role, "egress", "reply").contains(&format!("{v}/estimates")),
                "{role} receives resent estimates"
            );
            assert!(!allowed(&acl, role, "ingress", "query")
                .iter()
                .any(|k| k.contains("samples")));
        }
    }

    #[test]
    fn only_the_service_publishes_and_answers_and_only_operators_touch_configs() {
        let keys = Keys::new(Prefix::new("fleet/eu").expect("prefix"));
        let acl = access_control(&keys, &Fleet::default(), &roles(), DEFAULT_SHARD_COUNT).expect("acl");
        let published = set(&[
            "fleet/eu/v1/vehicles/*/estimates",
            "fleet/eu/v1/vehicles/*/events",
            "fleet/eu/v1/shards/*/estimates",
            "fleet/eu/v1/shards/*/events",
        ]);
        assert_eq!(allowed(&acl, "services", "ingress", "put"), published);
        assert_eq!(
            allowed(&acl, "backends", "ingress", "declare_subscriber"),
            published
        );
        assert_eq!(allowed(&acl, "backends", "egress", "put"), published);
        for role in ["backends", "operators"] {
            for message in ["put", "delete", "declare_queryable", "reply", "liveliness_token"] {
                assert!(
                    allowed(&acl, role, "ingress", message).is_empty(),
                    "{role} {message}"
                );
            }
        }
        let read = set(&[
            "fleet/eu/v1/vehicles/*/state",
            "fleet/eu/v1/service/*/status",
            "fleet/eu/v1/service/*/shards",
            "fleet/eu/v1/vehicles/*/estimates/@adv/*/*/*/**",
        ]);
        assert_eq!(allowed(&acl, "backends", "ingress", "query"), read);
        let mut operator = read.clone();
        operator.insert("fleet/eu/v1/vehicles/*/config".to_owned());
        assert_eq!(allowed(&acl, "operators", "ingress", "query"), operator);
        let replies = set(&[
            "fleet/eu/v1/vehicles/*/state",
            "fleet/eu/v1/service/*/status",
            "fleet/eu/v1/service/*/shards",
            "fleet/eu/v1/vehicles/*/config",
            "fleet/eu/v1/vehicles/*/estimates",
        ]);
        assert_eq!(allowed(&acl, "operators", "egress", "reply"), replies);
        assert!(allowed(&acl, "services", "ingress", "reply").contains("fleet/eu/v1/vehicles/*/config"));
        assert!(acl["policies"]
            .as_array()
            .expect("policies")
            .iter()
            .all(|p| !p["id"].as_str().unwrap_or_default().starts_with("gateway")));
    }

    #[test]
    fn the_service_serves_the_shard_keys_and_backends_follow_them() {
        let acl =
            access_control(&Keys::default(), &Fleet::default(), &roles(), DEFAULT_SHARD_COUNT).expect("acl");
        let s = "sideslip/v1/shards/*";
        for (message, flow, key) in [
            ("declare_subscriber", "ingress", format!("{s}/samples/**")),
            (
                "declare_subscriber",
                "ingress",
                format!("{s}/samples/**/@adv/pub/**"),
            ),
            ("put", "egress", format!("{s}/samples/**")),
            ("put", "egress", format!("{s}/samples/**/@adv/pub/*/*/_")),
            (
                "declare_queryable",
                "egress",
                format!("{s}/samples/**/@adv/pub/*/*/_"),
            ),
            ("put", "ingress", format!("{s}/estimates")),
            ("put", "ingress", format!("{s}/events")),
            (
                "declare_queryable",
                "ingress",
                "sideslip/v1/service/*/shards".to_owned(),
            ),
            ("reply", "ingress", "sideslip/v1/service/*/shards".to_owned()),
            (
                "liveliness_token",
                "ingress",
                "sideslip/v1/service/*/shards/**".to_owned(),
            ),
        ] {
            assert!(
                allowed(&acl, "services", flow, message).contains(&key),
                "service {flow} {message} {key}"
            );
        }
        for role in ["backends", "operators"] {
            for key in [format!("{s}/estimates"), format!("{s}/events")] {
                assert!(
                    allowed(&acl, role, "ingress", "declare_subscriber").contains(&key),
                    "{role} {key}"
                );
                assert!(
                    allowed(&acl, role, "egress", "put").contains(&key),
                    "{role} {key}"
                );
            }
            assert!(allowed(&acl, role, "ingress", "liveliness_query")
                .contains("sideslip/v1/service/*/shards/**"));
            assert!(!allowed(&acl, role, "ingress", "declare_subscriber")
                .iter()
                .any(|k| k.contains("samples")));
        }
        let zero = access_control(&Keys::default(), &Fleet::default(), &roles(), 0).expect_err("0 shards");
        assert!(zero.to_string().contains("shard count 0"), "{zero}");
    }

    #[test]
    fn zenoh_accepts_the_section_for_both_subject_kinds() {
        let fleet = Fleet::from_csv(FLEET).expect("fleet");
        for subject in [SubjectKind::Username, SubjectKind::CertCommonName] {
            let roles = Roles { subject, ..roles() };
            let acl = access_control(&Keys::default(), &fleet, &roles, DEFAULT_SHARD_COUNT).expect("acl");
            let text = to_json5("generated\nfor a test", &acl);
            assert!(text.starts_with("// generated\n// for a test\n{"), "{text}");
            let mut config = zenoh::Config::default();
            config
                .insert_json5("access_control", &text)
                .unwrap_or_else(|e| panic!("{}: {e}\n{text}", subject.field()));
            assert!(text.contains(subject.field()));
        }
    }

    #[test]
    fn an_identity_has_one_role() {
        let fleet = Fleet::from_csv("vehicle_id,gateway\ncar-1,dash\n").expect("fleet");
        let err =
            access_control(&Keys::default(), &fleet, &roles(), DEFAULT_SHARD_COUNT).expect_err("two roles");
        assert!(
            err.to_string().contains("`dash` is both a gateway and a backend"),
            "{err}"
        );
        let roles = Roles {
            operators: vec!["bad,name".into()],
            ..roles()
        };
        let err = access_control(&Keys::default(), &Fleet::default(), &roles, DEFAULT_SHARD_COUNT)
            .expect_err("a comma");
        assert!(err.to_string().contains("','"), "{err}");
        assert_eq!("cert-common-name".parse(), Ok(SubjectKind::CertCommonName));
        assert!("cn".parse::<SubjectKind>().is_err());
    }
}
