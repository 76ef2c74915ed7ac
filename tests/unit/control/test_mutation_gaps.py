"""Edges of the joint-speed filter and of the restart tolerance that the other tests leave
open, each pinned so that a changed comparison fails:

* the low-pass filters at every positive cut-off, also at and below 1 Hz (only 0 means
  the raw finite difference);
* ``daemon.restart_tolerance`` is checked once, at the first running cycle of a resumed
  session: a tracking error beyond it later in that session does not restart the DMP.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.feedback import Feedback, FeedbackEstimator
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.offline import setups
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

DT = 0.004
MODEL = ArmModel("right")
HOME = np.array(HOME_CONFIGURATION["right"], dtype=np.float64)
PARAMS = setups.get_setup(2).params


@pytest.mark.parametrize("cutoff", [1.0, 0.5])
def test_velocity_lowpass_filters_at_low_cutoffs(cutoff: float) -> None:
    """A 0.01 rad step of joint 0: the raw difference is 2.5 rad/s for one tick; the
    filter answers α·2.5 with α = 1 − exp(−2π f_c · 4 ms), then decays by (1 − α)."""
    est = FeedbackEstimator(velocity_cutoff=cutoff)
    est.reset(Feedback(np.zeros(7), 0.0))
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * DT)
    step = np.zeros(7)
    step[0] = 0.01
    speeds = [float(est.measure(Feedback(step, k * DT))[1][0]) for k in (1, 2)]
    assert speeds[0] == pytest.approx(alpha * 2.5, rel=1e-12)
    assert speeds[0] < 0.1  # far below the raw 2.5 rad/s
    assert speeds[1] == pytest.approx(alpha * 2.5 * (1.0 - alpha), rel=1e-12)


def _field(control: ControlCycle, name: str) -> np.ndarray:
    return np.array(control.telemetry[LAYOUT.slice(name)])


def test_restart_tolerance_is_checked_only_when_a_session_resumes() -> None:
    """A session resumes 1 cm from the coupled pose (within a 2 cm tolerance): the DMP
    is kept. Then a load disturbance drives the coupled error beyond 2 cm: the DMP is
    still not restarted, its phase runs on."""
    config = load_config(data={"daemon": {"restart_tolerance": 0.02}})
    control = ControlCycle(MODEL, config, PARAMS)
    q = HOME.copy()
    control.start_session(Feedback(q, 0.0, 0))
    for k in range(1, 201):  # 50 holding (the ramp-in), 150 running
        mode = Mode.HOLDING if k <= 50 else Mode.RUNNING
        q = control.cycle(Feedback(q, k * DT, k), mode).q_ref
    assert control.dmp_restarts == 1
    q = q + np.linalg.pinv(MODEL.jacobian(q)) @ np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    control.start_session(Feedback(q, 100.0, 0))
    push = np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0])  # [m/s²; rad/s²], after the ramp-in
    worst = 0.0
    phases = []
    for k in range(1, 121):
        disturbance = push if 60 <= k < 90 else None
        result = control.cycle(
            Feedback(q, 100.0 + k * DT, k), Mode.RUNNING, disturbance=disturbance
        )
        q = result.q_ref
        assert control.dmp_restarts == 1, k
        error = float(np.linalg.norm(_field(control, "y_a") - _field(control, "y_c")))
        worst = max(worst, error)
        phases.append(float(control.telemetry[LAYOUT.index("x")]))
    assert worst > 0.02  # the error did exceed the tolerance
    assert all(b < a for a, b in itertools.pairwise(phases))  # no reset to x = 1
