"""Per-stage compute time of the daemon's control cycle, in process, unloaded.

One realistic cycle is what :meth:`egm_dmp.daemon.loop.Daemon._serve` does per datagram:
decode an ``EgmRobot`` (built by the simulator's own wire module, with feedback,
planned, states and a 7-value ``torqueRef``), run :meth:`ControlCycle.cycle` in
RUNNING mode (FK + Jacobian, contact estimator, coupled DMP step, IK, limits,
telemetry) and encode the ``EgmSensor`` reply. The robot is ideal with a one-cycle
lag (it reports the previous reference); its torques are gravity plus a small
noise, plus ``Jᵀ F`` during two 0.2 s pushes per episode so that the estimator's
contact path runs. An episode is Setup 2's 4 s reaching motion plus 1 s at the goal;
each episode starts a new session at the home posture.

``--source`` chooses the contact source (``wrench.source``) of the configuration and
what the robot sends with it:

* ``torque`` (default): the above, a RobotWare 7 ``EgmRobot`` with ``torqueRef``;
* ``egm_force``: a RobotWare 6 ``EgmRobot`` (no ``torqueRef``) whose V1.1
  ``measuredForce`` carries the reading of a sensor between tool0 and a tool (the
  simulator's ``SensorModel``: mounted off tool0 and turned, a tool's weight, the
  pushes), turned into the contact wrench by ``SensorContactEstimator``;
* ``netft``: a RobotWare 6 ``EgmRobot`` without force, and the same reading streamed at
  1 kHz of robot time by the simulator's RDT server on 127.0.0.1 to a real
  ``NetFtClient``; the cycle adds the client's ``poll`` (four records drained and
  checked) and ``latest``, as the daemon does every cycle (``netft poll``);
* ``none``: no contact estimate;
* ``all``: each of them in turn.

The sensor's bias is not tared here (``bias_on_start = false``): the tare runs in the
session's hold, not in a running cycle.

Two passes over the same cycles:

* ``total``: decode + cycle + encode (+ the sensor poll) with nothing patched (the
  real cost);
* ``stages``: the same, with timing shims around the ``ArmModel`` kinematics
  (``fk``, ``jacobian``, ``pose_and_jacobian``, ``pose_and_task_terms``), the contact
  estimator's ``update``, ``coupling.step`` and ``ik_step``; ``glue`` is the
  cycle minus those stages (the cycle's own work, plus the shims' small overhead).

``--path`` chooses how the cycle computes: ``fused`` (the default: one compiled call
after the model terms, :data:`egm_dmp.control.compiled.CYCLE`), ``stages`` (a compiled
kernel per stage with the Python between them, ``ControlCycle.fused = False``) or ``both``
(passes of each in turn, in the same run). For ``fused`` the stages are the model terms
(``ArmModel.cycle_terms``: the kinematics at both joint states and the contact observer's
dynamics, which ``stages`` counts inside ``wrench estimator``; and ``fk`` in the cycles
the per-stage path takes) and the kernel.

Usage::

    python scripts/bench_cycle.py [--cycles 5000] [--warmup 500] [--source SOURCE]
        [--path fused|stages|both] [--json]
"""

from __future__ import annotations

import argparse
import gc
import importlib
import json
import math
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from egm_dmp.config import load_config
from egm_dmp.control import compiled as control_compiled
from egm_dmp.control import cycle as control_cycle
from egm_dmp.control.cycle import NOMINAL_PERIOD, ControlCycle
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.feedback import feedback_of
from egm_dmp.dmp import coupling
from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import RobotDecoder, SensorEncoder
from egm_dmp.offline.setups import DEMO_SENSOR, setup2
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.sensors.netft import NetFtClient
from sim_server.netft import SensorModel, SimNetFt
from sim_server.wire import EgmRobotWriter, RobotStatus

step_module: Any = importlib.import_module("egm_dmp.control.cycle")  # patched by the shims

SOURCES = ("torque", "egm_force", "netft", "none")
EPISODE_CYCLES = 1250  # 5 s at 250 Hz
PUSHES = (
    (1.0, 1.2, np.array([0.0, 15.0, 0.0, 0.0, 0.0, 1.0])),
    (3.0, 3.2, np.array([-8.0, 0.0, -10.0, 0.5, 0.0, 0.0])),
)  # [s], [s], F on robot [N, N·m]


class _Timer:
    """Accumulates per-call durations of one stage [ns] for the current cycle."""

    def __init__(self) -> None:
        self.current = 0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.perf_counter_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.current += clock() - t0

        return timed


def _wait(seconds: float) -> None:
    """Idle like the daemon in poll(); BENCH_SPIN=1 busy-waits instead (hot CPU)."""
    if os.environ.get("BENCH_SPIN") == "1":
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass
    else:
        time.sleep(seconds)


def _config(source: str) -> Any:
    sensor = DEMO_SENSOR
    table: dict[str, Any] = {"source": source}
    if source in ("egm_force", "netft"):
        table["sensor"] = {
            "pose": list(sensor.pose),
            "tool_mass": sensor.tool_mass,
            "tool_com": list(sensor.tool_com),
            "bias_on_start": False,
            "stale_after": 0.05,
        }
    return load_config(data={"wrench": table})


