"""The exceptions of the sideslip client.

Every error the package raises derives from :class:`SideslipError`, so one
``except sideslip.SideslipError`` catches them all. Decoding errors carry the
:class:`~sideslip.messages.RejectReason` name under which the service would
count the same input (``truncated``, ``malformed_payload``, …).
"""

from __future__ import annotations


class SideslipError(Exception):
    """Base class of every error raised by the sideslip client."""


class DecodeError(SideslipError, ValueError):
    """A payload is not a valid encoding of the expected message.

    Attributes:
        type_name: the message type that was expected, e.g. ``"SampleBatch"``.
        reason: the wire name of the matching reject reason
            (``"malformed_payload"``, ``"truncated"``, ``"wrong_encoding"``,
            ``"unsupported_version"``).
    """

    reason = "malformed_payload"

    def __init__(self, type_name: str, detail: str) -> None:
        super().__init__(f"{self._what()} {type_name} payload: {detail}")
        self.type_name = type_name
        self.detail = detail

    def _what(self) -> str:
        return "malformed"


class Malformed(DecodeError):
    """The bytes are not a valid encoding (bad tag, bad UTF-8, trailing bytes, …)."""


class Truncated(DecodeError):
    """The payload ends before the message is complete."""

    reason = "truncated"

    def _what(self) -> str:
        return "truncated"


class WrongEncoding(DecodeError):
    """The encoding string is unknown or names another message type."""

    reason = "wrong_encoding"

    def _what(self) -> str:
        return "wrong encoding for a"


class UnsupportedVersion(DecodeError):
    """The message's ``version`` field is not 1, the version this client speaks."""

    reason = "unsupported_version"

    def __init__(self, type_name: str, found: int) -> None:
        super().__init__(type_name, f"version {found}; this client speaks version 1")
        self.found = found

    def _what(self) -> str:
        return "unsupported"


class EncodeError(SideslipError, ValueError):
    """A value cannot be encoded (out of range integer, wrong type, NaN in a required JSON field, …)."""


class ServiceError(SideslipError):
    """The service answered a query with an error reply.

    Attributes:
        code: the wire name of the :class:`~sideslip.messages.ErrorCode`,
            e.g. ``"invalid_config"`` or ``"unknown_vehicle"``.
        message: the service's explanation, verbatim.
        key: the key expression of the query.
    """

    def __init__(self, code: str, message: str, key: str = "") -> None:
        where = f" (query on {key})" if key else ""
        super().__init__(f"{code}: {message}{where}")
        self.code = code
        self.message = message
        self.key = key


class NoReply(SideslipError, TimeoutError):
    """Nobody answered a query within the timeout (no service, wrong prefix or endpoint)."""
