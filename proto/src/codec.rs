//! Payload codecs selected by the Zenoh encoding string (SPEC §8):
//! postcard (`application/x-postcard;sideslip.v1.<Type>`, the default) and
//! JSON (`application/json`).
//!
//! Decoding never panics on any input. It checks, in this order: the payload
//! size against [`Limits::max_payload`] (before looking at the bytes), the
//! encoding string and its type name, the message `version`, the body
//! (trailing bytes are an error), and the batch length against
//! [`Limits::max_batch`]. Each failure is a distinct [`DecodeError`] that
//! maps to a [`RejectReason`] and an [`ErrorCode`].
//!
//! ```
//! use sideslip_proto::{codec, Sample, SampleBatch};
//! let batch = SampleBatch::new(vec![Sample {
//!     t_us: 10_000, steer: 0.1, ax: -0.2, yaw_rate: Some(0.05), ay: None, speed: Some(20.0),
//! }]);
//! let (bytes, encoding) = codec::encode(&batch).unwrap();
//! assert_eq!(encoding, "application/x-postcard;sideslip.v1.SampleBatch");
//! let back: SampleBatch = codec::decode(&bytes, &encoding).unwrap();
//! assert_eq!(back, batch);
//!
//! // The same message as JSON, and a wrong encoding:
//! let (json, enc) = codec::encode_with(&batch, codec::Codec::Json).unwrap();
//! assert_eq!(enc, "application/json");
//! assert_eq!(codec::decode::<SampleBatch>(&json, &enc).unwrap(), batch);
//! let err = codec::decode::<SampleBatch>(&bytes, "text/plain").unwrap_err();
//! assert_eq!(err.reject_reason(), sideslip_proto::RejectReason::WrongEncoding);
//! ```

use std::fmt;
use std::str::FromStr;

use serde::Deserialize;

use crate::messages::{ErrorCode, ErrorReply, Message, RejectReason, PROTOCOL_VERSION};

/// The Zenoh encoding of JSON payloads.
pub const JSON_ENCODING: &str = "application/json";
/// The Zenoh encoding prefix of postcard payloads (before `;schema`).
pub const POSTCARD_ENCODING: &str = "application/x-postcard";
/// The schema prefix that precedes the type name: `sideslip.v1.`.
pub const SCHEMA_PREFIX: &str = "sideslip.v1.";
/// Default [`Limits::max_payload`]: 1 MiB.
pub const DEFAULT_MAX_PAYLOAD: usize = 1 << 20;
/// Default [`Limits::max_batch`]: 10 000 elements.
pub const DEFAULT_MAX_BATCH: usize = 10_000;

/// A payload format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Codec {
    /// postcard 1.x, the default.
    #[default]
    Postcard,
    /// JSON (UTF-8).
    Json,
}

impl Codec {
    /// The encoding string for message type `T` in this codec:
    /// `application/x-postcard;sideslip.v1.<Type>` or `application/json`.
    pub fn encoding_for<T: Message>(self) -> String {
        self.encoding_string(T::TYPE_NAME)
    }

    /// The encoding string for the message type named `type_name`.
    pub fn encoding_string(self, type_name: &str) -> String {
        match self {
            Codec::Postcard => format!("{POSTCARD_ENCODING};{SCHEMA_PREFIX}{type_name}"),
            Codec::Json => JSON_ENCODING.to_owned(),
        }
    }

    /// The codec named by a query parameter value: `json` or `postcard`
    /// (the `encoding=` selector parameter, see `docs/PROTOCOL.md`).
    pub fn from_parameter(value: &str) -> Option<Codec> {
        match value.trim().to_ascii_lowercase().as_str() {
            "json" => Some(Codec::Json),
            "postcard" => Some(Codec::Postcard),
            _ => None,
        }
    }

    /// Encodes `msg`.
    pub fn encode<T: Message>(self, msg: &T) -> Result<Vec<u8>, EncodeError> {
        let res = match self {
            Codec::Postcard => postcard::to_allocvec(msg).map_err(|e| e.to_string()),
            Codec::Json => serde_json::to_vec(msg).map_err(|e| e.to_string()),
        };
        res.map_err(|detail| EncodeError {
            type_name: T::TYPE_NAME,
            detail,
        })
    }
}

impl fmt::Display for Codec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Codec::Postcard => "postcard",
            Codec::Json => "json",
        })
    }
}

