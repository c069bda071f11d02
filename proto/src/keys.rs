//! Zenoh key expressions of the protocol (SPEC §8): validated vehicle
//! ids, instance names and prefixes, key builders and a parser that maps a
//! concrete key back to what it addresses.
//!
//! ```text
//! {prefix}/v1/vehicles/{id}/samples|estimates|events|state|config
//! {prefix}/v1/service/{instance}/status
//! {prefix}/v1/service/{instance}            (liveliness token)
//! {prefix}/v1/shards/{s}/samples|estimates|events
//! {prefix}/v1/shards/{s}/samples/{gateway}  (a gateway's own shard samples)
//! {prefix}/v1/service/{instance}/shards      (ShardMap queryable)
//! {prefix}/v1/service/{instance}/shards/{count}/{set}   (liveliness token)
//! ```
//!
//! ```
//! use sideslip_proto::keys::{parse_key, Channel, Keys, KeyTarget, VehicleId};
//! let keys = Keys::default(); // prefix "sideslip"
//! let id: VehicleId = "car-42".parse().unwrap();
//! let key = keys.vehicle(&id, Channel::Samples);
//! assert_eq!(key, "sideslip/v1/vehicles/car-42/samples");
//! let parsed = parse_key(&key).unwrap();
//! assert_eq!(parsed.prefix.as_str(), "sideslip");
//! assert_eq!(parsed.target, KeyTarget::Vehicle { id, channel: Channel::Samples });
//! ```

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::shards::ShardSet;

/// The default key prefix.
pub const DEFAULT_PREFIX: &str = "sideslip";
/// The protocol-version key chunk.
pub const VERSION_CHUNK: &str = "v1";
/// Maximum length of a vehicle id or instance name, bytes.
pub const MAX_ID_LEN: usize = 128;

/// Why a string is not a valid vehicle id or instance name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IdError {
    /// The id is empty.
    Empty {
        /// `"vehicle id"` or `"instance name"`.
        what: &'static str,
    },
    /// The id is longer than [`MAX_ID_LEN`] bytes.
    TooLong {
        /// `"vehicle id"` or `"instance name"`.
        what: &'static str,
        /// Its length in bytes.
        len: usize,
    },
    /// The id contains a character outside `[A-Za-z0-9._-]`.
    BadChar {
        /// `"vehicle id"` or `"instance name"`.
        what: &'static str,
        /// The offending character.
        ch: char,
        /// Its byte offset.
        at: usize,
    },
}

impl fmt::Display for IdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const RULE: &str = "it must be 1 to 128 bytes of A-Z, a-z, 0-9, '.', '_' or '-'";
        match self {
            IdError::Empty { what } => write!(f, "empty {what}: {RULE}"),
            IdError::TooLong { what, len } => {
                write!(f, "{what} is {len} bytes long: {RULE}")
            }
            IdError::BadChar { what, ch, at } => {
                write!(f, "{what} has {ch:?} at byte {at}: {RULE}")
            }
        }
    }
}

impl std::error::Error for IdError {}

fn check_id(what: &'static str, s: &str) -> Result<(), IdError> {
    if s.is_empty() {
        return Err(IdError::Empty { what });
    }
    if let Some((at, ch)) = s
        .char_indices()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(IdError::BadChar { what, ch, at });
    }
    if s.len() > MAX_ID_LEN {
        return Err(IdError::TooLong { what, len: s.len() });
    }
    Ok(())
}

