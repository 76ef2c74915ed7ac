"""Expected failures of every command end in one line on stderr and the documented exit
code, never a Python traceback: bad paths, bad numbers, addresses this machine cannot
bind, a reader that closes the pipe. Each case runs the real command as a process.
"""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from processes import REPO, egm_dmp, egm_sim

from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.record.recorder import SessionRecorder

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

#: An address of no machine (TEST-NET-1, RFC 5737): never one of this machine's.
FOREIGN = "192.0.2.1"
UNRESOLVABLE = "nonexistent.invalid"  # the .invalid domain never resolves (RFC 6761)


@dataclass(frozen=True)
class Case:
    """One failing command line; ``{tmp}``, ``{busy}``, ``{log}`` etc. are filled in."""

    argv: tuple[str, ...]
    code: int
    needle: str
    sim: bool = False  # egm-sim instead of egm-dmp
    only_line: bool = True  # the message is all of stderr (else its last line)
    no_log: str = ""  # this file must not exist afterwards


CASES: dict[str, Case] = {
    "run-bind-not-here": Case(
        ("run", "--config", "{bind_toml}", "--control", "off", "--log", "{log}"),
        2,
        f"egm-dmp run: arms.right.bind = '{FOREIGN}': cannot bind {FOREIGN}:0: ",
        no_log="{log}",
    ),
    "run-port-in-use": Case(
        ("run", "--arm", "right", "--port", "{busy}", "--control", "off", "--log", "{log}"),
        2,
        "egm-dmp run: arms.right.port = {busy}: cannot bind 127.0.0.1:{busy}: ",
        no_log="{log}",
    ),
    "run-control-not-here": Case(
        ("run", "--config", "{control_toml}", "--arm", "right", "--port", "0"),
        2,
        f"egm-dmp run: control.address = '{FOREIGN}:6600': cannot bind {FOREIGN}:6600: ",
    ),
    "run-control-in-use": Case(
        ("run", "--arm", "right", "--port", "0", "--control", "127.0.0.1:{busy}"),
        2,
        "egm-dmp run: control.address = '127.0.0.1:{busy}': cannot bind 127.0.0.1:{busy}: ",
    ),
    "run-robot-unresolvable": Case(
        ("run", "--arm", "right", "--port", "0", "--control", "off", "--robot", UNRESOLVABLE),
        2,
        f"egm-dmp run: arms.right.robot = '{UNRESOLVABLE}': ",
    ),
    "run-netft-unresolvable": Case(
        ("run", "--config", "{netft_toml}", "--arm", "right", "--port", "0"),
        2,
        f"egm-dmp run: wrench.netft.address = '{UNRESOLVABLE}': does not resolve",
        no_log="{log}",
    ),
    "run-refused-realtime": Case(
        ("run", "--config", "{enforce_toml}", "--arm", "right", "--port", "0", "--log", "{log}"),
        2,
        "egm-dmp run: realtime.policy = 'enforce': ",
        only_line=False,  # the start-up lines come first
        no_log="{log}",
    ),
    "run-log-dir-missing": Case(
        ("run", "--arm", "right", "--port", "0", "--log", "{tmp}/no/such/dir/s.mcap"),
        2,
        "egm-dmp run: --log = '{tmp}/no/such/dir/s.mcap': its directory does not exist",
    ),
    "record-bind-not-here": Case(
        ("record", "--port", "0", "--bind", FOREIGN, "-o", "{log}"),
        2,
        f"egm-dmp record: arms.right.bind = '{FOREIGN}': cannot bind {FOREIGN}:0: ",
        no_log="{log}",
    ),
    "record-output-is-a-directory": Case(
        ("record", "--port", "0", "-o", "{tmp}/directory.mcap"),
        2,
        "egm-dmp record: -o = '{tmp}/directory.mcap': is a directory",
    ),
    "identify-bind-not-here": Case(
        ("identify", "--port", "0", "--bind", FOREIGN, "-o", "{tmp}/f.toml", "--quiet"),
        2,
        f"egm-dmp identify: arms.right.bind = '{FOREIGN}': cannot bind {FOREIGN}:0: ",
    ),
    "identify-output-is-a-directory": Case(
        ("identify", "--port", "0", "-o", "{tmp}", "--quiet"),
        2,
        "egm-dmp identify: -o = '{tmp}': is a directory",
    ),
    "simulate-out-is-a-file": Case(
        ("simulate", "--setup", "2", "--out", "{file}"),
        2,
        "egm-dmp simulate: error: --out {file}: cannot create the directory",
    ),
    "plot-output-is-a-file": Case(
        ("plot", "{session}", "-o", "{file}"),
        2,
        "egm-dmp plot: -o {file}: cannot create the directory",
    ),
    "inspect-negative-events": Case(
        ("inspect", "{session}", "--events", "-1"), 2, "egm-dmp inspect: --events must be >= 0"
    ),
    "replay-not-mcap": Case(
        ("replay", "{file}"), 2, "egm-dmp replay: {file}: cannot read: not a valid MCAP file"
    ),
    "replay-empty": Case(("replay", "{empty}"), 2, "egm-dmp replay: {empty}: cannot read: "),
    "demo-out-under-a-file": Case(
        ("demo", "--out", "{file}/demo", "--no-plots"),
        2,
        "egm-dmp demo: --out {file}/demo: cannot create",
    ),
    "bench-loop-json-out-is-a-directory": Case(
        ("bench-loop", "--json-out", "{tmp}", "--seconds", "1"),
        2,
        "egm-dmp bench-loop: error: --json-out: {tmp} is a directory",
    ),
    "sim-sensor-unresolvable": Case(
        ("--sensor", f"{UNRESOLVABLE}:6512", "--seconds", "0"),
        2,
        f"egm-sim: error: right.sensor = '{UNRESOLVABLE}:6512': does not resolve",
        sim=True,
    ),
    "sim-netft-not-here": Case(
        ("--netft", f"{FOREIGN}:0", "--seconds", "0"),
        2,
        f"egm-sim: error: netft = '{FOREIGN}:0': cannot bind {FOREIGN}:0: ",
        sim=True,
    ),
    "sim-netft-in-use": Case(
        ("--netft", "127.0.0.1:{busy}", "--seconds", "0"),
        2,
        "egm-sim: error: netft = '127.0.0.1:{busy}': cannot bind 127.0.0.1:{busy}: "
        "Address already in use",
        sim=True,
    ),
    "sim-epoch-nan": Case(
        ("--epoch", "nan", "--seconds", "0"),
        2,
        "egm-sim: error: epoch = nan: must be finite and >= 0",
        sim=True,
    ),
    "sim-epoch-negative": Case(
        ("--epoch", "-1e3", "--seconds", "0"),
        2,
        "egm-sim: error: epoch = -1000.0: must be finite and >= 0",
        sim=True,
    ),
    "sim-seconds-negative": Case(
        ("--seconds", "-1"), 2, "egm-sim: error: seconds = -1.0: must be finite and >= 0", sim=True
    ),
}


