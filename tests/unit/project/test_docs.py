"""The README and docs/*.md name only files, tests and modules that exist, and state no
hand-written test counts (they go stale with the next test; pytest prints the real one)."""

from __future__ import annotations

import ast
import importlib.util
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: The repository's top-level folders whose paths the docs name.
TOP = (
    "egm_dmp",
    "tests",
    "scripts",
    "examples",
    "docs",
    "sim_server",
    "proto",
    "robot_description",
)

#: A repository path, in a code block or in prose: a top-level folder, then path characters
#: (globs and a pytest node id's ``::`` included; a single colon separates paths, as in
#: ``PYTHONPATH=tests/unit:tests/support``). Not inside a longer word or path, nor a URL's
#: path (``https://docs.foxglove.dev/docs/...``).
_PATH = re.compile(rf"(?<![\w/.-])(?:{'|'.join(TOP)})/(?:[\w./*?\[\]-]|::)*")
#: A relative link target of a Markdown link: ``[text](target)``.
_LINK = re.compile(r"\]\((?!https?:|mailto:|#)([^)\s]+)\)")
#: ``python -m MODULE``.
_MODULE = re.compile(r"python3? -m ([\w.]+)")
#: A stated number of tests: "1140 tests", "1 007 unit tests", "12 passed", "3 test cases".
_COUNT = re.compile(
    r"\b\d[\d,\u00a0\u202f ]*\s+"
    r"(?:(?:unit|end-to-end|e2e)\s+)?(?:tests?|test cases|passed|failed)\b"
)


def _text(doc: Path) -> str:
    return doc.read_text(encoding="utf-8")


def _named_paths(text: str) -> list[str]:
    """The repository paths ``text`` names, without trailing punctuation."""
    found = []
    for match in _PATH.finditer(text):
        path = match.group(0).rstrip(".,;:)")
        found.append(path)
    return found


@cache
def _defined_names(path: Path) -> frozenset[str]:
    """Top-level functions and classes of a Python file, and the methods of its classes as
    ``Class::method``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        if isinstance(node, ast.ClassDef):
            names |= {
                f"{node.name}::{item.name}"
                for item in node.body
                if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef)
            }
    return frozenset(names)


def _missing(path: str) -> str | None:
    """Why ``path`` (a file, directory, glob or pytest node id) is not in the repository."""
    file_part, _sep, node = path.partition("::")
    if any(ch in file_part for ch in "*?["):
        return None if list(ROOT.glob(file_part)) else "no file matches"
    target = ROOT / file_part
    if not target.exists():
        return "no such file or directory"
    if node:
        name = re.sub(r"\[.*\]$", "", node)  # a parametrization: test_x[case]
        if name not in _defined_names(target):
            return f"no {name} in {file_part}"
    return None


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_repository_path_a_doc_names_exists(doc: Path) -> None:
    text = _text(doc)
    wrong = {p: why for p in _named_paths(text) if (why := _missing(p)) is not None}
    for link in _LINK.findall(text):
        target = link.split("#")[0]
        if target and not (doc.parent / target).exists():
            wrong[link] = f"broken link from {doc.name}"
    assert not wrong, wrong


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_module_a_doc_runs_with_python_m_exists(doc: Path) -> None:
    modules = set(_MODULE.findall(_text(doc)))
    missing = {m for m in modules if m != "pytest" and importlib.util.find_spec(m) is None}
    assert not missing, missing


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_doc_states_a_test_count(doc: Path) -> None:
    counts = [m.group(0) for m in _COUNT.finditer(_text(doc))]
    assert not counts, f"{doc.name} states test counts {counts}; pytest prints the real one"


def test_the_checks_find_what_they_look_for() -> None:
    """The patterns on text that has every case: a stale path, a test id, a glob, a URL's
    path (not a repository path), counts and numbers that are not counts."""
    text = (
        "See `tests/test_daemon_e2e.py`, PYTHONPATH=tests/unit:tests/support and"
        " tests/unit/project/test_docs.py::test_no_doc_states_a_test_count,"
        " `tests/unit/daemon/test_d*.py`,"
        " https://docs.foxglove.dev/docs/visualization, and "
        "(`scripts/bench_cycle.py --json`). 1140 tests, 1 007 passed, 3 unit tests."
    )
    assert _named_paths(text) == [
        "tests/test_daemon_e2e.py",
        "tests/unit",
        "tests/support",
        "tests/unit/project/test_docs.py::test_no_doc_states_a_test_count",
        "tests/unit/daemon/test_d*.py",
        "scripts/bench_cycle.py",
    ]
    assert _missing("tests/test_daemon_e2e.py") is not None
    assert _missing("tests/unit/project/test_docs.py::test_no_doc_states_a_test_count") is None
    assert _missing("tests/unit/project/test_docs.py::test_that_is_not_there") is not None
    assert _missing("tests/unit/daemon/test_d*.py") is None
    assert _missing("tests/unit/daemon/test_zz*.py") is not None
    assert [m.group(0) for m in _COUNT.finditer(text)] == [
        "1140 tests",
        "1 007 passed",
        "3 unit tests",
    ]
    assert not list(_COUNT.finditer("100,000 inputs through the codec; the tests compare the two"))
