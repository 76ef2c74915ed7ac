"""The daemon stays readable: no module of ``egm_dmp/daemon`` over 400 lines and no
function over 60, so that each part (answering, waking, events, status, commands) can be
read on its own."""

from __future__ import annotations

import ast
from pathlib import Path

import egm_dmp.daemon

DAEMON = Path(egm_dmp.daemon.__file__).parent
MODULE_LINES = 400
FUNCTION_LINES = 60


def test_no_daemon_module_is_over_400_lines() -> None:
    long = {
        p.name: n
        for p in sorted(DAEMON.glob("*.py"))
        if (n := len(p.read_text().splitlines())) > MODULE_LINES
    }
    assert not long, long


def test_no_daemon_function_is_over_60_lines() -> None:
    long = {}
    for path in sorted(DAEMON.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno is not None
                if (n := node.end_lineno - node.lineno + 1) > FUNCTION_LINES:
                    long[f"{path.name}:{node.name}"] = n
    assert not long, long
