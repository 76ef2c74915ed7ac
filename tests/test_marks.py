"""The lists in conftest.py name tests that exist (a renamed test would lose its mark)."""

from __future__ import annotations

import importlib
from pathlib import Path

import conftest

TESTS = Path(__file__).resolve().parent


def test_every_listed_module_and_test_exists() -> None:
    for module in conftest.E2E_MODULES:
        assert (TESTS / module).is_file(), module
    for entry in conftest.E2E_TESTS | conftest.SLOW_TESTS:
        module, _, name = entry.partition("::")
        assert (TESTS / module).is_file(), entry
        assert callable(getattr(importlib.import_module(module[: -len(".py")]), name, None)), entry
