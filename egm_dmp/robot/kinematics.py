"""Kinematics and dynamics of one YuMi arm, on top of Pinocchio.

This module is the only place that touches Pinocchio's conventions: its joint
order (left arm first), its (x, y, z, w) quaternions and its exceptions. Outside
it, an arm is seven joints in **chain order** ``[1, 2, 7, 3, 4, 5, 6]`` (ABB axis
numbers, see ``robot_description/README.md``), positions in [rad], speeds in
[rad/s], poses of ``tool0`` in the robot base frame ``yumi_body`` with w-first
quaternions, and twists / Jacobians in world-aligned axes at the tool0 origin
(Pinocchio's ``LOCAL_WORLD_ALIGNED``), linear part first.

An :class:`ArmModel` owns a preallocated ``pin.Data``; it is not thread safe.
The methods allocate only their (small) result arrays, so a control cycle that
needs the pose, ``J`` and ``J̇q̇`` costs a few microseconds (see
:meth:`ArmModel.task_terms`).
"""

from __future__ import annotations

import types
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

import robot_description
from egm_dmp.errors import ConfigError, ModelError

__all__ = [
    "ARMS",
    "CHAIN_AXES",
    "HOME_CONFIGURATION",
    "ArmModel",
    "Side",
    "joint_names",
    "pose_of",
]

FloatArray = NDArray[np.float64]
Side = Literal["right", "left"]

#: The two arms and their URDF name suffixes.
ARMS: Mapping[str, str] = types.MappingProxyType({"right": "r", "left": "l"})

#: ABB axis number of each chain joint: ABB axis 7 is the third joint of the chain.
CHAIN_AXES: tuple[int, ...] = (1, 2, 7, 3, 4, 5, 6)

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_PIN_ERRORS = (ValueError, RuntimeError, TypeError, IndexError)


def _home(degrees: list[float]) -> FloatArray:
    q = np.deg2rad(np.array(degrees, dtype=np.float64))
    q.setflags(write=False)
    return q


#: A non-singular working posture per arm, chain order [rad], at least 49° inside every
#: limit: tool0 about 0.40 m in front of the body, 0.20 m to the side, 0.20 m above the
#: base plane, pointing down, elbow bent outwards. The left arm mirrors the right one
#: (q1, q7, q4, q6 negated). σ_min of the Jacobian (rotational rows scaled by 0.2 m)
#: is about 0.10.
HOME_CONFIGURATION: Mapping[str, FloatArray] = types.MappingProxyType(
    {
        "right": _home([62.0, -65.0, -77.0, 31.0, -121.0, 61.0, 53.0]),
        "left": _home([-62.0, -65.0, 77.0, 31.0, 121.0, 61.0, -53.0]),
    }
)


def joint_names(side: Side) -> tuple[str, ...]:
    """URDF joint names of one arm, in chain order.

    Args:
        side: ``"right"`` or ``"left"``.
    """
    return tuple(f"yumi_joint_{axis}_{_suffix(side)}" for axis in CHAIN_AXES)


def _suffix(side: str) -> str:
    try:
        return ARMS[side]
    except KeyError:
        raise ConfigError("arm", side, "must be 'right' or 'left'") from None


