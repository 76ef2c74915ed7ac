"""Decode and encode time of the EGM codec against an earlier revision, in one process.

The earlier ``egm_dmp/egm/codec.py`` is read from git (``--baseline REV``) and loaded as a
second module next to the current one; both decode the same simulator datagrams (RobotWare 7
with ``torqueRef``, built by ``sim_server.wire``, fresh bytes per call) and encode the same
references (with ``speedRef``, ``tm`` a large millisecond clock), the calls interleaved, the
order swapped every iteration. Each call is timed alone (``perf_counter_ns``).

Two conditions:

* ``hot``: the calls back to back, everything in the caches;
* ``cold``: before each call, 4 MiB of memory is rewritten (twice the L2 cache of the
  project's VM) and 5 000 small dicts are serialized to JSON (other interpreter code and
  objects), roughly what the simulator, the writer and the kernel leave behind between
  two datagrams of the running daemon.

With ``--cycle-runs N``, the same comparison inside the control cycle instead:
``scripts/bench_cycle.py`` runs N times with each codec (alternating, its ``decode`` and
``encode`` stages reported), optionally ``--idle-ms`` apart as the daemon waits for the
robot.

Usage::

    python scripts/bench_codec.py --baseline REV [--calls 5000] [--json]
    python scripts/bench_codec.py --baseline REV --cycle-runs 3 [--cycles 4000] [--idle-ms 4]
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import io
import json
import math
import statistics
import subprocess
import sys
import time
import types
from collections.abc import Callable
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.egm import codec, egm_pb2
from sim_server.wire import EgmRobotWriter, RobotStatus

HOME = np.deg2rad([0.0, -130.0, 135.0, 30.0, 0.0, 40.0, 0.0])
ROOT = Path(__file__).resolve().parents[1]


def load_baseline(rev: str) -> Any:
    """``egm_dmp/egm/codec.py`` at ``rev`` as a module of its own."""
    source = subprocess.run(
        ["git", "show", f"{rev}:egm_dmp/egm/codec.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    module = types.ModuleType("codec_baseline")
    sys.modules[module.__name__] = module  # dataclasses and typing look the module up
    exec(compile(source, f"codec.py@{rev}", "exec"), module.__dict__)
    return module


def datagrams(count: int) -> list[bytes]:
    """Simulator datagrams of a moving arm, seqno from 100 000, clock near 1.7e9 s."""
    writer = EgmRobotWriter(epoch=1.7e9, robotware=7)
    status = RobotStatus(True, egm_pb2.EgmMCIState.MCI_RUNNING, True, False)
    rng = np.random.default_rng(1)
    out = []
    for k in range(count):
        q = HOME + 0.1 * np.sin(0.01 * k + np.arange(7))
        quat = np.array([0.0, 1.0, 0.0, 0.0])
        pose = (np.array([0.3, -0.2, 0.25]), quat)
        out.append(
            writer.build(
                seqno=100_000 + k,
                t=k * 0.004,
                q_measured=q,
                pose_measured=pose,
                q_planned=q,
                pose_planned=pose,
                torque=rng.standard_normal(7),
                status=status,
                utilization=10.0,
            )
        )
    return out


def _same(a: Any, b: Any) -> bool:
    """Equal values; the two modules' enums and named tuples are different classes."""
    if isinstance(a, IntEnum):
        return isinstance(b, IntEnum) and int(a) == int(b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.tobytes() == b.tobytes()
    if isinstance(a, tuple):
        return len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


def measure(
    calls: list[tuple[Callable[..., Any], Callable[..., Any]]], cold: bool
) -> tuple[list[float], list[float]]:
    """Per-call times [µs] of each pair's first and second function, interleaved."""
    scratch = np.zeros(1 << 19)  # 4 MiB
    churn = [{"k": i, "v": float(i)} for i in range(5000)]
    clock = time.perf_counter_ns
    before: list[float] = []
    after: list[float] = []
    for i, (old, new) in enumerate(calls):
        order = ((old, before), (new, after)) if i % 2 else ((new, after), (old, before))
        for fn, samples in order:
            if cold:
                scratch += 1.0
                json.dumps(churn)  # other Python code and objects, as between two datagrams
            t0 = clock()
            fn()
            samples.append((clock() - t0) * 1e-3)
    return before, after


def in_cycle(old: Any, runs: int, cycles: int, idle_ms: float) -> dict[str, dict[str, Any]]:
    """Medians over ``runs`` of bench_cycle's decode and encode medians, per codec [µs]."""
    sys.path.insert(0, str(ROOT / "scripts"))
    bench_cycle: Any = importlib.import_module("bench_cycle")

    current = (bench_cycle.RobotDecoder, bench_cycle.SensorEncoder)
    medians: dict[str, list[float]] = {}
    argv = ["--json", "--cycles", str(cycles), "--idle-ms", str(idle_ms)]
    for _ in range(runs):
        for side, classes in (
            ("before", (old.RobotDecoder, old.SensorEncoder)),
            ("after", current),
        ):
            bench_cycle.RobotDecoder, bench_cycle.SensorEncoder = classes
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                bench_cycle.main(argv)
            stages = json.loads(out.getvalue())["stages"]
            for name in ("decode", "encode"):
                medians.setdefault(f"{name} {side}", []).append(stages[name]["median_us"])
    bench_cycle.RobotDecoder, bench_cycle.SensorEncoder = current
    return {name: {"median_us": statistics.median(v), "runs_us": v} for name, v in medians.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", required=True, help="git revision of the 'before' codec")
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--cycle-runs", type=int, default=0, help="compare in bench_cycle")
    parser.add_argument("--cycles", type=int, default=4000, help="bench_cycle's cycles")
    parser.add_argument("--idle-ms", type=float, default=0.0, help="bench_cycle's idle time")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    old = load_baseline(args.baseline)
    if args.cycle_runs > 0:
        result = in_cycle(old, args.cycle_runs, args.cycles, args.idle_ms)
        if args.json:
            print(json.dumps({"baseline": args.baseline, **result}, indent=2))
        else:
            print(f"bench_cycle.py, {args.cycle_runs} runs each, medians of the runs [µs]")
            for name, row in result.items():
                print(f"{name:14} {row['median_us']:8.2f}   runs: {row['runs_us']}")
        return 0
    data = datagrams(args.calls)
    old_dec, new_dec = old.RobotDecoder(7), codec.RobotDecoder(7)
    for d in data[:200]:
        if not _same(tuple(old_dec.decode(d)), tuple(new_dec.decode(d))):
            raise SystemExit("the two decoders disagree")
    old_enc, new_enc = old.SensorEncoder(7), codec.SensorEncoder(7)
    rng = np.random.default_rng(2)
    refs = [(HOME + 0.1 * rng.standard_normal(7), 0.2 * rng.standard_normal(7)) for _ in data]
    tm0 = 3_487_930_580
    for q, qd in refs[:200]:
        if old_enc.encode(q, qd, tm0) != new_enc.encode(q, qd, tm0):
            raise SystemExit("the two encoders disagree")

    report: dict[str, dict[str, float]] = {}
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for cold in (False, True):
            condition = "cold" if cold else "hot"
            decode_calls = [
                (lambda d=d: old_dec.decode(d), lambda d=d: new_dec.decode(d)) for d in data
            ]
            encode_calls = [
                (
                    lambda q=q, qd=qd, k=k: old_enc.encode(q, qd, tm0 + 4 * k),
                    lambda q=q, qd=qd, k=k: new_enc.encode(q, qd, tm0 + 4 * k),
                )
                for k, (q, qd) in enumerate(refs)
            ]
            for name, pairs in (("decode", decode_calls), ("encode", encode_calls)):
                before, after = measure(pairs, cold)
                report[f"{name} {condition}"] = {
                    "before_median_us": statistics.median(before),
                    "after_median_us": statistics.median(after),
                    "before_p90_us": _quantile(before, 0.9),
                    "after_p90_us": _quantile(after, 0.9),
                }
    finally:
        gc.enable()
        gc.unfreeze()

    if args.json:
        print(json.dumps({"baseline": args.baseline, "calls": args.calls, **report}, indent=2))
        return 0
    print(f"{args.calls} calls each, before = {args.baseline}, after = this tree [µs]")
    print(f"{'':14} {'before p50':>10} {'after p50':>10} {'before p90':>10} {'after p90':>10}")
    for name, row in report.items():
        print(
            f"{name:14} {row['before_median_us']:10.2f} {row['after_median_us']:10.2f} "
            f"{row['before_p90_us']:10.2f} {row['after_p90_us']:10.2f}"
        )
    return 0


def _quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.floor(q * len(ordered)))]


if __name__ == "__main__":
    sys.exit(main())
