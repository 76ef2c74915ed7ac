"""The measured deviation in the temporal coupling: lag estimate, dead band, a blocked arm.

Offline tests drive ControlCycle with an arm in process that follows the joint
references it was sent after a pure delay (linear interpolation between them, as a servo
interpolates) and can be stopped dead (a stiff servo against an obstacle, a person
holding the arm): while stopped it reports the same joints; released, it catches up at a
bounded joint speed. The end-to-end tests run egm-sim and the daemon as processes.
"""

from __future__ import annotations

import bisect
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from egm_dmp.commands.demo import check_session, daemon_command, model_error_flags, sim_command
from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.deviation import MeasuredDeviation
from egm_dmp.control.feedback import Feedback
from egm_dmp.control.telemetry import Mode
from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.errors import ConfigError
from egm_dmp.offline.setups import daemon_setup
from egm_dmp.record.reader import read_session
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.tools.processes import free_udp_port, wait_for_bind

DT = 0.004
MODEL = ArmModel("right")
SETUP = daemon_setup(2)
TAU = SETUP.params.tau


class DelayedArm:
    """Reports the references it was sent, delayed by ``delay`` [s]; stopped in ``stops``.

    Args:
        q0: Start joints (7,) [rad]; the reference before the first one sent.
        delay: The pure delay [s].
        stops: ``(start, end)`` windows [s] in which the arm does not move.
        catch_up: Largest joint speed when it catches up after a stop [rad/s].
        noise: Standard deviation of white noise on the reported joints [rad].
    """

    def __init__(
        self,
        q0: np.ndarray,
        delay: float,
        stops: tuple[tuple[float, float], ...] = (),
        catch_up: float = 1.0,
        noise: float = 0.0,
    ) -> None:
        self.q = np.array(q0, dtype=np.float64)
        self._times = [-1.0, 0.0]
        self._refs = [self.q.copy(), self.q.copy()]
        self._delay = delay
        self._stops = stops
        self._max_step = catch_up * DT
        self._noise = noise
        self._rng = np.random.default_rng(7)

    def command(self, t: float, q_ref: np.ndarray) -> None:
        self._times.append(t)
        self._refs.append(np.array(q_ref))

    def blocked(self, t: float) -> bool:
        return any(a <= t < b for a, b in self._stops)

    def measure(self, t: float) -> np.ndarray:
        if not self.blocked(t):
            target = self._reference_at(t - self._delay)
            step = target - self.q
            ratio = float(np.max(np.abs(step))) / self._max_step
            self.q = self.q + (step / ratio if ratio > 1.0 else step)
        if self._noise:
            return self.q + self._rng.normal(0.0, self._noise, 7)
        return self.q.copy()

    def _reference_at(self, t: float) -> np.ndarray:
        i = bisect.bisect_right(self._times, t)
        if i >= len(self._times):
            return self._refs[-1]
        t0, t1 = self._times[i - 1], self._times[i]
        f = (t - t0) / (t1 - t0)
        return (1.0 - f) * self._refs[i - 1] + f * self._refs[i]


def _run(arm: DelayedArm, seconds: float, data: dict[str, Any] | None = None) -> dict[str, Any]:
    """A session of Setup 2's movement against ``arm``: 0.2 s holding, then running."""
    control = ControlCycle(MODEL, load_config(data=data or {}), SETUP.params)
    control.start_session(Feedback(arm.q.copy(), 0.0, 0))
    names = ("t", "tau", "lag", "updates", "gap", "held", "y_c")
    rows: dict[str, list[Any]] = {k: [] for k in names}
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        q = arm.measure(t)
        result = control.cycle(Feedback(q, t, k), Mode.HOLDING if k <= 50 else Mode.RUNNING)
        arm.command(t, result.q_ref)
        rows["t"].append(t)
        rows["tau"].append(result.tau_a / TAU if result.tau_a else math.nan)
        rows["lag"].append(control.deviation.lag if control.deviation else math.nan)
        rows["updates"].append(control.deviation.updates if control.deviation else 0)
        gap = MODEL.fk(arm.q)[0] - MODEL.fk(result.q_ref)[0]
        rows["gap"].append(float(np.linalg.norm(gap)))
        rows["held"].append(result.held)
        state = control.loop_state
        rows["y_c"].append(np.zeros(3) if state is None else np.array(state.y_c))
    out: dict[str, Any] = {k: np.array(v) for k, v in rows.items()}
    out["control"] = control
    return out