def _session_log(path: Path) -> Path:
    """A small complete session log: 50 holding cycles of the right arm."""
    recorder = SessionRecorder(path, metadata={"config": "{}"})
    t0 = time.monotonic_ns()
    for i in range(50):
        v = LAYOUT.new_buffer()
        v[LAYOUT.index("mode")] = Mode.HOLDING
        v[LAYOUT.index("cycle")] = i
        v[LAYOUT.slice("q_c")] = v[LAYOUT.slice("q_a")] = [1.0, 0.0, 0.0, 0.0]
        recorder.record_cycle(t0 + 4_000_000 * i, b"\x0a\x02\x08\x01", b"", v)
    stats = recorder.close()
    assert stats.written == 50 and not stats.last_error
    return path


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _session_log(tmp_path_factory.mktemp("log") / "session.mcap")


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A UDP port of 127.0.0.1 that another socket holds."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        yield int(sock.getsockname()[1])


def _fields(tmp: Path, session: Path, busy: int) -> dict[str, str]:
    (tmp / "bind.toml").write_text(f'[arms.right]\nport = 0\nbind = "{FOREIGN}"\n')
    (tmp / "control.key").write_text("key\n")
    (tmp / "control.toml").write_text(
        f'[control]\naddress = "{FOREIGN}:6600"\nkey_file = "{tmp / "control.key"}"\n'
    )
    (tmp / "netft.toml").write_text(
        f'[daemon]\nlog = "{tmp / "session.mcap"}"\n[control]\naddress = "off"\n'
        f'[wrench]\nsource = "netft"\n[wrench.netft]\naddress = "{UNRESOLVABLE}"\n'
    )
    # CPU 4095 exists on no machine this runs on: the request is refused at start-up.
    (tmp / "enforce.toml").write_text(
        '[realtime]\ncpu_affinity = [4095]\npolicy = "enforce"\n[control]\naddress = "off"\n'
    )
    (tmp / "a_file").write_text("not a directory, not a session log\n")
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "directory.mcap").mkdir()
    return {
        "tmp": str(tmp),
        "busy": str(busy),
        "log": str(tmp / "session.mcap"),
        "session": str(session),
        "file": str(tmp / "a_file"),
        "empty": str(tmp / "empty.mcap"),
        "bind_toml": str(tmp / "bind.toml"),
        "control_toml": str(tmp / "control.toml"),
        "netft_toml": str(tmp / "netft.toml"),
        "enforce_toml": str(tmp / "enforce.toml"),
    }


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_an_expected_failure_is_one_line_and_its_exit_code(
    case: Case, tmp_path: Path, session: Path, busy_port: int
) -> None:
    fields = _fields(tmp_path, session, busy_port)
    argv = [arg.format(**fields) for arg in case.argv]
    command = egm_sim(*argv) if case.sim else egm_dmp(*argv)
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=90)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == case.code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines, "no message on stderr"
    if case.only_line:
        assert len(lines) == 1, lines
    assert lines[-1].startswith(case.needle.format(**fields)), lines[-1]
    if case.no_log:
        assert not Path(case.no_log.format(**fields)).exists(), "a log of a daemon that never ran"


