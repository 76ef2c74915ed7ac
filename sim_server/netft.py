"""A simulated RDT force/torque sensor (ATI Net F/T, OnRobot HEX) on a UDP socket.

Two parts:

* :class:`SensorModel`: what a sensor mounted between tool0 and a tool reads when the
  environment applies a contact wrench (the :mod:`sim_server.contact` convention: on the robot,
  force at tool0, moment about tool0, base axes) and gravity pulls on the tool. The reading is
  the wrench the tool side transmits, in the sensor frame, about the sensor origin, plus a
  constant bias and Gaussian noise from its own seeded generator. The whole contact wrench is
  taken to pass through the sensor (the push is on the tool).
* :class:`SimNetFt`: the RDT server. It binds ``host:port``, honours start (count 0 = until
  stopped, or N records), stop and set-bias requests, and streams one 36-byte record per
  datagram at ``rate`` to the address that sent the last start request. It has no thread:
  the simulator calls :meth:`SimNetFt.service` every tick and it sends the records that fell
  due since the previous call, each computed at its own time.

A fault window makes the sensor go quiet: from ``mute_from`` it neither streams nor reads
requests; at ``mute_until`` (None = never) it comes back with its stream ended, as after a
power cycle, so a client must send a new start request.

Counts are rounded to the nearest integer and saturated to int32; a saturated record carries
the error and saturation bits in its status word, as a real sensor flags it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from types import TracebackType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp.quaternion import as_quaternion, to_matrix
from egm_dmp.errors import ConfigError, bind_error
from egm_dmp.sensors.rdt import (
    CMD_SET_BIAS,
    CMD_START_STREAMING,
    CMD_STOP_STREAMING,
    STATUS_ERROR,
    STATUS_SATURATION,
    RdtError,
    decode_request,
    encode_record,
)
from egm_dmp.system.udp import open_udp

__all__ = ["SensorModel", "SimNetFt"]

FloatArray = NDArray[np.float64]

_INT32_MIN = -(1 << 31)
_INT32_MAX = (1 << 31) - 1
_UINT32_MASK = 0xFFFF_FFFF
#: A record due this little after ``now`` [s] is due now (sample times carry rounding).
_TIME_EPS = 1e-9


def _vector(name: str, value: ArrayLike, size: int) -> FloatArray:
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ConfigError(name, value, f"must be {size} finite numbers")
    return arr


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    """``u × v`` of two 3-vectors, without the large fixed cost of ``np.cross`` on small arrays."""
    u0, u1, u2 = u.tolist()
    v0, v1, v2 = v.tolist()
    return np.array((u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0))


class SensorModel:
    """The reading of a sensor between tool0 and a tool (see the module docstring).

    Args:
        sensor_pose_in_tool0: ``(x, y, z, qw, qx, qy, qz)``: the sensor origin [m] and
            orientation in the tool0 frame.
        tool_mass: Mass of everything on the tool side of the sensor [kg], >= 0.
        tool_com: Its centre of mass in the sensor frame (3,) [m].
        gravity: Gravity acceleration in base axes (3,) [m/s²].
        bias: Constant offset added to every reading (6,) [N, N·m], sensor frame.
        noise_force: Standard deviation of the noise on each force component [N].
        noise_torque: Standard deviation of the noise on each torque component [N·m].
        seed: Seed of the noise generator.
    """

    def __init__(
        self,
        sensor_pose_in_tool0: ArrayLike = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        *,
        tool_mass: float = 0.0,
        tool_com: ArrayLike = (0.0, 0.0, 0.0),
        gravity: ArrayLike = (0.0, 0.0, -9.81),
        bias: ArrayLike = (0.0,) * 6,
        noise_force: float = 0.0,
        noise_torque: float = 0.0,
        seed: int = 0,
    ) -> None:
        pose = _vector("sensor_pose_in_tool0", sensor_pose_in_tool0, 7)
        try:
            q = as_quaternion(pose[3:])
        except ValueError as exc:
            raise ConfigError("sensor_pose_in_tool0", sensor_pose_in_tool0, str(exc)) from None
        if not (math.isfinite(tool_mass) and tool_mass >= 0.0):
            raise ConfigError("tool_mass", tool_mass, "must be finite and >= 0")
        for name, sigma in (("noise_force", noise_force), ("noise_torque", noise_torque)):
            if not (math.isfinite(sigma) and sigma >= 0.0):
                raise ConfigError(name, sigma, "must be finite and >= 0")
        self._p_tool0_sensor = pose[:3]
        self._R_tool0_sensor = to_matrix(q)
        self._weight = float(tool_mass) * _vector("gravity", gravity, 3)
        self._com = _vector("tool_com", tool_com, 3)
        self._bias = _vector("bias", bias, 6)
        self._sigma = np.array([noise_force] * 3 + [noise_torque] * 3, dtype=np.float64)
        self._rng = np.random.default_rng(seed)

    def ideal(self, contact_wrench: ArrayLike, R_base_tool0: ArrayLike) -> FloatArray:
        """The noiseless, unbiased reading (6,) in the sensor frame.

        Args:
            contact_wrench: On the robot, force at tool0 and moment about tool0, base axes (6,).
            R_base_tool0: Orientation of tool0 in the base frame (3, 3).
        """
        w = np.asarray(contact_wrench, dtype=np.float64)
        R_bt = np.asarray(R_base_tool0, dtype=np.float64)
        R_bs = R_bt @ self._R_tool0_sensor
        sensor_origin = R_bt @ self._p_tool0_sensor  # from tool0, base axes
        com = R_bs @ self._com  # from the sensor origin, base axes
        force = w[:3] + self._weight
        # Moments about the sensor origin: the contact moment moved from tool0, and the weight
        # acting at the centre of mass.
        moment = w[3:] + _cross(-sensor_origin, w[:3]) + _cross(com, self._weight)
        return np.concatenate((R_bs.T @ force, R_bs.T @ moment))

    def reading(self, contact_wrench: ArrayLike, R_base_tool0: ArrayLike) -> FloatArray:
        """:meth:`ideal` plus the bias and one draw of the noise."""
        noise = self._rng.standard_normal(6) * self._sigma
        return self.ideal(contact_wrench, R_base_tool0) + self._bias + noise


class SimNetFt:
    """RDT server of one simulated sensor, serviced from the simulator's loop.

    Args:
        source: The reading at time ``t`` [s] (6,) [N, N·m], sensor frame (e.g. a
            :meth:`SensorModel.reading` of the current contact and pose).
        host: Address to bind.
        port: UDP port (0 picks a free one; see :attr:`address`).
        rate: Records per second while streaming [Hz].
        counts_per_force: Counts per newton of the encoded force.
        counts_per_torque: Counts per newton-metre of the encoded torque.
        mute_from: From this time [s] the sensor is silent and deaf (None = never).
        mute_until: At this time it comes back, its stream ended (None = never).
        max_burst: At most this many records per :meth:`service`; a loop that fell further
            behind skips the rest (counted in ``skipped``).

    Raises:
        ConfigError: an argument out of range.
        AddressError: (an :class:`OSError`) the socket cannot be bound (field ``netft``).
    """

    def __init__(
        self,
        source: Callable[[float], ArrayLike],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        rate: float = 1000.0,
        counts_per_force: float = 1e6,
        counts_per_torque: float = 1e6,
        mute_from: float | None = None,
        mute_until: float | None = None,
        max_burst: int = 64,
    ) -> None:
        for name, value in (
            ("rate", rate),
            ("counts_per_force", counts_per_force),
            ("counts_per_torque", counts_per_torque),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(name, value, "must be finite and > 0")
        if mute_from is not None and mute_until is not None and mute_until < mute_from:
            raise ConfigError("mute_until", mute_until, "must be >= mute_from")
        if max_burst < 1:
            raise ConfigError("max_burst", max_burst, "must be >= 1")
        self._source = source
        self._period = 1.0 / rate
        self._rate = rate
        self._scale = np.array([counts_per_force] * 3 + [counts_per_torque] * 3)
        self._mute_from = mute_from
        self._mute_until = mute_until
        self._max_burst = max_burst
        self._sensor_bias = np.zeros(6)
        self._client: tuple[str, int] | None = None
        self._remaining: int | None = None  # records left in a finite stream
        self._rdt_sequence = 0
        # Record k of a stream is due at _stream_start + k / rate: no sum of periods, whose
        # rounding would let a record due at a tick's time slip to the next tick.
        self._stream_start = 0.0
        self._due_index = 0
        self._next_due = 0.0
        self.counters: dict[str, int] = {
            "requests": 0,
            "bad_requests": 0,
            "starts": 0,
            "stops": 0,
            "biases": 0,
            "records": 0,
            "saturated": 0,
            "skipped": 0,
            "send_errors": 0,
            "ignored_while_muted": 0,
        }
        try:
            self._sock = open_udp(host, port)
        except OSError as exc:
            raise bind_error(exc, host, port, host_field=("netft", f"{host}:{port}")) from None

    @property
    def address(self) -> tuple[str, int]:
        """``(ip, port)`` the sensor listens on."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def streaming(self) -> bool:
        """True while a stream is running."""
        return self._client is not None

    def next_due(self, now: float) -> float | None:
        """When the next record falls due [s], or None while nothing is streamed at ``now``."""
        if self._client is None or self._muted(now):
            return None
        return self._next_due

    @property
    def rdt_sequence(self) -> int:
        """``rdt_sequence`` of the last record sent in the current (or last) stream."""
        return self._rdt_sequence

    def fileno(self) -> int:
        """The socket's file descriptor (readable when a request waits)."""
        return self._sock.fileno()

    def _muted(self, now: float) -> bool:
        if self._mute_from is None or now < self._mute_from:
            return False
        return self._mute_until is None or now < self._mute_until

    def service(self, now: float) -> int:
        """Read pending requests, then send the records due by ``now``.

        Args:
            now: Simulator time [s].

        Returns:
            Records sent.
        """
        if self._muted(now):
            self._client = None  # the stream ends: after the fault a new start is needed
            self._drain_requests(now, ignore=True)
            return 0
        self._drain_requests(now, ignore=False)
        return self._stream(now)

    def _drain_requests(self, now: float, *, ignore: bool) -> None:
        while True:
            try:
                data, source = self._sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.counters["send_errors"] += 1  # an ICMP error from an earlier send
                return
            if ignore:
                self.counters["ignored_while_muted"] += 1
                continue
            self.counters["requests"] += 1
            try:
                request = decode_request(data)
            except RdtError:
                self.counters["bad_requests"] += 1
                continue
            if request.command == CMD_START_STREAMING:
                self.counters["starts"] += 1
                self._client = (str(source[0]), int(source[1]))
                self._remaining = request.count or None
                self._rdt_sequence = 0
                self._stream_start = now
                self._due_index = 0
                self._next_due = now
            elif request.command == CMD_STOP_STREAMING:
                self.counters["stops"] += 1
                self._client = None
            elif request.command == CMD_SET_BIAS:
                self.counters["biases"] += 1
                self._sensor_bias = np.asarray(self._source(now), dtype=np.float64).copy()
            else:
                self.counters["bad_requests"] += 1

    def _stream(self, now: float) -> int:
        client = self._client
        if client is None:
            return 0
        sent = 0
        limit = now + _TIME_EPS
        while self._next_due <= limit and sent < self._max_burst:
            t = self._next_due
            self._due_index += 1
            self._next_due = self._stream_start + self._due_index * self._period
            self._send_record(client, t)
            sent += 1
            if self._remaining is not None:
                self._remaining -= 1
                if self._remaining <= 0:
                    self._client = None
                    return sent
        if self._next_due <= limit:
            behind = math.floor((limit - self._next_due) / self._period) + 1
            self.counters["skipped"] += behind
            self._due_index += behind
            self._next_due = self._stream_start + self._due_index * self._period
        return sent

    def _send_record(self, client: tuple[str, int], t: float) -> None:
        reading = np.asarray(self._source(t), dtype=np.float64) - self._sensor_bias
        raw = np.rint(reading * self._scale)
        status = 0
        if not np.all(np.isfinite(raw)) or np.any(raw < _INT32_MIN) or np.any(raw > _INT32_MAX):
            status = STATUS_ERROR | STATUS_SATURATION
            self.counters["saturated"] += 1
            raw = np.clip(np.nan_to_num(raw), _INT32_MIN, _INT32_MAX)
        c = [int(v) for v in raw]
        self._rdt_sequence = (self._rdt_sequence + 1) & _UINT32_MASK
        ft_sequence = math.floor(t * self._rate + 1e-6) & _UINT32_MASK
        data = encode_record(
            self._rdt_sequence, ft_sequence, status, (c[0], c[1], c[2], c[3], c[4], c[5])
        )
        try:
            self._sock.sendto(data, client)
        except OSError:
            self.counters["send_errors"] += 1
            return
        self.counters["records"] += 1

    def close(self) -> None:
        """Release the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> SimNetFt:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
