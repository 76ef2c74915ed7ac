"""The daemon's kernel loader and the cache marker, in process (the compiler process itself
and the daemon's start are end-to-end tests: tests/e2e/test_first_contact.py)."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from egm_dmp.control import compiled as control_compiled
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp import jit
from egm_dmp.errors import KernelFallbackError
from egm_dmp.robot import compiled as robot_compiled

#: Every kernel of the package, layer by layer.
PACKAGE_KERNELS = (*dmp_compiled.KERNELS, *robot_compiled.KERNELS, *control_compiled.KERNELS)


@pytest.fixture(autouse=True)
def _restore_switches() -> Iterator[None]:
    """Every test leaves the process's kernel switches as it found them."""
    use, inline, fallbacks = jit.use_compiled, jit.inline_compile, jit.FALLBACKS
    jit.FALLBACKS = jit.FallbackCounter()
    try:
        yield
    finally:
        jit.use_compiled, jit.inline_compile, jit.FALLBACKS = use, inline, fallbacks


@pytest.fixture
def marker_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The marker goes to a scratch NUMBA_CACHE_DIR (the kernels of this process stay
    where numba cached them when it loaded them)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_compile_into_cache_writes_a_marker_that_says_warm(marker_dir: Path) -> None:
    report = jit.compile_into_cache()
    assert set(jit.kernels()) == set(PACKAGE_KERNELS)
    assert report.kernels == len(PACKAGE_KERNELS)
    assert report.cached and report.marker is not None
    marker = Path(report.marker)
    assert marker.parent == marker_dir and marker.name.startswith("egm-dmp-kernels-")
    files = json.loads(marker.read_text())["index_files"]
    assert len(files) == len(PACKAGE_KERNELS) and all(Path(f).is_file() for f in files)
    assert all(f.endswith(".nbi") for f in files)
    assert jit.cache_is_warm()


def test_the_marker_is_not_trusted_when_anything_is_off(marker_dir: Path) -> None:
    jit.compile_into_cache()
    marker = jit.cache_marker()
    files = json.loads(marker.read_text())["index_files"]
    for broken in (
        {"index_files": files[:-1]},  # a kernel missing
        {"index_files": [*files[:-1], str(marker_dir / "gone.nbi")]},  # an index gone
        {"index_files": "not a list"},
        {"files": files},
    ):
        marker.write_text(json.dumps(broken))
        assert not jit.cache_is_warm(), broken
    marker.write_text("{not json")
    assert not jit.cache_is_warm()
    marker.unlink()
    assert not jit.cache_is_warm()


def test_the_fingerprint_follows_the_cache_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "a"))
    a = jit.cache_marker()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "b"))
    b = jit.cache_marker()
    assert a.name != b.name and a.parent != b.parent
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jit.cache_marker().parent == tmp_path / "xdg" / "egm-dmp"