/// A parsed encoding string: the codec and, if the string names one, the
/// message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Encoding {
    /// The codec.
    pub codec: Codec,
    /// The type name from a `;sideslip.v1.<Type>` schema, if present.
    pub type_name: Option<String>,
}

/// An encoding string that is not one of the protocol's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodingError {
    /// The encoding string given.
    pub found: String,
    /// What is wrong with it.
    pub detail: String,
}

impl fmt::Display for EncodingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unsupported encoding `{}` ({}); use `{POSTCARD_ENCODING};{SCHEMA_PREFIX}<Type>` or `{JSON_ENCODING}`",
            self.found, self.detail
        )
    }
}

impl std::error::Error for EncodingError {}

impl Encoding {
    /// Parses an encoding string.
    ///
    /// Accepted: `application/x-postcard;sideslip.v1.<Type>`, bare
    /// `application/x-postcard` (type known from the key),
    /// `application/json`, `application/json;charset=utf-8` and
    /// `application/json;sideslip.v1.<Type>`. The MIME part is
    /// case-insensitive; surrounding whitespace is ignored.
    ///
    /// ```
    /// use sideslip_proto::codec::{Codec, Encoding};
    /// let e = Encoding::parse("application/x-postcard;sideslip.v1.Event").unwrap();
    /// assert_eq!(e.codec, Codec::Postcard);
    /// assert_eq!(e.type_name.as_deref(), Some("Event"));
    /// assert!(Encoding::parse("zenoh/bytes").is_err());
    /// ```
    pub fn parse(s: &str) -> Result<Encoding, EncodingError> {
        let err = |detail: &str| EncodingError {
            found: s.to_owned(),
            detail: detail.to_owned(),
        };
        let (mime, schema) = match s.split_once(';') {
            Some((m, sch)) => (m.trim(), Some(sch.trim())),
            None => (s.trim(), None),
        };
        let codec = if mime.eq_ignore_ascii_case(POSTCARD_ENCODING) {
            Codec::Postcard
        } else if mime.eq_ignore_ascii_case(JSON_ENCODING) {
            Codec::Json
        } else if mime.is_empty() {
            return Err(err("no encoding given"));
        } else {
            return Err(err("unknown MIME type"));
        };
        let type_name = match schema {
            None | Some("") => None,
            Some(sch) => {
                if let Some(name) = sch.strip_prefix(SCHEMA_PREFIX) {
                    if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric()) {
                        return Err(err("the schema's type name is empty or not alphanumeric"));
                    }
                    Some(name.to_owned())
                } else if codec == Codec::Json && sch.eq_ignore_ascii_case("charset=utf-8") {
                    None
                } else if sch.starts_with("sideslip.") {
                    return Err(err("schema of another protocol version"));
                } else {
                    return Err(err("unknown schema"));
                }
            }
        };
        Ok(Encoding { codec, type_name })
    }
}

impl FromStr for Encoding {
    type Err = EncodingError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Encoding::parse(s)
    }
}

/// A message that could not be encoded (does not happen for the types of
/// this crate; kept so that no encoder path can panic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodeError {
    /// The message type.
    pub type_name: &'static str,
    /// What the serialiser said.
    pub detail: String,
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "cannot encode {}: {}", self.type_name, self.detail)
    }
}