macro_rules! id_newtype {
    ($(#[$doc:meta])* $name:ident, $what:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            /// Validates `s`: 1–128 bytes of `[A-Za-z0-9._-]`.
            pub fn new(s: impl Into<String>) -> Result<Self, IdError> {
                let s = s.into();
                check_id($what, &s)?;
                Ok(Self(s))
            }

            /// The id as a string slice.
            pub fn as_str(&self) -> &str {
                &self.0
            }

            /// The id as an owned string.
            pub fn into_string(self) -> String {
                self.0
            }
        }

        impl FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

id_newtype!(
    /// A vehicle id: 1–128 bytes of `[A-Za-z0-9._-]`, so always exactly one
    /// key chunk. It can only hold a valid id.
    ///
    /// ```
    /// use sideslip_proto::keys::VehicleId;
    /// assert!(VehicleId::new("truck_7.eu-west").is_ok());
    /// let err = VehicleId::new("a/b").unwrap_err();
    /// assert!(err.to_string().contains("'/' at byte 1"));
    /// assert!(VehicleId::new("*").is_err());
    /// assert!(VehicleId::new("x".repeat(129)).is_err());
    /// ```
    VehicleId,
    "vehicle id"
);

id_newtype!(
    /// A service instance name: the same rules as a [`VehicleId`].
    InstanceId,
    "instance name"
);

id_newtype!(
    /// A gateway id: the identity a gateway has in the fleet file and the
    /// access-control rules (`docs/DEPLOY.md`), and the last chunk of its
    /// shard samples key `{prefix}/v1/shards/{s}/samples/{gateway}`
    /// (`docs/PROTOCOL.md` §15). The same rules as a [`VehicleId`].
    ///
    /// ```
    /// use sideslip_proto::keys::GatewayId;
    /// assert!(GatewayId::new("gw-depot-north").is_ok());
    /// assert!(GatewayId::new("gw a").is_err());
    /// ```
    GatewayId,
    "gateway id"
);

/// A key prefix: one or more non-empty chunks separated by `/`, without
/// wildcards or the Zenoh special characters `* $ ? #`, e.g. `sideslip` or
/// `fleet/eu/sideslip`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Prefix(String);

/// Why a string is not a valid [`Prefix`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PrefixError {
    /// The prefix is empty.
    Empty,
    /// The prefix has an empty chunk (leading, trailing or double `/`).
    EmptyChunk {
        /// The prefix given.
        prefix: String,
    },
    /// The prefix has a wildcard or special character.
    BadChar {
        /// The prefix given.
        prefix: String,
        /// The offending character.
        ch: char,
    },
}

impl fmt::Display for PrefixError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PrefixError::Empty => write!(
                f,
                "empty key prefix: give one or more '/'-separated chunks such as `{DEFAULT_PREFIX}`"
            ),
            PrefixError::EmptyChunk { prefix } => write!(
                f,
                "key prefix `{prefix}` has an empty chunk: no leading, trailing or doubled '/'"
            ),
            PrefixError::BadChar { prefix, ch } => write!(
                f,
                "key prefix `{prefix}` contains {ch:?}: wildcards and '*', '$', '?', '#' are not allowed in a prefix"
            ),
        }
    }
}

impl std::error::Error for PrefixError {}

impl Prefix {
    /// Validates a prefix.
    ///
    /// ```
    /// use sideslip_proto::keys::Prefix;
    /// assert!(Prefix::new("fleet/eu").is_ok());
    /// assert!(Prefix::new("fleet/**").is_err());
    /// assert!(Prefix::new("/fleet").is_err());
    /// ```
    pub fn new(s: impl Into<String>) -> Result<Self, PrefixError> {
        let s = s.into();
        if s.is_empty() {
            return Err(PrefixError::Empty);
        }
        if let Some(ch) = s
            .chars()
            .find(|c| matches!(c, '*' | '$' | '?' | '#') || c.is_control())
        {
            return Err(PrefixError::BadChar { prefix: s, ch });
        }
        if s.split('/').any(str::is_empty) {
            return Err(PrefixError::EmptyChunk { prefix: s });
        }
        Ok(Self(s))
    }

    /// The prefix as a string slice.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for Prefix {
    /// `sideslip`.
    fn default() -> Self {
        Self(DEFAULT_PREFIX.to_owned())
    }
}

impl FromStr for Prefix {
    type Err = PrefixError;
    fn from_str(s: &str) -> Result<Self, PrefixError> {
        Self::new(s)
    }
}

impl TryFrom<String> for Prefix {
    type Error = PrefixError;
    fn try_from(s: String) -> Result<Self, PrefixError> {
        Self::new(s)
    }
}

impl From<Prefix> for String {
    fn from(p: Prefix) -> String {
        p.0
    }
}

impl fmt::Display for Prefix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The per-vehicle channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// `samples`: vehicles put [`crate::SampleBatch`].
    Samples,
    /// `estimates`: the service puts [`crate::EstimateBatch`].
    Estimates,
    /// `events`: the service puts [`crate::Event`].
    Events,
    /// `state`: queryable, replies [`crate::VehicleState`].
    State,
    /// `config`: queryable, replies [`crate::VehicleConfig`].
    Config,
}

impl Channel {
    /// Every channel.
    pub const ALL: [Channel; 5] = [
        Channel::Samples,
        Channel::Estimates,
        Channel::Events,
        Channel::State,
        Channel::Config,
    ];

