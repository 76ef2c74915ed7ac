"""Contact sensing from each ``wrench.source`` through the real control cycle, in process.

An ideal joint robot follows the references (it reports exactly the joints it was sent) and
the mode machine decides each cycle as the daemon does, with ``sensor_ready`` from the cycle's
contact input. The force/torque sensor is the simulator's :class:`sim_server.netft.SensorModel`
(mounted off tool0, rotated, with a tool below it and a bias), so the estimate has to undo the
mounting, the tool's weight at the measured orientation and the bias to find the push.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from egm_dmp.config import load_config
from egm_dmp.control.contact import ContactState
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.feedback import Feedback
from egm_dmp.control.modes import ModeInputs, next_mode
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.offline import setups
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.robot.wrench import (
    ContactEstimator,
    SensorContactEstimator,
    WrenchConfig,
    WrenchSensorConfig,
)
from sim_server.netft import SensorModel

FloatArray = NDArray[np.float64]
DT = 0.004
MODEL = ArmModel("right")
HOME = np.array(HOME_CONFIGURATION["right"])
PARAMS = setups.get_setup(2).params  # a reach that turns the tool by 0.5π about z
#: 4 cm below the flange, turned 30° about tool0's z axis (w, x, y, z = cos 15°, 0, 0, sin 15°).
MOUNT = (0.0, 0.0, 0.04, float(np.cos(np.pi / 12)), 0.0, 0.0, float(np.sin(np.pi / 12)))
TOOL_MASS = 0.5  # 4.9 N: above the 3 N dead zone if its weight were not removed
TOOL_COM = (0.01, 0.0, 0.03)
BIAS = (1.5, -2.0, 0.7, 0.05, -0.03, 0.02)
PUSH = np.array([-15.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # on the robot at tool0, base axes

Wrench = Callable[[float], FloatArray]


def _config(source: str, **sensor: Any) -> Any:
    table = {"pose": list(MOUNT), "tool_mass": TOOL_MASS, "tool_com": list(TOOL_COM), **sensor}
    return load_config(data={"wrench": {"source": source, "sensor": table}})


def _rotation(q: FloatArray) -> FloatArray:
    return np.asarray(MODEL.rotation(q))


def _no_push(_t: float) -> FloatArray:
    return np.zeros(6)


def _push(start: float, end: float) -> Wrench:
    return lambda t: PUSH if start <= t < end else np.zeros(6)


class Run:
    """One session of the daemon's loop against an ideal robot, cycle by cycle."""

    def __init__(self, control: ControlCycle, q0: FloatArray, t0: float = 0.0) -> None:
        self.control = control
        self.q = np.array(q0)
        self.t = t0
        self.k = 0
        self.mode = Mode.WAITING
        self.modes: list[Mode] = []
        self.wrench: list[FloatArray] = []
        self.contact: list[bool] = []
        self.raw: list[FloatArray] = []
        self.tau_a: list[float] = []

    def step(self, torques: FloatArray | None = None, force: FloatArray | None = None) -> None:
        control = self.control
        feedback = Feedback(self.q, self.t, self.k, torques, force)
        started = self.k == 0
        if started:
            control.start_session(feedback)
        inputs = ModeInputs(
            message=True,
            session_started=started,
            hold_elapsed=control.session_time >= control.config.daemon.hold_before_start,
            sensor_ready=control.contact.ready(force, control.session_time),
        )
        self.mode = next_mode(self.mode, inputs)
        result = control.cycle(feedback, self.mode)
        self.modes.append(self.mode)
        tel = control.telemetry
        self.wrench.append(np.array(tel[LAYOUT.slice("wrench")]))
        self.contact.append(bool(tel[LAYOUT.index("contact")]))
        self.tau_a.append(result.tau_a)
        estimator = control.estimator
        self.raw.append(np.array(estimator.last.wrench) if estimator else np.zeros(6))
        self.q = np.array(result.q_ref)
        self.t += DT
        self.k += 1

    def sensor(self, model: SensorModel, n: int, contact: Wrench = _no_push) -> None:
        """``n`` cycles with the sensor reading ``model`` gives at the measured pose."""
        for _ in range(n):
            t = self.control.session_time
            self.step(force=model.reading(contact(t), _rotation(self.q)))


def _sensor_model(bias: tuple[float, ...] = BIAS, noise: float = 0.0) -> SensorModel:
    return SensorModel(
        MOUNT,
        tool_mass=TOOL_MASS,
        tool_com=TOOL_COM,
        bias=bias,
        noise_force=noise,
        noise_torque=0.1 * noise,
        seed=3,
    )


