"""The exception hierarchy of egm-dmp.

Every error that egm-dmp raises on purpose derives from :class:`EgmDmpError`,
and carries the data needed to debug it. Expected events on the wire (a lost,
late, duplicated or reordered packet) are counted and recorded, never raised.
"""

from __future__ import annotations

import errno as _errno
from typing import Any

__all__ = [
    "AddressError",
    "ConfigError",
    "DemonstrationError",
    "DmpFileError",
    "EgmDmpError",
    "IdentificationError",
    "KernelFallbackError",
    "ModelError",
    "ProtocolError",
    "SafetyLimitExceeded",
    "SessionLogError",
    "bind_error",
]


class EgmDmpError(Exception):
    """Base class of all egm-dmp errors."""


class ConfigError(EgmDmpError, ValueError):
    """A configuration value is invalid.

    Attributes:
        field: Dotted name of the offending field, e.g. ``"coupling.k_c"``.
        value: The value that was given.
        reason: Why it was rejected.
    """

    def __init__(self, field: str, value: Any, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")


class AddressError(ConfigError, OSError):
    """A configured address cannot be used: this machine cannot bind it, or a host name
    does not resolve.

    A :class:`ConfigError` whose ``field`` names the setting to change, and an
    :class:`OSError` with the system's ``errno``, so that code that catches ``OSError``
    for a port that cannot be bound keeps working. :func:`bind_error` makes one from a
    failed ``bind``.

    Attributes:
        field: Dotted name of the setting, e.g. ``"arms.right.bind"``.
        value: Its value.
        reason: What went wrong, e.g. ``"cannot bind 10.0.0.5:6512: Cannot assign
            requested address (not an address of this machine)"``.
        errno: The system's error number (None if there was none).
    """

    def __init__(self, field: str, value: Any, reason: str, errno: int | None = None) -> None:
        super().__init__(field, value, reason)
        self.errno = errno

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.field, self.value, self.reason, self.errno))


_BIND_HINTS: dict[int, tuple[bool, str]] = {
    # errno -> (the port is to blame, hint)
    _errno.EADDRNOTAVAIL: (False, "not an address of this machine"),
    _errno.EADDRINUSE: (True, "another program has this port"),
    _errno.EACCES: (True, "a port below 1024 needs privileges"),
}


def bind_error(
    error: OSError,
    host: str,
    port: int,
    *,
    host_field: tuple[str, Any],
    port_field: tuple[str, Any] | None = None,
) -> AddressError:
    """The :class:`AddressError` of ``bind((host, port))`` failing with ``error``.

    Args:
        error: What ``bind`` raised.
        host, port: The address that was bound.
        host_field: ``(field, value)`` of the setting that gives the host; the error
            names it unless the port is to blame.
        port_field: ``(field, value)`` of the setting that gives the port, named for a
            port in use or reserved (default ``host_field``).
    """
    to_blame, hint = _BIND_HINTS.get(error.errno or 0, (False, ""))
    field, value = (port_field or host_field) if to_blame else host_field
    reason = f"cannot bind {host}:{port}: {error.strerror or error}" + (
        f" ({hint})" if hint else ""
    )
    return AddressError(field, value, reason, error.errno)


class DemonstrationError(EgmDmpError, ValueError):
    """A demonstration cannot be learned from (shape, NaN, time order...)."""


class DmpFileError(EgmDmpError, ValueError):
    """A DMP file is unreadable, of an unknown version, or inconsistent.

    Attributes:
        path: The file, or ``"<memory>"``.
        reason: What was wrong.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class ProtocolError(EgmDmpError, ValueError):
    """An EGM datagram is malformed or violates the protocol.

    Attributes:
        reason: A short machine-friendly tag, e.g. ``"not_finite"``.
        detail: Human readable detail (which field, which value).
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class SafetyLimitExceeded(EgmDmpError):
    """A command would violate a safety limit.

    Attributes:
        quantity: What was limited, e.g. ``"joint_speed[3]"``.
        value: The offending value (SI units).
        limit: The limit (SI units).
    """

    def __init__(self, quantity: str, value: float, limit: float) -> None:
        self.quantity = quantity
        self.value = value
        self.limit = limit
        super().__init__(f"{quantity} = {value:.6g} exceeds limit {limit:.6g}")


class IdentificationError(EgmDmpError):
    """A friction identification could not be carried out or gave no usable model.

    Attributes:
        reason: A short machine-friendly tag, e.g. ``"no_torque"`` or ``"robot_silent"``.
        detail: Human readable detail.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class ModelError(EgmDmpError):
    """The robot model is missing a joint or frame, or is inconsistent."""


class SessionLogError(EgmDmpError, ValueError):
    """A session log (MCAP) is missing, unreadable or not an MCAP file.

    Attributes:
        path: The file.
        reason: What was wrong.
    """

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class KernelFallbackError(Exception):
    """A compiled kernel was selected but a call fell back to the Python reference.

    Raised only where fallbacks are made fatal (``EGM_DMP_KERNEL_FALLBACK=raise``, as the
    test suite sets it); elsewhere a fallback is counted and logged once per kernel. It
    derives from neither :class:`EgmDmpError` nor ``ValueError``/``TypeError`` on
    purpose: no handler of bad input may swallow it.

    Attributes:
        kernel: The kernel's name.
        cause: The exception the compiled call raised.
    """

    def __init__(self, kernel: str, cause: BaseException) -> None:
        self.kernel = kernel
        self.cause = cause
        super().__init__(f"compiled kernel {kernel} fell back to the reference: {cause!r}")
