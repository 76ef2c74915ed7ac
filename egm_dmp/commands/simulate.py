"""``egm-dmp simulate``: the coupled loop against the ideal robot, offline.

    egm-dmp simulate (--setup 1|2|3 | --dmp DMP.json) [--perturb none|setup]
                     --out DIR [--seed S] [--trials N] [--trial K] [--demo DEMO.csv]

Writes ``DIR/trajectory.csv`` (columns of :meth:`egm_dmp.offline.simulator.TimeSeries.columns`,
at least ``t, yc_*, qc_*, ya_*, qa_*, tau_a``), ``DIR/state_norms.png``,
``DIR/quaternion_spheres.png`` and ``DIR/summary.json``, and prints a short
summary. With ``--dmp`` and ``--perturb none`` the learned movement is
reproduced from the DMP's own start. Setup 1 runs ``--trials`` seeded
releases, draws trial ``--trial`` and summarises all of them.

Exit codes: 0 converged; 1 simulated but not converged (or diverged); 2 bad
arguments or unreadable input.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.errors import EgmDmpError

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp simulate``."""
    from egm_dmp.offline.setups import SETUP_NUMBERS

    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--setup", type=int, choices=SETUP_NUMBERS, help="a paper setup")
    source.add_argument("--dmp", type=Path, help="a learned DMP (JSON)")
    parser.add_argument(
        "--perturb",
        choices=("none", "setup"),
        default="setup",
        help="setup: the setup's pushes/offsets (with --dmp: Setup 2's pushes); none: unperturbed",
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Setup 1 offsets")
    parser.add_argument("--trials", type=int, default=100, help="Setup 1 releases (default 100)")
    parser.add_argument("--trial", type=int, default=0, help="Setup 1 trial to draw and write")
    parser.add_argument("--demo", type=Path, help="demonstration, for --dmp figures and errors")
    parser.add_argument("--duration", type=float, help="simulated time [s] (default: automatic)")
    parser.add_argument("--dt", type=float, default=0.004, help="control period [s] (0.004)")
    parser.add_argument(
        "--threshold", type=float, default=1e-3, help="convergence threshold on each ξ norm"
    )


def _fail(message: str) -> int:
    print(f"egm-dmp simulate: error: {message}", file=sys.stderr)
    return 2


def _endpoint_errors(series: Any) -> tuple[float, float]:
    from egm_dmp.dmp import quaternion as quat

    pos = float(np.linalg.norm(series.y_a[-1] - series.goal_position))
    rot = float(np.linalg.norm(quat.difference(series.q_a[-1], series.goal_orientation)))
    return pos, rot


def _trial_summary(series: Any, threshold: float) -> dict[str, Any]:
    from egm_dmp.offline import simulator as offline

    finals = offline.final_norms(series)
    worst = max(finals, key=lambda k: finals[k])
    pos, rot = _endpoint_errors(series)
    return {
        "duration": float(series.t[-1]),
        "ticks": len(series.t) - 1,
        "final_pos_error_to_goal_m": pos,
        "final_rot_error_to_goal_rad": rot,
        "final_norms": finals,
        "worst_final_component": worst,
        "max_tau_ratio": float(np.max(series.tau_a) / series.tau),
        "max_qc_step": series.max_qc_step(),
        "converged": offline.converged(series, threshold),
    }


def _reproduction(series: Any, demo: tuple[np.ndarray, ...]) -> dict[str, float]:
    from egm_dmp.dmp import quaternion as quat

    t_d, p_d, q_d = demo
    q_d = quat.make_continuous(q_d)
    mask = series.t <= t_d[-1]
    ts = series.t[mask]
    p_i = np.column_stack([np.interp(ts, t_d, p_d[:, j]) for j in range(3)])
    idx = np.clip(np.searchsorted(t_d, ts), 0, len(t_d) - 1)
    pos = np.linalg.norm(series.y_c[mask] - p_i, axis=1)
    rot = [quat.so3_angle(a, b) for a, b in zip(series.q_c[mask], q_d[idx], strict=True)]
    return {"max_pos_error_m": float(np.max(pos)), "max_rot_error_rad": float(np.max(rot))}


def _write_outputs(out: Path, series: Any, demo_q: np.ndarray | None, title: str) -> list[Path]:
    from egm_dmp.dmp import trajectory_io
    from egm_dmp.offline import figures

    out.mkdir(parents=True, exist_ok=True)
    trajectory_io.write_columns_csv(out / "trajectory.csv", series.columns())
    return [
        figures.plot_state_norms(series, out / "state_norms.png", title=title),
        figures.plot_quaternion_spheres(
            series, out / "quaternion_spheres.png", demo_quaternions=demo_q, title=title
        ),
    ]


def _print_summary(label: str, s: dict[str, Any], threshold: float) -> None:
    print(f"{label}: {s['duration']:.2f} s simulated ({s['ticks']} ticks)")
    print(
        f"  final error to goal: {s['final_pos_error_to_goal_m'] * 1e3:.4f} mm, "
        f"{s['final_rot_error_to_goal_rad']:.2e} rad; largest final xi component "
        f"{s['worst_final_component']} = {s['final_norms'][s['worst_final_component']]:.2e}"
    )
    print(f"  max tau_a/tau: {s['max_tau_ratio']:.2f}; max |q_c step|: {s['max_qc_step']:.2e}")
    print(f"  converged (every xi norm < {threshold:g}): {'yes' if s['converged'] else 'no'}")


def _run_setup1(args: argparse.Namespace) -> int:
    from egm_dmp.dmp import quaternion as quat
    from egm_dmp.offline import setups

    if args.trials < 1 or not 0 <= args.trial < args.trials:
        return _fail(
            f"need --trials >= 1 and 0 <= --trial < --trials, got {args.trials}, {args.trial}"
        )
    kwargs = {} if args.duration is None else {"duration": args.duration}
    trials = setups.setup1_trials(args.trials, args.seed, **kwargs)
    summaries = []
    drawn = None
    for k, trial in enumerate(trials):
        series = trial.run(perturb=args.perturb == "setup", dt=args.dt)
        s = _trial_summary(series, args.threshold)
        s["offset_m"] = float(np.linalg.norm(trial.robot.y - trial.params.goal_position))
        s["offset_rad"] = float(
            np.linalg.norm(quat.difference(trial.robot.q, trial.params.goal_orientation))
        )
        summaries.append(s)
        if k == args.trial:
            drawn = (trial, series)
    assert drawn is not None
    figs = _write_outputs(args.out, drawn[1], None, drawn[0].title)
    n_conv = sum(s["converged"] for s in summaries)
    worst = max(max(s["final_norms"].values()) for s in summaries)
    _print_summary(f"setup 1, trial {args.trial}", summaries[args.trial], args.threshold)
    print(
        f"setup 1, all {len(summaries)} trials: offsets up to "
        f"{max(s['offset_m'] for s in summaries) * 1e3:.1f} mm and "
        f"{max(s['offset_rad'] for s in summaries):.3f} rad; converged {n_conv}/{len(summaries)}; "
        f"largest final xi norm {worst:.2e}"
    )
    (args.out / "summary.json").write_text(json.dumps({"setup": 1, "trials": summaries}, indent=1))
    print("figures: " + " ".join(str(f) for f in figs))
    return 0 if n_conv == len(summaries) else 1


def run(args: argparse.Namespace) -> int:
    """Simulate, write the outputs, print the summary. Returns the exit code."""
    from egm_dmp.commands.learn import read_demonstration
    from egm_dmp.dmp import primitive as dmp
    from egm_dmp.offline import setups
    from egm_dmp.offline import simulator as offline

    if not (args.dt > 0.0) or (args.duration is not None and not args.duration > 0.0):
        return _fail("--dt and --duration must be positive")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _fail(f"--out {args.out}: cannot create the directory ({exc.strerror})")
    try:
        if args.setup == 1:
            return _run_setup1(args)
        demo = None
        if args.setup is not None:
            setup = setups.get_setup(args.setup)
            perturbed = args.perturb == "setup"
            series = setup.run(perturb=perturbed, dt=args.dt, duration=args.duration)
            demo, title, label = setup.demo, setup.title, f"setup {args.setup}"
        else:
            params = dmp.load(args.dmp)
            if args.demo is not None:
                demo = read_demonstration(args.demo)
            perturbed = args.perturb == "setup"
            duration = (
                setups.default_duration(params, perturbed=perturbed)
                if args.duration is None
                else args.duration
            )
            series = offline.simulate(
                params,
                duration,
                disturbances=setups.scaled_pushes(params) if perturbed else (),
                dt=args.dt,
            )
            title = f"{args.dmp.name} ({'pushed' if perturbed else 'unperturbed'})"
            label = str(args.dmp)
    except offline.SimulationDivergedError as exc:
        print(f"egm-dmp simulate: diverged: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        raise  # the reader of the output went away: egm_dmp.cli ends quietly
    except (EgmDmpError, OSError) as exc:
        return _fail(str(exc))
    summary = _trial_summary(series, args.threshold)
    if demo is not None and not perturbed:
        summary["reproduction"] = _reproduction(series, demo)
    figs = _write_outputs(args.out, series, None if demo is None else demo[2], title)
    _print_summary(label, summary, args.threshold)
    if "reproduction" in summary:
        rep = summary["reproduction"]
        print(
            f"  y_c, q_c against the demonstration: max {rep['max_pos_error_m'] * 1e3:.3f} mm, "
            f"{rep['max_rot_error_rad']:.2e} rad"
        )
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print("figures: " + " ".join(str(f) for f in figs))
    print("command: egm-dmp simulate " + shlex.join(_argv(args)))
    return 0 if summary["converged"] else 1


def _argv(args: argparse.Namespace) -> list[str]:
    out = ["--setup", str(args.setup)] if args.setup is not None else ["--dmp", str(args.dmp)]
    out += ["--perturb", args.perturb, "--out", str(args.out)]
    if args.demo is not None:
        out += ["--demo", str(args.demo)]
    return out