@pytest.mark.parametrize("source", ["egm_force", "netft"])
def test_sensor_push_is_found_at_tool0_while_the_tool_turns(source: str) -> None:
    """Setup 2's reach turns the tool by 0.5π. Tared at the start, the weight of the tool
    (more than the dead zone) is removed at every orientation: no contact in free motion.
    A 15 N push is found at tool0 in base axes, and it slows the movement (τ_a rises)."""
    control = ControlCycle(MODEL, _config(source), PARAMS)
    run = Run(control, HOME)
    run.sensor(_sensor_model(noise=0.05), 1000, _push(1.5, 2.3))
    modes = np.array([int(m) for m in run.modes])
    assert run.modes[0] is Mode.HOLDING and Mode.RUNNING in run.modes
    assert control.contact.estimator is not None and control.estimator.tares == 1  # type: ignore[union-attr]
    t = np.arange(len(modes)) * DT  # session time of each cycle's reading
    raw = np.array(run.raw)
    free = (modes == Mode.RUNNING) & ((t < 1.5) | (t > 2.5))
    pushed = (t > 1.52) & (t < 2.3)
    assert not np.array(run.contact)[free].any()
    assert np.abs(raw[free]).max() < 0.5  # the weight moved with the tool and was removed
    assert np.allclose(raw[pushed], PUSH, atol=0.5)
    assert all(run.contact[i] for i in np.flatnonzero(pushed))
    # The telemetry has the wrench after the dead zone: 15 N − 3 N along −x.
    assert np.allclose(np.array(run.wrench)[pushed][:, 0], -12.0, atol=0.5)
    tau = np.array(run.tau_a)
    assert tau[pushed].max() > 1.5 * PARAMS.tau


def test_the_bias_is_tared_anew_in_each_session() -> None:
    """The sensor's zero drifts between sessions; each session's tare finds the new one."""
    control = ControlCycle(MODEL, _config("egm_force"), PARAMS)
    for bias, t0 in ((BIAS, 0.0), ((-4.0, 3.0, 2.0, -0.1, 0.2, 0.0), 100.0)):
        run = Run(control, HOME, t0)
        run.sensor(_sensor_model(bias), 150)
        sensor = control.estimator
        assert isinstance(sensor, SensorContactEstimator) and sensor.tare_bias is not None
        # The tare measured bias + weight, and took the weight back out.
        assert np.allclose(sensor.tare_bias, bias, atol=1e-9)
        assert np.abs(np.array(run.raw)[-50:]).max() < 1e-9
    assert sensor.tares == 2


def test_the_arm_holds_until_the_tare_is_done_and_while_the_sensor_is_stale() -> None:
    """With a hold shorter than the tare, the movement waits for the tare. Readings that
    stop (or that are rejected) for longer than stale_after hold the arm, with a warning
    naming the sensor; the DMP resumes where it was when they return."""
    config = load_config(
        data={
            "daemon": {"hold_before_start": 0.0},
            "wrench": {"source": "egm_force", "sensor": {"tare_time": 0.2, "stale_after": 0.02}},
        }
    )
    control = ControlCycle(MODEL, config, PARAMS)
    run = Run(control, HOME)
    model = SensorModel()
    run.sensor(model, 60)
    first_run = run.modes.index(Mode.RUNNING)
    assert first_run * DT >= 0.2  # the tare's 0.2 s, although the hold is 0
    notices = [n.text for n in control.contact.take_notices()]
    assert len(notices) == 1 and "bias tared" in notices[0]
    run.sensor(model, 40)
    assert run.modes[-1] is Mode.RUNNING
    # An overloaded reading is rejected, never used; the last valid one stands in for it
    # while it is younger than stale_after (5 cycles of 4 ms here), then the arm holds.
    overload = np.array([0.0, 0.0, 500.0, 0.0, 0.0, 0.0])
    for _ in range(4):
        run.step(force=overload)
        assert run.modes[-1] is Mode.RUNNING and not run.contact[-1]
    for _ in range(10):
        run.step(force=overload)
    assert run.modes[-1] is Mode.HOLDING
    assert control.contact.state is ContactState.STALE
    assert control.contact.rejections == {"overload": 14}
    x_held = control.loop_state.x  # type: ignore[union-attr]
    run.sensor(model, 5)
    assert run.modes[-1] is Mode.RUNNING
    assert control.dmp_restarts == 1  # the DMP went on, it was not restarted
    assert control.loop_state.x < x_held  # type: ignore[union-attr]
    texts = [n.text for n in control.contact.take_notices()]
    assert len(texts) == 2
    assert "force sensor (EGM measuredForce) is stale" in texts[0]
    assert "valid readings again" in texts[1]
    assert control.contact.stale_episodes == 1