    /// The key chunk, e.g. `"samples"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Channel::Samples => "samples",
            Channel::Estimates => "estimates",
            Channel::Events => "events",
            Channel::State => "state",
            Channel::Config => "config",
        }
    }

    /// The message type carried on the channel (by a put or a successful
    /// reply), as in [`crate::Message::TYPE_NAME`].
    pub const fn message_type(self) -> &'static str {
        match self {
            Channel::Samples => "SampleBatch",
            Channel::Estimates => "EstimateBatch",
            Channel::Events => "Event",
            Channel::State => "VehicleState",
            Channel::Config => "VehicleConfig",
        }
    }

    fn from_chunk(s: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The channels of a shard key `{prefix}/v1/shards/{s}/{channel}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ShardChannel {
    /// `samples`: gateways put [`crate::FleetSampleBatch`].
    Samples,
    /// `estimates`: the service puts [`crate::FleetEstimateBatch`].
    Estimates,
    /// `events`: the service puts [`crate::Event`] (it names its vehicle).
    Events,
}

impl ShardChannel {
    /// Every shard channel.
    pub const ALL: [ShardChannel; 3] = [
        ShardChannel::Samples,
        ShardChannel::Estimates,
        ShardChannel::Events,
    ];

    /// The key chunk, e.g. `"samples"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            ShardChannel::Samples => "samples",
            ShardChannel::Estimates => "estimates",
            ShardChannel::Events => "events",
        }
    }

    /// The message type carried on the channel.
    pub const fn message_type(self) -> &'static str {
        match self {
            ShardChannel::Samples => "FleetSampleBatch",
            ShardChannel::Estimates => "FleetEstimateBatch",
            ShardChannel::Events => "Event",
        }
    }

    fn from_chunk(s: &str) -> Option<ShardChannel> {
        ShardChannel::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

impl fmt::Display for ShardChannel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Builds the key expressions under one prefix.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Keys {
    prefix: Prefix,
}

impl Keys {
    /// Keys under `prefix`.
    pub fn new(prefix: Prefix) -> Self {
        Self { prefix }
    }

    /// The prefix.
    pub fn prefix(&self) -> &Prefix {
        &self.prefix
    }

    /// `{prefix}/v1/vehicles/{id}/{channel}`.
    pub fn vehicle(&self, id: &VehicleId, channel: Channel) -> String {
        format!("{}/{VERSION_CHUNK}/vehicles/{id}/{channel}", self.prefix)
    }

    /// `{prefix}/v1/vehicles/*/{channel}`: every vehicle's channel (for
    /// subscribers, queryables and `state` queries for many vehicles).
    pub fn all_vehicles(&self, channel: Channel) -> String {
        format!("{}/{VERSION_CHUNK}/vehicles/*/{channel}", self.prefix)
    }

    /// `{prefix}/v1/vehicles/{id}/samples`.
    pub fn samples(&self, id: &VehicleId) -> String {
        self.vehicle(id, Channel::Samples)
    }

    /// `{prefix}/v1/vehicles/{id}/estimates`.
    pub fn estimates(&self, id: &VehicleId) -> String {
        self.vehicle(id, Channel::Estimates)
    }

    /// `{prefix}/v1/vehicles/{id}/events`.
    pub fn events(&self, id: &VehicleId) -> String {
        self.vehicle(id, Channel::Events)
    }

    /// `{prefix}/v1/vehicles/{id}/state`.
    pub fn state(&self, id: &VehicleId) -> String {
        self.vehicle(id, Channel::State)
    }

    /// `{prefix}/v1/vehicles/{id}/config`.
    pub fn config(&self, id: &VehicleId) -> String {
        self.vehicle(id, Channel::Config)
    }

    /// `{prefix}/v1/service/{instance}/status`.
    pub fn status(&self, instance: &InstanceId) -> String {
        format!("{}/{VERSION_CHUNK}/service/{instance}/status", self.prefix)
    }

    /// `{prefix}/v1/service/*/status`: every instance's status.
    pub fn all_status(&self) -> String {
        format!("{}/{VERSION_CHUNK}/service/*/status", self.prefix)
    }

    /// `{prefix}/v1/service/{instance}`: the instance's liveliness token.
    pub fn liveliness(&self, instance: &InstanceId) -> String {
        format!("{}/{VERSION_CHUNK}/service/{instance}", self.prefix)
    }

    /// `{prefix}/v1/service/*`: every instance's liveliness token.
    pub fn all_liveliness(&self) -> String {
        format!("{}/{VERSION_CHUNK}/service/*", self.prefix)
    }

    /// `{prefix}/v1/shards/{shard}/{channel}`.
    ///
    /// ```
    /// use sideslip_proto::keys::{Keys, ShardChannel};
    /// assert_eq!(Keys::default().shard(7, ShardChannel::Samples), "sideslip/v1/shards/7/samples");
    /// ```
    pub fn shard(&self, shard: u32, channel: ShardChannel) -> String {
        format!("{}/{VERSION_CHUNK}/shards/{shard}/{channel}", self.prefix)
    }

    /// `{prefix}/v1/shards/*/{channel}`: every shard's channel.
    pub fn all_shards(&self, channel: ShardChannel) -> String {
        format!("{}/{VERSION_CHUNK}/shards/*/{channel}", self.prefix)
    }

    /// The key a gateway puts shard `shard`'s fleet batches on:
    /// `{prefix}/v1/shards/{shard}/samples/{gateway}` with a gateway id,
    /// the plain `{prefix}/v1/shards/{shard}/samples` without.
    ///
    /// ```
    /// use sideslip_proto::keys::{GatewayId, Keys};
    /// let gw: GatewayId = "gw-a".parse().unwrap();
    /// assert_eq!(Keys::default().shard_samples(7, Some(&gw)), "sideslip/v1/shards/7/samples/gw-a");
    /// assert_eq!(Keys::default().shard_samples(7, None), "sideslip/v1/shards/7/samples");
    /// ```
    pub fn shard_samples(&self, shard: u32, gateway: Option<&GatewayId>) -> String {
        let plain = self.shard(shard, ShardChannel::Samples);
        match gateway {
            Some(gateway) => format!("{plain}/{gateway}"),
            None => plain,
        }
    }

    /// The service's fleet intake on shard `shard` (every shard for `None`):
    /// `{prefix}/v1/shards/{shard|*}/samples/**`, which matches the plain
    /// shard samples key and every gateway's, and no `@adv` key (a verbatim
    /// chunk, `docs/PROTOCOL.md` §1.1).
    ///
    /// ```
    /// use sideslip_proto::keys::Keys;
    /// assert_eq!(Keys::default().shard_intake(None), "sideslip/v1/shards/*/samples/**");
    /// assert_eq!(Keys::default().shard_intake(Some(3)), "sideslip/v1/shards/3/samples/**");
    /// ```
    pub fn shard_intake(&self, shard: Option<u32>) -> String {
        match shard {
            Some(shard) => format!("{}/**", self.shard(shard, ShardChannel::Samples)),
            None => format!("{}/**", self.all_shards(ShardChannel::Samples)),
        }
    }

    /// `{prefix}/v1/service/{instance}/shards`: the instance's
    /// [`crate::ShardMap`] queryable.
    pub fn shard_map(&self, instance: &InstanceId) -> String {
        format!("{}/{VERSION_CHUNK}/service/{instance}/shards", self.prefix)
    }

    /// `{prefix}/v1/service/*/shards`: every instance's [`crate::ShardMap`]
    /// queryable.
    ///
    /// ```
    /// use sideslip_proto::keys::Keys;
    /// assert_eq!(Keys::default().all_shard_maps(), "sideslip/v1/service/*/shards");
    /// ```
    pub fn all_shard_maps(&self) -> String {
        format!("{}/{VERSION_CHUNK}/service/*/shards", self.prefix)
    }

    /// `{prefix}/v1/service/{instance}/shards/{count}/{set}`: the liveliness
    /// token naming the shards the instance serves, e.g.
    /// `sideslip/v1/service/eu-1/shards/256/0-127`.
    pub fn shard_token(&self, instance: &InstanceId, set: &ShardSet) -> String {
        format!(
            "{}/{VERSION_CHUNK}/service/{instance}/shards/{}/{set}",
            self.prefix,
            set.count()
        )
    }

    /// `{prefix}/v1/service/*/shards/**`: every instance's shard token.
    pub fn all_shard_tokens(&self) -> String {
        format!("{}/{VERSION_CHUNK}/service/*/shards/**", self.prefix)
    }

    /// Parses `key` like [`parse_key`] and also requires it to be under this
    /// prefix.
    ///
    /// ```
    /// use sideslip_proto::keys::{KeyError, Keys, Prefix};
    /// let keys = Keys::new(Prefix::new("fleet").unwrap());
    /// assert!(keys.parse("fleet/v1/service/a/status").is_ok());
    /// assert!(matches!(keys.parse("sideslip/v1/service/a/status"),
    ///                  Err(KeyError::ForeignPrefix { .. })));
    /// ```
    pub fn parse(&self, key: &str) -> Result<KeyTarget, KeyError> {
        let parsed = parse_key(key)?;
        if parsed.prefix != self.prefix {
            return Err(KeyError::ForeignPrefix {
                key: key.to_owned(),
                expected: self.prefix.clone(),
            });
        }
        Ok(parsed.target)
    }
}

/// What a key addresses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyTarget {
    /// `…/v1/vehicles/{id}/{channel}`.
    Vehicle {
        /// The vehicle.
        id: VehicleId,
        /// The channel.
        channel: Channel,
    },
    /// `…/v1/service/{instance}/status`.
    Status {
        /// The instance.
        instance: InstanceId,
    },
    /// `…/v1/service/{instance}` (liveliness).
    Liveliness {
        /// The instance.
        instance: InstanceId,
    },
    /// `…/v1/shards/{shard}/{channel}`.
    Shard {
        /// The shard number (below the deployment's shard count, which the
        /// key does not carry).
        shard: u32,
        /// The channel.
        channel: ShardChannel,
    },
    /// `…/v1/shards/{shard}/samples/{gateway}`: gateway `gateway`'s fleet
    /// batches of shard `shard`.
    GatewaySamples {
        /// The shard number (as in [`KeyTarget::Shard`]).
        shard: u32,
        /// The gateway that puts on it.
        gateway: GatewayId,
    },
    /// `…/v1/service/{instance}/shards` (the shard map queryable).
    ShardMap {
        /// The instance.
        instance: InstanceId,
    },
    /// `…/v1/service/{instance}/shards/{count}/{set}` (liveliness).
    ShardToken {
        /// The instance.
        instance: InstanceId,
        /// The shards it serves.
        set: ShardSet,
    },
}