class _Sensor:
    """The sensor's reading at the robot's pose, and for ``netft`` its RDT link."""

    def __init__(self, source: str, plant: ArmModel) -> None:
        sensor = DEMO_SENSOR
        self._plant = plant
        self.model = SensorModel(sensor.pose, tool_mass=sensor.tool_mass, tool_com=sensor.tool_com)
        self.wrench = np.zeros(6)
        self.q = np.zeros(7)
        self.server: SimNetFt | None = None
        self.client: NetFtClient | None = None
        if source == "netft":
            self.server = SimNetFt(self.reading, rate=1000.0)
            host, port = self.server.address
            self.client = NetFtClient(
                host, counts_per_force=1e6, counts_per_torque=1e6, port=port, bind="127.0.0.1"
            )
            self.client.start()

    def reading(self, _t: float) -> Any:
        return self.model.ideal(self.wrench, self._plant.rotation(self.q))

    def close(self) -> None:
        for part in (self.client, self.server):
            if part is not None:
                part.close()


def _run(
    cycles: int,
    warmup: int,
    seed: int,
    staged: bool,
    idle: float = 0.0,
    source: str = "torque",
    fused: bool = True,
) -> dict[str, list[float]]:
    config = _config(source)
    model = ArmModel("right")
    params = setup2().params
    home = np.array(HOME_CONFIGURATION["right"])
    rng = np.random.default_rng(seed)
    robotware = 7 if source == "torque" else 6
    wire = EgmRobotWriter(epoch=1.7e9, robotware=robotware, measured_force=source == "egm_force")
    status = RobotStatus(True, egm_pb2.EgmMCIState.MCI_RUNNING, True, False)
    decoder = RobotDecoder(7)
    encoder = SensorEncoder(7)
    # A second model for the simulated robot, so that the cycle's model Data is its own.
    plant = ArmModel("right")
    sensor = _Sensor(source, plant)

    timers: dict[str, _Timer] = {}
    restore: list[tuple[Any, str, Any]] = [
        (control_cycle.ControlCycle, "fused", control_cycle.ControlCycle.fused)
    ]
    control_cycle.ControlCycle.fused = fused
    if staged and fused:
        timers = {name: _Timer() for name in ("model", "kernel")}
        kernel = control_compiled.CYCLE
        restore.append((kernel, "fn", kernel.fn))
        kernel.fn = timers["kernel"].wrap(kernel.fn)
        for name in ("fk", "pose_and_jacobian", "pose_and_task_terms", "cycle_terms"):
            setattr(model, name, timers["model"].wrap(getattr(model, name)))
    elif staged:
        timers = {name: _Timer() for name in ("fk_jacobian", "wrench", "coupling", "ik")}
        restore.append((coupling, "step", coupling.step))
        coupling.step = timers["coupling"].wrap(coupling.step)
        restore.append((step_module, "ik_step", step_module.ik_step))
        step_module.ik_step = timers["ik"].wrap(step_module.ik_step)
        for name in ("fk", "jacobian", "pose_and_jacobian", "pose_and_task_terms"):
            setattr(model, name, timers["fk_jacobian"].wrap(getattr(model, name)))

    names = ["decode", "poll", "cycle", "encode", "total", *timers]
    samples: dict[str, list[float]] = {n: [] for n in names}
    clock = time.perf_counter_ns
    control: ControlCycle | None = None
    q_robot = home.copy()
    t_robot = 0.0
    seqno = 0
    gc.collect()
    gc.freeze()
    try:
        for k in range(warmup + cycles):
            tick = k % EPISODE_CYCLES
            if tick == 0:
                control = ControlCycle(model, config, params)
                if staged and not fused and control.estimator is not None:
                    est = control.estimator
                    est.update = timers["wrench"].wrap(est.update)  # type: ignore[method-assign]
                q_robot = home.copy()
                seqno = 0
            assert control is not None
            t_episode = tick * NOMINAL_PERIOD
            tau = plant.gravity(q_robot) + 0.02 * rng.standard_normal(7)
            sensor.wrench = np.zeros(6)
            sensor.q = q_robot
            for start, end, wrench in PUSHES:
                if start <= t_episode < end:
                    tau -= plant.jacobian(q_robot).T @ wrench  # τ_m balances g − Jᵀ F
                    sensor.wrench = wrench
            pose = plant.fk(q_robot)
            force = sensor.reading(t_robot) + 0.02 * rng.standard_normal(6)
            data = wire.build(
                seqno=seqno,
                t=t_robot,
                q_measured=q_robot,
                pose_measured=pose,
                q_planned=q_robot,
                pose_planned=pose,
                torque=tau,
                status=status,
                utilization=10.0,
                force=force,
            )
            if sensor.server is not None:
                sensor.server.service(t_robot)  # the sensor's side: not the daemon's cost
            for timer in timers.values():
                timer.current = 0
            t0 = clock()
            msg = decoder.decode(data)
            t1 = clock()
            reading = None
            if sensor.client is not None:
                sensor.client.poll(t_robot)
                sample = sensor.client.latest(t_robot)
                reading = None if sample is None else sample.wrench
            tp = clock()
            feedback = feedback_of(msg, source, reading)
            if tick == 0:
                control.start_session(feedback)
            result = control.cycle(feedback, Mode.RUNNING)
            t2 = clock()
            encoder.encode(result.q_ref, result.qd_ref, seqno * 4)
            t3 = clock()
            q_robot = np.array(result.q_ref)
            if idle > 0.0:
                _wait(idle)
            t_robot += NOMINAL_PERIOD
            seqno += 1
            if k < warmup:
                continue
            samples["decode"].append((t1 - t0) * 1e-3)
            samples["poll"].append((tp - t1) * 1e-3)
            samples["cycle"].append((t2 - tp) * 1e-3)
            samples["encode"].append((t3 - t2) * 1e-3)
            samples["total"].append((t3 - t0) * 1e-3)
            for name, timer in timers.items():
                samples[name].append(timer.current * 1e-3)
    finally:
        gc.unfreeze()
        sensor.close()
        for owner, attr, value in restore:
            setattr(owner, attr, value)
    if staged:
        stage_sum = np.sum([samples[n] for n in timers], axis=0)
        samples["glue"] = list(np.array(samples["cycle"]) - stage_sum)
    return samples


