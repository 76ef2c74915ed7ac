"""The README's "Python API" section runs as written: its ```python blocks, in order, are
one script, run in a fresh directory with its own interpreter, against a real egm-sim."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.dmp.primitive import load
from egm_dmp.record.reader import read_session

README = Path(__file__).resolve().parents[2] / "README.md"

pytestmark = pytest.mark.timeout(180)


def _section(text: str, title: str) -> str:
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end >= 0 else len(text)]


def _python_blocks(section: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", section, flags=re.DOTALL | re.MULTILINE)


def test_the_python_api_section_runs_and_reaches_the_goal(tmp_path: Path) -> None:
    blocks = _python_blocks(_section(README.read_text(encoding="utf-8"), "Python API"))
    script = "\n".join(blocks)
    for call in ("egm_dmp.learn(", "egm_dmp.simulate(", "egm_dmp.Daemon(", "read_session("):
        assert call in script, call
    (tmp_path / "api.py").write_text(script, encoding="utf-8")
    # egm-sim is the console script installed next to this interpreter.
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    proc = subprocess.run(
        [sys.executable, "api.py"],
        cwd=tmp_path,
        env={**os.environ, "PATH": path},
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert proc.returncode == 0, proc.stderr
    # The script has no __main__ guard: it ran once (the log writer never imports it).
    assert "__main__" not in script
    assert proc.stdout.count("offline: ") == 1, proc.stdout
    assert "daemon: {'right': 1251}" in proc.stdout, proc.stdout  # 5 s at 250 Hz, each answered
    assert re.search(r"^log: 1251 cycles, ", proc.stdout, flags=re.MULTILINE), proc.stdout

    # What the script left behind is what it claims.
    params = load(tmp_path / "dmp.json")
    assert np.allclose(params.goal_position, [0.30, -0.20, 0.25], atol=1e-6)
    right = read_session(tmp_path / "session.mcap").telemetry["right"]
    assert len(right) == 1251
    assert np.linalg.norm(right.series("y_a")[-1] - params.goal_position) < 1e-3
    assert (right.series("mode") >= 2).any()  # it ran the DMP, not only held