/// A parsed key: its prefix and what it addresses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParsedKey {
    /// Everything before `/v1/`.
    pub prefix: Prefix,
    /// What the key addresses.
    pub target: KeyTarget,
}

/// Why a key is not a sideslip key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyError {
    /// The key does not have the shape of any sideslip key.
    Foreign {
        /// The key.
        key: String,
    },
    /// The key is a sideslip key of another protocol version (`v2/…`).
    UnsupportedVersion {
        /// The key.
        key: String,
        /// The version chunk found.
        found: String,
    },
    /// The key has a sideslip shape but an unknown channel.
    UnknownChannel {
        /// The key.
        key: String,
        /// The last chunk found.
        found: String,
    },
    /// The vehicle id (or instance name) chunk is invalid.
    InvalidId {
        /// The key.
        key: String,
        /// Why.
        error: IdError,
    },
    /// The prefix part is invalid (e.g. a wildcard).
    InvalidPrefix {
        /// The key.
        key: String,
        /// Why.
        error: PrefixError,
    },
    /// The shard chunk of a shard key is not a decimal number without
    /// leading zeros, or a shard token's count or set is invalid.
    InvalidShard {
        /// The key.
        key: String,
        /// Why.
        detail: String,
    },
    /// The key is under another prefix than the one configured.
    ForeignPrefix {
        /// The key.
        key: String,
        /// The configured prefix.
        expected: Prefix,
    },
}

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyError::Foreign { key } => write!(
                f,
                "`{key}` is not a sideslip key: expected {{prefix}}/v1/vehicles/{{id}}/{{samples|estimates|events|state|config}}, {{prefix}}/v1/service/{{instance}}/status, {{prefix}}/v1/service/{{instance}}, {{prefix}}/v1/shards/{{s}}/{{samples|estimates|events}}, {{prefix}}/v1/shards/{{s}}/samples/{{gateway}} or {{prefix}}/v1/service/{{instance}}/shards[/{{count}}/{{set}}]"
            ),
            KeyError::UnsupportedVersion { key, found } => write!(
                f,
                "`{key}` uses protocol version chunk `{found}`; this build speaks `{VERSION_CHUNK}`"
            ),
            KeyError::UnknownChannel { key, found } => write!(
                f,
                "`{key}` ends in unknown channel `{found}`; use samples, estimates, events, state or config"
            ),
            KeyError::InvalidId { key, error } => write!(f, "in key `{key}`: {error}"),
            KeyError::InvalidPrefix { key, error } => write!(f, "in key `{key}`: {error}"),
            KeyError::InvalidShard { key, detail } => write!(f, "in key `{key}`: {detail}"),
            KeyError::ForeignPrefix { key, expected } => {
                write!(f, "`{key}` is not under the configured prefix `{expected}`")
            }
        }
    }
}