def _goal_error(run: dict[str, Any]) -> float:
    y, _ = MODEL.fk(run["control"].last_reference.q)
    return float(np.linalg.norm(y - run["control"].run_params.goal_position))


# -- the lag estimate ----------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0.012, 0.014, 0.02, 0.037, 0.049])
def test_lag_estimate_converges_to_the_true_delay(delay: float) -> None:
    """During the movement the estimate is the arm's delay to well within one cycle,
    also for delays that are not a whole number of cycles; it starts at half of
    ``coupling.max_lag``, 25 ms."""
    run = _run(DelayedArm(SETUP.q_start, delay), 2.0)
    moving = run["t"] >= 0.8
    assert run["control"].deviation.updates > 100
    assert np.max(np.abs(run["lag"][moving] - delay)) < 0.1 * DT


@pytest.mark.slow
def test_lag_estimate_holds_at_rest() -> None:
    """Once the movement has ended, the arm resting at the goal with noisy joints
    teaches nothing: the estimate keeps the value learnt during the movement."""
    run = _run(DelayedArm(SETUP.q_start, 0.012, noise=1e-5), 16.0)
    rest = run["t"] >= 12.0
    assert np.ptp(run["updates"][rest]) == 0
    assert np.all(run["lag"][rest] == run["lag"][-1])
    assert abs(run["lag"][-1] - 0.012) < 0.1 * DT
    # ...and before any movement it keeps its initial value, half of coupling.max_lag.
    np.testing.assert_allclose(run["lag"][run["t"] <= 0.2], 0.025, rtol=1e-12)


def test_pd_on_the_measured_pose_has_no_deviation_term() -> None:
    """With ``pd_state = "measured"`` the paper's error already sees the arm."""
    measured = ControlCycle(MODEL, load_config(data={"daemon": {"pd_state": "measured"}}), None)
    off = ControlCycle(MODEL, load_config(data={"coupling": {"measured_deviation": False}}), None)
    assert measured.deviation is None and off.deviation is None
    assert ControlCycle(MODEL, load_config(), None).deviation is not None


# -- free motion ---------------------------------------------------------------------------


@pytest.mark.slow
def test_free_motion_with_delay_leaves_the_movement_unchanged() -> None:
    """A 20 ms delay with the lag compensated: the deviation stays inside the dead band,
    its term is exactly 0, and τ_a is that of the same run without the term."""
    with_term = _run(DelayedArm(SETUP.q_start, 0.02), 6.0)
    without = _run(
        DelayedArm(SETUP.q_start, 0.02), 6.0, {"coupling": {"measured_deviation": False}}
    )
    running = with_term["t"] > 0.2
    np.testing.assert_array_equal(with_term["tau"][running], without["tau"][running])
    assert np.nanmax(with_term["tau"]) < 1.01
    # The uncompensated gap is the speed times the lag; the deviation is much smaller.
    assert with_term["gap"].max() > 0.002
    deviation = with_term["control"].deviation
    assert deviation.term == 0.0
    assert not with_term["held"][running].any()


@pytest.mark.slow
def test_supervision_compares_with_the_delayed_reference() -> None:
    """``limits.max_pose_error`` applies to what the lag does not explain: at 3 mm a
    40 ms delay in free motion (a 6 mm gap to the newest reference) keeps running, a
    stopped arm makes the cycle hold."""
    limits = {"limits": {"max_pose_error": 0.003}}
    free = _run(DelayedArm(SETUP.q_start, 0.04), 4.0, limits)
    assert free["gap"].max() > 0.005
    assert not free["held"].any()
    stopped = _run(DelayedArm(SETUP.q_start, 0.04, stops=((1.5, 3.0),)), 3.0, limits)
    assert stopped["held"][stopped["t"] > 1.5].any()
    assert not stopped["held"][stopped["t"] < 1.5].any()


