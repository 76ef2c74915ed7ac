"""Configuration values of the simulated YuMi EGM controller (frozen, validated once).

Every constant of the simulator lives here with its unit and default. Defaults follow the
ABB EGM manual where it states one (ABB, *Application manual – Externally Guided Motion*,
3HAC073318-001) and are marked as our own choice otherwise. Validation happens in
``__post_init__`` and raises :class:`egm_dmp.errors.ConfigError`, so a running simulator
never sees a bad value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from egm_dmp.errors import ConfigError

from .faults import FaultConfig
from .model_error import check_fraction
from .obstacle import Obstacle

if TYPE_CHECKING:
    from .leadthrough import JointPath

__all__ = [
    "REAL_CONTROLLER_PERIOD",
    "ArmConfig",
    "NetFtConfig",
    "PlantConfig",
    "SensorConfig",
    "ServoConfig",
    "SessionConfig",
    "SimConfig",
]

#: The EGM period of a real IRB controller as the ABB EGM manual states it [s]; a virtual
#: controller uses 4 ms.
REAL_CONTROLLER_PERIOD = 0.004032

#: Default sensor ports of a YuMi (abb_robot_driver examples): ROB_L 6511, ROB_R 6512.
DEFAULT_SENSOR_PORTS = {"left": 6511, "right": 6512}


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(name, value, "must be finite and > 0")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError(name, value, "must be finite and >= 0")


def _seven(name: str, values: tuple[float, ...] | None) -> None:
    if values is None:
        return
    if len(values) != 7 or not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise ConfigError(name, values, "must be 7 finite values >= 0 (chain order)")


@dataclass(frozen=True)
class SessionConfig:
    """EGM session supervision, as the RAPID arguments of EGMSetupUC / EGMRunJoint set it.

    Attributes:
        comm_timeout: ``\\CommTimeout`` [s]: after this long without a valid EgmSensor the
            session ends (mciState STOPPED, streaming stops). ABB gives no default; 1 s
            is what ABB's maintainer recalls and what SMA and KTH use.
        cond_time: ``\\CondTime`` [s]: all joints must stay inside the convergence window
            this long before ``mciConvergenceMet`` is set (ABB default 1 s).
        convergence_window_deg: ``\\J1``...``\\J7`` half-width [deg] on (ordered - actual).
        ramp_in_time: ``\\RampInTime`` [s]: the EGM speed contribution ramps linearly from
            0 to 1 over this time after the session (or motion) starts. Manual examples
            use 0.05 s.
        stop_on_convergence: End the session when convergence is met, like EGMRunJoint
            returning. Off by default: streaming users give huge CondTime values.
        auto_start: Start a session on every arm when the simulation starts.
        retry_after: A session ended by ``comm_timeout`` is followed by a new one this
            long after it ended [s], again and again while nobody answers, as a RAPID
            program that retries ``EGMRunJoint`` from its ``ERR_UDPUC_COMM`` handler
            (``RETRY``) does. Each new session starts from seqno 0. ``None`` (the
            default here; egm-sim's ``--session-retry`` sets 1 s): the program ends
            there, as ``examples/EGM_DMP.mod`` does, and no session follows.
    """

    comm_timeout: float = 1.0
    cond_time: float = 1.0
    convergence_window_deg: float = 0.5
    ramp_in_time: float = 0.05
    stop_on_convergence: bool = False
    auto_start: bool = True
    retry_after: float | None = None

    def __post_init__(self) -> None:
        _positive("session.comm_timeout", self.comm_timeout)
        if self.retry_after is not None:
            _non_negative("session.retry_after", self.retry_after)
        _non_negative("session.cond_time", self.cond_time)
        _positive("session.convergence_window_deg", self.convergence_window_deg)
        _non_negative("session.ramp_in_time", self.ramp_in_time)


@dataclass(frozen=True)
class ServoConfig:
    """ABB-style handling of the sensor's joint reference (:mod:`sim_server.servo`).

    Per tick: the reference (and its speed feed-forward) passes a first-order low-pass
    filter at ``lp_filter_hz``; the controller's internal joint position ``q_c`` moves
    with ``v = r(t) · (k · pos_corr_gain · (q_ref_f − q_c) + v_ref_f)``, where ``r`` is the
    ramp-in factor; ``v`` changes by at most ``max_speed_deviation_deg_s`` per tick (all
    joints scaled by one ratio) and never exceeds the joint speed limits (one ratio too).

    Attributes:
        k: "Default Proportional Position Gain" [1/s] (ABB default 5).
        pos_corr_gain: ``\\PosCorrGain`` in [0, 1] (ABB default 1; 0 = speed control).
        lp_filter_hz: ``\\LpFilter`` / "Default Low Pass Filter Bandwidth" [Hz] (20).
        max_speed_deviation_deg_s: ``\\MaxSpeedDeviation`` [deg/s], read as the largest
            change of the commanded joint speed per tick (ABB default 1 deg/s, i.e.
            250 deg/s² at 4 ms). Where ABB applies it is unverified. ``None`` disables it.
        delay_ticks: Extra transport delay between the reference handling and the servo
            [ticks] (our choice: 0; a real controller shows 10-20 ms of lag).
    """

    k: float = 5.0
    pos_corr_gain: float = 1.0
    lp_filter_hz: float = 20.0
    max_speed_deviation_deg_s: float | None = 1.0
    delay_ticks: int = 0

    def __post_init__(self) -> None:
        _non_negative("servo.k", self.k)
        if not 0.0 <= self.pos_corr_gain <= 1.0:
            raise ConfigError("servo.pos_corr_gain", self.pos_corr_gain, "must be in [0, 1]")
        _positive("servo.lp_filter_hz", self.lp_filter_hz)
        if self.max_speed_deviation_deg_s is not None:
            _positive("servo.max_speed_deviation_deg_s", self.max_speed_deviation_deg_s)
        if self.delay_ticks < 0:
            raise ConfigError("servo.delay_ticks", self.delay_ticks, "must be >= 0")


@dataclass(frozen=True)
class PlantConfig:
    """Joint servo, friction and sensor noise of the rigid-body plant (plant.py).

    Gains default to a critically damped second-order loop of ``bandwidth_hz`` per joint,
    scaled by the diagonal of M(q) at the start configuration:
    ``Kp_i = M_ii ω²``, ``Kd_i = 2 ζ M_ii ω`` with ``ω = 2π · bandwidth_hz``, plus an
    integral action ``Ki_i = integral_ratio · Kp_i · ω`` (stable for ratio < 2ζ) that
    removes the static error Coulomb friction and external pushes would otherwise leave,
    as the integral part of an industrial servo does.
    Friction is ``τ_f = F_v q̇ + F_c tanh(q̇ / v_s)`` (YuMi values are unknown; ours are
    guesses of the right order). Joint values are in chain order [1, 2, 7, 3, 4, 5, 6].

    Attributes:
        substeps: Plant integration steps per tick (4 → 1 kHz at 4 ms).
        bandwidth_hz: Servo bandwidth [Hz] for the default gains.
        damping_ratio: Servo damping ratio for the default gains.
        kp: Explicit position gains [N·m/rad], overriding the default.
        kd: Explicit velocity gains [N·m·s/rad], overriding the default.
        integral_ratio: Ki / (Kp ω) [1]; 0 gives a pure PD servo.
        viscous: F_v [N·m·s/rad].
        coulomb: F_c [N·m].
        coulomb_speed: v_s [rad/s], the tanh smoothing speed.
        joint_noise_std: Gaussian noise on the reported joint angles [rad] (0 = off).
        torque_noise_std: Gaussian noise on the reported torques [N·m] (0 = off).
        model_error: ``F`` in ``[0, 1)``: the plant's link masses, inertias, centres of mass
            and joint friction are scaled by random factors within ``1 ± F``, seeded by
            :attr:`SimConfig.seed` (:mod:`sim_server.model_error`); 0 = the URDF and the
            friction above exactly.
    """

    substeps: int = 4
    bandwidth_hz: float = 20.0
    damping_ratio: float = 1.0
    kp: tuple[float, ...] | None = None
    kd: tuple[float, ...] | None = None
    integral_ratio: float = 0.5
    viscous: tuple[float, ...] = (0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.02)
    coulomb: tuple[float, ...] = (0.4, 0.4, 0.3, 0.3, 0.05, 0.05, 0.02)
    coulomb_speed: float = 0.05
    joint_noise_std: float = 0.0
    torque_noise_std: float = 0.0
    model_error: float = 0.0

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ConfigError("plant.substeps", self.substeps, "must be >= 1")
        _positive("plant.bandwidth_hz", self.bandwidth_hz)
        _positive("plant.damping_ratio", self.damping_ratio)
        for name in ("kp", "kd", "viscous", "coulomb"):
            _seven(f"plant.{name}", getattr(self, name))
        _non_negative("plant.integral_ratio", self.integral_ratio)
        _positive("plant.coulomb_speed", self.coulomb_speed)
        _non_negative("plant.joint_noise_std", self.joint_noise_std)
        _non_negative("plant.torque_noise_std", self.torque_noise_std)
        check_fraction(self.model_error, "plant.model_error")


@dataclass(frozen=True)
class SensorConfig:
    """The force/torque sensor between tool0 and the tool, and the tool (every arm has one).

    The sensor reads what :class:`sim_server.netft.SensorModel` computes: the contact wrench
    on tool0 plus the tool's weight, in the sensor frame about its origin, plus ``bias`` and
    noise. ``--netft`` serves it over RDT, ``--egm-force`` puts it into
    ``EgmRobot.measuredForce``. The tool's mass also loads the arm (:mod:`sim_server.plant`).

    Attributes:
        pose: ``(x, y, z, qw, qx, qy, qz)``: the sensor frame in tool0 [m, unit quaternion].
        tool_mass: Mass on the tool side of the sensor [kg], >= 0 (0 = no tool).
        tool_com: Its centre of mass in the sensor frame [m].
        bias: Constant offset of every reading ``(fx, fy, fz, tx, ty, tz)`` [N, N·m].
        noise_force: Standard deviation of the noise on each force component [N].
        noise_torque: Standard deviation of the noise on each torque component [N·m].
    """

    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    tool_mass: float = 0.0
    tool_com: tuple[float, ...] = (0.0, 0.0, 0.0)
    bias: tuple[float, ...] = (0.0,) * 6
    noise_force: float = 0.0
    noise_torque: float = 0.0

    def __post_init__(self) -> None:
        for name, size in (("pose", 7), ("tool_com", 3), ("bias", 6)):
            values = getattr(self, name)
            if len(values) != size or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"sensor.{name}", values, f"must be {size} finite numbers")
        norm = math.sqrt(sum(v * v for v in self.pose[3:]))
        if abs(norm - 1.0) > 1e-6:
            raise ConfigError("sensor.pose", self.pose, "quaternion must have unit norm")
        _non_negative("sensor.tool_mass", self.tool_mass)
        _non_negative("sensor.noise_force", self.noise_force)
        _non_negative("sensor.noise_torque", self.noise_torque)


@dataclass(frozen=True)
class NetFtConfig:
    """The simulated RDT sensor (ATI Net F/T, OnRobot HEX) of one arm (:mod:`sim_server.netft`).

    Attributes:
        host: Address to bind.
        port: UDP port (0 picks a free one).
        arm: Whose sensor it is; None = the first simulated arm (right if simulated).
        rate: Records per second while streaming [Hz].
        counts_per_force: Counts per newton.
        counts_per_torque: Counts per newton-metre.
        stop_at: From this simulated time [s] the sensor neither streams nor reads requests
            (None = never).
        resume_at: At this time it answers again, its stream ended (None = never).
    """

    host: str = "127.0.0.1"
    port: int = 49152
    arm: str | None = None
    rate: float = 1000.0
    counts_per_force: float = 1e6
    counts_per_torque: float = 1e6
    stop_at: float | None = None
    resume_at: float | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ConfigError("netft.port", self.port, "must be 0..65535")
        if self.arm not in (None, "right", "left"):
            raise ConfigError("netft.arm", self.arm, "must be 'right' or 'left'")
        _positive("netft.rate", self.rate)
        _positive("netft.counts_per_force", self.counts_per_force)
        _positive("netft.counts_per_torque", self.counts_per_torque)
        if self.stop_at is not None:
            _non_negative("netft.stop_at", self.stop_at)
        if self.resume_at is not None:
            if self.stop_at is None:
                raise ConfigError("netft.resume_at", self.resume_at, "needs a stop time")
            if not (math.isfinite(self.resume_at) and self.resume_at >= self.stop_at):
                raise ConfigError("netft.resume_at", self.resume_at, "must be >= stop_at")


@dataclass(frozen=True)
class ArmConfig:
    """One EGM channel: an arm and the sensor (our daemon) it streams to.

    Attributes:
        arm: ``"right"`` (ROB_R) or ``"left"`` (ROB_L).
        sensor: ``(host, port)`` the controller sends EgmRobot to (the UdpUc device's
            Remote Address / Remote Port Number). Replies are accepted only from there.
        home: Start configuration in chain order [rad], or ``None`` for
            ``egm_dmp.robot.kinematics.HOME_CONFIGURATION[arm]``.
        local_host: Local address to bind; the local port is ephemeral unless
            ``local_port`` is given.
        local_port: Local port (0 = ephemeral).
        lead_through: A person leads this arm along this joint path
            (:mod:`sim_server.leadthrough`); the arm starts at its first sample instead of
            ``home``. Needs :attr:`SimConfig.stream_only`.
    """

    arm: str
    sensor: tuple[str, int]
    home: tuple[float, ...] | None = None
    local_host: str = "0.0.0.0"
    local_port: int = 0
    lead_through: JointPath | None = None

    def __post_init__(self) -> None:
        if self.arm not in ("right", "left"):
            raise ConfigError("arm", self.arm, "must be 'right' or 'left'")
        if not 0 < self.sensor[1] < 65536:
            raise ConfigError(f"{self.arm}.sensor", self.sensor, "port must be in 1..65535")
        if self.home is not None and (
            len(self.home) != 7 or not all(math.isfinite(v) for v in self.home)
        ):
            raise ConfigError(f"{self.arm}.home", self.home, "must be 7 finite values [rad]")
        if not 0 <= self.local_port < 65536:
            raise ConfigError(f"{self.arm}.local_port", self.local_port, "must be 0..65535")
        if self.lead_through is not None and self.lead_through.arm != self.arm:
            raise ConfigError(
                f"{self.arm}.lead_through", self.lead_through.arm, "is a path of the other arm"
            )


@dataclass(frozen=True)
class SimConfig:
    """Everything a :class:`sim_server.robot.SimRobot` needs.

    Attributes:
        arms: One :class:`ArmConfig` per EGM channel (distinct arms).
        period: Tick period T [s] (4 ms; :data:`REAL_CONTROLLER_PERIOD` as an option).
        lockstep: Send the next message as soon as the replies arrive (simulated time).
        reply_timeout: Lock-step only: wall-clock wait for a reply [s]; on timeout the
            tick counts as one without a new reference.
        ideal: The arm follows the reference exactly (see plant.py, "ideal mode").
        seed: Seed of every random stream (faults, noise, the plant's model error).
        scenario: Name in :data:`sim_server.scenarios.SCENARIOS`.
        faults: Fault injection (applies to every channel, both directions unless set).
        truth_log: Path of a JSON-lines ground-truth log, or ``None``.
        late_tolerance: Real time only: a tick that starts more than this after its
            schedule counts as late [s]; ``None`` = a quarter period.
        epoch: Base of EgmClock times [s since 1970]; ``None`` = wall clock at start.
        session, servo, plant, sensor: See the classes.
        netft: The RDT sensor server of one arm, or ``None``.
        egm_force: Fill ``EgmRobot.measuredForce`` with the sensor's reading.
        robotware: 7 (``torqueRef``, RobotWare 7 ``measuredForce`` layout) or 6 (no
            ``torqueRef``, V1.1 ``measuredForce`` layout; docs/egm-protocol.md).
        obstacles: Obstacles in the world (:mod:`sim_server.obstacle`), besides the
            scenario's.
        transport_delay: Every EgmRobot leaves this long after its tick [s] (the feedback
            direction; the references are not delayed).
        stream_only: Behave like RAPID ``EGMStreamStart`` (EGM streaming without motion
            control): every session streams EgmRobot at the tick rate, every reply is read
            and counted but ignored, and no ``comm_timeout`` supervises the replies.
            ``mciState`` reads STOPPED (no EGM motion runs), motors on and RAPID running
            (docs/simulator.md). An arm moves only by its ``lead_through`` path or a push.
    """

    arms: tuple[ArmConfig, ...]
    period: float = 0.004
    lockstep: bool = False
    reply_timeout: float = 0.1
    ideal: bool = False
    seed: int = 0
    scenario: str = "hold"
    faults: FaultConfig = field(default_factory=FaultConfig)
    truth_log: str | None = None
    late_tolerance: float | None = None
    epoch: float | None = None
    session: SessionConfig = field(default_factory=SessionConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    netft: NetFtConfig | None = None
    egm_force: bool = False
    robotware: int = 7
    obstacles: tuple[Obstacle, ...] = ()
    transport_delay: float = 0.0
    stream_only: bool = False

    def __post_init__(self) -> None:
        if not self.arms:
            raise ConfigError("arms", self.arms, "at least one arm is needed")
        names = [a.arm for a in self.arms]
        if len(set(names)) != len(names):
            raise ConfigError("arms", names, "each arm may appear once")
        _positive("period", self.period)
        _positive("reply_timeout", self.reply_timeout)
        if self.late_tolerance is not None:
            _non_negative("late_tolerance", self.late_tolerance)
        if self.seed < 0:
            raise ConfigError("seed", self.seed, "must be >= 0")
        if self.robotware not in (6, 7):
            raise ConfigError("robotware", self.robotware, "must be 6 or 7")
        _non_negative("transport_delay", self.transport_delay)
        if self.epoch is not None:
            _non_negative("epoch", self.epoch)
        if self.netft is not None and self.netft.arm not in (None, *names):
            raise ConfigError("netft.arm", self.netft.arm, "that arm is not simulated")
        for arm in self.arms:
            if arm.lead_through is not None and not self.stream_only:
                raise ConfigError(
                    "lead_through",
                    arm.lead_through.source or arm.arm,
                    "needs stream_only (--stream-only): a person leads the arm only while "
                    "EGM streams without motion control",
                )

    @property
    def netft_arm(self) -> str | None:
        """The arm whose sensor ``netft`` serves (None without ``netft``)."""
        if self.netft is None:
            return None
        if self.netft.arm is not None:
            return self.netft.arm
        names = [a.arm for a in self.arms]
        return "right" if "right" in names else names[0]

    @property
    def late_threshold(self) -> float:
        """Lateness above which a real-time tick counts as late [s]."""
        return 0.25 * self.period if self.late_tolerance is None else self.late_tolerance
