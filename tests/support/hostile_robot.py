"""Hostile EGM traffic for the robustness tests and the soak: valid robot messages, classes
of hostile datagrams (garbage, truncations, wrong types, missing or non-finite fields, bad
quaternions, oversized ones), and an independent validity oracle.

Everything here is built with the generated ``egm_pb2`` classes in ABB units (mm, degrees,
wire order), never with egm-dmp's codec, so that a codec bug cannot hide behind the test.
:func:`oracle_accepts` restates the codec's documented acceptance rules
(:class:`egm_dmp.egm.codec.RobotDecoder`) from the schema alone; tests compare the two.
"""

from __future__ import annotations

import json
import math
import random
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from google.protobuf.unknown_fields import UnknownFieldSet
from numpy.typing import NDArray

from egm_dmp.egm import egm_pb2
from egm_dmp.tools.processes import StartupError, free_udp_port, wait_for_bind

FloatArray = NDArray[np.float64]
Address = tuple[str, int]

#: A valid YuMi right-arm configuration, chain order [rad] (inside every joint range).
Q_HOME = np.deg2rad([0.0, -130.0, 135.0, 30.0, 0.0, 40.0, 0.0])
#: The joints carried by hostile messages: a reference computed from one would show them.
Q_POISON = np.deg2rad([100.0, -20.0, -100.0, -60.0, 90.0, -90.0, 150.0])
MAX_DATAGRAM = 4096
_DATA = egm_pb2.EgmHeader.MSGTYPE_DATA


def wire_joints(q: FloatArray) -> tuple[list[float], float]:
    """Chain-order q [rad] → (joints[0..5] [deg], axis 7 [deg])."""
    d = np.degrees(np.asarray(q, dtype=np.float64)).tolist()
    return [d[0], d[1], d[3], d[4], d[5], d[6]], d[2]


def chain_from_sensor(data: bytes) -> FloatArray:
    """planned joints of an EgmSensor reply, chain order [rad]."""
    msg = egm_pb2.EgmSensor()
    msg.ParseFromString(data)
    j = list(msg.planned.joints.joints)
    e = msg.planned.externalJoints.joints[0]
    return np.radians(np.array([j[0], j[1], e, j[2], j[3], j[4], j[5]], dtype=np.float64))