# -- a blocked arm -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.004, 0.02])
def test_blocked_arm_makes_the_movement_wait_and_resume(delay: float) -> None:
    """Stopped for 2 s at the movement's fastest: τ_a rises by orders of magnitude, the
    reference stays within 2 cm of the arm and the DMP hardly advances; released, the
    deviation decays, τ_a returns to τ and the goal is reached."""
    block = (1.5, 3.5)
    arm = DelayedArm(SETUP.q_start, delay, stops=(block,))
    run = _run(arm, 14.0)
    t, tau = run["t"], run["tau"]
    blocked = (t >= block[0]) & (t < block[1])
    assert np.nanmax(tau[blocked]) > 50.0
    assert run["gap"].max() < 0.02
    # The coupled position moves less than 1 cm in the second half of the block...
    late = (t >= block[0] + 1.0) & blocked
    y_c = run["y_c"][late]
    assert np.linalg.norm(y_c[-1] - y_c[0]) < 0.01
    # ...whereas it covered several cm per second before it.
    i = np.searchsorted(t, block[0])
    assert np.linalg.norm(run["y_c"][i] - run["y_c"][i - 50]) > 0.02
    # Released: τ_a back within 1 % of τ after 1.5 s, the movement ends at the goal.
    after = t >= block[1] + 1.5
    assert np.nanmax(tau[after]) < 1.01
    assert _goal_error(run) < 1e-3
    assert not run["held"].any()
    assert abs(run["lag"][-1] - delay) < 0.1 * DT


def test_without_the_term_the_reference_runs_away() -> None:
    """The same stop without the measured deviation: nothing slows the movement, the
    reference runs on until the pose supervision (against the latest reference) holds
    the arm."""
    arm = DelayedArm(SETUP.q_start, 0.02, stops=((1.5, 3.5),))
    run = _run(arm, 3.5, {"coupling": {"measured_deviation": False}})
    held = np.flatnonzero(run["held"])
    assert held.size > 0 and run["t"][held[0]] > 1.5
    before = np.flatnonzero(run["t"] >= 1.5)[0], held[0]
    assert np.nanmax(run["tau"][before[0] : before[1]]) < 1.05
    assert np.linalg.norm(run["y_c"][before[1] - 1] - run["y_c"][before[0]]) > 0.01


# -- the deviation and its term, directly --------------------------------------------------


def _feed(
    deviation: MeasuredDeviation, q: np.ndarray, offset: np.ndarray, rotation: np.ndarray
) -> float:
    """One cycle at rest: reference joints q, the measured pose moved by offset and
    rotated by the rotation vector."""
    y, r = MODEL.fk(q)
    y_m = y + offset
    r_m = quat.multiply(quat.exp_difference(rotation), r)
    return deviation.update(q, y, r, q, y_m, r_m, DT)


def test_deviation_direction_dead_band_and_rate() -> None:
    """δ_p, δ_o are the measured pose minus the delayed reference pose; the dead band
    shrinks them radially; the term's rate is its time derivative."""
    gains = coupling.CouplingGains()
    deviation = MeasuredDeviation(gains)
    q = SETUP.q_start
    offset, rotation = np.array([0.003, -0.004, 0.0]), np.array([0.0, 0.006, 0.012])
    tracking = _feed(deviation, q, offset, rotation)
    np.testing.assert_allclose(deviation.position_deviation, offset, atol=1e-12)
    np.testing.assert_allclose(deviation.orientation_deviation, rotation, atol=1e-12)
    assert tracking == pytest.approx(max(0.005, float(np.linalg.norm(rotation))))
    assert deviation.term == 0.0  # the filter starts at zero
    terms, rates = [], []
    for _ in range(1000):
        _feed(deviation, q, offset, rotation)
        terms.append(deviation.term)
        rates.append(deviation.term_rate)
    # The filter settles on the shrunk deviation: 5 mm − 2 mm, 13.4 mrad − 10 mrad.
    e_p, e_o = (np.array(v) for v in deviation.filtered)
    band_p, band_o = gains.deviation_deadband
    np.testing.assert_allclose(e_p, offset * (1.0 - band_p / 0.005), rtol=1e-6, atol=1e-15)
    norm_o = float(np.linalg.norm(rotation))
    np.testing.assert_allclose(e_o, rotation * (1.0 - band_o / norm_o), rtol=1e-6, atol=1e-15)
    expected = gains.k_dev * (0.003**2) + gains.k_dev_o * (norm_o - band_o) ** 2
    assert terms[-1] == pytest.approx(expected, rel=1e-6)
    # The analytic rate against a central difference of the term.
    fd = (np.array(terms[2:]) - np.array(terms[:-2])) / (2 * DT)
    np.testing.assert_allclose(fd[:100], rates[1:101], rtol=1e-2)
    # Inside the dead band: nothing, and the filter decays back to zero.
    for _ in range(1000):
        _feed(deviation, q, 0.5 * offset / 2.5, 0.5 * rotation / 1.34)
    assert deviation.term < 1e-6 * expected


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("deviation_deadband", [0.002]),
        ("deviation_deadband", [0.002, -0.01]),
        ("deviation_deadband", [0.002, math.inf]),
        ("max_lag", 0.5),
        ("max_lag", 0.001),
        ("measured_deviation", 1),
    ],
)
def test_bad_deviation_settings_name_the_field(key: str, value: Any) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(data={"coupling": {key: value}})
    assert info.value.field.startswith(f"coupling.{key}")


