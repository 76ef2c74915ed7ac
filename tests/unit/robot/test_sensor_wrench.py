"""Contact wrench at tool0 from a force/torque sensor: signs, gravity, and a static push end to end.

The sign of the moment transfer and the simulated sensor's model are checked against a force
at a known point, worked out here from first principles; the end-to-end test then streams the
simulated sensor over real UDP to the client and processes its samples in real arm
orientations (Pinocchio forward kinematics of the YuMi model).

Run with ``-s`` to see the accuracy figures of the static push.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest
from netft_peer import SensorLoop

from egm_dmp.dmp.quaternion import from_axis_angle, to_matrix
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.robot.sensor_wrench import SensorWrench
from egm_dmp.sensors.netft import REJECTION_REASONS, FtSample, NetFtClient
from sim_server.netft import SensorModel, SimNetFt

GRAVITY = np.array([0.0, 0.0, -9.81])
# A sensor 45 mm out from the flange, slightly off axis, turned 30° about tool0's z axis.
MOUNT_Q = from_axis_angle([0.0, 0.0, 1.0], np.deg2rad(30.0))
MOUNT = (0.01, -0.02, 0.045, *MOUNT_Q)
TOOL_MASS = 0.4
TOOL_COM = (0.015, -0.01, 0.06)  # sensor frame
BIAS = (2.0, -1.5, 3.0, 0.1, -0.05, 0.08)
NOISE_FORCE = 0.05
NOISE_TORQUE = 0.005


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel("right")


def _orientations(arm: ArmModel) -> list[np.ndarray]:
    """tool0 orientations of real postures: home, and five others up to ~160° away from it."""
    home = HOME_CONFIGURATION["right"]
    offsets = [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.7, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.9, -0.5, 1.2],
        [0.3, -0.2, 0.2, 0.3, -0.7, 0.4, -1.5],
        [-0.4, 0.3, -0.3, -0.2, 0.8, 0.8, 2.0],
        [0.2, 0.2, 0.4, 0.1, -1.2, -0.6, 0.5],
    ]
    out = []
    for dq in offsets:
        q = np.clip(home + np.array(dq), arm.lower, arm.upper)
        out.append(arm.rotation(q))
    return out


def _first_principles_reading(
    R_b0: np.ndarray, force: np.ndarray, point_from_tool0: np.ndarray
) -> np.ndarray:
    """Sensor reading of a force applied at a point of the tool (no weight, no bias)."""
    p_0S = np.array(MOUNT[:3])
    R_bS = R_b0 @ to_matrix(np.array(MOUNT[3:]))
    lever = point_from_tool0 - R_b0 @ p_0S  # sensor origin -> point, base axes
    return np.concatenate((R_bS.T @ force, R_bS.T @ np.cross(lever, force)))


def test_moment_moves_to_tool0_with_the_right_sign(arm: ArmModel) -> None:
    R_b0 = _orientations(arm)[3]
    force = np.array([3.0, -4.0, -10.0])
    point = R_b0 @ np.array([0.02, 0.01, 0.15])  # on the tool, 15 cm beyond tool0
    reading = _first_principles_reading(R_b0, force, point)

    estimate = SensorWrench(MOUNT).to_tool0_base(reading, R_b0)

    np.testing.assert_allclose(estimate[:3], force, atol=1e-12)
    np.testing.assert_allclose(estimate[3:], np.cross(point, force), atol=1e-12)
    # The test discriminates: the opposite transfer sign would miss by 2 r × f.
    r = R_b0 @ np.array(MOUNT[:3])
    assert np.linalg.norm(2.0 * np.cross(r, force)) > 0.5


def test_simulated_sensor_reads_a_point_force_as_first_principles_say(arm: ArmModel) -> None:
    R_b0 = _orientations(arm)[2]
    force = np.array([-2.0, 5.0, 1.0])
    point = R_b0 @ np.array([-0.03, 0.02, 0.12])
    contact_at_tool0 = np.concatenate((force, np.cross(point, force)))
    model = SensorModel(MOUNT)
    np.testing.assert_allclose(
        model.ideal(contact_at_tool0, R_b0),
        _first_principles_reading(R_b0, force, point),
        atol=1e-12,
    )


def test_tool_weight_is_removed_in_every_orientation(arm: ArmModel) -> None:
    orientations = _orientations(arm)
    p_0S = np.array(MOUNT[:3])
    R_0S = to_matrix(np.array(MOUNT[3:]))
    weight = TOOL_MASS * GRAVITY

    def reading(R_b0: np.ndarray) -> np.ndarray:
        # The weight acts at the centre of mass, R_bS c from the sensor origin.
        R_bS = R_b0 @ R_0S
        com_from_tool0 = R_b0 @ p_0S + R_bS @ np.array(TOOL_COM)
        out: np.ndarray = _first_principles_reading(R_b0, weight, com_from_tool0) + BIAS
        return out

    sw = SensorWrench(MOUNT, TOOL_MASS, TOOL_COM, GRAVITY)
    bias = sw.tare(reading(orientations[0]), orientations[0])
    np.testing.assert_allclose(bias, BIAS, atol=1e-12)
    for R_b0 in orientations:
        np.testing.assert_allclose(sw.to_tool0_base(reading(R_b0), R_b0), 0.0, atol=1e-12)
    # Without the tool's weight the estimate is off by the weight once the arm turns.
    naive = SensorWrench(MOUNT)
    naive.tare(reading(orientations[0]), orientations[0])
    errors = [np.abs(naive.to_tool0_base(reading(R), R)[:3]).max() for R in orientations[1:]]
    assert max(errors) > 1.0


def test_running_tare_equals_batch_tare(arm: ArmModel) -> None:
    rng = np.random.default_rng(1)
    orientations = _orientations(arm)
    samples = rng.normal(size=(len(orientations), 6))
    batch = SensorWrench(MOUNT, TOOL_MASS, TOOL_COM).tare(samples, np.array(orientations))
    running = SensorWrench(MOUNT, TOOL_MASS, TOOL_COM)
    assert not running.is_tared
    for w, R in zip(samples, orientations, strict=True):
        running.add_tare_sample(w, R)
    assert running.tare_samples == len(orientations)
    np.testing.assert_allclose(running.finish_tare(), batch, atol=1e-12)
    assert running.is_tared and running.tare_samples == 0
    with pytest.raises(ValueError):
        running.finish_tare()
    with pytest.raises(ValueError):
        running.add_tare_sample([np.nan] * 6, orientations[0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sensor_pose_in_tool0": (0, 0, 0, 2.0, 0, 0, 0)}, "sensor_pose_in_tool0"),
        ({"sensor_pose_in_tool0": (0, 0, 0, 1.0, 0, 0)}, "sensor_pose_in_tool0"),
        ({"tool_mass": -0.1}, "tool_mass"),
        ({"tool_com": (0.0, np.inf, 0.0)}, "tool_com"),
    ],
)
def test_bad_configuration_is_a_config_error(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        SensorWrench(**kwargs)  # type: ignore[arg-type]
    assert info.value.field == field


# -- a static push, streamed over UDP ----------------------------------------------------------

PUSHES = [
    np.zeros(6),
    np.array([4.0, -2.0, 6.0, 0.2, -0.3, 0.15]),
    np.array([-8.0, 1.0, -3.0, -0.1, 0.4, 0.0]),
    np.array([0.0, 0.0, -15.0, 0.0, 0.0, 0.5]),
    np.array([2.5, 7.0, 0.0, 0.3, 0.0, -0.2]),
    np.array([-1.0, -1.0, 10.0, -0.25, -0.25, 0.3]),
]
TARE_SAMPLES = 250
WINDOW = 150


@pytest.fixture
def rig(arm: ArmModel) -> Iterator[tuple[SensorLoop, dict[str, np.ndarray]]]:
    """The simulated sensor reads the current push at the current orientation."""
    state = {"R": _orientations(arm)[0], "push": np.zeros(6)}
    model = SensorModel(
        MOUNT,
        tool_mass=TOOL_MASS,
        tool_com=TOOL_COM,
        gravity=arm.gravity_vector,
        bias=BIAS,
        noise_force=NOISE_FORCE,
        noise_torque=NOISE_TORQUE,
        seed=3,
    )
    server = SimNetFt(lambda t: model.reading(state["push"], state["R"]))
    client = NetFtClient(
        "127.0.0.1",
        port=server.address[1],
        bind="127.0.0.1",
        counts_per_force=1e6,
        counts_per_torque=1e6,
        force_limit=200.0,
        torque_limit=10.0,
    )
    try:
        yield SensorLoop(server, client), state
    finally:
        client.close()
        server.close()


def _from_sequence(first: int) -> Callable[[FtSample], bool]:
    return lambda sample: sample.rdt_sequence >= first


def test_static_push_is_estimated_within_tolerance(
    arm: ArmModel, rig: tuple[SensorLoop, dict[str, np.ndarray]]
) -> None:
    loop, state = rig
    orientations = _orientations(arm)
    sw = SensorWrench(MOUNT, TOOL_MASS, TOOL_COM, arm.gravity_vector)
    loop.client.start()

    tare = loop.collect(TARE_SAMPLES)
    assert len(tare) == TARE_SAMPLES
    for sample in tare:
        sw.add_tare_sample(sample.wrench, orientations[0])
    sw.finish_tare()

    rows = []
    for R_b0, push in zip(orientations, PUSHES, strict=True):
        state["R"], state["push"] = R_b0, push
        first = loop.server.rdt_sequence + 1  # records from here on see the new state
        window = loop.collect(WINDOW, accept=_from_sequence(first))
        assert len(window) == WINDOW
        estimate = np.mean([sw.to_tool0_base(s.wrench, R_b0) for s in window], axis=0)
        error = estimate - push
        rows.append((np.abs(error[:3]).max(), np.abs(error[3:]).max()))
        assert np.abs(error[:3]).max() < 0.3, f"force error {error[:3]} at push {push}"
        assert np.abs(error[3:]).max() < 0.03, f"moment error {error[3:]} at push {push}"

    counters = loop.client.counters
    assert {r: counters[r] for r in REJECTION_REASONS if counters[r]} == {}
    angles = [
        np.degrees(np.arccos((np.trace(orientations[0].T @ R) - 1) / 2)) for R in orientations
    ]
    print(
        f"\nstatic push, {len(PUSHES)} orientations (0..{max(angles):.0f} deg from the tare pose), "
        f"tare {TARE_SAMPLES} samples, window {WINDOW} samples, "
        f"noise {NOISE_FORCE} N / {NOISE_TORQUE} N·m:"
    )
    for angle, push, (ef, em) in zip(angles, PUSHES, rows, strict=True):
        print(f"  {angle:5.1f} deg  push {push}  max |error| {ef:.4f} N  {em:.5f} N·m")
