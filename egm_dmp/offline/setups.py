"""The paper's three experimental setups, as data for the offline simulation.

The paper ran them on a YuMi with pushes by a human operator; here each push
is a scripted load-disturbance acceleration (:class:`~egm_dmp.offline.simulator.LoadDisturbance`)
added to the ideal robot, which is what the paper did with its force estimate.
Numbers are YuMi-scale: the right arm's tool in front of the body around
(0.35, −0.2, 0.25) m, gripper pointing down (tool z along world −z), 4 s
demonstrations built with :func:`egm_dmp.offline.demos.synthetic_demo`.

* **Setup 1** (subsystem a-c of Eq. ``cartesian_entire_control``): the DMP has
  converged (x = 0, y_c = g, q_c = q_g) and the robot is released at rest from
  a random offset, up to 5 cm and 0.3 rad; 100 seeded trials.
* **Setup 2** (whole system): a reaching movement from a home pose to the work
  object (0.5π about the vertical, clockwise seen from above), pushed twice on
  the way: 0.2 s at 2 m/s² with 3 rad/s², then 0.2 s at 2 m/s² with 2 rad/s².
* **Setup 3** (whole system, rotation > π): a hand-over movement rotating the
  tool by 1.5π about the vertical (clockwise seen from above), pushed first
  *sideways* (the angular push is perpendicular to the rotation axis) at
  t = 0.8 s while the remaining rotation ‖d_cg‖ is still above π, then again
  at t = 3 s.

Both rotate clockwise (−z) so that they fit the right arm: its axis 6 (±229°)
cannot turn the tool +1.5π from the default wrist configuration, and a +0.5π
turn from there passes close to the wrist singularity, where the damped IK
stops realising the Cartesian acceleration exactly. From
:data:`egm_dmp.robot.kinematics.HOME_CONFIGURATION` the −0.5π and −1.5π turns keep
σ_min(S J) ≥ 0.088 m (no damping) and ≥ 0.16 rad from every joint limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline.demos import synthetic_demo
from egm_dmp.offline.simulator import LoadDisturbance, RobotState, TimeSeries, robot_at, simulate

FloatArray = NDArray[np.float64]

__all__ = [
    "DEMO_DURATION",
    "GRIPPER_DOWN",
    "SETUP1_MAX_ANGLE",
    "SETUP1_MAX_OFFSET",
    "SETUP2_ROTATION",
    "SETUP3_ROTATION",
    "SETUP_NUMBERS",
    "WORKSPACE_ORIGIN",
    "Setup",
    "default_duration",
    "get_setup",
    "scaled_pushes",
    "setup1_trials",
    "setup2",
    "setup3",
]

SETUP_NUMBERS = (1, 2, 3)

#: Start of the demonstrated path [m]; the recipe adds up to +0.3 m in x.
WORKSPACE_ORIGIN: FloatArray = np.array([0.20, -0.25, 0.22])

#: Tool pointing down: π about world x (w, x, y, z).
GRIPPER_DOWN: FloatArray = np.array([0.0, 1.0, 0.0, 0.0])

#: Demonstration duration T [s].
DEMO_DURATION = 4.0

#: Setup 1: largest position offset [m] and orientation offset [rad].
SETUP1_MAX_OFFSET = 0.05
SETUP1_MAX_ANGLE = 0.3

#: Total rotation about world z of Setups 2 and 3 [rad] (module docstring: why negative).
SETUP2_ROTATION = -0.5 * math.pi
SETUP3_ROTATION = -1.5 * math.pi


@dataclass(frozen=True)
class Setup:
    """One simulated trial of a paper setup.

    Attributes:
        number: 1, 2 or 3.
        title: Short description for figures and summaries.
        params: The DMP.
        demo: The demonstration it was learned from: ``(t, positions, quaternions)``.
        robot: Initial robot state (at rest).
        state: Initial loop state.
        disturbances: Scripted pushes (simulation time).
        duration: Simulated time [s].
    """

    number: int
    title: str
    params: dmp.DmpParameters
    demo: tuple[FloatArray, FloatArray, FloatArray]
    robot: RobotState
    state: coupling.LoopState
    disturbances: tuple[LoadDisturbance, ...]
    duration: float

    def run(
        self,
        *,
        perturb: bool = True,
        gains: coupling.CouplingGains | None = None,
        dt: float = 0.004,
        substeps: int = 4,
    ) -> TimeSeries:
        """Simulate the trial (:func:`egm_dmp.offline.simulator.simulate`).

        Args:
            perturb: If false, drop the pushes (Setup 1: also start the robot
                at the converged pose).
            gains: Coupling gains; default :class:`~egm_dmp.dmp.coupling.CouplingGains`.
            dt: Control period [s].
            substeps: DMP sub-steps per period.
        """
        robot = self.robot
        if not perturb and self.number == 1:
            robot = robot_at(self.params.goal_position, self.params.goal_orientation)
        return simulate(
            self.params,
            self.duration,
            robot=robot,
            state=self.state,
            gains=gains,
            disturbances=self.disturbances if perturb else (),
            dt=dt,
            substeps=substeps,
        )


def default_duration(params: dmp.DmpParameters, *, perturbed: bool) -> float:
    """A simulated duration long enough for ξ to settle below 1e-3 [s].

    The unperturbed phase falls as ``exp(−α_x t/τ)``; we run until it is below
    1e-5, and at least twice the demonstration. A perturbed run is stretched
    by τ_a > τ while the robot deviates, so it gets two more demonstration
    lengths.
    """
    phase_time = params.tau * math.log(1e5) / params.alpha_x
    nominal = max(2.0 * params.demo_duration, phase_time)
    return nominal + (2.0 * params.demo_duration if perturbed else 0.0)


def scaled_pushes(params: dmp.DmpParameters) -> tuple[LoadDisturbance, ...]:
    """Setup-2-like pushes for an arbitrary DMP, at 25 % and 60 % of its duration."""
    t_demo = params.demo_duration
    return (
        LoadDisturbance(0.25 * t_demo, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0])),
        LoadDisturbance(0.60 * t_demo, 0.2, np.array([0.0, 0.0, -2.0]), np.array([2.0, 0.0, 0.0])),
    )


def _learned(total_rotation: float) -> tuple[dmp.DmpParameters, tuple[FloatArray, ...]]:
    demo = synthetic_demo(
        total_rotation,
        duration=DEMO_DURATION,
        origin=WORKSPACE_ORIGIN,
        base_orientation=GRIPPER_DOWN,
    )
    return dmp.learn(*demo), demo


def setup2() -> Setup:
    """Setup 2: reaching (0.5π about the vertical), two pushes during the motion."""
    params, demo = _learned(SETUP2_ROTATION)
    pushes = (
        LoadDisturbance(1.0, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0])),
        LoadDisturbance(3.0, 0.2, np.array([-1.0, 0.0, -1.7]), np.array([2.0, 0.0, 0.0])),
    )
    return Setup(
        number=2,
        title="Setup 2: reaching, two pushes",
        params=params,
        demo=(demo[0], demo[1], demo[2]),
        robot=robot_at(params.start_position, params.start_orientation),
        state=coupling.initial_state(params),
        disturbances=pushes,
        duration=default_duration(params, perturbed=True),
    )


def setup3() -> Setup:
    """Setup 3: hand-over rotating 1.5π; a sideways push while ‖d_cg‖ > π."""
    params, demo = _learned(SETUP3_ROTATION)
    pushes = (
        # Angular part about world x: perpendicular to the rotation axis (z).
        LoadDisturbance(0.8, 0.2, np.array([0.0, 2.0, 0.0]), np.array([4.0, 0.0, 0.0])),
        LoadDisturbance(3.0, 0.2, np.array([0.0, -2.0, 0.0]), np.array([0.0, 3.0, 0.0])),
    )
    return Setup(
        number=3,
        title="Setup 3: hand-over, rotation 1.5π, sideways push",
        params=params,
        demo=(demo[0], demo[1], demo[2]),
        robot=robot_at(params.start_position, params.start_orientation),
        state=coupling.initial_state(params),
        disturbances=pushes,
        duration=default_duration(params, perturbed=True),
    )


def _offset(rng: np.random.Generator, radius: float) -> FloatArray:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return np.asarray(direction * rng.uniform(0.2 * radius, radius), dtype=np.float64)


def setup1_trials(n: int = 100, seed: int = 0, duration: float = 3.0) -> list[Setup]:
    """Setup 1: release from random offsets around a converged DMP.

    The DMP is Setup 2's. Trial k draws, from ``default_rng([seed, k])``, a
    position offset of random direction and length in [1, 5] cm, and an
    orientation offset about a random axis by [0.06, 0.3] rad.

    Args:
        n: Number of trials.
        seed: Seed of the offsets.
        duration: Simulated time per trial [s]; the PD has a double pole at
            −k_v/2 = −5 /s, so 3 s takes every component below 1e-3 of its peak.
    """
    base = setup2()
    params = base.params
    converged = coupling.converged_state(params)
    trials = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        dp = _offset(rng, SETUP1_MAX_OFFSET)
        rot = _offset(rng, SETUP1_MAX_ANGLE)
        q_a = quat.multiply(quat.exp_difference(rot), params.goal_orientation)
        trials.append(
            replace(
                base,
                number=1,
                title=f"Setup 1: release from an offset (trial {k})",
                robot=robot_at(params.goal_position + dp, q_a),
                state=converged,
                disturbances=(),
                duration=duration,
            )
        )
    return trials


def get_setup(number: int, *, trial: int = 0, seed: int = 0) -> Setup:
    """Setup ``number`` (1, 2 or 3); for Setup 1 the given trial.

    Raises:
        ValueError: for an unknown setup number or a negative trial.
    """
    if number == 1:
        if trial < 0:
            raise ValueError(f"trial must be >= 0, got {trial}")
        return setup1_trials(trial + 1, seed)[trial]
    if number == 2:
        return setup2()
    if number == 3:
        return setup3()
    raise ValueError(f"unknown setup {number}, expected one of {SETUP_NUMBERS}")