def test_deviation_settings_load_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "daemon.toml"
    path.write_text(
        "[coupling]\nmeasured_deviation = true\ndeviation_deadband = [0.003, 0.02]\n"
        "max_lag = 0.08\nk_dev = 5e4\n"
    )
    gains = load_config(path).coupling
    assert gains.deviation_deadband == (0.003, 0.02)
    assert (gains.max_lag, gains.k_dev, gains.k_dev_o) == (0.08, 5e4, 1e5)


# -- end to end: egm-sim and the daemon as processes ---------------------------------------

#: egm-sim's transport delay of the feedback in these runs [s].
TRANSPORT_DELAY = 0.02
#: The wall across Setup 2's path: the plane x = 0.35 m, free side towards smaller x.
WALL_X = 0.35
#: Simulated time at which egm-sim removes the wall [s].
WALL_UNTIL = 5.0
#: The daemon's configuration: no contact estimate, only the coupling reacts.
NO_CONTACT_ESTIMATE = '[wrench]\nsource = "none"\n'


def _run_on_sim(tmp_path: Path, config: str, sim_flags: list[str], seconds: float) -> Path:
    """Setup 2 against egm-sim in lock-step with ``sim_flags``; returns the session log."""
    dmp_path = tmp_path / "setup2.json"
    dmp.save(SETUP.params, dmp_path)
    config_path = tmp_path / "daemon.toml"
    config_path.write_text(config)
    log = tmp_path / "session.mcap"
    port = free_udp_port()
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log, config=config_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_bind(daemon, [port], timeout=30.0)
        argv = sim_command(
            port, q_start=SETUP.q_start, seconds=seconds, lockstep=True, extra=tuple(sim_flags)
        )
        sim = subprocess.run(argv, capture_output=True, text=True, timeout=150)
        daemon.send_signal(2)
        daemon.communicate(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
    assert sim.returncode == 0, sim.stderr
    assert daemon.returncode == 0
    return log


def _series(log: Path) -> dict[str, np.ndarray]:
    arm = read_session(log).telemetry["right"]
    t = arm.series("t_robot")
    q_meas, q_ref = arm.series("q_meas"), arm.series("q_ref")
    gap = [
        np.linalg.norm(MODEL.fk(a)[0] - MODEL.fk(b)[0]) for a, b in zip(q_meas, q_ref, strict=True)
    ]
    return {
        "t": t - t[0],
        "running": arm.series("mode") >= 2,
        "tau": arm.series("tau_a") / TAU,
        "gap": np.array(gap),
        "y": np.array([MODEL.fk(q)[0] for q in q_meas]),
    }


def _replayed_lag(log: Path) -> float:
    """The daemon's lag estimate at the end of the session [s]: the cycle's inputs (the
    reference sent one cycle earlier, the measured joints) replayed from the log."""
    arm = read_session(log).telemetry["right"]
    q_meas, q_ref = arm.series("q_meas"), arm.series("q_ref")
    deviation = MeasuredDeviation(coupling.CouplingGains())
    for k in np.flatnonzero(arm.series("mode") >= 2):
        y_r, r = MODEL.fk(q_ref[k - 1])
        y_m, m = MODEL.fk(q_meas[k])
        deviation.update(q_ref[k - 1], y_r, r, q_meas[k], y_m, m, DT)
    return deviation.lag


def _reached_at(data: dict[str, np.ndarray]) -> float:
    """First time the measured tool is within 1 mm of the goal [s]."""
    near = np.linalg.norm(data["y"] - SETUP.params.goal_position, axis=1) < 1e-3
    return float(data["t"][np.flatnonzero(near)[0]])


@pytest.mark.e2e
@pytest.mark.timeout(240)
def test_e2e_free_motion_with_transport_delay_is_not_slowed(tmp_path: Path) -> None:
    """Setup 2 without pushes, the feedback 20 ms late, nothing but the coupling to slow
    the movement (``wrench.source = "none"``): the deviation stays in its dead band,
    τ_a/τ stays at most 1.05, the goal is reached."""
    flags = ["--transport-delay", str(TRANSPORT_DELAY)]
    log = _run_on_sim(tmp_path, NO_CONTACT_ESTIMATE, flags, 10.0)
    data = _series(log)
    running = data["running"]
    assert running.sum() > 2000
    peak = float(data["tau"][running].max())
    lag = _replayed_lag(log)
    print(
        f"free, 20 ms delay: max tau_a/tau {peak:.4f}, lag {lag * 1e3:.1f} ms, "
        f"goal (1 mm) at {_reached_at(data):.2f} s"
    )
    assert peak <= 1.05
    # The loop's lag: the transport delay plus the simulated servo's few milliseconds.
    assert TRANSPORT_DELAY < lag < TRANSPORT_DELAY + 0.015
    # The gap to the newest reference is the speed times the lag: millimetres, not 0.
    assert 0.001 < data["gap"][running].max() < 0.02
    check = check_session(log, SETUP.params)
    assert check.final_position_error < 1e-3 and check.final_orientation_error < 0.01


@pytest.mark.e2e
@pytest.mark.timeout(240)
@pytest.mark.parametrize("model_error", [0.0, 0.1])
def test_e2e_obstacle_blocks_the_arm_the_movement_waits_and_resumes(
    tmp_path: Path, model_error: float
) -> None:
    """No contact estimate at all (``wrench.source = "none"``, as on a RobotWare 6
    controller without a force sensor) and a stiff wall across the path until 5 s:
    τ_a rises while the arm is pressed against the wall, the reference stays within
    2 cm of the arm, and once the wall is gone the movement resumes and ends at the
    goal; on the plant of the daemon's model and on one whose links and friction are off
    by up to ±10 % (``egm-sim --model-error 0.1``)."""
    flags = [
        "--obstacle",
        f"plane:{WALL_X},0,0,-1,0,0",
        "--obstacle-until",
        str(WALL_UNTIL),
        "--transport-delay",
        str(TRANSPORT_DELAY),
        *model_error_flags(model_error),
    ]
    data = _series(_run_on_sim(tmp_path, NO_CONTACT_ESTIMATE, flags, 12.0))
    t, running, tau, gap, x = data["t"], data["running"], data["tau"], data["gap"], data["y"][:, 0]
    # The wall stops the arm: it reaches the plane and stays there until the wall goes.
    touch = float(t[np.flatnonzero(x > WALL_X - 0.001)[0]])
    blocked = (t > touch + 0.3) & (t < WALL_UNTIL - 0.1)
    assert 1.5 < touch < 3.0
    assert np.all(x[blocked] < WALL_X + 0.003)
    assert np.all(tau[blocked] > 10.0)
    peak = float(tau[running].max())
    assert gap[running].max() < 0.02
    # The wall gone, the movement goes on: past the wall, back to τ, at the goal.
    assert x[t > WALL_UNTIL + 1.0].max() > WALL_X + 0.1
    assert tau[running & (t > WALL_UNTIL + 2.0)].max() < 1.01
    reached = _reached_at(data)
    print(
        f"wall, model error {model_error:g}: tau_a/tau peak {peak:.1f}, max gap "
        f"{gap[running].max() * 100:.2f} cm, goal (1 mm) at {reached:.2f} s"
    )
    assert WALL_UNTIL < reached < 10.0
