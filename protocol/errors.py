"""The protocol package's one exception tree.

    ProtocolError
    ├── CatalogError            the message catalog itself is malformed (found at import)
    ├── EncodeError             a message cannot be put on the wire (names message, field, value)
    ├── DecodeError             bytes from the wire are refused
    │   ├── CobsError           the COBS code bytes do not add up
    │   ├── FrameTooShort       fewer bytes than a header and a CRC
    │   ├── FrameTooLong        more bytes than the largest frame
    │   ├── CrcError            checksum (with the schema hash folded in) does not match
    │   ├── VersionMismatch     valid CRC, other protocol version in the header
    │   ├── UnknownMessageType  valid CRC, type id not in this catalog
    │   ├── PayloadLengthError  the payload is not the size the message type has
    │   └── FieldDecodeError    a decoded value is outside its field's range
    └── LinkError               (protocol.emulator) the line or a transport failed
        ├── LinkConfigError     a LineConfig value is out of range (also a ValueError)
        ├── LinkTimeError       emulator time went backwards (also a ValueError)
        └── TransportError      (protocol.transport) a port cannot be opened or used

Every error carries the values that disagree as attributes (`expected`/`actual` and the like),
so a counter or a log line can say what was wrong without parsing the text. The streaming
decoder never raises these: it counts them (see `codec.FrameDecoder`).
"""

from __future__ import annotations

from typing import Any


class ProtocolError(Exception):
    """Base of every protocol failure."""

    def __init__(self, text: str, *args: Any) -> None:
        super().__init__(text)
        # The structured arguments, so the error pickles (the relay crosses processes).
        self._args = args

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), self._args)


class CatalogError(ProtocolError):
    """A message class in the catalog is malformed (a bug in catalog.py, found at import)."""

    def __init__(self, message_name: str, reason: str) -> None:
        super().__init__(f"catalog: {message_name}: {reason}", message_name, reason)
        self.message_name = message_name
        self.reason = reason


class EncodeError(ProtocolError):
    """A message (or a header value) cannot be encoded; nothing was produced."""

    def __init__(self, message_name: str, field: str | None, value: Any, reason: str) -> None:
        where = f"{message_name}.{field}" if field else message_name
        super().__init__(f"cannot encode {where} = {value!r}: {reason}", message_name, field, value, reason)
        self.message_name = message_name
        self.field = field
        self.value = value
        self.reason = reason


class DecodeError(ProtocolError):
    """Bytes from the wire are refused."""

    def __init__(self, text: str, *args: Any) -> None:
        super().__init__(text, *(args or (text,)))


class CobsError(DecodeError):
    """The COBS code bytes do not describe the frame (a cut or corrupted frame)."""

    def __init__(self, reason: str, offset: int) -> None:
        super().__init__(f"COBS: {reason} (at byte {offset})", reason, offset)
        self.reason = reason
        self.offset = offset


class FrameTooShort(DecodeError):
    """A frame body shorter than a header plus a CRC."""

    def __init__(self, minimum: int, actual: int) -> None:
        super().__init__(f"frame body of {actual} bytes, at least {minimum} expected", minimum, actual)
        self.minimum = minimum
        self.actual = actual


class FrameTooLong(DecodeError):
    """A frame (or a run of bytes without a delimiter) longer than the largest frame."""

    def __init__(self, limit: int, actual: int) -> None:
        super().__init__(f"frame of {actual} bytes, at most {limit} allowed", limit, actual)
        self.limit = limit
        self.actual = actual


class CrcError(DecodeError):
    """`expected` is the CRC computed over the received bytes, `actual` the one the frame carries."""

    def __init__(self, expected: int, actual: int) -> None:
        text = f"CRC mismatch: computed {expected:#06x}, frame carries {actual:#06x}"
        super().__init__(text, expected, actual)
        self.expected = expected
        self.actual = actual


class VersionMismatch(DecodeError):
    """A frame with a valid CRC but another protocol version in its header."""

    def __init__(self, expected: int, actual: int) -> None:
        super().__init__(f"protocol version {actual}, expected {expected}", expected, actual)
        self.expected = expected
        self.actual = actual


class UnknownMessageType(DecodeError):
    """A frame with a valid CRC whose type id names no message of this catalog."""

    def __init__(self, type_id: int) -> None:
        super().__init__(f"unknown message type id {type_id}", type_id)
        self.type_id = type_id


class PayloadLengthError(DecodeError):
    """The payload is not the size its message type has. `bound` says how `expected` binds:
    "exactly" for fixed-size messages, "at least"/"at most" for one with trailing text."""

    def __init__(self, message_name: str, expected: int, actual: int, bound: str = "exactly") -> None:
        super().__init__(f"{message_name}: payload of {actual} bytes, expected {bound} {expected}",
                         message_name, expected, actual, bound)
        self.message_name = message_name
        self.expected = expected
        self.actual = actual
        self.bound = bound


class FieldDecodeError(DecodeError):
    """A payload of the right size holding a value its field does not allow (a duty of 101 %)."""

    def __init__(self, message_name: str, field: str, value: Any, reason: str) -> None:
        super().__init__(f"{message_name}.{field} = {value!r}: {reason}", message_name, field, value, reason)
        self.message_name = message_name
        self.field = field
        self.value = value
        self.reason = reason
