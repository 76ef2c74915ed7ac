"""The command channel's wire format: framing, authentication, reasons, value checks.

Every datagram, in both directions, is one serialized ``egm_dmp.control.Envelope``:
``payload`` holds a serialized ``Request`` (client to daemon) or ``Response``
(daemon to client), and ``mac`` is HMAC-SHA256 of the payload under the shared key
(empty when the channel has no key). ``docs/command-channel.md`` describes the
protocol as a whole.

Two kinds of "no":

* a **refusal** is an answer: the request was authentic and well formed, but cannot
  be carried out (``Response.ok`` is false, ``Response.reason`` one of
  :data:`REFUSALS`). Command handling raises :class:`Refusal`;
* a **rejection** is silence: the datagram is not a request the daemon may act on
  (unparsable, too large, not authentic, a replay, a stranger). It is counted under
  one of :data:`REJECTIONS` and never answered, so that a forger learns nothing.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from collections.abc import Iterable

from google.protobuf.message import DecodeError

from egm_dmp.errors import EgmDmpError
from egm_dmp.remote import control_pb2

__all__ = [
    "ARMS",
    "BAD_MAC",
    "BAD_ORIENTATION",
    "BAD_VALUE",
    "BUSY",
    "EMPTY",
    "MALFORMED",
    "MAX_DATAGRAM",
    "NO_ROBOT",
    "NO_RWS",
    "OVERSIZED",
    "REFUSALS",
    "REJECTIONS",
    "REPLAY",
    "TOO_LARGE",
    "UNIT_TOLERANCE",
    "UNKNOWN_DMP",
    "UNKNOWN_SENDER",
    "UNREACHABLE",
    "WRONG_ARM",
    "Refusal",
    "Rejected",
    "arm_name",
    "arm_value",
    "check_duration",
    "command_of",
    "decode",
    "encode",
    "mac_of",
    "orientation_or_none",
    "parse_request",
    "parse_response",
    "position_or_none",
    "refused",
]

#: Largest datagram accepted, in either direction [bytes].
MAX_DATAGRAM = 64 * 1024

# Refusals: answered with ok = false.
UNKNOWN_DMP = "unknown_dmp"
"""No DMP of that name in the daemon's library."""
BAD_VALUE = "bad_value"
"""A number is NaN or infinite, a vector has the wrong length, a duration is negative."""
BAD_ORIENTATION = "bad_orientation"
"""A quaternion is not of unit norm (within :data:`UNIT_TOLERANCE`)."""
UNREACHABLE = "unreachable"
"""The goal is outside the arm's workspace or its joint limits."""
WRONG_ARM = "wrong_arm"
"""The arm is not configured, or the command needs one arm and got another value."""
BUSY = "busy"
"""The arm cannot take the command in its current mode."""
NO_ROBOT = "no_robot"
"""The arm's robot is not talking to the daemon."""
EMPTY = "empty_request"
"""The request names no command (or one this daemon does not know)."""
TOO_LARGE = "too_large"
"""The answer would not fit in one datagram (:data:`MAX_DATAGRAM`)."""
NO_RWS = "no_rws"
"""``restart_session`` to a daemon that runs no Robot Web Services supervisor."""
REFUSALS: tuple[str, ...] = (
    UNKNOWN_DMP,
    BAD_VALUE,
    BAD_ORIENTATION,
    UNREACHABLE,
    WRONG_ARM,
    BUSY,
    NO_ROBOT,
    EMPTY,
    TOO_LARGE,
    NO_RWS,
)

# Rejections: counted, never answered.
MALFORMED = "malformed"
"""The envelope or the request does not parse (random bytes, truncated protobuf)."""
OVERSIZED = "oversized"
"""The datagram is larger than the server's limit."""
BAD_MAC = "bad_mac"
"""The channel has a key and the MAC is missing or wrong."""
REPLAY = "replay"
"""The channel has a key and the counter is not above the last accepted one."""
UNKNOWN_SENDER = "unknown_sender"
"""The source address is not in the server's allow list."""
REJECTIONS: tuple[str, ...] = (MALFORMED, OVERSIZED, BAD_MAC, REPLAY, UNKNOWN_SENDER)

#: Largest accepted deviation of a quaternion's norm from 1 (then it is normalised).
UNIT_TOLERANCE = 1e-6

#: Arm name -> ``egm_dmp.control.Arm`` value.
ARMS: dict[str, control_pb2.Arm] = {
    "right": control_pb2.ARM_RIGHT,
    "left": control_pb2.ARM_LEFT,
    "both": control_pb2.ARM_BOTH,
}
_ARM_NAMES: dict[int, str] = {int(value): name for name, value in ARMS.items()}


class Refusal(EgmDmpError):
    """A command that is authentic and well formed but cannot be carried out.

    Raised by the daemon's command handling; it becomes the answer
    :func:`refused` builds.

    Attributes:
        reason: One of :data:`REFUSALS`.
        detail: Human readable detail (which field, which value).
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class Rejected(EgmDmpError):
    """A datagram that is not a request to act on (raised by :func:`decode`).

    Attributes:
        reason: One of :data:`REJECTIONS`.
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def mac_of(key: bytes, payload: bytes) -> bytes:
    """HMAC-SHA256 of ``payload`` under ``key`` (32 bytes)."""
    return hmac.new(key, payload, hashlib.sha256).digest()