def robot_message(
    seqno: int,
    q: FloatArray,
    t: float,
    *,
    cartesian: bool = True,
    torques: bool = True,
) -> egm_pb2.EgmRobot:
    """A valid EgmRobot of a running robot at chain-order joints ``q`` [rad], time ``t`` [s]."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno & 0xFFFFFFFF
    msg.header.tm = round(t * 1000.0) & 0xFFFFFFFF
    msg.header.mtype = _DATA
    joints, axis7 = wire_joints(q)
    for part in (msg.feedBack, msg.planned):
        part.joints.joints.extend(joints)
        part.externalJoints.joints.append(axis7)
        part.time.sec = math.floor(t)
        part.time.usec = min(999_999, round((t - math.floor(t)) * 1e6))
        if cartesian:
            pose = part.cartesian
            pose.pos.x, pose.pos.y, pose.pos.z = 300.0, -200.0, 250.0
            pose.orient.u0, pose.orient.u1, pose.orient.u2, pose.orient.u3 = 0.0, 1.0, 0.0, 0.0
            pose.euler.x, pose.euler.y, pose.euler.z = 180.0, 0.0, 0.0
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    msg.mciConvergenceMet = False
    msg.utilizationRate = 12.5
    if torques:
        msg.torqueRef.joints.extend([0.5, -1.0, 0.25, 0.1, -0.2, 0.05, 0.01])
    return msg


def robot_bytes(seqno: int, q: FloatArray, t: float, **kwargs: bool) -> bytes:
    """Serialized :func:`robot_message`."""
    return robot_message(seqno, q, t, **kwargs).SerializeToString()


# -- the hostile classes --------------------------------------------------------------------

Mutation = Callable[[egm_pb2.EgmRobot], None]


def _set(path: str, value: float) -> Mutation:
    def apply(msg: egm_pb2.EgmRobot) -> None:
        *parents, leaf = path.split(".")
        target = msg
        for name in parents:
            target = getattr(target, name)
        setattr(target, leaf, value)

    return apply


def _joint(part: str, index: int, value: float) -> Mutation:
    def apply(msg: egm_pb2.EgmRobot) -> None:
        getattr(msg, part).joints.joints[index] = value

    return apply


def _clear(path: str) -> Mutation:
    def apply(msg: egm_pb2.EgmRobot) -> None:
        *parents, leaf = path.split(".")
        target = msg
        for name in parents:
            target = getattr(target, name)
        target.ClearField(leaf)

    return apply


def _resize(part: str, count: int) -> Mutation:
    def apply(msg: egm_pb2.EgmRobot) -> None:
        joints = getattr(msg, part).joints.joints
        values = list(joints)
        del joints[:]
        joints.extend((values * 2)[:count])

    return apply


def _no_external(msg: egm_pb2.EgmRobot) -> None:
    del msg.feedBack.externalJoints.joints[:]


def _quaternion(part: str, u: tuple[float, float, float, float]) -> Mutation:
    def apply(msg: egm_pb2.EgmRobot) -> None:
        o = getattr(msg, part).cartesian.orient
        o.u0, o.u1, o.u2, o.u3 = u

    return apply


#: Structured hostile classes: reason the codec must give → mutations of a valid message.
STRUCTURED: dict[str, tuple[Mutation, ...]] = {
    "joint_count": (
        _resize("feedBack", 5),
        _resize("feedBack", 7),
        _resize("feedBack", 0),
        _resize("planned", 3),
        _no_external,
    ),
    "not_finite": (
        _joint("feedBack", 0, math.nan),
        _joint("feedBack", 5, math.inf),
        _joint("feedBack", 2, -math.inf),
        lambda m: m.feedBack.externalJoints.joints.__setitem__(0, math.nan),
        _set("feedBack.cartesian.pos.x", math.nan),
        _set("feedBack.cartesian.orient.u2", math.inf),
        _joint("planned", 3, math.nan),
        _set("utilizationRate", math.nan),
        lambda m: m.torqueRef.joints.__setitem__(6, math.inf),
    ),
    "bad_quaternion": (
        _quaternion("feedBack", (0.0, 0.0, 0.0, 0.0)),
        _quaternion("feedBack", (2.0, 0.0, 0.0, 0.0)),
        _quaternion("feedBack", (0.5, 0.5, 0.0, 0.0)),
        _quaternion("planned", (0.0, 0.0, 0.0, 1.01)),
    ),
    "missing": (
        _clear("header"),
        _clear("header.seqno"),
        _clear("feedBack"),
        _clear("feedBack.joints"),
        _clear("feedBack.cartesian.orient"),
        _clear("feedBack.cartesian.pos"),
        _clear("feedBack.time.usec"),
        _clear("planned.cartesian.pos.z"),
    ),
    "wrong_type": (
        _set("header.mtype", egm_pb2.EgmHeader.MSGTYPE_CORRECTION),
        _set("header.mtype", egm_pb2.EgmHeader.MSGTYPE_COMMAND),
        _clear("header.mtype"),
    ),
}


def structured_hostile(seqno: int, t: float) -> Iterator[tuple[str, bytes]]:
    """Every structured hostile message once, each carrying :data:`Q_POISON`."""
    for reason, mutations in STRUCTURED.items():
        for mutate in mutations:
            msg = robot_message(seqno, Q_POISON, t)
            mutate(msg)
            yield reason, msg.SerializePartialToString()


def wrong_message_types(rng: random.Random) -> list[bytes]:
    """Valid EgmSensor and EgmSensorPathCorr datagrams (the sensor's side of EGM)."""
    sensor = egm_pb2.EgmSensor()
    sensor.header.seqno = rng.randrange(1 << 32)
    sensor.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    joints, axis7 = wire_joints(Q_POISON)
    sensor.planned.joints.joints.extend(joints)
    sensor.planned.externalJoints.joints.append(axis7)
    path = egm_pb2.EgmSensorPathCorr()
    path.header.seqno = rng.randrange(1 << 32)
    path.header.mtype = egm_pb2.EgmHeader.MSGTYPE_PATH_CORRECTION
    path.pathCorr.pos.x, path.pathCorr.pos.y, path.pathCorr.pos.z = 1.0, 2.0, 3.0
    path.pathCorr.age = 1
    return [sensor.SerializeToString(), path.SerializeToString()]


def random_bytes(rng: random.Random, max_len: int = 300) -> bytes:
    """Uniformly random bytes of random length (1..max_len)."""
    return rng.randbytes(rng.randint(1, max_len))


def truncated(rng: random.Random, valid: bytes) -> bytes:
    """``valid`` cut inside its header or feedBack, so the outer length always overruns.

    A cut at a top-level field boundary could leave a shorter but valid message;
    inside a length-delimited field it cannot.
    """
    # Layout of a serialized EgmRobot: 0x0a len header..., 0x12 len feedBack...
    header_len = valid[1]
    fb_start = 2 + header_len
    fb_len_bytes = 1 if valid[fb_start + 1] < 0x80 else 2
    fb_end = fb_start + 1 + fb_len_bytes + _varint(valid, fb_start + 1)
    inside = [*range(3, 2 + header_len), *range(fb_start + 1 + fb_len_bytes + 1, fb_end)]
    return valid[: rng.choice(inside)]


def _varint(data: bytes, pos: int) -> int:
    value, shift = 0, 0
    while True:
        b = data[pos]
        value |= (b & 0x7F) << shift
        pos += 1
        shift += 7
        if b < 0x80:
            return value


def mutated(rng: random.Random, valid: bytes) -> bytes:
    """Bit flips, byte overwrites, insertions, deletions or a splice of ``valid``."""
    data = bytearray(valid)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        pos = rng.randrange(len(data)) if data else 0
        if op == 0 and data:
            data[pos] ^= 1 << rng.randrange(8)
        elif op == 1 and data:
            data[pos] = rng.randrange(256)
        elif op == 2:
            data[pos:pos] = rng.randbytes(rng.randint(1, 8))
        elif op == 3 and data:
            del data[pos : pos + rng.randint(1, 8)]
        else:
            a, b = sorted(rng.randrange(len(valid) + 1) for _ in range(2))
            data[pos:pos] = valid[a:b]
    return bytes(data)


def oversized(rng: random.Random, valid: bytes, limit: int = MAX_DATAGRAM) -> bytes:
    """A valid message padded with an unknown field to more than ``limit`` bytes."""
    size = rng.randint(limit + 1, min(65000, 4 * limit))
    pad = b"\x00" * size
    # Field 999, wire type 2: unknown, so the message stays well formed and only the size is bad.
    return valid + encode_varint((999 << 3) | 2) + encode_varint(len(pad)) + pad


def encode_varint(value: int) -> bytes:
    """A protobuf base-128 varint."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


# -- the independent oracle -----------------------------------------------------------------


def _finite(values: list[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _pose_ok(pose: egm_pb2.EgmPose) -> bool:
    if not (pose.HasField("pos") and pose.HasField("orient")):
        return False
    p, o = pose.pos, pose.orient
    u = [o.u0, o.u1, o.u2, o.u3]
    if not _finite([p.x, p.y, p.z, *u]):
        return False
    return abs(math.sqrt(sum(v * v for v in u)) - 1.0) <= 1e-3


def _joints_ok(part: egm_pb2.EgmFeedBack | egm_pb2.EgmPlanned) -> bool:
    joints = list(part.joints.joints)
    external = list(part.externalJoints.joints)
    return len(joints) == 6 and len(external) >= 1 and _finite([*joints, external[0]])


def _legacy_force_ok(force: egm_pb2.EgmMeasuredForce) -> tuple[bool, list[float]]:
    values: list[float] = []
    unknown = UnknownFieldSet(force)
    for i in range(len(unknown)):
        f = unknown[i]
        if f.field_number != 1:
            continue
        if f.wire_type == 1:
            values.append(struct.unpack("<d", struct.pack("<Q", f.data))[0])
        elif f.wire_type == 2:
            raw = bytes(f.data)
            if len(raw) % 8:
                return False, []
            values.extend(v for (v,) in struct.iter_unpack("<d", raw))
    return True, values


def oracle_accepts(data: bytes, max_datagram: int = MAX_DATAGRAM) -> bool:
    """Should a 7-axis RobotDecoder accept ``data``? (Its documented rules, restated.)"""
    if len(data) > max_datagram:
        return False
    msg = egm_pb2.EgmRobot()
    try:
        msg.ParseFromString(data)
    except Exception:
        return False
    h = msg.header
    if not (msg.HasField("header") and h.mtype == _DATA and h.HasField("seqno")):
        return False
    fb = msg.feedBack
    if not (msg.HasField("feedBack") and fb.IsInitialized() and fb.HasField("joints")):
        return False
    if not _joints_ok(fb) or (fb.HasField("cartesian") and not _pose_ok(fb.cartesian)):
        return False
    if msg.HasField("planned"):
        pl = msg.planned
        if not pl.IsInitialized():
            return False
        if pl.HasField("joints") and not _joints_ok(pl):
            return False
        if pl.HasField("cartesian") and not _pose_ok(pl.cartesian):
            return False
    if msg.HasField("torqueRef"):
        torques = list(msg.torqueRef.joints)
        if len(torques) == 7 and not _finite(torques):
            return False
    if msg.HasField("measuredForce"):
        values = list(msg.measuredForce.force)
        if not values:
            ok, values = _legacy_force_ok(msg.measuredForce)
            if not ok:
                return False
        if len(values) == 6 and not _finite(values):
            return False
    return not (msg.HasField("utilizationRate") and not math.isfinite(msg.utilizationRate))


# -- a robot on 127.0.0.1 ----------------------------------------------------------------------


@dataclass
class RobotPeer:
    """One UDP socket playing the robot: sends EgmRobot, collects EgmSensor replies.

    Args:
        host: Local address to bind (127.0.0.1, or 127.0.0.2 for a foreign IP).
        port: Local port (0 = ephemeral).
    """

    host: str = "127.0.0.1"
    port: int = 0

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((self.host, self.port))

    @property
    def address(self) -> Address:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, data: bytes, target: Address) -> None:
        self.sock.sendto(data, target)

    def receive(self, timeout: float) -> bytes | None:
        """The next datagram, or None after ``timeout`` [s]."""
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(65536)
        except TimeoutError:
            return None
        return data

    def drain(self, quiet: float = 0.05) -> list[bytes]:
        """Everything that arrives until ``quiet`` [s] of silence."""
        out: list[bytes] = []
        while (data := self.receive(quiet)) is not None:
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


# -- garbage streams ---------------------------------------------------------------------------

#: Reason the daemon must report for each garbage kind (None: any codec reason).
EXPECTED_REASON: dict[str, str | None] = {
    "random": None,
    "truncated": "parse",
    "mutated": None,
    "wrong_message": "wrong_type",
    "oversized": "oversized",
    **{f"structured/{reason}": reason for reason in STRUCTURED},
}


def garbage_stream(seed: int, *, oversized_every: int = 50) -> Iterator[tuple[str, bytes]]:
    """An endless mix of datagrams that must all be rejected, each tagged with its kind.

    Mutations that happen to stay valid (a flipped bit inside a float) are skipped, so
    that every datagram yielded is one the robot could never have sent.
    """
    rng = random.Random(seed)
    structured = list(structured_hostile(7, 9.0))
    wrong = wrong_message_types(rng)
    k = 0
    while True:
        k += 1
        valid = robot_bytes(rng.randrange(1 << 32), Q_POISON, rng.uniform(0.0, 1e4))
        if k % oversized_every == 0:
            yield "oversized", oversized(rng, valid)
        yield "random", random_bytes(rng)
        yield "truncated", truncated(rng, valid)
        while oracle_accepts(data := mutated(rng, valid)):
            pass
        yield "mutated", data
        reason, data = structured[k % len(structured)]
        yield f"structured/{reason}", data
        yield "wrong_message", wrong[k % len(wrong)]


def flood_main(argv: list[str]) -> None:
    """``flood PORT COUNT RATE SEED``: send COUNT garbage datagrams at RATE per second to
    127.0.0.1:PORT, then listen 0.5 s; print ``{"sent": .., "replies": .., "seconds": ..}``."""
    port, count, rate, seed = int(argv[0]), int(argv[1]), float(argv[2]), int(argv[3])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    stream = garbage_stream(seed)
    batch = max(1, int(rate / 500))  # send in small bursts every 2 ms
    start = time.monotonic()
    sent = 0
    while sent < count:
        for _ in range(min(batch, count - sent)):
            sock.sendto(next(stream)[1], ("127.0.0.1", port))
            sent += 1
        pause = start + sent / rate - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    elapsed = time.monotonic() - start
    sock.settimeout(0.5)
    replies = 0
    try:
        while True:
            sock.recvfrom(65536)
            replies += 1
    except TimeoutError:
        pass
    print(json.dumps({"sent": sent, "replies": replies, "seconds": elapsed}), flush=True)


# -- the daemon as a subprocess, and a 250 Hz robot driving it ----------------------------------


def free_port() -> int:
    """A currently free UDP port on 127.0.0.1."""
    return free_udp_port()


def start_daemon(
    port: int, robot: str | None, log: str | None = None, *extra: str
) -> subprocess.Popen[str]:
    """``egm-dmp run`` for the right arm, hold only (no DMP), quiet; returns once bound."""
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--arm", "right", "--port", str(port)]
    argv += ["--quiet", "--control", "127.0.0.1:0", *extra]
    if robot is not None:
        argv += ["--robot", robot]
    if log is not None:
        argv += ["--log", log]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_bind(proc, [port], timeout=30.0)
    except StartupError:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        raise
    return proc


def stop_daemon(proc: subprocess.Popen[str]) -> tuple[int, dict[str, Any], str]:
    """SIGINT, then (exit code, summary JSON, stderr)."""
    if proc.poll() is None:
        proc.send_signal(2)
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    start = out.find("{")
    summary = json.loads(out[start : out.rfind("}") + 1]) if start >= 0 else {}
    return int(proc.returncode), summary, err


@dataclass
class Traffic:
    """What the robot saw while driving the daemon."""

    valid: int = 0
    replies: int = 0
    unanswered: int = 0
    wrong_content: int = 0
    poison: int = 0
    latencies: list[float] = field(default_factory=list)
    hostile: Counter[str] = field(default_factory=Counter)
    intruder_sent: int = 0


def q_of(k: int) -> FloatArray:
    """Joints of valid message k: near home, different every cycle."""
    return np.asarray(Q_HOME + 0.01 * math.sin(k / 40.0) * np.ones(7), dtype=np.float64)


def drive(
    robot: RobotPeer,
    target: Address,
    seconds: float,
    *,
    garbage: Iterator[tuple[str, bytes]] | None = None,
    per_cycle: int = 0,
    burst_every: int = 0,
    intruder: RobotPeer | None = None,
) -> Traffic:
    """Run a 250 Hz robot against a hold-only daemon and check every reply.

    Before each valid message, ``per_cycle`` garbage datagrams go out from the robot's
    own address, and ``intruder`` (if given) sends a *valid* message with the same
    seqno carrying :data:`Q_POISON`. Every ``burst_every``-th cycle sends three valid
    messages back to back (one drain, one cycle, three replies). A reply must hold
    exactly the joints of one valid message of its cycle.
    """
    out = Traffic()
    k = 0
    t0 = time.monotonic()
    tick = 0
    sent_at = t0
    while time.monotonic() - t0 < seconds:
        tick += 1
        burst = 3 if burst_every and tick % burst_every == 0 else 1
        expected: list[FloatArray] = []
        for _ in range(burst):
            if garbage is not None:
                for _ in range(per_cycle):
                    kind, data = next(garbage)
                    out.hostile[kind] += 1
                    robot.send(data, target)
            if intruder is not None:
                intruder.send(robot_bytes(k, Q_POISON, 0.004 * k), target)
                out.intruder_sent += 1
            q = q_of(k)
            robot.send(robot_bytes(k, q, 0.004 * k), target)
            sent_at = time.perf_counter()
            expected.append(q)
            out.valid += 1
            k += 1
        for _ in range(burst):
            reply = robot.receive(1.0)
            if reply is None:
                out.unanswered += 1
                continue
            out.latencies.append(time.perf_counter() - sent_at)
            out.replies += 1
            got = chain_from_sensor(reply)
            if np.max(np.abs(got - Q_POISON)) < 1e-6:
                out.poison += 1
            if min(float(np.max(np.abs(got - q))) for q in expected) > 1e-9:
                out.wrong_content += 1
        pause = t0 + tick * 0.004 - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    out.replies += len(robot.drain(0.2))  # nothing more may come
    return out
