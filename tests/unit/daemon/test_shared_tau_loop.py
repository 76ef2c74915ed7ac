"""Both arms through the real :class:`Daemon` with ``daemon.shared_tau``, in process.

An in-memory transport per arm stands in for the wire; the daemon's own loop (decode,
mode machine, the real control cycle with the real Pinocchio model, the shared-τ
wiring, encode) serves both arms cycle by cycle through :meth:`Daemon.poll_once`. An
ideal robot reports exactly the joints it was sent, except while an arm is pushed: its
measured joints are then displaced by a fixed TCP offset (2 cm and 0.05 rad); one run
pushes the right arm, another the left. ``daemon.pd_state = "measured"`` makes that
displacement the PD's tracking error.

* ``shared_tau = true``: each arm's τ_a gets the OTHER arm's ``k_c e_pᵀe_p + k_c,o
  e_oᵀe_o``, exactly, after every cycle; so a push on either arm slows the other one.
* ``shared_tau = false``: no arm gets a term; the arm that is not pushed keeps τ_a = τ.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hostile_robot import chain_from_sensor, robot_bytes
from numpy.typing import NDArray

from egm_dmp.config import ArmChannelConfig, load_config
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.dmp import primitive as dmp
from egm_dmp.egm.transport import Datagram, TransportCounters
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

FloatArray = NDArray[np.float64]
ARMS = ("right", "left")
ROBOT = ("127.0.0.1", 50123)
DT = 0.004
CYCLES = 250
#: Cycles during which the pushed arm's measured joints are displaced (running from 50 on).
PUSHED = range(100, 180)
#: The displacement of the measured TCP while pushed: [m; rad].
PUSH_TWIST = np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.05])
MODELS = {"right": ArmModel("right"), "left": ArmModel("left")}
HOME: dict[str, FloatArray] = {arm: np.array(HOME_CONFIGURATION[arm]) for arm in ARMS}


def _reach(arm: str) -> dmp.DmpParameters:
    """A 3 s reach from the arm's home pose, 8 cm towards the body and 4 cm up."""
    y0, q0 = MODELS[arm].fk(HOME[arm])
    t = np.linspace(0.0, 3.0, 301)
    u = t / 3.0
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    positions = y0 + np.outer(s, [-0.08, 0.0, 0.04])
    return dmp.learn(t, positions, np.tile(q0, (len(t), 1)), n_basis=20)


DMPS: dict[str, dmp.DmpParameters] = {arm: _reach(arm) for arm in ARMS}


class _MemoryTransport:
    """One arm's channel in memory: the test queues datagrams, the replies are kept."""

    def __init__(self) -> None:
        self.counters = TransportCounters()
        self.inbox: list[Datagram] = []
        self.sent: list[bytes] = []

    @property
    def local_address(self) -> tuple[str, int]:
        return ("127.0.0.1", 0)

    @property
    def robot_filter(self) -> tuple[str | None, int | None]:
        return ("127.0.0.1", None)

    def fileno(self) -> int | None:
        return None  # the daemon drains it on every step

    def drain(self) -> list[Datagram]:
        batch, self.inbox = self.inbox, []
        self.counters.received += len(batch)
        self.counters.accepted += len(batch)
        return batch

    def send(self, data: bytes, address: tuple[str, int]) -> bool:
        assert address == ROBOT
        self.sent.append(data)
        self.counters.sent += 1
        return True

    def close(self) -> None:
        pass


def _term(control: ControlCycle) -> float:
    """An arm's own ``k_c e_pᵀe_p + k_c,o e_oᵀe_o`` after its latest cycle."""
    e_p2, e_o2 = control.last_error_sq
    return control.gains.k_c * e_p2 + control.gains.k_c_o * e_o2


def _run(shared: bool, pushed: str) -> dict[str, FloatArray]:
    """Serve both arms for CYCLES cycles, ``pushed`` pushed; τ_a of each arm per cycle
    (telemetry)."""
    config = load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {"right": {"port": 6511}, "left": {"port": 6512}},
            "daemon": {"shared_tau": shared, "pd_state": "measured"},
        }
    )
    fakes: dict[str, _MemoryTransport] = {}

    def factory(name: str, _arm: ArmChannelConfig) -> _MemoryTransport:
        fakes[name] = _MemoryTransport()
        return fakes[name]

    tau_a: dict[str, FloatArray] = {arm: np.zeros(CYCLES) for arm in ARMS}
    with Daemon(config, DMPS, models=MODELS, transport_factory=factory) as daemon:
        arms = {a.name: a for a in daemon.arms}
        assert set(arms) == set(ARMS)
        offset = np.linalg.pinv(MODELS[pushed].jacobian(HOME[pushed])) @ PUSH_TWIST
        q = dict(HOME)
        for k in range(CYCLES):
            for arm in ARMS:
                q_meas = q[arm] + offset if arm == pushed and k in PUSHED else q[arm]
                data = robot_bytes(k, q_meas, DT * k, torques=False)
                fakes[arm].inbox.append(Datagram(data, ROBOT, time.perf_counter_ns()))
            assert daemon.poll_once() == 2  # one reply per arm
            right, left = arms["right"].control, arms["left"].control
            if shared:
                # The exact wiring: each arm carries the other arm's term.
                assert right.tau_extra == _term(left)
                assert left.tau_extra == _term(right)
            else:
                assert right.tau_extra == left.tau_extra == 0.0
            for arm in ARMS:
                q[arm] = chain_from_sensor(fakes[arm].sent[-1])  # an ideal robot follows
                tau_a[arm][k] = arms[arm].control.telemetry[LAYOUT.index("tau_a")]
        assert {a.mode for a in daemon.arms} == {Mode.RUNNING}
    return tau_a


@pytest.fixture(scope="module")
def runs() -> dict[tuple[bool, str], dict[str, FloatArray]]:
    """τ_a per arm and cycle, by (shared_tau, pushed arm)."""
    return {(shared, pushed): _run(shared, pushed) for shared in (True, False) for pushed in ARMS}


@pytest.mark.parametrize(("pushed", "other"), [("right", "left"), ("left", "right")])
def test_with_shared_tau_a_push_on_one_arm_slows_both(
    runs: dict[tuple[bool, str], dict[str, FloatArray]], pushed: str, other: str
) -> None:
    tau_a = runs[True, pushed]
    assert tau_a[pushed].max() > 1.5 * DMPS[pushed].tau
    assert tau_a[other].max() > 1.5 * DMPS[other].tau


@pytest.mark.parametrize(("pushed", "other"), [("right", "left"), ("left", "right")])
def test_without_shared_tau_a_push_slows_only_the_pushed_arm(
    runs: dict[tuple[bool, str], dict[str, FloatArray]], pushed: str, other: str
) -> None:
    tau_a = runs[False, pushed]
    assert tau_a[pushed].max() > 1.5 * DMPS[pushed].tau
    running = tau_a[other][60:]
    # Not slowed by the other arm's push; the limits' time scaling (its barrier) slows each
    # arm by a few parts per million of its own.
    assert running.min() == pytest.approx(DMPS[other].tau, rel=1e-4)
    assert running.max() < 1.01 * DMPS[other].tau
