"""The exception hierarchy of egm-dmp.

Every error that egm-dmp raises on purpose derives from :class:`EgmDmpError`,
and carries the data needed to debug it. Expected events on the wire (a lost,
late, duplicated or reordered packet) are counted and recorded, never raised.
"""

from __future__ import annotations

from typing import Any

__all__ = [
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
