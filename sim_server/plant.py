"""Rigid-body plant of one simulated YuMi arm: joint servo, friction, contact (Pinocchio).

The model is the bundled URDF (``robot_description.urdf_path()``), reduced to the seven
joints of one arm (the other arm locked at zero), mapped by joint name to chain order
``[1, 2, 7, 3, 4, 5, 6]`` (ABB axis numbers). Signs and frames of wrenches and torques
follow the convention stated in :mod:`sim_server.contact`.

Dynamic mode (default), per sub-step of ``T / substeps`` (1 kHz at 4 ms):

* servo: ``τ_m = clip(Kp e + Kd ė + Ki ∫e dt + g(q), ±effort)`` with ``e = q_d − q``
  (PID plus gravity; the integral is frozen while the torque saturates);
* friction: ``τ_f = F_v q̇ + F_c tanh(q̇ / v_s)``;
* contact: ``τ_c = J(q)ᵀ F`` (F on the robot, world axes at tool0): the tick's scripted
  wrench plus the force of the obstacles (:mod:`sim_server.obstacle`) at the sub-step's
  tool0 position and speed;
* ``q̈ = aba(q, q̇, τ_m − τ_f + τ_c)``, then semi-implicit Euler, with the velocity-
  dependent terms (Kd, F_v and the local slope of the Coulomb term) taken implicitly,
  ``q̇⁺ = q̇ + h (M + h D)⁻¹ M q̈``, so the stiff tanh stays stable on light wrist links.
  In contact with an obstacle its linearized stiffness and damping, mapped to the joints
  (``K = J_vᵀ K_c J_v``, ``D_c = J_vᵀ D_c J_v``), are taken implicitly too:
  ``q̇⁺ = q̇ + h (M + h (D + D_c) + h² K)⁻¹ (M q̈ − h K q̇)``.

With ``PlantConfig.model_error`` ``F > 0`` the links' inertias and the joint friction are
scaled by seeded random factors within ``1 ± F`` (:mod:`sim_server.model_error`) before
anything else, the servo's gains and gravity term included: the plant is then a robot that
its URDF, and the daemon's model, describe only approximately.

A tool (``tool_mass`` at ``tool_com``, a point mass) is added to the inertia of the last link,
so gravity, the mass matrix, the servo's gravity term and the reported torque include it, as
on a controller given the tool's load data.

The reported torque is the tick mean of ``τ_m`` (with the servo's damping at the
sub-step's new speed, as the implicit step applies it): it includes what the motor spends on
friction, inertia and Coriolis terms, and equals ``g(q) − JᵀF`` at rest.

Ideal mode (``ideal=True``): the arm *is* at its reference. At each tick the joint
position becomes the commanded position exactly and the joint speed the commanded speed
(``q = q_ref``, ``q̇ = q̇_ref``), so the tool0 motion is exactly the one the controller
integrated: the double-integrator model of the paper, seen in joint space. Contact does
not move the arm; the torque the motors would need is reported instead,
``τ_m = rnea(q, q̇, q̈) + τ_f(q̇) − JᵀF`` with ``q̈`` the finite difference of ``q̇`` over
the tick. An obstacle then pushes with the force of the penetration the reference drives the
arm into, but cannot stop it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

import robot_description
from egm_dmp.dmp import quaternion
from egm_dmp.errors import ModelError

from .config import PlantConfig
from .model_error import ModelErrorFactors, apply_to_links, draw_factors
from .obstacle import ContactForce

__all__ = ["CHAIN_AXES", "ArmPlant", "ContactModel", "chain_joint_names", "load_arm_model"]

FloatArray = NDArray[np.float64]

#: The state-dependent contact: tool0 position [m] and linear speed [m/s] (base axes) to
#: the force on tool0 and its linearization, or None when nothing touches.
ContactModel = Callable[[FloatArray, FloatArray], ContactForce | None]

#: ABB axis number of each chain joint (ABB axis 7 is the third joint of the chain).
CHAIN_AXES: tuple[int, ...] = (1, 2, 7, 3, 4, 5, 6)

_SUFFIX = {"right": "r", "left": "l"}
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def chain_joint_names(arm: str) -> tuple[str, ...]:
    """URDF joint names of one arm in chain order (``yumi_joint_<axis>_<r|l>``)."""
    return tuple(f"yumi_joint_{axis}_{_SUFFIX[arm]}" for axis in CHAIN_AXES)


def load_arm_model(arm: str) -> tuple[pin.Model, NDArray[np.int64], int]:
    """Load the YuMi URDF and reduce it to one arm.

    Args:
        arm: ``"right"`` or ``"left"``.

    Returns:
        ``(model, idx_q, tool0_frame_id)``: the reduced model, the configuration index
        of each chain joint (shape (7,)), and the frame id of ``yumi_tool0_<r|l>``.

    Raises:
        ModelError: The URDF lacks a joint or the tool0 frame.
    """
    names = chain_joint_names(arm)
    try:
        full = pin.buildModelFromUrdf(str(robot_description.urdf_path()))
        lock = [full.getJointId(n) for n in full.names[1:] if n not in names]
        model = pin.buildReducedModel(full, lock, pin.neutral(full))
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        raise ModelError(f"cannot build the {arm} arm model: {exc}") from exc
    if model.nq != 7 or model.nv != 7:
        raise ModelError(f"{arm} arm model has nq={model.nq}, expected 7")
    idx = []
    for name in names:
        if not model.existJointName(name):
            raise ModelError(f"joint {name} missing from the URDF")
        idx.append(model.joints[model.getJointId(name)].idx_q)
    frame = f"yumi_tool0_{_SUFFIX[arm]}"
    if not model.existFrame(frame):
        raise ModelError(f"frame {frame} missing from the URDF")
    return model, np.array(idx, dtype=np.int64), int(model.getFrameId(frame))


class ArmPlant:
    """The simulated arm: state, servo, friction and contact (module docstring).

    All vectors are chain order, SI units. Not thread safe (one ``pin.Data``).

    After each :meth:`step`, :attr:`contact_samples` holds the contact wrench (scripted plus
    obstacles, on the robot at tool0, base axes) and the tool0 orientation at the start of
    every sub-step and, last, at the end of the tick (only the latter in ideal mode), for the
    simulated force/torque sensors; nothing (and no cost) while :attr:`record_contact` is
    false.

    Args:
        arm: ``"right"`` or ``"left"``.
        config: Servo gains, friction and sub-steps.
        q0: Start configuration [rad], shape (7,).
        ideal: Follow references exactly (ideal mode).
        tool_mass: Mass of a tool at tool0 [kg] (module docstring).
        tool_com: Its centre of mass in the tool0 frame [m], shape (3,).
        seed: Seed of the model error's factors (``config.model_error``).

    Attributes:
        model_error: The factors applied, or None when ``config.model_error`` is 0.
    """

    def __init__(
        self,
        arm: str,
        config: PlantConfig,
        q0: FloatArray,
        *,
        ideal: bool,
        tool_mass: float = 0.0,
        tool_com: FloatArray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        seed: int = 0,
    ) -> None:
        self.arm = arm
        self.ideal = ideal
        self._config = config
        self._model, self._idx, self._tool = load_arm_model(arm)
        self.model_error: ModelErrorFactors | None = None
        if config.model_error > 0.0:
            self.model_error = draw_factors(
                config.model_error, seed, arm, links=self._model.njoints - 1
            )
            apply_to_links(self._model, self.model_error)
        if tool_mass > 0.0:
            frame = self._model.frames[self._tool]
            com = frame.placement.act(np.asarray(tool_com, dtype=np.float64))
            joint = frame.parentJoint
            self._model.inertias[joint] = self._model.inertias[joint] + pin.Inertia(
                float(tool_mass), com, np.zeros((3, 3))
            )
        self._data = self._model.createData()
        self.lower = np.asarray(self._model.lowerPositionLimit, dtype=np.float64)[self._idx]
        self.upper = np.asarray(self._model.upperPositionLimit, dtype=np.float64)[self._idx]
        self.velocity_limit = np.asarray(self._model.velocityLimit, dtype=np.float64)[self._idx]
        self.effort_limit = np.asarray(self._model.effortLimit, dtype=np.float64)[self._idx]
        q0 = np.asarray(q0, dtype=np.float64)
        if q0.shape != (7,) or np.any(q0 < self.lower) or np.any(q0 > self.upper):
            raise ModelError(f"start configuration {q0} is outside the joint limits")
        self.q = q0.copy()
        self.v = np.zeros(7)
        self.a = np.zeros(7)
        m_diag = np.diag(self._mass_matrix(self.q))
        omega = 2.0 * math.pi * config.bandwidth_hz
        self.kp = np.asarray(config.kp, dtype=np.float64) if config.kp else m_diag * omega * omega
        self.kd = (
            np.asarray(config.kd, dtype=np.float64)
            if config.kd
            else 2.0 * config.damping_ratio * m_diag * omega
        )
        self.ki = config.integral_ratio * self.kp * omega
        self._integral = np.zeros(7)
        self._fv = np.asarray(config.viscous, dtype=np.float64)
        self._fc = np.asarray(config.coulomb, dtype=np.float64)
        if self.model_error is not None:
            self._fv = self._fv * self.model_error.viscous
            self._fc = self._fc * self.model_error.coulomb
        self._vs = config.coulomb_speed
        self.tau_m = self.gravity(self.q)
        self._q_d_prev: FloatArray | None = None
        self._qpin = np.zeros(self._model.nq)
        self.contact_samples: list[tuple[FloatArray, FloatArray]] = []
        #: Fill :attr:`contact_samples` (off when no sensor reads them).
        self.record_contact = True

    # --- model terms (chain order) -------------------------------------------------

    def _to_pin(self, q: FloatArray) -> FloatArray:
        out = np.empty(self._model.nq)
        out[self._idx] = q
        return out

    def _from_pin(self, x: FloatArray) -> FloatArray:
        return np.asarray(x, dtype=np.float64)[self._idx]

    def _mass_matrix(self, q: FloatArray) -> FloatArray:
        m = np.asarray(pin.crba(self._model, self._data, self._to_pin(q)), dtype=np.float64)
        return m[np.ix_(self._idx, self._idx)]

    def gravity(self, q: FloatArray) -> FloatArray:
        """g(q) [N·m], shape (7,)."""
        g = pin.computeGeneralizedGravity(self._model, self._data, self._to_pin(q))
        return self._from_pin(g)

    def jacobian(self, q: FloatArray) -> FloatArray:
        """tool0 Jacobian, LOCAL_WORLD_ALIGNED, linear rows first, shape (6, 7)."""
        j = pin.computeFrameJacobian(self._model, self._data, self._to_pin(q), self._tool, _LWA)
        return np.asarray(j, dtype=np.float64)[:, self._idx]

    def tool_pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pose of tool0 in ``yumi_body``.

        Returns:
            ``(position [m] shape (3,), quaternion (w, x, y, z) shape (4,))``.
        """
        pin.framesForwardKinematics(self._model, self._data, self._to_pin(q))
        placement = self._data.oMf[self._tool]
        position = np.array(placement.translation, dtype=np.float64)
        return position, quaternion.from_matrix(np.array(placement.rotation))

    def friction(self, v: FloatArray) -> FloatArray:
        """τ_f(q̇) [N·m], shape (7,)."""
        return np.asarray(self._fv * v + self._fc * np.tanh(v / self._vs), dtype=np.float64)

    @property
    def gravity_vector(self) -> FloatArray:
        """Gravity acceleration of the model in base axes [m/s²], shape (3,)."""
        return np.array(self._model.gravity.linear, dtype=np.float64)

    def contact_sample(
        self, wrench: FloatArray, contact: ContactModel | None
    ) -> tuple[FloatArray, FloatArray]:
        """The contact wrench and tool0 orientation at the current state (no motion).

        Args:
            wrench: Scripted wrench on the robot at tool0, base axes, shape (6,).
            contact: The obstacles, or None.

        Returns:
            ``(wrench (6,), R_base_tool0 (3, 3))``.
        """
        jac = self.jacobian(self.q)  # also places the tool0 frame
        placement = self._data.oMf[self._tool]
        total = np.array(wrench, dtype=np.float64)
        if contact is not None:
            touch = contact(np.array(placement.translation), jac[:3] @ self.v)
            if touch is not None:
                total[:3] += touch.force
        return total, np.array(placement.rotation, dtype=np.float64)

    # --- integration ---------------------------------------------------------------

    def step(
        self,
        q_d: FloatArray,
        v_d: FloatArray,
        wrench: FloatArray,
        dt: float,
        contact: ContactModel | None = None,
    ) -> None:
        """Advance the arm by one tick.

        Args:
            q_d: Servo position reference at the end of the tick [rad], shape (7,).
            v_d: Servo speed reference [rad/s], shape (7,).
            wrench: Wrench on the robot at tool0, world axes [N, N·m], shape (6,).
            dt: Tick length [s].
            contact: The obstacles, evaluated at every sub-step, or None.
        """
        self.contact_samples = []
        if self.ideal:
            self._step_ideal(q_d, v_d, wrench, dt, contact)
            return
        # Like a real servo, interpolate the reference linearly across the 1 kHz
        # sub-steps instead of stepping it once per tick, and report the tick mean
        # of the motor torque (a filtered torque reading). A single end-of-tick
        # sample of a stiff servo's torque would alias the per-tick reference steps
        # into a false external torque of several N·m.
        n = self._config.substeps
        h = dt / n
        start = q_d if self._q_d_prev is None else self._q_d_prev
        tau_sum = np.zeros(7)
        for i in range(1, n + 1):
            self._substep(start + (i / n) * (q_d - start), v_d, wrench, h, contact)
            tau_sum += self.tau_m
        self.tau_m = tau_sum / n
        if self.record_contact:
            self.contact_samples.append(self.contact_sample(wrench, contact))
        self._q_d_prev = np.array(q_d, dtype=np.float64)

    def _substep(
        self,
        q_d: FloatArray,
        v_d: FloatArray,
        wrench: FloatArray,
        h: float,
        contact: ContactModel | None,
    ) -> None:
        q, v = self.q, self.v
        qp = self._to_pin(q)
        model, data = self._model, self._data
        g = self._from_pin(pin.computeGeneralizedGravity(model, data, qp))
        error = q_d - q
        raw = self.kp * error + self.kd * (v_d - v) + self.ki * self._integral + g
        tau_m = np.clip(raw, -self.effort_limit, self.effort_limit)
        saturated = np.abs(raw) > self.effort_limit
        self._integral = np.where(saturated, self._integral, self._integral + h * error)
        jac = np.asarray(pin.computeFrameJacobian(model, data, qp, self._tool, _LWA))[:, self._idx]
        placement = data.oMf[self._tool]
        touch = None
        if contact is not None:
            touch = contact(np.array(placement.translation), jac[:3] @ v)
        if touch is not None:
            wrench = np.concatenate((wrench[:3] + touch.force, wrench[3:]))
        if self.record_contact:
            self.contact_samples.append((wrench, np.array(placement.rotation)))
        tau = np.empty(model.nv)
        tau[self._idx] = tau_m - self.friction(v) + jac.T @ wrench
        vp = self._to_pin(v)
        acc = self._from_pin(pin.aba(model, data, qp, vp, tau))
        # Implicit treatment of the velocity-dependent torques (module docstring).
        sech2 = 1.0 - np.tanh(v / self._vs) ** 2
        kd = np.where(saturated, 0.0, self.kd)
        damping = kd + self._fv + self._fc * sech2 / self._vs
        mass = self._mass_matrix(q)
        lhs = mass + h * np.diag(damping)
        rhs = mass @ acc
        if touch is not None:
            jv = jac[:3]
            stiffness = jv.T @ touch.stiffness @ jv
            lhs += h * (jv.T @ touch.damping @ jv) + (h * h) * stiffness
            rhs -= h * (stiffness @ v)
        v_new = v + h * np.linalg.solve(lhs, rhs)
        q_new = q + h * v_new
        # Hard end stops: the arm cannot pass its axis range.
        hit = (q_new < self.lower) | (q_new > self.upper)
        if np.any(hit):
            q_new = np.clip(q_new, self.lower, self.upper)
            v_new = np.where(hit, 0.0, v_new)
        self.a = (v_new - v) / h
        # The implicit step applies the servo's damping at the new speed; report the
        # torque that was applied, −K_d Δq̇ included (≈ h K_d q̈, a quarter of M q̈ at
        # 20 Hz, which a model-based observer would otherwise read as contact).
        self.q, self.v, self.tau_m = q_new, v_new, tau_m - kd * (v_new - v)

    def _step_ideal(
        self,
        q_d: FloatArray,
        v_d: FloatArray,
        wrench: FloatArray,
        dt: float,
        contact: ContactModel | None,
    ) -> None:
        q = np.clip(np.asarray(q_d, dtype=np.float64), self.lower, self.upper)
        v = np.asarray(v_d, dtype=np.float64).copy()
        a = (v - self.v) / dt
        qp = self._to_pin(q)
        rnea = self._from_pin(
            pin.rnea(self._model, self._data, qp, self._to_pin(v), self._to_pin(a))
        )
        self.q, self.v, self.a = q, v, a
        sample = self.contact_sample(wrench, contact)
        if self.record_contact:
            self.contact_samples.append(sample)
        self.tau_m = rnea + self.friction(v) - self.jacobian(q).T @ sample[0]

    def brake(self) -> None:
        """Motors off: the brakes hold the arm still and take any external wrench; the
        motors give no torque."""
        self._q_d_prev = None
        self.v = np.zeros(7)
        self.a = np.zeros(7)
        self.tau_m = np.zeros(7)
        self._integral = np.zeros(7)