impl std::error::Error for EncodeError {}

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecodeError {
    /// The bytes are not a valid encoding of the message (bad JSON, bad
    /// UTF-8, bad Option tag or enum discriminant, trailing bytes, missing
    /// field, …).
    Malformed {
        /// The expected message type.
        type_name: &'static str,
        /// What the decoder said.
        detail: String,
    },
    /// The payload ended before the message was complete.
    Truncated {
        /// The expected message type.
        type_name: &'static str,
        /// Payload length, bytes.
        len: usize,
    },
    /// The payload is larger than [`Limits::max_payload`]; it was not
    /// decoded.
    Oversized {
        /// Payload length, bytes.
        len: usize,
        /// The limit, bytes.
        max: usize,
    },
    /// The batch has more elements than [`Limits::max_batch`].
    BatchTooLong {
        /// The message type.
        type_name: &'static str,
        /// Elements in the batch.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The encoding string is unknown or names another message type.
    WrongEncoding {
        /// The expected message type.
        type_name: &'static str,
        /// The encoding string given.
        found: String,
        /// What is wrong with it.
        detail: String,
    },
    /// The message's `version` is not [`PROTOCOL_VERSION`].
    UnsupportedVersion {
        /// The message type.
        type_name: &'static str,
        /// The version found.
        found: u16,
    },
}

impl DecodeError {
    /// The reject reason under which the service counts this error.
    pub fn reject_reason(&self) -> RejectReason {
        match self {
            DecodeError::Malformed { .. } => RejectReason::MalformedPayload,
            DecodeError::Truncated { .. } => RejectReason::Truncated,
            DecodeError::Oversized { .. } | DecodeError::BatchTooLong { .. } => RejectReason::Oversized,
            DecodeError::WrongEncoding { .. } => RejectReason::WrongEncoding,
            DecodeError::UnsupportedVersion { .. } => RejectReason::UnsupportedVersion,
        }
    }

    /// The error code of the [`ErrorReply`] to a query whose payload failed.
    pub fn error_code(&self) -> ErrorCode {
        match self {
            DecodeError::Malformed { .. } => ErrorCode::MalformedPayload,
            DecodeError::Truncated { .. } => ErrorCode::Truncated,
            DecodeError::Oversized { .. } | DecodeError::BatchTooLong { .. } => ErrorCode::Oversized,
            DecodeError::WrongEncoding { .. } => ErrorCode::WrongEncoding,
            DecodeError::UnsupportedVersion { .. } => ErrorCode::UnsupportedVersion,
        }
    }

    /// An [`ErrorReply`] describing this error.
    pub fn to_error_reply(&self) -> ErrorReply {
        ErrorReply::new(self.error_code(), self.to_string())
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Malformed { type_name, detail } => write!(
                f,
                "malformed {type_name} payload: {detail}; see docs/PROTOCOL.md for the layout"
            ),
            DecodeError::Truncated { type_name, len } => write!(
                f,
                "truncated {type_name} payload: {len} bytes end before the message is complete"
            ),
            DecodeError::Oversized { len, max } => write!(
                f,
                "payload of {len} bytes exceeds the maximum of {max} bytes; split it into smaller batches"
            ),
            DecodeError::BatchTooLong { type_name, len, max } => write!(
                f,
                "{type_name} has {len} elements, more than the maximum of {max}; split it into smaller batches"
            ),
            DecodeError::WrongEncoding {
                type_name,
                found,
                detail,
            } => write!(
                f,
                "wrong encoding `{found}` for a {type_name} ({detail}); use `{POSTCARD_ENCODING};{SCHEMA_PREFIX}{type_name}` or `{JSON_ENCODING}`"
            ),
            DecodeError::UnsupportedVersion { type_name, found } => write!(
                f,
                "{type_name} has version {found}; this build speaks version {PROTOCOL_VERSION}"
            ),
        }
    }
}

impl std::error::Error for DecodeError {}

/// Size limits applied when decoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted payload, bytes (checked before decoding).
    pub max_payload: usize,
    /// Largest accepted number of samples or estimates in one batch.
    pub max_batch: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_payload: DEFAULT_MAX_PAYLOAD,
            max_batch: DEFAULT_MAX_BATCH,
        }
    }
}

/// Reads only the `version` field of a JSON object.
#[derive(Deserialize)]
struct JsonVersionProbe {
    #[serde(default)]
    version: Option<u16>,
}

impl Limits {
    /// Decodes a `T` from `bytes` labelled with the encoding string
    /// `encoding`, under these limits.
    ///
    /// ```
    /// use sideslip_proto::codec::{DecodeError, Limits};
    /// use sideslip_proto::SampleBatch;
    /// let limits = Limits { max_payload: 4, ..Limits::default() };
    /// let err = limits.decode::<SampleBatch>(&[1, 0, 0, 0, 0], "application/x-postcard").unwrap_err();
    /// assert_eq!(err, DecodeError::Oversized { len: 5, max: 4 });
    /// ```
    pub fn decode<T: Message>(&self, bytes: &[u8], encoding: &str) -> Result<T, DecodeError> {
        if bytes.len() > self.max_payload {
            return Err(DecodeError::Oversized {
                len: bytes.len(),
                max: self.max_payload,
            });
        }
        let enc = Encoding::parse(encoding).map_err(|e| DecodeError::WrongEncoding {
            type_name: T::TYPE_NAME,
            found: e.found,
            detail: e.detail,
        })?;
        if let Some(name) = &enc.type_name {
            if name != T::TYPE_NAME {
                return Err(DecodeError::WrongEncoding {
                    type_name: T::TYPE_NAME,
                    found: encoding.to_owned(),
                    detail: format!("it labels a {name}"),
                });
            }
        }
        let msg: T = match enc.codec {
            Codec::Postcard => decode_postcard(bytes)?,
            Codec::Json => decode_json(bytes)?,
        };
        if let Some(len) = msg.batch_len() {
            if len > self.max_batch {
                return Err(DecodeError::BatchTooLong {
                    type_name: T::TYPE_NAME,
                    len,
                    max: self.max_batch,
                });
            }
        }
        Ok(msg)
    }
}