def test_learn_creates_the_output_directory(tmp_path: Path) -> None:
    from egm_dmp.dmp.trajectory_io import write_demo_csv
    from egm_dmp.offline.demos import synthetic_demo

    demo = tmp_path / "demo.csv"
    write_demo_csv(demo, *synthetic_demo(1.0, n=200, origin=(0.3, -0.2, 0.25)))
    output = tmp_path / "library" / "right" / "handover.json"
    proc = subprocess.run(
        egm_dmp("learn", str(demo), "-o", str(output)),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"learned {output}: 200 samples")
    from egm_dmp.dmp.primitive import load

    assert load(output).tau > 0.0


@pytest.mark.parametrize(
    "command",
    [
        ("inspect", "{session}"),
        ("recover", "{session}", "-o", "{tmp}/recovered.mcap"),
        ("sim", "--list-scenarios"),
    ],
    ids=["inspect", "recover", "egm-sim-list"],
)
def test_a_reader_that_closes_the_pipe_ends_the_command_quietly(
    command: tuple[str, ...], session: Path, tmp_path: Path
) -> None:
    """``egm-dmp inspect S.mcap | head``: the reader goes away before the output comes."""
    args = [arg.format(session=session, tmp=tmp_path) for arg in command]
    argv = egm_sim(*args[1:]) if args[0] == "sim" else egm_dmp(*args)
    proc = subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the command has written anything (it is still importing)
    err = proc.stderr.read()
    code = proc.wait(timeout=90)
    assert err == ""  # no traceback, no "Exception ignored ... BrokenPipeError"
    assert code == 1


def test_the_same_commands_print_in_full_into_an_open_pipe(session: Path) -> None:
    proc = subprocess.run(
        egm_dmp("inspect", str(session)), cwd=REPO, capture_output=True, text=True, timeout=90
    )
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout.startswith(f"file      {session}")
    assert "arm right: 50 cycles" in proc.stdout