impl std::error::Error for KeyError {}

fn is_version_chunk(s: &str) -> bool {
    s.len() >= 2 && s.starts_with('v') && s[1..].bytes().all(|b| b.is_ascii_digit())
}

/// The prefix of `key`: its first `end` chunks (at least one).
fn prefix_before(key: &str, chunks: &[&str], end: usize) -> Result<Prefix, KeyError> {
    if end == 0 {
        return Err(KeyError::Foreign { key: key.to_owned() });
    }
    Prefix::new(chunks[..end].join("/")).map_err(|error| KeyError::InvalidPrefix {
        key: key.to_owned(),
        error,
    })
}

/// `Ok` for this build's version chunk, else the version `key` speaks.
fn check_version_chunk(key: &str, chunk: &str) -> Result<(), KeyError> {
    if chunk == VERSION_CHUNK {
        Ok(())
    } else {
        Err(KeyError::UnsupportedVersion {
            key: key.to_owned(),
            found: chunk.to_owned(),
        })
    }
}

/// Parses a concrete key back into its prefix and target.
///
/// The key is split into chunks and matched from the end, so any valid
/// prefix (including one with several chunks) works. Keys of another shape
/// are [`KeyError::Foreign`]; `…/v2/vehicles/…` is
/// [`KeyError::UnsupportedVersion`].
///
/// ```
/// use sideslip_proto::keys::{parse_key, KeyError, KeyTarget};
/// let p = parse_key("fleet/eu/v1/service/node-1").unwrap();
/// assert_eq!(p.prefix.as_str(), "fleet/eu");
/// assert!(matches!(p.target, KeyTarget::Liveliness { .. }));
/// assert!(matches!(parse_key("some/other/key"), Err(KeyError::Foreign { .. })));
/// ```
pub fn parse_key(key: &str) -> Result<ParsedKey, KeyError> {
    let chunks: Vec<&str> = key.split('/').collect();
    let n = chunks.len();
    let foreign = || KeyError::Foreign { key: key.to_owned() };
    let prefix_of = |end: usize| prefix_before(key, &chunks, end);
    let check_version = |chunk: &str| check_version_chunk(key, chunk);
    let invalid_id = |error| KeyError::InvalidId {
        key: key.to_owned(),
        error,
    };

    // {prefix}/vN/vehicles/{id}/{channel}
    if n >= 5 && chunks[n - 3] == "vehicles" && is_version_chunk(chunks[n - 4]) {
        check_version(chunks[n - 4])?;
        let channel = Channel::from_chunk(chunks[n - 1]).ok_or_else(|| KeyError::UnknownChannel {
            key: key.to_owned(),
            found: chunks[n - 1].to_owned(),
        })?;
        let id = VehicleId::new(chunks[n - 2]).map_err(invalid_id)?;
        return Ok(ParsedKey {
            prefix: prefix_of(n - 4)?,
            target: KeyTarget::Vehicle { id, channel },
        });
    }
    // {prefix}/vN/service/{instance}/status
    if n >= 5 && chunks[n - 1] == "status" && chunks[n - 3] == "service" && is_version_chunk(chunks[n - 4]) {
        check_version(chunks[n - 4])?;
        let instance = InstanceId::new(chunks[n - 2]).map_err(invalid_id)?;
        return Ok(ParsedKey {
            prefix: prefix_of(n - 4)?,
            target: KeyTarget::Status { instance },
        });
    }
    if let Some(parsed) = parse_shard_key(key, &chunks)? {
        return Ok(parsed);
    }
    // {prefix}/vN/service/{instance}
    if n >= 4 && chunks[n - 2] == "service" && is_version_chunk(chunks[n - 3]) {
        check_version(chunks[n - 3])?;
        let instance = InstanceId::new(chunks[n - 1]).map_err(invalid_id)?;
        return Ok(ParsedKey {
            prefix: prefix_of(n - 3)?,
            target: KeyTarget::Liveliness { instance },
        });
    }
    Err(foreign())
}