def encode(message: control_pb2.Request | control_pb2.Response, key: bytes | None) -> bytes:
    """Serialize a request or response into a signed envelope.

    Raises:
        ValueError: when the datagram would exceed :data:`MAX_DATAGRAM`.
    """
    payload = message.SerializeToString()
    envelope = control_pb2.Envelope(payload=payload, mac=mac_of(key, payload) if key else b"")
    data = envelope.SerializeToString()
    if len(data) > MAX_DATAGRAM:
        raise ValueError(f"datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    return data


def decode(data: bytes, key: bytes | None, max_datagram: int = MAX_DATAGRAM) -> bytes:
    """Check a datagram's size, framing and MAC; return its payload.

    The envelope must be exactly what :func:`encode` writes for its fields
    (canonical encoding, a non-empty payload): a datagram of random bytes that
    happens to parse is still malformed. Without a key the MAC is not looked at.

    Raises:
        Rejected: ``oversized``, ``malformed`` or ``bad_mac``.
    """
    if len(data) > max_datagram:
        raise Rejected(OVERSIZED)
    try:
        envelope = control_pb2.Envelope.FromString(data)
    except DecodeError:
        raise Rejected(MALFORMED) from None
    if not envelope.payload or envelope.SerializeToString() != data:
        raise Rejected(MALFORMED)
    if key and not hmac.compare_digest(envelope.mac, mac_of(key, envelope.payload)):
        raise Rejected(BAD_MAC)
    return envelope.payload


def parse_request(payload: bytes) -> control_pb2.Request:
    """Parse a request payload.

    Raises:
        Rejected: ``malformed``.
    """
    try:
        return control_pb2.Request.FromString(payload)
    except DecodeError:
        raise Rejected(MALFORMED) from None


def parse_response(payload: bytes) -> control_pb2.Response:
    """Parse a response payload.

    Raises:
        Rejected: ``malformed``.
    """
    try:
        return control_pb2.Response.FromString(payload)
    except DecodeError:
        raise Rejected(MALFORMED) from None


def command_of(request: control_pb2.Request) -> str | None:
    """The command a request carries (``"status"``, ``"start"``...), or None."""
    name = request.WhichOneof("command")
    return None if name is None else str(name)


def refused(reason: str, detail: str = "") -> control_pb2.Response:
    """A refusal answer (``ok`` false); the server sets its ``id``."""
    return control_pb2.Response(ok=False, reason=reason, detail=detail)


def arm_value(name: str) -> control_pb2.Arm:
    """``"right"``, ``"left"`` or ``"both"`` -> the ``Arm`` enum value.

    Raises:
        ValueError: for another name.
    """
    try:
        return ARMS[name]
    except (KeyError, TypeError):
        raise ValueError(f"arm must be one of {sorted(ARMS)}, not {name!r}") from None


def arm_name(value: int) -> str:
    """The ``Arm`` enum value of a request -> its name.

    proto3 enums are open: an unknown number parses and is kept.

    Raises:
        Refusal: ``wrong_arm`` for a number that is no arm.
    """
    try:
        return _ARM_NAMES[value]
    except KeyError:
        raise Refusal(WRONG_ARM, f"arm {value} is none of right (0), left (1), both (2)") from None


def _finite(values: Iterable[float], field: str, length: int) -> tuple[float, ...]:
    vector = tuple(float(v) for v in values)
    if len(vector) != length:
        raise Refusal(BAD_VALUE, f"{field} has {len(vector)} values, expected {length}")
    if not all(math.isfinite(v) for v in vector):
        raise Refusal(BAD_VALUE, f"{field} = {list(vector)} is not finite")
    return vector


def position_or_none(values: Iterable[float], field: str = "position") -> tuple[float, ...] | None:
    """Validate a position [m] from a request.

    Returns:
        ``(x, y, z)``, or None for an empty field (keep the current value).

    Raises:
        Refusal: ``bad_value`` unless it is 3 finite numbers.
    """
    vector = tuple(values)
    if not vector:
        return None
    return _finite(vector, field, 3)


def orientation_or_none(
    values: Iterable[float], field: str = "orientation"
) -> tuple[float, ...] | None:
    """Validate a w-first unit quaternion from a request and normalise it.

    Returns:
        ``(w, x, y, z)`` of norm 1, or None for an empty field (keep the current value).

    Raises:
        Refusal: ``bad_value`` unless it is 4 finite numbers; ``bad_orientation``
            when its norm differs from 1 by more than :data:`UNIT_TOLERANCE`.
    """
    vector = tuple(values)
    if not vector:
        return None
    q = _finite(vector, field, 4)
    norm = math.sqrt(math.fsum(c * c for c in q))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise Refusal(BAD_ORIENTATION, f"{field} has norm {norm:.9g}, expected 1")
    return tuple(c / norm for c in q)


def check_duration(value: float, field: str = "duration") -> float | None:
    """Validate a movement duration τ [s] from a request.

    Returns:
        The duration, or None for 0 (the DMP's own τ).

    Raises:
        Refusal: ``bad_value`` for a negative or non-finite number.
    """
    if not math.isfinite(value) or value < 0.0:
        raise Refusal(BAD_VALUE, f"{field} = {value!r} must be a finite number >= 0")
    return float(value) if value > 0.0 else None
