"""The parts of a daemon that are built once, before the loop: each arm's runtime, the
DMPs it runs, the command channel's library, its handler and the answerer."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from egm_dmp.config import Config
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.telemetry import ARM_NAMES
from egm_dmp.daemon.answer import Answerer
from egm_dmp.daemon.arm import ArmRuntime
from egm_dmp.daemon.beside import Beside
from egm_dmp.daemon.channels import TransportFactory, netft_client
from egm_dmp.daemon.commanding import CommandHandler
from egm_dmp.daemon.events import EventLog
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.supervise import Stop
from egm_dmp.daemon.wake import Waiter
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.dmp.primitive import load as load_dmp
from egm_dmp.egm.codec import RobotDecoder, SensorEncoder
from egm_dmp.egm.transport import Transport
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import ArmModel

__all__ = [
    "check_sensors",
    "command_library",
    "command_side",
    "configured_dmps",
    "new_arm",
    "open_arms",
    "session_index",
]


def session_index(arm: Any) -> int:
    """The arm's current EGM session (for the command channel's status)."""
    return int(arm.session.index)


def configured_dmps(config: Config) -> dict[str, DmpParameters | None]:
    """The DMP files named by ``arms.<arm>.dmp`` (None where none is named)."""
    return {name: load_dmp(arm.dmp) if arm.dmp else None for name, arm in config.arms.items()}


def check_sensors(config: Config, source: str) -> None:
    """One Net F/T sensor serves one arm.

    Raises:
        ConfigError: ``wrench.source = "netft"`` with two arms.
    """
    if source == "netft" and len(config.arms) != 1:
        raise ConfigError(
            "wrench.source",
            source,
            f"one Net F/T sensor serves one arm, but {len(config.arms)} arms are "
            "configured (run one daemon per arm, or select one with --arm)",
        )


def new_arm(
    name: str,
    config: Config,
    model: ArmModel,
    params: DmpParameters | None,
    channel: Transport,
) -> ArmRuntime:
    """One arm's runtime: its control cycle, codec and channel."""
    index = ARM_NAMES.index(name)
    control = ControlCycle(
        model,
        config,
        params,
        arm_index=index,
        velocity_cutoff=config.daemon.velocity_cutoff,
        substeps=config.daemon.dmp_substeps,
    )
    return ArmRuntime(
        name=name,
        index=index,
        channel=channel,
        decoder=RobotDecoder(7, max_datagram=config.arms[name].max_datagram),
        encoder=SensorEncoder(7),
        control=control,
    )


def command_library(
    config: Config,
    arms: Sequence[ArmRuntime],
    library: Mapping[str, Mapping[str, DmpParameters]] | None,
) -> dict[str, dict[str, DmpParameters]]:
    """The command channel's DMPs: ``library``, and each arm's own DMP under its file name
    (which becomes the arm's current DMP)."""
    known = {a.name: dict((library or {}).get(a.name, {})) for a in arms}
    for arm in arms:
        own = arm.control.params
        if own is not None:
            path = config.arms[arm.name].dmp
            name = Path(path).stem if path else arm.name
            known[arm.name].setdefault(name, own)
            arm.commands.dmp = name
    for dmps in known.values():  # the tables a start needs, built now, not in the loop
        for params in dmps.values():
            _ = params.step_constants
    return known


def open_arms(
    config: Config,
    arms: list[ArmRuntime],
    waiter: Waiter,
    *,
    dmps: Mapping[str, DmpParameters | None],
    models: Mapping[str, ArmModel] | None,
    factory: TransportFactory,
) -> None:
    """Build each configured arm into ``arms`` (one by one, so that a failure leaves the
    channels opened so far there to close), its channel and F/T sensor in ``waiter``."""
    source = config.wrench.source
    check_sensors(config, source)
    for name, channel_config in config.arms.items():
        model = models[name] if models and name in models else ArmModel(name)  # type: ignore[arg-type]
        arm = new_arm(name, config, model, dmps.get(name), factory(name, channel_config))
        arms.append(arm)
        waiter.add_arm(arm)
        if source == "netft":
            arm.sensor = netft_client(config)
            waiter.add_sensor(arm, arm.sensor.fileno())
            arm.sensor.start()


def command_side(
    config: Config,
    arms: Sequence[ArmRuntime],
    library: Mapping[str, Mapping[str, DmpParameters]] | None,
    events: EventLog,
    kernels: KernelLoader,
    stop: Stop,
    beside: Beside,
) -> tuple[CommandHandler, Answerer]:
    """The command handler (the library, the kernels' and the RWS supervisor's status, the
    session restart) and the answerer that serves the arms' datagrams with it (and applies
    the cut movement's policy at a session start)."""
    rws = beside.rws
    commands = CommandHandler(
        command_library(config, arms, library),
        arms,
        session_index,
        kernels=kernels.summary,
        rws=None if rws is None else beside.rws_status,
        restart_session=None if rws is None else lambda: rws.request("restart"),
    )
    cut = beside.cut
    answerer = Answerer(
        config,
        arms,
        events,
        kernels,
        commands,
        stop,
        on_session_start=None if cut is None else cut.on_session_start,
    )
    return commands, answerer
