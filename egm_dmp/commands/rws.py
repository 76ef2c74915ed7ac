"""``egm-dmp rws``: run the controller from the PC over Robot Web Services.

::

    egm-dmp rws [--url URL] [--user U] [--password-file F] [--rws-version 1|2]
                [--tasks T_ROB_L,T_ROB_R] [--timeout S]
                status [--json] | motors on|off | start | stop | pp-to-main
                | log [--limit N] [--follow] | signal NAME [VALUE]

The URL comes from ``--url`` or ``EGM_DMP_RWS_URL``; the password from ``--password-file``
or ``EGM_DMP_RWS_PASSWORD`` (never from the command line), else the factory default. A
refusal is one line on standard error that says what the operator must do; exit code 1
for a refused or failed call, 2 for a usage error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from egm_dmp.rws import RwsClient

__all__ = ["register", "run"]

#: The environment variables the command reads.
URL_ENV = "EGM_DMP_RWS_URL"
PASSWORD_ENV = "EGM_DMP_RWS_PASSWORD"


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp rws``."""
    # No abbreviations: ``--password SECRET`` must be an error, not a file name.
    parser.allow_abbrev = False
    parser.add_argument("--url", help=f"http://HOST[:PORT] or https://... (or ${URL_ENV})")
    parser.add_argument("--user", default="Default User", help="RWS user (Default User)")
    parser.add_argument(
        "--password-file", metavar="FILE", help=f"file holding the password (or ${PASSWORD_ENV})"
    )
    parser.add_argument(
        "--rws-version",
        type=int,
        choices=(1, 2),
        help="1 (IRC5, RobotWare 6) or 2 (OmniCore); default: https means 2, http means 1",
    )
    parser.add_argument(
        "--tasks", default="T_ROB_L,T_ROB_R", help="motion tasks to start (T_ROB_L,T_ROB_R)"
    )
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds per HTTP call (2)")
    sub = parser.add_subparsers(dest="rws_command", metavar="ACTION", required=True)
    status = sub.add_parser("status", help="operating mode, motors, RAPID, tasks")
    status.add_argument("--json", action="store_true", help="one JSON object")
    motors = sub.add_parser("motors", help="switch the motors on or off")
    motors.add_argument("state", choices=("on", "off"))
    sub.add_parser("start", help="start RAPID (all configured tasks together)")
    sub.add_parser("stop", help="stop RAPID")
    sub.add_parser("pp-to-main", help="move the program pointer to main")
    log = sub.add_parser("log", help="the event log, newest first")
    log.add_argument("--limit", type=int, default=20, help="entries (20)")
    log.add_argument("--follow", action="store_true", help="keep printing new entries")
    log.add_argument("--interval", type=float, default=1.0, help=argparse.SUPPRESS)
    signal = sub.add_parser("signal", help="read or write an IO signal")
    signal.add_argument("name")
    signal.add_argument("value", nargs="?")


def read_password(path: str | None) -> str:
    """The RWS password: the file's first line, else ``$EGM_DMP_RWS_PASSWORD``, else ``robotics``.

    Raises:
        OSError: The file cannot be read.
    """
    if path:
        with open(path, encoding="utf-8") as f:
            return f.readline().rstrip("\r\n")
    return os.environ.get(PASSWORD_ENV, "robotics")


def run(args: argparse.Namespace) -> int:
    """Run one RWS action. Exit code 0, 1 (refused or failed), or 2 (usage)."""
    from egm_dmp.rws import RwsClient, RwsError

    name = "egm-dmp rws"
    url = args.url or os.environ.get(URL_ENV)
    if not url:
        print(f"{name}: error: give --url URL or set {URL_ENV}", file=sys.stderr)
        return 2
    try:
        password = read_password(args.password_file)
    except OSError as exc:
        print(f"{name}: error: password file: {exc.strerror or exc}", file=sys.stderr)
        return 2
    tasks = [t for t in args.tasks.split(",") if t]
    try:
        client = RwsClient(
            url,
            user=args.user,
            password=password,
            version=args.rws_version,
            timeout=args.timeout,
            tasks=tasks,
        )
    except ValueError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        with client:
            return _action(client, args)
    except RwsError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _action(client: RwsClient, args: argparse.Namespace) -> int:
    cmd = args.rws_command
    if cmd == "status":
        st = client.status()
        if args.json:
            doc = {
                "url": client.url,
                "version": client.version,
                "opmode": st.opmode,
                "ctrlstate": st.ctrlstate,
                "execution": st.execution,
                "tasks": [
                    {"name": t.name, "active": t.active, "excstate": t.excstate} for t in st.tasks
                ],
            }
            print(json.dumps(doc))
        else:
            print(f"controller {client.url} (RWS {client.version}.0)")
            print(f"  operating mode  {st.opmode}")
            print(f"  motors          {st.ctrlstate}")
            print(f"  RAPID           {st.execution}")
            for t in st.tasks:
                print(f"  task {t.name:<10} {'active' if t.active else 'inactive'}, {t.excstate}")
    elif cmd == "motors":
        client.motors(args.state == "on")
        print(f"motors {args.state}")
    elif cmd == "start":
        client.start()
        print(f"RAPID started ({', '.join(client.tasks)})")
    elif cmd == "stop":
        client.stop()
        print("RAPID stopped")
    elif cmd == "pp-to-main":
        client.pp_to_main()
        print("program pointer at main")
    elif cmd == "log":
        seen = 0
        entries = client.elog(limit=max(1, args.limit))
        for e in reversed(entries) if args.follow else entries:
            print(f"{e.seqnum:>6} {e.tstamp} {e.severity:<7} {e.code:>6} {e.title}")
            seen = max(seen, e.seqnum)
        while args.follow:
            time.sleep(args.interval)
            for e in reversed(client.elog(limit=max(1, args.limit))):
                if e.seqnum > seen:
                    print(f"{e.seqnum:>6} {e.tstamp} {e.severity:<7} {e.code:>6} {e.title}")
                    seen = e.seqnum
            sys.stdout.flush()
    elif cmd == "signal":
        if args.value is not None:
            client.set_signal(args.name, args.value)
        print(f"{args.name} = {client.signal(args.name)}")
    return 0
