"""Named, writable views of one arm's telemetry vector, and how one step is written to it.

The cycle fills the vector of :data:`egm_dmp.control.telemetry.LAYOUT` in place
every cycle; the views are made once, so that no dictionary look-up or slice object
is built per cycle.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control.telemetry import LAYOUT, XI_COMPONENTS
from egm_dmp.dmp import coupling

__all__ = ["TelemetryViews"]

FloatArray = NDArray[np.float64]

#: (offset, size) of the ξ components in LAYOUT's ξ span, as record_step writes them.
_XI_OFFSETS = (
    (0, 3),
    (3, 3),
    (6, 3),
    (9, 3),
    (12, 6),
    (18, 1),
    (19, 3),
    (22, 3),
    (25, 3),
    (28, 3),
)


class TelemetryViews:
    """One view per field of :data:`~egm_dmp.control.telemetry.LAYOUT` (attribute = field
    name), plus ``e_p``/``e_o`` (the halves of ``e``), ``xi_block`` (the ξ span),
    ``ref_accel`` (``ydd_r`` and ``wd_r``) and ``poses`` (``y_a`` to ``q_c``).

    Args:
        buf: The telemetry vector, ``LAYOUT.new_buffer()``.

    Raises:
        ValueError: if ``buf`` has the wrong size.
    """

    def __init__(self, buf: FloatArray) -> None:
        if buf.shape != (LAYOUT.size,):
            raise ValueError(f"telemetry vector of shape {buf.shape}, expected ({LAYOUT.size},)")
        for name in LAYOUT.names:
            setattr(self, name, buf[LAYOUT.slice(name)])
        e = buf[LAYOUT.slice("e")]
        self.e_p: FloatArray = e[:3]
        self.e_o: FloatArray = e[3:]
        # ξ's slices are contiguous in LAYOUT (never reordered): written with one assignment.
        slices = [LAYOUT.slice(n) for n in XI_COMPONENTS]
        first = slices[0].start
        offsets = tuple((sl.start - first, sl.stop - sl.start) for sl in slices)
        if offsets != _XI_OFFSETS:
            raise RuntimeError(f"LAYOUT's xi span moved to {offsets}: update _XI_OFFSETS")
        self.xi_block: FloatArray = buf[first : slices[-1].stop]
        # Blocks of adjacent fields, written at once.
        self.ref_accel: FloatArray = buf[_span("ydd_r", "wd_r")]
        self.poses: FloatArray = buf[_span("y_a", "q_a", "y_c", "q_c")]

    def __getattr__(self, name: str) -> FloatArray:
        # Only reached for a name that is not a field.
        raise AttributeError(f"telemetry layout has no field {name!r}")

    def record_measured_pose(self, y: FloatArray, q: FloatArray) -> None:
        """The measured TCP pose into ``y_a``, ``q_a``; ``q`` sign-continuous with the
        previous ``q_a``."""
        self.y_a[:] = y
        q_a = self.q_a
        if float(q @ q_a) >= 0.0:
            q_a[:] = q
        else:
            np.negative(q, out=q_a)

    def record_step(
        self,
        state: coupling.LoopState,
        measured: coupling.Measured,
        out: coupling.StepOutput,
        goal_position: FloatArray,
        y_m: FloatArray,
        q_m: FloatArray,
    ) -> list[float]:
        """Write ξ and the coupled quantities of one step, all at the incoming ``state``.

        Args:
            state: DMP state at the start of the step.
            measured: The pose and twist the PD closed on.
            out: The step's output.
            goal_position: The DMP goal [m].
            y_m: Measured TCP position [m] (FK of the measured joints).
            q_m: Measured TCP orientation (w, x, y, z), logged sign-aligned with ``q_c``.

        Returns:
            The Euclidean norm of every ξ component as written, in
            :data:`~egm_dmp.control.telemetry.XI_COMPONENTS` order [SI] (``|x|`` for
            the phase).
        """
        # On Python floats, written with one assignment per contiguous block: cheaper
        # than a numpy operation per field on vectors of three.
        y0, y1, y2 = measured.y_a.tolist()
        c0, c1, c2 = yc = state.y_c.tolist()
        v0, v1, v2 = measured.v_a.tolist()
        u0, u1, u2 = out.yd_c.tolist()
        w0, w1, w2 = measured.w_a.tolist()
        o0, o1, o2 = out.w_c.tolist()
        g0, g1, g2 = goal_position.tolist()
        d_ac = out.d_ac.tolist()
        e = state.e_p.tolist() + state.e_o.tolist()
        x = state.x
        z = state.z.tolist()
        d_cg = out.d_cg.tolist()
        omega_z = state.omega_z.tolist()
        pos = [y0 - c0, y1 - c1, y2 - c2]
        vel = [v0 - u0, v1 - u1, v2 - u2]
        ang = [w0 - o0, w1 - o1, w2 - o2]
        ycg = [c0 - g0, c1 - g1, c2 - g2]
        self.xi_block[:] = pos + vel + d_ac + ang + e + [x] + ycg + z + d_cg + omega_z
        self.tau_a[0] = out.tau_a
        self.ref_accel[:] = out.ydd_r.tolist() + out.wd_r.tolist()
        qc = state.q_c.tolist()
        qm = q_m.tolist()
        if not qm[0] * qc[0] + qm[1] * qc[1] + qm[2] * qc[2] + qm[3] * qc[3] >= 0.0:
            qm = [-qm[0], -qm[1], -qm[2], -qm[3]]
        self.poses[:] = y_m.tolist() + qm + yc + qc
        sqrt = math.sqrt
        return [
            _norm3(pos),
            _norm3(vel),
            _norm3(d_ac),
            _norm3(ang),
            sqrt(sum([a * a for a in e])),
            abs(x),
            _norm3(ycg),
            _norm3(z),
            _norm3(d_cg),
            _norm3(omega_z),
        ]


def _norm3(v: list[float]) -> float:
    a, b, c = v
    return math.sqrt(a * a + b * b + c * c)


def _span(*names: str) -> slice:
    """The slice covering adjacent LAYOUT fields ``names``, in this order."""
    slices = [LAYOUT.slice(n) for n in names]
    for before, after in itertools.pairwise(slices):
        if before.stop != after.start:
            raise RuntimeError(f"LAYOUT fields {names} are no longer adjacent")
    return slice(slices[0].start, slices[-1].stop)