def test_a_fallback_is_counted_and_logged_once_per_kernel(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(jit.FALLBACK_ENV_VAR, "count")
    counter = jit.FallbackCounter()
    with caplog.at_level(logging.WARNING, logger="egm_dmp.dmp.jit"):
        for _ in range(3):
            counter.note("_ik", TypeError("first"))
        counter.note("_tick", TypeError("other"))
    assert counter.total == 4
    assert counter.by_kernel == {"_ik": 3, "_tick": 1}
    assert counter.causes == {"_ik": "TypeError('first')", "_tick": "TypeError('other')"}
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and "_ik" in lines[0] and "'first'" in lines[0]
    monkeypatch.setenv(jit.FALLBACK_ENV_VAR, "raise")
    with pytest.raises(KernelFallbackError) as raised:
        counter.note("_ik", TypeError("again"))
    assert raised.value.kernel == "_ik" and counter.total == 5


def test_no_inline_compile_makes_an_unloaded_kernel_a_type_error() -> None:
    kernel = jit.Kernel(lambda x: x, "f8(f8)")
    try:
        jit.inline_compile = False
        with pytest.raises(TypeError, match="not loaded in this process"):
            kernel.fn(1.0)
        assert not kernel.compiled
    finally:
        jit._REGISTRY.remove(kernel)


def test_in_process_the_loader_compiles_at_once_and_runs_compiled() -> None:
    loader = KernelLoader(background=False)
    loader.select()
    line = loader.begin()
    assert line.startswith("kernels: compiled, ready in ")
    assert loader.path == "compiled" and jit.use_compiled
    assert loader.compile_seconds is not None and loader.compile_seconds >= 0.0
    assert not loader.compiling and not loader.pending and loader.fileno() is None
    loader.cycles_compiled, loader.cycles_reference = 7, 3
    assert loader.summary() == {
        "path": "compiled",
        "cycles_compiled": 7,
        "cycles_reference": 3,
        "fallbacks": 0,
        "compile_seconds": loader.compile_seconds,
    }


def test_in_the_background_a_warm_cache_is_loaded_before_the_sockets(marker_dir: Path) -> None:
    """A warm cache is loaded in select() (the daemon calls it before binding the arms'
    ports); nothing is pending, no compiler runs, and nothing compiles on a first call."""
    jit.compile_into_cache()
    jit.use_compiled = False
    loader = KernelLoader(background=True)
    loader.select()
    assert jit.use_compiled and not jit.inline_compile
    assert loader.load_seconds is not None and loader.compile_seconds is None
    assert not loader.pending and not loader.compiling
    assert loader.begin().startswith("kernels: compiled, loaded from the cache in ")
    assert loader.load_if_idle(True) is None


def test_pending_kernels_are_loaded_only_when_idle_and_still_cached(marker_dir: Path) -> None:
    """After the compiler reported a filled cache: not while a session runs; when idle,
    loaded once; a cache that changed meanwhile keeps the reference."""
    jit.compile_into_cache()
    loader = KernelLoader(background=True)
    jit.use_compiled = False
    loader._output = b'{"kernels": 6, "seconds": 1.0, "cached": true}\n'
    loader._finished(0)
    assert loader.pending
    assert loader.load_if_idle(False) is None and not jit.use_compiled  # a session: not now
    line = loader.load_if_idle(True)
    assert line is not None and line.startswith("kernels: compiled, loaded in ")
    assert jit.use_compiled and not loader.pending
    assert loader.load_if_idle(True) is None  # once
    jit.use_compiled = False
    loader._finished(0)
    jit.cache_marker().unlink()
    assert "staying on the reference" in (loader.load_if_idle(True) or "")
    assert not jit.use_compiled


@pytest.mark.parametrize(
    ("code", "output", "expected", "pending"),
    [
        (0, '{"kernels": 6, "seconds": 8.5, "cached": true}\n', "compiled in 8.5 s", True),
        (0, '{"kernels": 6, "seconds": 8.5, "cached": false}\n', "no writable cache", False),
        (1, '{"error": "RuntimeError: boom"}\n', "exit code 1: RuntimeError: boom", False),
        (-9, "", "exit code -9", False),
        (0, "garbage\n", "failed (exit code 0)", False),
    ],
    ids=["cached", "not-cached", "error", "killed", "garbage"],
)
def test_what_the_compiler_said_decides_what_follows(
    code: int, output: str, expected: str, pending: bool
) -> None:
    loader = KernelLoader(background=True)
    loader._output = output.encode()
    line = loader._finished(code)
    assert expected in line
    assert loader.pending is pending
    if pending:
        assert loader.compile_seconds == 8.5
    elif code != 0 or "error" in output:
        assert "staying on the Python reference path" in line


def test_without_compiled_kernels_the_loader_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit, "_SELECTED", False)
    loader = KernelLoader(background=True)
    loader.select()
    assert not jit.use_compiled
    assert loader.begin() == "kernels: Python reference path (EGM_DMP_KERNELS=reference)"
    assert not loader.compiling and not loader.pending
    monkeypatch.setattr(jit, "_SELECTED", True)
    monkeypatch.setattr(jit, "_NUMBA_FOUND", False)
    assert jit.reference_reason() == "numba is not installed"
