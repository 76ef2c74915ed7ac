"""The compiled kernels give the numbers of their readable references.

Each compiled path (``egm_dmp.dmp.compiled``, ``egm_dmp.robot.compiled``) is run against
the Python/NumPy path it replaces (``EGM_DMP_KERNELS=reference``) on many seeded random
inputs, with agreement required to 1e-12 relative to the largest component of each
compared vector (absolute below 1), as in ``test_kernel_reference.py``; that file also
holds ``step`` (compiled by default) to the plain NumPy reference of the coupled loop.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from test_kernel_reference import SETTINGS, assert_close, learn, random_case

from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp import jit
from egm_dmp.dmp.coupling import LoopState, StepOutput, step
from egm_dmp.errors import KernelFallbackError, SafetyLimitExceeded
from egm_dmp.robot import compiled
from egm_dmp.robot.ik import IkConfig, IkResult, JointReference, ik_step
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.robot.momentum_observer import MomentumObserver
from egm_dmp.robot.wrench import (
    ContactEstimate,
    ContactEstimator,
    WrenchConfig,
    WrenchStages,
)

STEP_FIELDS = ("ydd_r", "wd_r", "yd_c", "w_c", "ydd_c", "wd_c", "tau_a", "d_ac", "d_cg")
STATE_FIELDS = ("t", "x", "y_c", "z", "q_c", "omega_z", "e_p", "e_o", "eps_c", "eta")
ESTIMATE_FIELDS = ("wrench", "wrench_filtered", "tau_external", "residual", "accel_disturbance")


@pytest.fixture(autouse=True)
def _registry_restored() -> Iterator[None]:
    """A test's own scratch kernels leave the process's registry when it ends (the cache
    marker and warm-up count the package's kernels)."""
    before = list(jit._REGISTRY)
    yield
    jit._REGISTRY[:] = before


@contextmanager
def kernels(use: bool) -> Iterator[None]:
    """Run the block with the compiled kernels (True) or the references (False)."""
    before = jit.use_compiled
    jit.use_compiled = use
    try:
        yield
    finally:
        jit.use_compiled = before


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel("right")


def test_warm_up_loads_every_kernel() -> None:
    compiled.warm_up()
    assert all(k.compiled for k in compiled.KERNELS + dmp_compiled.KERNELS)


@pytest.mark.parametrize("form", ["paper", "log_linear"])
@pytest.mark.parametrize(("substeps", "integrator", "robot_model"), SETTINGS)
def test_step_kernel_matches_the_python_kernel(
    form: str, substeps: int, integrator: str, robot_model: str
) -> None:
    params = learn(form)
    rng = np.random.default_rng(substeps + 7 * len(integrator) + 31 * len(robot_model))
    for i in range(60):
        state, robot, gains, extra, extra_rate = random_case(rng, params)
        kwargs = {
            "substeps": substeps,
            "integrator": integrator,
            "robot_model": robot_model,
            "tau_extra": extra,
            "tau_extra_rate": extra_rate,
        }
        with kernels(True):
            fast = step(params, gains, state, robot, 0.004, **kwargs)  # type: ignore[arg-type]
        with kernels(False):
            ref = step(params, gains, state, robot, 0.004, **kwargs)  # type: ignore[arg-type]
        try:
            for name in STEP_FIELDS:
                assert_close(name, getattr(fast, name), getattr(ref, name))
            for name in STATE_FIELDS:
                assert_close(f"state.{name}", getattr(fast.state, name), getattr(ref.state, name))
            assert fast.near_singular == ref.near_singular
        except AssertionError as exc:
            raise AssertionError(f"sample {i}: {exc}") from None
        assert not fast.ydd_r.flags.writeable and not fast.state.q_c.flags.writeable


def test_step_kernel_rejects_a_wrong_length() -> None:
    params = learn("paper")
    state, robot, gains, _, _ = random_case(np.random.default_rng(5), params)
    short = type(robot)(robot.y_a[:2], robot.q_a, robot.v_a, robot.w_a)
    with kernels(True), pytest.raises(ValueError, match="wrong length"):
        step(params, gains, state, short, 0.004)


def random_joint_state(
    rng: np.random.Generator, arm: ArmModel, i: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q within the limits (every 7th at a singularity: q4 = 0 stretches the arm),
    q̇ up to the speed limits, a reference acceleration up to 20 m/s², rad/s²."""
    q = rng.uniform(arm.lower + 0.05, arm.upper - 0.05)
    if i % 7 == 0:
        q[4] = 0.0
    if i % 5 == 0:  # at a position limit, moving out
        q[0] = arm.upper[0] - 0.05
    qd = rng.uniform(-1.0, 1.0) * arm.velocity_limit * rng.uniform(0.0, 1.0, 7)
    return q, qd, rng.normal(scale=rng.uniform(0.1, 20.0), size=6)


def test_ik_kernel_matches_the_reference(arm: ArmModel) -> None:
    rng = np.random.default_rng(40)
    configs = [IkConfig(), IkConfig(singular_threshold=0.2, speed_scale=0.3, limit_gain=0.0)]
    damped = saturated = 0
    for i in range(400):
        config = configs[i % 2]
        q, qd, xdd = random_joint_state(rng, arm, i)
        q_pref = np.array(HOME_CONFIGURATION["right"])
        jac, drift = arm.task_terms(q, qd)
        ref = JointReference(q, qd)
        with kernels(True):
            fast = ik_step(arm, config, ref, xdd, 0.004, q_pref, task=(jac.copy(), drift))
        with kernels(False):
            slow = ik_step(arm, config, ref, xdd, 0.004, q_pref, task=(jac.copy(), drift))
        try:
            assert_close("qdd", fast.qdd, slow.qdd)
            assert_close("q", fast.ref.q, slow.ref.q)
            assert_close("qd", fast.ref.qd, slow.ref.qd)
            assert_close("sigma_min", fast.sigma_min, slow.sigma_min)
            assert_close("damping", fast.damping, slow.damping)
            assert fast.saturated == slow.saturated
        except AssertionError as exc:
            raise AssertionError(f"sample {i}: {exc}") from None
        damped += slow.damping > 0.0
        saturated += slow.saturated
    assert damped > 20 and saturated > 20  # both branches were exercised


def test_ik_kernel_without_task_terms_and_its_errors(arm: ArmModel) -> None:
    q = np.array(HOME_CONFIGURATION["right"])
    ref = JointReference(q, np.full(7, 0.2))
    xdd = np.array([0.5, -0.2, 0.1, 0.3, 0.0, -0.4])
    with kernels(True):
        fast = ik_step(arm, IkConfig(), ref, xdd, 0.004, q)
    with kernels(False):
        slow = ik_step(arm, IkConfig(), ref, xdd, 0.004, q)
    assert_close("q", fast.ref.q, slow.ref.q)
    with kernels(True):
        with pytest.raises(SafetyLimitExceeded):
            ik_step(arm, IkConfig(), ref, np.full(6, math.nan), 0.004, q)
        with pytest.raises(ValueError, match="must be"):
            ik_step(arm, IkConfig(), ref, xdd[:5], 0.004, q)


def test_observer_kernel_matches_the_reference(arm: ArmModel) -> None:
    rng = np.random.default_rng(41)
    gains = rng.uniform(10.0, 200.0, 7)
    fast, slow = MomentumObserver(arm, gains, 0.1), MomentumObserver(arm, gains, 0.1)
    q = np.array(HOME_CONFIGURATION["right"])
    qd = np.zeros(7)
    for k in range(300):
        qd = qd + rng.normal(scale=0.1, size=7)
        q = q + qd * 0.004
        tau = arm.gravity(q) + rng.normal(scale=2.0, size=7)
        dt = float(rng.choice([0.004, 0.004, 0.012, 0.2]))  # late cycles and gaps
        with kernels(True):
            a = fast.update(q, qd, tau, dt)
        with kernels(False):
            b = slow.update(q, qd, tau, dt)
        assert a == b
        assert_close(f"residual {k}", fast.residual, slow.residual)


@pytest.mark.parametrize(
    "config",
    [
        WrenchConfig(),
        WrenchConfig(
            lowpass_cutoff=15.0,
            joint_deadzone=(0.3,) * 7,
            friction_viscous=(0.2,) * 7,
            friction_coulomb=(0.5,) * 7,
            force_deadzone=1.0,
            max_linear_accel=0.5,
            axis_mask=(True, False, True, True, True, False),
        ),
        WrenchConfig(damping=0.0, moment_deadzone=0.0),
    ],
)
def test_contact_estimator_kernels_match_the_reference(arm: ArmModel, config: WrenchConfig) -> None:
    rng = np.random.default_rng(42)
    fast, slow = ContactEstimator(arm, config), ContactEstimator(arm, config)
    q = np.array(HOME_CONFIGURATION["right"])
    qd = np.zeros(7)
    contacts = 0
    for k in range(400):
        qd = 0.98 * qd + rng.normal(scale=0.05, size=7)
        q = q + qd * 0.004
        jac = arm.jacobian(q)
        push = np.zeros(6) if (k // 60) % 2 == 0 else rng.normal(scale=20.0, size=6)
        tau = arm.gravity(q) - jac.T @ push + rng.normal(scale=0.3, size=7)
        with kernels(True):
            a = fast.update(q, qd, tau, 0.004, jacobian=jac)
        with kernels(False):
            b = slow.update(q, qd, tau, 0.004, jacobian=jac)
        try:
            for name in ESTIMATE_FIELDS:
                assert_close(name, getattr(a, name), getattr(b, name))
            assert (a.in_contact, a.saturated, a.status) == (b.in_contact, b.saturated, b.status)
        except AssertionError as exc:
            raise AssertionError(f"cycle {k}: {exc}") from None
        assert not a.wrench_filtered.flags.writeable and not a.tau_external.flags.writeable
        contacts += a.in_contact
    assert contacts > 50


def test_wrench_stages_kernel_saturates_like_the_reference() -> None:
    config = WrenchConfig(lowpass_cutoff=5.0, contact_exit_cycles=3)
    fast, slow = WrenchStages(config), WrenchStages(config)
    rng = np.random.default_rng(43)
    for k in range(200):
        wrench = rng.normal(scale=30.0 if k < 100 else 0.5, size=6)
        with kernels(True):
            a = fast.update(wrench.copy(), 0.004, [0.1 * k] * 7, 0.5)
        with kernels(False):
            b = slow.update(wrench.copy(), 0.004, [0.1 * k] * 7, 0.5)
        for name in ESTIMATE_FIELDS:
            assert_close(name, getattr(a, name), getattr(b, name))
        assert (a.in_contact, a.saturated) == (b.in_contact, b.saturated)
    assert fast.in_contact == slow.in_contact


def test_the_environment_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(jit.ENV_VAR, "reference")
    assert jit._choice() is False
    monkeypatch.setenv(jit.ENV_VAR, "compiled")
    assert jit._choice() is True
    monkeypatch.setenv(jit.ENV_VAR, "fast")
    with pytest.raises(ValueError, match=jit.ENV_VAR):
        jit._choice()


def _plus_one(x: float) -> float:
    return x + 1.0


def test_a_kernel_compiles_without_a_writable_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where numba finds no writable cache directory, the kernel is compiled uncached."""
    numba = pytest.importorskip("numba")
    # The one locator left applies only to code inside zip files: no cache for this file.
    monkeypatch.setattr(numba.config, "CACHE_LOCATOR_CLASSES", "ZipCacheLocator")
    kernel = jit.Kernel(_plus_one, "f8(f8)")
    assert not kernel.compiled
    assert kernel.fn(2.0) == 3.0
    assert kernel.compiled
    with pytest.raises(TypeError):
        kernel.fn("2")


@pytest.mark.parametrize("cls", [LoopState, StepOutput, IkResult, JointReference, ContactEstimate])
def test_the_assembled_results_are_plain_dataclasses(cls: type) -> None:
    """The compiled paths build these without ``__init__`` (``jit.assemble``), which is only
    right while none of them validates or derives anything in ``__post_init__``."""
    assert dataclasses.is_dataclass(cls)
    assert not hasattr(cls, "__post_init__"), f"{cls.__name__}: assemble would skip it"
    assert not hasattr(cls, "__slots__")
    fields = {f.name: i for i, f in enumerate(dataclasses.fields(cls))}
    built = jit.assemble(cls, fields)
    assert dataclasses.asdict(built) == fields
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.x = 1  # type: ignore[attr-defined]


def test_the_kernels_run_after_the_compiler_pages_are_released(arm: ArmModel) -> None:
    compiled.warm_up()
    assert jit.release_compiler_pages() > 0  # Linux, numba loaded
    q = np.array(HOME_CONFIGURATION["right"])
    with kernels(True):
        fast = ik_step(arm, IkConfig(), JointReference.at_rest(q), np.ones(6), 0.004, q)
    with kernels(False):
        slow = ik_step(arm, IkConfig(), JointReference.at_rest(q), np.ones(6), 0.004, q)
    assert_close("q", fast.ref.q, slow.ref.q)


def test_integer_vectors_fall_back_counted_with_the_same_result(
    arm: ArmModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Vectors that are not float64 (which the kernels' signatures refuse) still work: the
    Python code takes them, with the same result as float input; each such call is a
    fallback, counted per kernel (the suite otherwise makes a fallback raise)."""
    monkeypatch.setenv(jit.FALLBACK_ENV_VAR, "count")
    monkeypatch.setattr(jit, "FALLBACKS", jit.FallbackCounter())
    params = learn("paper")
    state, robot, gains, _, _ = random_case(np.random.default_rng(6), params)
    zero = np.zeros(3, dtype=np.int64)
    with kernels(True):
        a = step(params, gains, state, type(robot)(robot.y_a, robot.q_a, zero, zero), 0.004)
        b = step(
            params, gains, state, type(robot)(robot.y_a, robot.q_a, zero * 0.0, zero * 0.0), 0.004
        )
    assert_close("ydd_r", a.ydd_r, b.ydd_r)
    assert jit.FALLBACKS.by_kernel == {"_tick": 1}
    q = np.array(HOME_CONFIGURATION["right"])
    with kernels(True):
        fast = ik_step(
            arm, IkConfig(), JointReference(q, np.zeros(7, dtype=np.int64)), np.ones(6), 0.004, q
        )
    with kernels(False):
        slow = ik_step(arm, IkConfig(), JointReference.at_rest(q), np.ones(6), 0.004, q)
    assert_close("q", fast.ref.q, slow.ref.q)
    assert jit.FALLBACKS.by_kernel == {"_tick": 1, "_ik": 1}
    assert jit.FALLBACKS.total == 2
    assert "No matching definition" in jit.FALLBACKS.causes["_ik"]


def test_a_fallback_raises_where_fallbacks_are_fatal(
    arm: ArmModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Under ``EGM_DMP_KERNEL_FALLBACK=raise`` (the suite's setting) the same call raises
    KernelFallbackError, which no bad-input handler catches, naming the kernel."""
    monkeypatch.setenv(jit.FALLBACK_ENV_VAR, "raise")
    monkeypatch.setattr(jit, "FALLBACKS", jit.FallbackCounter())
    q = np.array(HOME_CONFIGURATION["right"])
    with kernels(True), pytest.raises(KernelFallbackError, match="_ik"):
        ik_step(
            arm, IkConfig(), JointReference(q, np.zeros(7, dtype=np.int64)), np.ones(6), 0.004, q
        )
    assert jit.FALLBACKS.total == 1


def test_a_singular_jacobian_without_damping_takes_the_numpy_solve(arm: ArmModel) -> None:
    """λ = 0 and a J of rank 5: not positive definite, so the compiled path hands the cycle
    to the LU solve of the NumPy code (which rejects it); both paths end alike."""
    config = WrenchConfig(damping=0.0)
    fast, slow = ContactEstimator(arm, config), ContactEstimator(arm, config)
    q = np.array(HOME_CONFIGURATION["right"])
    qd = np.full(7, 0.1)
    jac = arm.jacobian(q)
    jac[5] = 0.0
    tau = arm.gravity(q) + 0.5
    for k in range(3):
        with kernels(True):
            a = fast.update(q, qd, tau, 0.004, jacobian=jac)
        with kernels(False):
            b = slow.update(q, qd, tau, 0.004, jacobian=jac)
        assert a.status == b.status, k
        assert fast.rejected_count == slow.rejected_count
    assert fast.rejected_count == 2  # the first cycle anchors the observer


def _times_two(x: float) -> float:
    return 2.0 * x


def test_any_layer_warm_up_loads_every_kernel_already_defined() -> None:
    """A kernel defined in any imported module (here, this one) is loaded by a lower
    layer's warm_up too, so no first call compiles it."""
    kernel = jit.Kernel(_times_two, "f8(f8)")
    assert not kernel.compiled
    compiled.warm_up(release=False)
    assert kernel.compiled
    assert kernel.fn(1.5) == 3.0


_STARTED = """
import json, sys
from egm_dmp.dmp import jit
import egm_dmp.control.compiled as compiled
jit.start_code_generator()
state = {"blas": "scipy.linalg" in sys.modules, "blocked": jit._BLAS_MODULE in sys.modules}
jit.inline_compile = True
compiled.warm_up()
state["loaded"] = all(k.compiled for k in jit.kernels())
print(json.dumps(state))
"""


def test_the_code_generator_starts_without_scipy_blas_and_the_kernels_load() -> None:
    """What the daemon does before it loads the cached kernels: numba up, SciPy's linear
    algebra (about 16 MB resident for good) never imported, nothing left blocked."""
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _STARTED], capture_output=True, text=True, check=True, timeout=300
    )
    assert json.loads(out.stdout.splitlines()[-1]) == {
        "blas": False,
        "blocked": False,
        "loaded": True,
    }