def _stats(values: list[float]) -> dict[str, float]:
    arr = np.sort(np.array(values))
    return {
        "median_us": float(statistics.median(values)),
        "p99_us": float(arr[min(len(arr) - 1, math.ceil(0.99 * len(arr)) - 1)]),
        "max_us": float(arr[-1]),
    }


_STAGE_ROWS = (
    ("fk_jacobian", "fk + jacobian"),
    ("model", "model terms (cycle_terms)"),
    ("kernel", "fused kernel (CYCLE)"),
    ("wrench", "wrench estimator"),
    ("coupling", "coupling.step"),
    ("ik", "ik_step"),
)


def _rows(plain: dict[str, list[float]], staged: dict[str, list[float]], source: str) -> Any:
    rows: list[tuple[str, dict[str, float]]] = [("decode", _stats(staged["decode"]))]
    if source == "netft":
        rows.append(("netft poll + latest", _stats(staged["poll"])))
    rows += [(label, _stats(staged[key])) for key, label in _STAGE_ROWS if key in staged]
    rows += [
        ("glue (cycle.py)", _stats(staged["glue"])),
        ("encode", _stats(staged["encode"])),
        ("cycle, shimmed", _stats(staged["cycle"])),
        ("cycle (cycle.py)", _stats(plain["cycle"])),
        ("TOTAL decode+poll+cycle+encode", _stats(plain["total"])),
    ]
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=5000, help="timed cycles per pass")
    parser.add_argument("--warmup", type=int, default=500, help="untimed cycles first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--idle-ms",
        type=float,
        default=0.0,
        help="sleep between cycles, as the daemon waits for the robot (cold caches)",
    )
    parser.add_argument(
        "--source",
        choices=(*SOURCES, "all"),
        default="torque",
        help="contact source (wrench.source) and what the robot sends with it",
    )
    parser.add_argument(
        "--path",
        choices=("fused", "stages", "both"),
        default="fused",
        help="the fused cycle, the per-stage kernels, or both in turn",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])])

    # As the daemon before its first cycle: every compiled kernel loaded (or compiled).
    control_compiled.warm_up()
    idle = args.idle_ms * 1e-3
    sources = SOURCES if args.source == "all" else (args.source,)
    paths = ("fused", "stages") if args.path == "both" else (args.path,)
    results: dict[str, Any] = {}
    for source in sources:
        for path in paths:
            fused = path == "fused"
            plain, staged = (
                _run(args.cycles, args.warmup, args.seed, shim, idle, source, fused)
                for shim in (False, True)
            )
            key = source if len(paths) == 1 else f"{source}, {path}"
            results[key] = _rows(plain, staged, source)
    if args.json:
        stages = {source: dict(rows) for source, rows in results.items()}
        out: dict[str, Any] = {"command": command, "cycles": args.cycles}
        out["stages"] = next(iter(stages.values())) if len(stages) == 1 else stages
        print(json.dumps(out))
        return 0
    print(f"command: {command}")
    print(
        f"{args.cycles} timed cycles per pass after {args.warmup} warm-up, gc frozen, "
        f"{args.idle_ms:g} ms idle between cycles"
    )
    for source, rows in results.items():
        print(f"source: {source}")
        print(f"{'stage':<32}{'median µs':>11}{'p99 µs':>10}{'max µs':>10}")
        for name, st in rows:
            print(f"{name:<32}{st['median_us']:>11.1f}{st['p99_us']:>10.1f}{st['max_us']:>10.1f}")
    if len(results) > 1:
        print(f"{'TOTAL per source':<32}{'median µs':>11}{'p99 µs':>10}")
        for source, rows in results.items():
            total = dict(rows)["TOTAL decode+poll+cycle+encode"]
            print(f"{source:<32}{total['median_us']:>11.1f}{total['p99_us']:>10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
