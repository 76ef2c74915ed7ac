"""The lists in conftest.py name tests that exist (a renamed test would lose its mark)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import conftest

TESTS = Path(__file__).resolve().parents[2]


def _find(module: str) -> Path | None:
    found = sorted(TESTS.glob(f"**/{module}"))
    return found[0] if found else None


def test_every_listed_module_and_test_exists() -> None:
    for entry in conftest.E2E_TESTS | conftest.SLOW_TESTS:
        module, _, name = entry.partition("::")
        path = _find(module)
        assert path is not None, entry
        if str(path.parent) not in sys.path:  # a folder pytest has not collected from yet
            sys.path.insert(0, str(path.parent))
        assert callable(getattr(importlib.import_module(module[: -len(".py")]), name, None)), entry