fn postcard_error<T: Message>(e: postcard::Error, len: usize) -> DecodeError {
    match e {
        postcard::Error::DeserializeUnexpectedEnd => DecodeError::Truncated {
            type_name: T::TYPE_NAME,
            len,
        },
        other => DecodeError::Malformed {
            type_name: T::TYPE_NAME,
            detail: other.to_string(),
        },
    }
}

fn check_version<T: Message>(version: u16) -> Result<(), DecodeError> {
    if version == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(DecodeError::UnsupportedVersion {
            type_name: T::TYPE_NAME,
            found: version,
        })
    }
}

fn decode_postcard<T: Message>(bytes: &[u8]) -> Result<T, DecodeError> {
    // The version comes first in every message: check it before the body,
    // whose layout may differ in another version.
    let (version, _) =
        postcard::take_from_bytes::<u16>(bytes).map_err(|e| postcard_error::<T>(e, bytes.len()))?;
    check_version::<T>(version)?;
    let (msg, rest) = T::take_postcard(bytes).map_err(|e| postcard_error::<T>(e, bytes.len()))?;
    if !rest.is_empty() {
        return Err(DecodeError::Malformed {
            type_name: T::TYPE_NAME,
            detail: format!("{} trailing bytes after the end of the message", rest.len()),
        });
    }
    Ok(msg)
}

fn json_error<T: Message>(e: serde_json::Error, len: usize) -> DecodeError {
    if e.is_eof() {
        DecodeError::Truncated {
            type_name: T::TYPE_NAME,
            len,
        }
    } else {
        DecodeError::Malformed {
            type_name: T::TYPE_NAME,
            detail: e.to_string(),
        }
    }
}

/// JSON is UTF-8 (RFC 8259 §8.1), checked over the whole payload first:
/// serde_json alone does not look inside the strings it skips, so a
/// Latin-1 byte in an ignored field would otherwise pass. A sequence cut
/// off at the end is [`DecodeError::Truncated`].
fn decode_json<T: Message>(bytes: &[u8]) -> Result<T, DecodeError> {
    let text = std::str::from_utf8(bytes).map_err(|e| match e.error_len() {
        None => DecodeError::Truncated {
            type_name: T::TYPE_NAME,
            len: bytes.len(),
        },
        Some(_) => DecodeError::Malformed {
            type_name: T::TYPE_NAME,
            detail: format!(
                "the JSON is not UTF-8 (invalid byte 0x{:02x} at offset {}): send JSON as UTF-8",
                bytes[e.valid_up_to()],
                e.valid_up_to()
            ),
        },
    })?;
    let probe: JsonVersionProbe = serde_json::from_str(text).map_err(|e| json_error::<T>(e, bytes.len()))?;
    if let Some(v) = probe.version {
        check_version::<T>(v)?;
    }
    serde_json::from_str(text).map_err(|e| json_error::<T>(e, bytes.len()))
}

/// Encodes `msg` as postcard; returns the bytes and the encoding string
/// `application/x-postcard;sideslip.v1.<Type>`.
pub fn encode<T: Message>(msg: &T) -> Result<(Vec<u8>, String), EncodeError> {
    encode_with(msg, Codec::Postcard)
}

/// Encodes `msg` in `codec`; returns the bytes and the encoding string.
pub fn encode_with<T: Message>(msg: &T, codec: Codec) -> Result<(Vec<u8>, String), EncodeError> {
    Ok((codec.encode(msg)?, codec.encoding_for::<T>()))
}

/// Decodes a `T` from `bytes` labelled `encoding`, with the default
/// [`Limits`].
pub fn decode<T: Message>(bytes: &[u8], encoding: &str) -> Result<T, DecodeError> {
    Limits::default().decode(bytes, encoding)
}
