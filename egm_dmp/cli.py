"""The ``egm-dmp`` command line.

Each sub-command lives in its own module under :mod:`egm_dmp.commands`, with
two functions: ``register(parser)`` adds its arguments, and ``run(args)``
executes it and returns the process exit code. Modules are imported lazily,
so that ``egm-dmp learn`` does not pay for Pinocchio or MCAP imports.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from egm_dmp.system.command_line import ArgumentParser, quiet_broken_pipe

__all__ = ["COMMANDS", "INTERRUPTED_EXIT", "build_parser", "main"]

#: The exit code of a command interrupted by SIGINT before it could stop cleanly (the
#: shell's 128 + SIGINT).
INTERRUPTED_EXIT = 130

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "learn": ("egm_dmp.commands.learn", "learn a DMP from a demonstration (CSV or MCAP)"),
    "simulate": ("egm_dmp.commands.simulate", "offline closed-loop simulation (ideal robot)"),
    "bench": ("egm_dmp.commands.bench", "benchmark learning and the coupled step"),
    "run": ("egm_dmp.commands.run", "run the EGM daemon against a robot or egm-sim"),
    "record": ("egm_dmp.commands.record", "record a lead-through demonstration over EGM"),
    "identify": ("egm_dmp.commands.identify", "identify the joint friction of an arm over EGM"),
    "demo": ("egm_dmp.commands.demo", "run a paper setup on the bundled simulator"),
    "plot": ("egm_dmp.commands.plot", "paper-style figures from a session log"),
    "inspect": ("egm_dmp.commands.inspect", "summary of a session log"),
    "recover": ("egm_dmp.commands.recover", "recover a truncated session log"),
    "export": ("egm_dmp.commands.export", "write a session log as a rosbag2 (--rosbag2)"),
    "replay": ("egm_dmp.commands.replay", "serve a session log to Foxglove (--live)"),
    "bench-loop": ("egm_dmp.commands.bench_loop", "real-time latency benchmark against egm-sim"),
    "ctl": ("egm_dmp.commands.ctl", "send a command to a running daemon (start, goal, stop...)"),
    "warm-up": ("egm_dmp.commands.warm_up", "compile the numba kernels into the cache now"),
    "rws": ("egm_dmp.commands.rws", "run the controller over Robot Web Services (RAPID, motors)"),
}


def build_parser(selected: str | None) -> argparse.ArgumentParser:
    """The ``egm-dmp`` parser, with the arguments of the sub-command ``selected`` only."""
    parser = ArgumentParser(prog="egm-dmp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        cmd.set_defaults(_module=module_name)
        if name == selected:
            importlib.import_module(module_name).register(cmd)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``egm-dmp`` console script. Returns the exit code.

    A value may start with a minus sign (``--position -0.1,0.2,0.3``); output piped
    into a reader that stops early (``| head``) ends the command quietly.
    """
    args_list = list(sys.argv[1:] if argv is None else argv)

    name = args_list[0] if args_list and args_list[0] in COMMANDS else ""

    def execute() -> int:
        parser = build_parser(args_list[0] if args_list else None)
        args = parser.parse_args(args_list)
        module = importlib.import_module(args._module)
        code: int = module.run(args)
        return code

    try:
        return quiet_broken_pipe(execute)
    except KeyboardInterrupt:  # Ctrl-C before a command installed its own handling
        print(f"egm-dmp{' ' + name if name else ''}: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT


if __name__ == "__main__":
    raise SystemExit(main())