def pose_of(xyzquat: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position (3,) and w-first quaternion (4,), ``w >= 0``, of a ``SE3ToXYZQUAT`` vector
    (``x, y, z, qx, qy, qz, qw``), as :meth:`ArmModel.fk` returns them."""
    x, y, z, qx, qy, qz, qw = xyzquat.tolist()
    if qw < 0.0:
        return np.array((x, y, z)), np.array((-qw, -qx, -qy, -qz))
    return np.array((x, y, z)), np.array((qw, qx, qy, qz))


class ArmModel:
    """Rigid-body model of one YuMi arm (seven joints), fixed base ``yumi_body``.

    Args:
        side: ``"right"`` or ``"left"``.
        urdf_xml: URDF text with both arms; default: the bundled
            ``robot_description`` URDF.

    Raises:
        ConfigError: Unknown ``side``.
        ModelError: The URDF does not parse, or lacks a joint or frame.

    Attributes:
        side: The arm.
        joint_names: URDF joint names, chain order.
        tool_frame: Name of the tool0 frame (``yumi_tool0_r`` / ``yumi_tool0_l``).
        lower, upper: Position limits (7,) [rad].
        velocity_limit: Speed limits (7,) [rad/s].
        effort_limit: Torque limits (7,) [N·m] (estimates, see the URDF README).
        mid_range: ``(lower + upper) / 2`` (7,) [rad].
        range_span_sq: ``(upper − lower)²`` (7,) [rad²] (Liégeois' joint-range criterion).
    """

    def __init__(self, side: Side, urdf_xml: str | None = None) -> None:
        suffix = _suffix(side)
        self.side: Side = side
        self.joint_names: tuple[str, ...] = joint_names(side)
        self.tool_frame = f"yumi_tool0_{suffix}"
        xml = robot_description.urdf_text() if urdf_xml is None else urdf_xml
        try:
            full = pin.buildModelFromXML(xml)
        except _PIN_ERRORS as exc:
            raise ModelError(f"cannot build the Pinocchio model: {exc}") from exc
        for name in self.joint_names:
            if not full.existJointName(name):
                raise ModelError(f"joint {name!r} missing from the URDF")
        keep = set(self.joint_names)
        locked = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        try:
            model = pin.buildReducedModel(full, locked, pin.neutral(full))
        except _PIN_ERRORS as exc:
            raise ModelError(f"cannot reduce the model to the {side} arm: {exc}") from exc
        if model.nq != 7 or model.nv != 7:
            raise ModelError(f"the {side} arm has nq={model.nq}, nv={model.nv}; expected 7")
        if not model.existFrame(self.tool_frame):
            raise ModelError(f"frame {self.tool_frame!r} missing from the URDF")
        # Chain index -> Pinocchio index. Pinocchio keeps the chain order inside one arm
        # today; we map by name anyway and only pay for a permutation if it differs.
        idx = np.array([model.joints[model.getJointId(n)].idx_q for n in self.joint_names])
        if sorted(idx.tolist()) != list(range(7)):
            raise ModelError(f"unexpected joint layout of the {side} arm: {idx.tolist()}")
        self._perm: NDArray[np.intp] | None = None if (idx == np.arange(7)).all() else idx
        self._model = model
        self._data = model.createData()
        self._frame_id = model.getFrameId(self.tool_frame)
        self._parent_joint = model.frames[self._frame_id].parentJoint
        self._zero = np.zeros(7)
        self._edge_ids: dict[tuple[tuple[str, str], ...], list[tuple[str, str, int, int]]] = {}
        self.lower: FloatArray = self._from_pin(model.lowerPositionLimit)
        self.upper: FloatArray = self._from_pin(model.upperPositionLimit)
        self.velocity_limit: FloatArray = self._from_pin(model.velocityLimit)
        self.effort_limit: FloatArray = self._from_pin(model.effortLimit)
        # Constants of the IK's joint-range criterion, computed once instead of per cycle.
        self.mid_range: FloatArray = 0.5 * (self.lower + self.upper)
        span = self.upper - self.lower
        self.range_span_sq: FloatArray = span * span
        for arr in (
            self.lower,
            self.upper,
            self.velocity_limit,
            self.effort_limit,
            self.mid_range,
            self.range_span_sq,
        ):
            arr.setflags(write=False)

    # -- conversions -------------------------------------------------------------------------

    def _to_pin(self, x: FloatArray) -> FloatArray:
        if self._perm is None:
            return x
        out = np.empty(7)
        out[self._perm] = x
        return out

    def _from_pin(self, x: FloatArray) -> FloatArray:
        arr = np.array(x, dtype=np.float64)
        return arr if self._perm is None else arr[self._perm]

    @property
    def gravity_vector(self) -> FloatArray:
        """Gravity acceleration in ``yumi_body`` (3,) [m/s²]."""
        return np.array(self._model.gravity.linear)

    # -- kinematics --------------------------------------------------------------------------

    def fk(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pose of tool0 in ``yumi_body``.

        Args:
            q: Joint positions (7,) [rad], chain order.

        Returns:
            ``(position (3,) [m], quaternion (4,) (w, x, y, z), w >= 0)``.
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q))
            return self._tool_pose()
        except _PIN_ERRORS as exc:
            raise ModelError(f"fk failed: {exc}") from exc

    def _tool_pose(self) -> tuple[FloatArray, FloatArray]:
        """Pose of tool0 from the joint placements already in ``Data`` (after a FK pass)."""
        placement = pin.updateFramePlacement(self._model, self._data, self._frame_id)
        # SE3ToXYZQUAT is Eigen's matrix-to-quaternion in one call; the single place where
        # Pinocchio's (x, y, z, w) order is turned into ours.
        x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(placement).tolist()
        if qw < 0.0:
            return np.array((x, y, z)), np.array((-qw, -qx, -qy, -qz))
        return np.array((x, y, z)), np.array((qw, qx, qy, qz))

    def link_transforms(
        self, q: FloatArray, edges: Sequence[tuple[str, str]]
    ) -> list[tuple[str, str, tuple[float, ...]]]:
        """The pose of each child link in its parent link, for drawing the robot.

        Args:
            q: Joint positions (7,) [rad], chain order.
            edges: ``(parent link, child link)`` pairs, e.g. the URDF's joints; pairs
                with a link this model does not have are left out. The other arm's
                links are at its neutral configuration.

        Returns:
            ``(parent, child, (x, y, z, qw, qx, qy, qz))`` per pair, [m] and a unit
            quaternion, w first.
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q))
            pin.updateFramePlacements(m, d)
        except _PIN_ERRORS as exc:
            raise ModelError(f"fk failed: {exc}") from exc
        key = tuple(edges)
        ids = self._edge_ids.get(key)
        if ids is None:
            ids = [
                (parent, child, m.getBodyId(parent), m.getBodyId(child))
                for parent, child in edges
                if m.existBodyName(parent) and m.existBodyName(child)
            ]
            self._edge_ids[key] = ids
        out: list[tuple[str, str, tuple[float, ...]]] = []
        placements = d.oMf
        for parent, child, parent_id, child_id in ids:
            relative = placements[parent_id].actInv(placements[child_id])
            x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(relative).tolist()
            out.append((parent, child, (x, y, z, qw, qx, qy, qz)))
        return out

    def rotation(self, q: FloatArray) -> FloatArray:
        """Orientation of tool0 in ``yumi_body`` as a rotation matrix (3, 3)."""
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q))
            return np.array(pin.updateFramePlacement(m, d, self._frame_id).rotation)
        except _PIN_ERRORS as exc:
            raise ModelError(f"fk failed: {exc}") from exc

    def jacobian(self, q: FloatArray) -> FloatArray:
        """Geometric Jacobian of tool0, world-aligned axes at the tool0 origin.

        Args:
            q: Joint positions (7,) [rad].

        Returns:
            ``J`` (6, 7): rows ``[v (m/s); ω (rad/s)]`` per unit joint speed.
        """
        try:
            jac: FloatArray = pin.computeFrameJacobian(
                self._model, self._data, self._to_pin(q), self._frame_id, _LWA
            )
        except _PIN_ERRORS as exc:
            raise ModelError(f"jacobian failed: {exc}") from exc
        return jac if self._perm is None else jac[:, self._perm]

    def jdot_qdot(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """Acceleration drift ``J̇ q̇`` of tool0 (classical, world-aligned) (6,).

        ``ẍ = J q̈ + J̇ q̇`` with ``ẍ = [p̈ (m/s²); ω̇ (rad/s²)]`` of the tool0 origin.

        Args:
            q: Joint positions (7,) [rad].
            v: Joint speeds (7,) [rad/s].
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q), self._to_pin(v), self._zero)
            acc = pin.getFrameClassicalAcceleration(m, d, self._frame_id, _LWA)
        except _PIN_ERRORS as exc:
            raise ModelError(f"jdot_qdot failed: {exc}") from exc
        return np.array(acc.vector)

    def twist(self, q: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Twist of tool0: linear velocity of its origin and angular velocity, world axes.

        Returns:
            ``(v (3,) [m/s], ω (3,) [rad/s])``; equal to ``J(q) v``.
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q), self._to_pin(v))
            vel = pin.getFrameVelocity(m, d, self._frame_id, _LWA)
        except _PIN_ERRORS as exc:
            raise ModelError(f"twist failed: {exc}") from exc
        return np.array(vel.linear), np.array(vel.angular)

    def task_terms(self, q: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``J(q)`` and ``J̇q̇(q, v)`` from one forward-kinematics pass (the IK hot path).

        Returns:
            ``(J (6, 7), J̇q̇ (6,))``, as :meth:`jacobian` and :meth:`jdot_qdot`.
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q), self._to_pin(v), self._zero)
            pin.computeJointJacobians(m, d)
            jac: FloatArray = pin.getFrameJacobian(m, d, self._frame_id, _LWA)
            acc = pin.getFrameClassicalAcceleration(m, d, self._frame_id, _LWA)
        except _PIN_ERRORS as exc:
            raise ModelError(f"task_terms failed: {exc}") from exc
        if self._perm is not None:
            jac = jac[:, self._perm]
        return jac, np.array(acc.vector)

    def pose_and_task_terms(
        self, q: FloatArray, v: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Pose, ``J(q)`` and ``J̇q̇(q, v)`` from one forward-kinematics pass.

        The control cycle needs all three at its joint reference (the PD's actual state
        and the IK's task terms); one pass instead of three saves the repeated
        kinematics and call overhead.

        Returns:
            ``(position (3,) [m], quaternion (4,) (w, x, y, z), J (6, 7), J̇q̇ (6,))``, as
            :meth:`fk` and :meth:`task_terms`. ``J`` is a new array the caller owns.
        """
        m, d = self._model, self._data
        try:
            pin.forwardKinematics(m, d, self._to_pin(q), self._to_pin(v), self._zero)
            pin.computeJointJacobians(m, d)
            jac: FloatArray = pin.getFrameJacobian(m, d, self._frame_id, _LWA)
            acc = pin.getFrameClassicalAcceleration(m, d, self._frame_id, _LWA)
            position, quaternion = self._tool_pose()
        except _PIN_ERRORS as exc:
            raise ModelError(f"pose_and_task_terms failed: {exc}") from exc
        if self._perm is not None:
            jac = jac[:, self._perm]
        return position, quaternion, jac, np.array(acc.vector)

    def pose_and_jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pose and ``J(q)`` from one forward-kinematics pass (the measured state per cycle).

        Returns:
            ``(position (3,) [m], quaternion (4,) (w, x, y, z), J (6, 7))``, as :meth:`fk`
            and :meth:`jacobian`.
        """
        m, d = self._model, self._data
        try:
            jac: FloatArray = pin.computeFrameJacobian(m, d, self._to_pin(q), self._frame_id, _LWA)
            position, quaternion = self._tool_pose()
        except _PIN_ERRORS as exc:
            raise ModelError(f"pose_and_jacobian failed: {exc}") from exc
        if self._perm is not None:
            jac = jac[:, self._perm]
        return position, quaternion, jac

    def cycle_terms(
        self, q: FloatArray, v: FloatArray, q_r: FloatArray, v_r: FloatArray, dynamics: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None, FloatArray | None,
               FloatArray | None, FloatArray, FloatArray, FloatArray]:  # fmt: skip
        """The model terms of one control cycle in one call, by the same Pinocchio calls as
        :meth:`pose_and_jacobian`, :meth:`mass_matrix`, :meth:`coriolis_matrix`,
        :meth:`gravity` (with ``dynamics``, else :meth:`fk`) at the measured state
        ``(q, v)`` and :meth:`pose_and_task_terms` at the joint reference ``(q_r, v_r)``.

        The poses are Pinocchio's ``SE3ToXYZQUAT`` vectors (7,): ``x, y, z, qx, qy, qz,
        qw`` (:func:`pose_of` turns one into this class's position and w-first
        quaternion, ``w >= 0``).

        Returns:
            ``(pose at q, J(q), M(q), C(q, v), g(q), pose at q_r, J(q_r), J̇q̇(q_r, v_r))``;
            the measured ``J``, ``M``, ``C``, ``g`` are None without ``dynamics``.
        """
        m, d, fid = self._model, self._data, self._frame_id
        try:
            qp = self._to_pin(q)
            jac: FloatArray | None = None
            mass = coriolis = gravity = None
            if dynamics:
                jac = pin.computeFrameJacobian(m, d, qp, fid, _LWA)
                pose_m: FloatArray = pin.SE3ToXYZQUAT(pin.updateFramePlacement(m, d, fid))
                vp = self._to_pin(v)
                mass = pin.crba(m, d, qp)
                coriolis = pin.computeCoriolisMatrix(m, d, qp, vp)
                gravity = pin.computeGeneralizedGravity(m, d, qp)
            else:
                pin.forwardKinematics(m, d, qp)
                pose_m = pin.SE3ToXYZQUAT(pin.updateFramePlacement(m, d, fid))
            pin.forwardKinematics(m, d, self._to_pin(q_r), self._to_pin(v_r), self._zero)
            pin.computeJointJacobians(m, d)
            jac_r: FloatArray = pin.getFrameJacobian(m, d, fid, _LWA)
            drift = np.array(pin.getFrameClassicalAcceleration(m, d, fid, _LWA).vector)
            pose_r: FloatArray = pin.SE3ToXYZQUAT(pin.updateFramePlacement(m, d, fid))
        except _PIN_ERRORS as exc:
            raise ModelError(f"cycle_terms failed: {exc}") from exc
        perm = self._perm
        if perm is not None:
            jac_r = jac_r[:, perm]
            if dynamics:
                assert jac is not None and mass is not None and coriolis is not None
                jac = jac[:, perm]
                mass = mass[np.ix_(perm, perm)]
                coriolis = coriolis[np.ix_(perm, perm)]
                gravity = np.asarray(gravity)[perm]
        return pose_m, jac, mass, coriolis, gravity, pose_r, jac_r, drift

    # -- dynamics ----------------------------------------------------------------------------

    def gravity(self, q: FloatArray) -> FloatArray:
        """Generalised gravity torque ``g(q)`` (7,) [N·m]."""
        try:
            g = pin.computeGeneralizedGravity(self._model, self._data, self._to_pin(q))
        except _PIN_ERRORS as exc:
            raise ModelError(f"gravity failed: {exc}") from exc
        return self._from_pin(g)

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """Joint-space inertia ``M(q)`` (7, 7) [kg·m²], symmetric."""
        try:
            mass: FloatArray = pin.crba(self._model, self._data, self._to_pin(q))
        except _PIN_ERRORS as exc:
            raise ModelError(f"mass_matrix failed: {exc}") from exc
        return mass if self._perm is None else mass[np.ix_(self._perm, self._perm)]

    def coriolis_matrix(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """Coriolis matrix ``C(q, q̇)`` (7, 7), with ``C q̇`` the velocity torques and
        ``Ṁ = C + Cᵀ``."""
        try:
            c: FloatArray = pin.computeCoriolisMatrix(
                self._model, self._data, self._to_pin(q), self._to_pin(v)
            )
        except _PIN_ERRORS as exc:
            raise ModelError(f"coriolis_matrix failed: {exc}") from exc
        return c if self._perm is None else c[np.ix_(self._perm, self._perm)]

    def momentum_terms(self, q: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Momentum ``p = M(q) q̇`` and ``β = g(q) − C(q, q̇)ᵀ q̇`` (the momentum observer's
        terms) in one call, without the per-method copies (7,) [kg·m²/s], [N·m].
        """
        m, d = self._model, self._data
        try:
            qp, vp = self._to_pin(q), self._to_pin(v)
            # Each product is taken before the next algorithm reuses Pinocchio's Data.
            momentum = pin.crba(m, d, qp) @ vp
            beta = (
                pin.computeGeneralizedGravity(m, d, qp)
                - pin.computeCoriolisMatrix(m, d, qp, vp).T @ vp
            )
        except _PIN_ERRORS as exc:
            raise ModelError(f"momentum_terms failed: {exc}") from exc
        if self._perm is None:
            return momentum, beta
        return momentum[self._perm], beta[self._perm]

    def rnea(self, q: FloatArray, v: FloatArray, a: FloatArray) -> FloatArray:
        """Inverse dynamics ``M q̈ + C q̇ + g`` (7,) [N·m], without friction."""
        try:
            tau = pin.rnea(
                self._model, self._data, self._to_pin(q), self._to_pin(v), self._to_pin(a)
            )
        except _PIN_ERRORS as exc:
            raise ModelError(f"rnea failed: {exc}") from exc
        return self._from_pin(tau)

    def forward_dynamics(self, q: FloatArray, v: FloatArray, tau: FloatArray) -> FloatArray:
        """Joint accelerations ``M⁻¹ (τ − C q̇ − g)`` (7,) [rad/s²] (ABA), without friction.

        Add ``Jᵀ F`` to ``tau`` for a wrench ``F`` applied on the robot at tool0.
        """
        try:
            acc = pin.aba(
                self._model, self._data, self._to_pin(q), self._to_pin(v), self._to_pin(tau)
            )
        except _PIN_ERRORS as exc:
            raise ModelError(f"forward_dynamics failed: {exc}") from exc
        return self._from_pin(acc)
