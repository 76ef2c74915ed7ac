"""The README's walkthrough "From demonstration to execution", on the simulator, run line
by line exactly as it stands in the README: record a lead-through, learn it, run it on
command to a moved goal.

The block is read from README.md (the fenced block of that section that starts egm-sim),
so the README cannot drift from what works. It runs in a scratch directory that links the
repository's ``examples/``, with this interpreter's ``egm-dmp`` and ``egm-sim`` first on
``PATH``, and uses the ports the README names.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from processes import REPO

from egm_dmp.dmp import primitive as dmp

pytestmark = pytest.mark.timeout(300)

SECTION = "## From demonstration to execution"


def walkthrough() -> list[str]:
    """The simulator block of the README's walkthrough, one command a line."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text[text.index(SECTION) :]
    section = section[: section.index("\n## ", len(SECTION))]
    blocks = re.findall(r"^```\n(.*?)^```", section, flags=re.S | re.M)
    simulated = [b for b in blocks if "egm-sim" in b]
    assert len(simulated) == 1, "the walkthrough has one simulator block"
    return [line for line in simulated[0].splitlines() if line.strip()]


def test_the_readme_walkthrough_runs_as_written(tmp_path: Path) -> None:
    lines = walkthrough()
    assert any(line.startswith("egm-dmp learn ") for line in lines)
    (tmp_path / "examples").symlink_to(REPO / "examples")
    script = tmp_path / "walkthrough.sh"
    script.write_text("set -euo pipefail\n" + "\n".join(lines) + "\n", encoding="utf-8")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    done = subprocess.run(
        ["bash", str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    # What the walkthrough promised: a demonstration, a DMP named by its file, the arm at
    # the goal given on the command line.
    assert (tmp_path / "demo.mcap").stat().st_size > 0
    params = dmp.load(tmp_path / "library" / "handover.json")
    assert params.tau > 3.0  # the 4 s lead-through, not a fragment
    goal = re.search(r"--goal-position (\S+)", "\n".join(lines))
    assert goal is not None
    wanted = np.array([float(v) for v in goal.group(1).split(",")])
    position = re.search(r"position\s+\[([^\]]+)\] m", done.stdout)
    assert position is not None, done.stdout
    reached = np.array([float(v) for v in position.group(1).split(",")])
    assert np.linalg.norm(reached - wanted) < 2e-3
    assert "right: done" in done.stdout and "converged" in done.stdout
    # The two daemons' run summaries: record's, then run's, which converged.
    summaries = [json.loads(m) for m in re.findall(r"^\{\n.*?^\}$", done.stdout, re.S | re.M)]
    assert len(summaries) == 2
    assert "converged" in summaries[1]["modes_seen"]["right"]
    assert all(s["kernels"]["fallbacks"] == 0 for s in summaries)