def test_a_missing_torque_ref_is_reported_once_per_session_and_never_invents_contact() -> None:
    control = ControlCycle(MODEL, load_config(), PARAMS)
    assert control.contact.source == "torque"
    for t0 in (0.0, 50.0):
        run = Run(control, HOME, t0)
        for _ in range(200):
            run.step(torques=None)
        assert Mode.RUNNING in run.modes  # the arm moves, without contact sensing
        assert not any(run.contact) and not np.any(run.wrench)
        notices = control.contact.take_notices()
        assert len(notices) == 1 and notices[0].warning
        assert "torqueRef" in notices[0].text and "RobotWare 6" in notices[0].text
        assert "Raw" in notices[0].text
        assert "no torqueRef" in control.contact.describe()
    assert control.contact.missing_sessions == 2


def test_a_missing_measured_force_is_like_a_missing_torque_ref() -> None:
    control = ControlCycle(MODEL, _config("egm_force"), PARAMS)
    run = Run(control, HOME)
    for _ in range(200):
        run.step(force=None)
    assert Mode.RUNNING in run.modes and not any(run.contact)
    (notice,) = control.contact.take_notices()
    assert notice.warning and "measuredForce" in notice.text
    assert "no measuredForce" in control.contact.describe()


def test_source_none_never_estimates() -> None:
    control = ControlCycle(MODEL, load_config(data={"wrench": {"source": "none"}}), PARAMS)
    assert control.estimator is None
    run = Run(control, HOME)
    torques = MODEL.gravity(HOME) - MODEL.jacobian(HOME).T @ PUSH
    for _ in range(150):
        run.step(torques=torques, force=PUSH)
    assert Mode.RUNNING in run.modes
    assert not any(run.contact) and not np.any(run.wrench)
    assert control.contact.take_notices() == []


def test_observer_and_sensor_share_the_stages_after_the_wrench() -> None:
    """A held push gives the same load disturbance from the torque observer (settled) as
    from a sensor, and both equal what the offline simulation assumes for that push."""
    cfg = WrenchConfig(damping=0.0)  # the exact inverse of Jᵀ: the observer's wrench is exact
    push = setups.Push(0.0, 1.0, force=(0.0, 9.0, -4.0), moment=(0.2, 0.0, 0.5))
    wrench = np.array(push.wrench)
    observer = ContactEstimator(MODEL, cfg)
    observer.reset(HOME, np.zeros(7))
    tau = MODEL.gravity(HOME) - MODEL.jacobian(HOME).T @ wrench  # τ_m balances g − Jᵀ F
    for _ in range(500):
        est_observer = observer.update(HOME, np.zeros(7), tau, DT)
    sensor = SensorContactEstimator(cfg, MODEL.gravity_vector)
    est_sensor = sensor.update(wrench, np.eye(3), DT)  # identity mount, no tool, untared
    expected = push.load_disturbance(cfg)
    for est in (est_observer, est_sensor):
        assert np.allclose(est.accel_disturbance[:3], expected.linear, atol=1e-6)
        assert np.allclose(est.accel_disturbance[3:], expected.angular, atol=1e-6)
    assert est_sensor.saturated == est_observer.saturated


def test_sensor_config_reaches_the_estimator() -> None:
    config = _config("netft", bias_on_start=False, stale_after=0.2)
    control = ControlCycle(MODEL, config, PARAMS)
    assert isinstance(control.config.wrench.sensor, WrenchSensorConfig)
    assert control.contact.ready(np.zeros(6), 0.0)  # no tare needed
    assert not control.contact.ready(None, 0.0)  # netft: no sample is a stale sensor
    assert "Net F/T sensor at 192.168.1.1:49152" in control.contact.sensor_name


def test_the_readmes_sensor_example_is_a_valid_configuration() -> None:
    text = (Path(__file__).resolve().parents[3] / "README.md").read_text(encoding="utf-8")
    start = text.index("\n## Contact sensing on your controller\n")
    section = text[start : text.index("\n## ", start + 1)]
    (block,) = re.findall(r"^```toml\n(.*?)^```$", section, flags=re.DOTALL | re.MULTILINE)
    wrench = load_config(data=tomllib.loads(block)).wrench
    assert wrench.source == "netft"
    assert (wrench.netft.counts_per_force, wrench.netft.counts_per_torque) == (1e4, 1e5)
    assert wrench.sensor.tool_mass > 0.0