/// The shard number of a key chunk: decimal, no leading zeros.
fn shard_number(chunk: &str) -> Option<u32> {
    let canonical = !chunk.is_empty()
        && chunk.bytes().all(|b| b.is_ascii_digit())
        && (chunk == "0" || !chunk.starts_with('0'));
    canonical.then(|| chunk.parse().ok()).flatten()
}

/// The shard of a shard key's chunk, or why it is none.
fn shard_chunk(key: &str, chunk: &str) -> Result<u32, KeyError> {
    shard_number(chunk).ok_or_else(|| KeyError::InvalidShard {
        key: key.to_owned(),
        detail: format!("shard `{chunk}` is not a shard number (decimal, no leading zeros)"),
    })
}

/// The shard keys of [`parse_key`]: `…/vN/shards/{s}/{channel}`,
/// `…/vN/shards/{s}/samples/{gateway}`, `…/vN/service/{instance}/shards` and
/// `…/vN/service/{instance}/shards/{count}/{set}`; `None` for other shapes.
fn parse_shard_key(key: &str, chunks: &[&str]) -> Result<Option<ParsedKey>, KeyError> {
    let n = chunks.len();
    let prefix_of = |end: usize| prefix_before(key, chunks, end);
    let version = |chunk: &str| check_version_chunk(key, chunk);
    let invalid_shard = |detail: String| KeyError::InvalidShard {
        key: key.to_owned(),
        detail,
    };
    let instance = |chunk: &str| {
        InstanceId::new(chunk).map_err(|error| KeyError::InvalidId {
            key: key.to_owned(),
            error,
        })
    };
    // {prefix}/vN/service/{instance}/shards/{count}/{set}
    if n >= 7 && chunks[n - 3] == "shards" && chunks[n - 5] == "service" && is_version_chunk(chunks[n - 6]) {
        version(chunks[n - 6])?;
        let count = shard_number(chunks[n - 2])
            .ok_or_else(|| invalid_shard(format!("shard count `{}` is not a number", chunks[n - 2])))?;
        let set = ShardSet::parse(chunks[n - 1], count).map_err(|e| invalid_shard(e.to_string()))?;
        let target = KeyTarget::ShardToken {
            instance: instance(chunks[n - 4])?,
            set,
        };
        return Ok(Some(ParsedKey {
            prefix: prefix_of(n - 6)?,
            target,
        }));
    }
    // {prefix}/vN/shards/{s}/{channel}
    if n >= 5 && chunks[n - 3] == "shards" && is_version_chunk(chunks[n - 4]) {
        version(chunks[n - 4])?;
        let channel = ShardChannel::from_chunk(chunks[n - 1]).ok_or_else(|| KeyError::UnknownChannel {
            key: key.to_owned(),
            found: chunks[n - 1].to_owned(),
        })?;
        let shard = shard_chunk(key, chunks[n - 2])?;
        let target = KeyTarget::Shard { shard, channel };
        return Ok(Some(ParsedKey {
            prefix: prefix_of(n - 4)?,
            target,
        }));
    }
    // {prefix}/vN/shards/{s}/samples/{gateway}
    if n >= 6
        && chunks[n - 2] == ShardChannel::Samples.as_str()
        && chunks[n - 4] == "shards"
        && is_version_chunk(chunks[n - 5])
    {
        version(chunks[n - 5])?;
        let shard = shard_chunk(key, chunks[n - 3])?;
        let gateway = GatewayId::new(chunks[n - 1]).map_err(|error| KeyError::InvalidId {
            key: key.to_owned(),
            error,
        })?;
        return Ok(Some(ParsedKey {
            prefix: prefix_of(n - 5)?,
            target: KeyTarget::GatewaySamples { shard, gateway },
        }));
    }
    // {prefix}/vN/service/{instance}/shards
    if n >= 5 && chunks[n - 1] == "shards" && chunks[n - 3] == "service" && is_version_chunk(chunks[n - 4]) {
        version(chunks[n - 4])?;
        let target = KeyTarget::ShardMap {
            instance: instance(chunks[n - 2])?,
        };
        return Ok(Some(ParsedKey {
            prefix: prefix_of(n - 4)?,
            target,
        }));
    }
    Ok(None)
}
