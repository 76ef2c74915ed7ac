"""Compiled kernels: numba, explicit signatures, an on-disk cache, and a way back to Python.

The control cycle's arithmetic on a few 3-, 6- and 7-vectors costs far more in Python
and NumPy call overhead than in floating-point work, so its hot parts exist twice: a
readable reference in Python/NumPy, and a compiled twin (``egm_dmp.dmp.compiled``,
``egm_dmp.robot.compiled``) that states the same operations in the same order, so that
both give the same numbers (the tests hold them to 1e-12 relative; in practice they
agree to the last bit or two).

* **Explicit signatures, compiled on demand.** A :class:`Kernel` compiles (or loads from
  the cache) the moment it is first called, or when :meth:`Kernel.compile` is called;
  the daemon does the latter for every kernel before its first cycle
  (``egm_dmp.control.compiled.warm_up``, which covers every layer's kernels; the robot
  and dmp layers' also prime the argument conversions, :meth:`Kernel.prime`), so no
  cycle waits for the compiler. Arguments are declared as
  read-only arrays of any layout, so one machine-code version takes writable and
  read-only, contiguous and strided float64 vectors alike; anything else is a
  ``TypeError`` (on which the callers run the Python code instead), never a second
  compilation in the middle of a run.
* **Cache.** ``cache=True``: numba keeps the machine code next to the source in
  ``__pycache__``, or, where that directory is not writable (a read-only
  site-packages), in the user's cache (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``);
  the environment variable ``NUMBA_CACHE_DIR`` chooses the directory instead (numba
  skips it when it is not writable). When no directory is writable, the kernels are
  compiled without a cache, at every start.
* **No threads, strict IEEE.** ``nogil`` (the GIL is released inside a kernel, which
  costs nothing and harms nothing), ``fastmath=False`` (no reassociation, no fused
  multiply-add), never ``parallel``.
* **Memory.** Importing numba maps LLVM (``libllvmlite.so``, about 180 MB) and its
  start-up touches most of it, about 100 MB of resident pages that a process which only
  runs already-compiled kernels never executes again. :func:`release_compiler_pages`
  (called by ``warm_up``) asks Linux to reclaim them (``madvise(MADV_PAGEOUT)`` on that
  library's read-only mappings: nothing is lost, a page needed later is read back in).
  What counts for the machine is the peak, though: a process that only loads cached
  kernels brings numba's code generator up first (:func:`start_code_generator`), in
  steps with those pages released after each, and without SciPy's BLAS (which numba
  imports only to offer ``np.dot`` and ``np.linalg``; no kernel here uses them).
* **The reference path.** ``EGM_DMP_KERNELS=reference`` in the environment of the
  process makes every caller use the Python/NumPy reference instead of the kernels
  (for debugging; it is read once, at import). So does a missing numba
  (:func:`reference_reason` says which). :data:`use_compiled` is the switch the callers
  read at each call: the daemon starts on the reference and sets it once the kernels
  are loaded (``egm_dmp.daemon.kernels``).
* **Fallbacks are bugs.** A caller runs a kernel through :meth:`Kernel.call`; when the
  compiled call raises ``TypeError`` (arguments it was not compiled for), the caller
  takes the reference code for that call, and the fallback is counted
  (:data:`FALLBACKS`) and logged once per kernel with its cause.
  ``EGM_DMP_KERNEL_FALLBACK=raise`` makes it raise
  :class:`~egm_dmp.errors.KernelFallbackError` instead (the test suite sets it, so that
  a kernel that stops being called fails the tests).
* **Knowing the cache is warm without numba.** :func:`compile_into_cache` (the
  daemon's compiler process and ``egm-dmp warm-up``) writes a marker that names the
  cache's index files under a fingerprint of the sources, numba and Python;
  :func:`cache_is_warm` checks it without importing numba, so that a daemon loads the
  kernels at start only when that costs a load, never a compilation.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import logging
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from egm_dmp.errors import KernelFallbackError

__all__ = [
    "ENV_VAR",
    "FALLBACK",
    "FALLBACKS",
    "FALLBACK_ENV_VAR",
    "CacheReport",
    "FallbackCounter",
    "Kernel",
    "assemble",
    "cache_is_warm",
    "cache_marker",
    "compile_all",
    "compile_into_cache",
    "kernels",
    "reference_reason",
    "release_compiler_pages",
    "start_code_generator",
    "use_compiled",
]

_LOG = logging.getLogger(__name__)

#: The environment variable that selects ``compiled`` (default) or ``reference``.
ENV_VAR = "EGM_DMP_KERNELS"


def _choice() -> bool:
    value = os.environ.get(ENV_VAR, "compiled").strip().lower()
    if value not in ("compiled", "reference", ""):
        raise ValueError(f"{ENV_VAR} must be 'compiled' or 'reference', got {value!r}")
    return value != "reference"


_NUMBA_FOUND = importlib.util.find_spec("numba") is not None
_SELECTED = _choice()


def reference_reason() -> str | None:
    """Why this process cannot use the compiled kernels at all, or None if it can."""
    if not _SELECTED:
        return f"{ENV_VAR}=reference"
    if not _NUMBA_FOUND:
        return "numba is not installed"
    return None


#: Whether the callers use the compiled kernels now: ``EGM_DMP_KERNELS`` is not
#: ``reference`` and numba is installed (without it, the Python code runs, as with
#: ``reference``). Read by the callers at each call; the daemon sets it False while its
#: kernels are being compiled in another process, and True once they are loaded.
use_compiled: bool = _SELECTED and _NUMBA_FOUND

#: Whether a kernel not yet loaded may be compiled (or loaded) on its first call. The
#: daemon sets it False: in its process a kernel is loaded only at a moment it chooses,
#: and a first call elsewhere is a fallback (a bug), never a stall of the loop.
inline_compile: bool = True

#: The environment variable that makes a fallback raise (``raise``) or count (default).
FALLBACK_ENV_VAR = "EGM_DMP_KERNEL_FALLBACK"

#: What :meth:`Kernel.call` returns when the compiled call fell back.
FALLBACK: Any = object()


@dataclass
class FallbackCounter:
    """Calls that fell back to the reference although the compiled kernel was selected.

    Attributes:
        total: All fallbacks so far, in this process.
        by_kernel: The same per kernel name.
        causes: The first cause seen per kernel (``repr`` of the exception).
    """

    total: int = 0
    by_kernel: dict[str, int] = field(default_factory=dict)
    causes: dict[str, str] = field(default_factory=dict)

    def note(self, kernel: str, exc: BaseException) -> None:
        """Count one fallback of ``kernel``; log the first one of each kernel; raise
        :class:`~egm_dmp.errors.KernelFallbackError` where fallbacks are fatal."""
        self.total += 1
        count = self.by_kernel.get(kernel, 0) + 1
        self.by_kernel[kernel] = count
        if count == 1:
            self.causes[kernel] = repr(exc)
            _LOG.warning(
                "compiled kernel %s fell back to the Python reference (a bug; counted, "
                "logged once): %r",
                kernel,
                exc,
                extra={"kind": "kernels"},
            )
        if os.environ.get(FALLBACK_ENV_VAR, "").strip().lower() == "raise":
            raise KernelFallbackError(kernel, exc) from exc


#: The fallbacks of this process.
FALLBACKS = FallbackCounter()


class Kernel:
    """A numba kernel compiled for one signature on first use (or on :meth:`compile`).

    Call it through :attr:`fn`: before compilation that is a stub which compiles and
    forwards; afterwards it is numba's dispatcher itself (no extra Python frame).

    Args:
        py_func: The function, at module level of its file (the cache needs that).
        signature: A numba signature string, e.g. ``"float64(float64[:], float64)"``.
        helpers: The module-level functions it calls, compiled with it.
        depends: Kernels it calls (by the name of their function in its module): they are
            compiled first and called as compiled, and their source files count for the
            cache (below).
        sources: Further files whose module-level constants it reads.

    numba's cache checks only the source file of the kernel itself. For a kernel with
    ``depends`` or ``sources``, a hash of those files is kept next to numba's cache index;
    when it differs (one of them changed), the cached machine code is dropped and the
    kernel compiled anew.
    """

    __slots__ = ("_depends", "_helpers", "_py_func", "_signature", "_sources", "fn")

    def __init__(
        self,
        py_func: Callable[..., Any],
        signature: str,
        helpers: tuple[Callable[..., Any], ...] = (),
        depends: tuple[Kernel, ...] = (),
        sources: tuple[str, ...] = (),
    ) -> None:
        self._py_func = py_func
        self._signature = signature
        self._helpers = helpers
        self._depends = depends
        self._sources = sources
        self.fn: Callable[..., Any] = self._first_call
        _REGISTRY.append(self)

    def dependency_files(self) -> tuple[str, ...]:
        """The other source files the compiled kernel depends on (sorted, no repeats)."""
        files = set(self._sources)
        for dep in self._depends:
            files.add(dep.source_file)
            files.update(dep.dependency_files())
        files.discard(self.source_file)
        return tuple(sorted(files))

    @property
    def name(self) -> str:
        """The Python name of the kernel."""
        return str(self._py_func.__name__)

    @property
    def compiled(self) -> bool:
        """Whether the machine code is loaded."""
        return self.fn != self._first_call

    def _first_call(self, *args: Any) -> Any:
        if not inline_compile:
            raise TypeError(f"kernel {self.name} is not loaded in this process")
        return self.compile()(*args)

    def call(self, *args: Any) -> Any:
        """The compiled kernel's result, or :data:`FALLBACK` when it refused the
        arguments (``TypeError``); the caller then runs the reference code. A fallback
        is a bug: counted in :data:`FALLBACKS`, logged once, fatal under
        ``EGM_DMP_KERNEL_FALLBACK=raise``."""
        try:
            return self.fn(*args)
        except TypeError as exc:
            FALLBACKS.note(self.name, exc)
            return FALLBACK

    @property
    def source_file(self) -> str:
        """The file that defines the kernel."""
        return str(self._py_func.__code__.co_filename)

    def index_file(self) -> str | None:
        """The path of numba's cache index of the compiled kernel; None before
        :meth:`compile` or when it could not be cached."""
        if not self.compiled:
            return None
        cache = getattr(self.fn, "_cache", None)
        path = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
        return None if path is None else str(path)

    def cache_hits(self) -> int:
        """How many of the kernel's signatures numba loaded from its cache."""
        stats = getattr(self.fn, "stats", None) if self.compiled else None
        hits = getattr(stats, "cache_hits", None)
        return int(sum(hits.values())) if hits else 0

    def compile(self) -> Callable[..., Any]:
        """Compile or load the kernel from the cache (once); returns the dispatcher."""
        if not self.compiled:
            import numba  # deferred: the reference path and the tools never pay for it

            namespace = self._py_func.__globals__
            for dep in self._depends:
                # Called by its module-level name: the compiled kernel itself, not a second
                # compilation of its function.
                namespace[dep.name] = dep.compile()
            for helper in self._helpers:
                # The kernel calls its helpers by their module-level names; numba needs them
                # compiled too. They are compiled as part of the kernel (or not at all when
                # the kernel comes from the cache).
                current = namespace[helper.__name__]
                if not isinstance(current, numba.core.registry.CPUDispatcher):
                    namespace[helper.__name__] = numba.njit(**_OPTIONS)(helper)
            signature = _signature(numba.types, self._signature)
            if self._depends or self._sources:
                fn = self._compile_with_dependencies(numba, signature)
            else:
                try:
                    fn = numba.njit(signature, cache=True, **_OPTIONS)(self._py_func)
                except RuntimeError:  # "cannot cache function ...: no locator available"
                    fn = numba.njit(signature, cache=False, **_OPTIONS)(self._py_func)
            self.fn = fn
        return self.fn

    def _compile_with_dependencies(self, numba: Any, signature: Any) -> Any:
        """Load from the cache unless a dependency changed since it was written (class
        docstring); else compile (and cache)."""
        try:
            fn = numba.njit(cache=True, **_OPTIONS)(self._py_func)
        except RuntimeError:  # no locator: no cache
            fn = numba.njit(cache=False, **_OPTIONS)(self._py_func)
        stamp_file: Path | None = None
        digest = ""
        index = getattr(
            getattr(getattr(fn, "_cache", None), "_cache_file", None), "_index_path", None
        )
        if index is not None:
            stamp_file = Path(f"{index}.deps")
            digest = _files_digest(self.dependency_files())
            try:
                current = stamp_file.read_text(encoding="ascii")
            except OSError:
                current = ""
            if current != digest:
                fn._cache.flush()  # the machine code may hold a changed helper: recompile
        fn.compile(signature)
        fn.disable_compile()
        if stamp_file is not None:
            with contextlib.suppress(OSError):  # not writable: compiled anew next time
                stamp_file.write_text(digest, encoding="ascii")
        return fn

    def prime(self) -> None:
        """Call the compiled kernel once per kind of argument it will meet, so that numba's
        dispatcher has looked up every argument conversion before the first real call
        (the first call with a new kind of array costs about half a millisecond).

        The arrays are empty or of an odd shape, C- and F-ordered, strided, writable and
        read-only; Python ints, floats and NumPy scalars stand for the scalars. Every
        kernel must therefore check its array sizes before it reads or writes one, and
        return at once when they are wrong.
        """
        import numpy as np

        fn = self.compile()
        tokens = _tokens(self._signature)

        def readonly(a: Any) -> Any:
            a = a.view()
            a.setflags(write=False)
            return a

        variants: list[dict[str, Any]] = [
            {"ro1": np.zeros(0), "ro2": np.zeros((0, 0)), "f8": 0.0, "i8": 0},
            {"ro1": readonly(np.zeros(0)), "ro2": readonly(np.zeros((0, 0))), "f8": 0},
            {"ro1": np.zeros(2)[::2], "ro2": np.zeros((2, 2), order="F"), "f8": np.float64(0)},
            {"ro1": readonly(np.zeros(2)[::2]), "ro2": readonly(np.zeros((3, 2), order="F"))},
            {"ro2": np.zeros((3, 4))[::2, ::2], "i8": np.int64(0)},
        ]
        for variant in variants:
            values = {**variants[0], "b1": False, **variant}
            args = []
            for token in tokens:
                if token == "w1":
                    args.append(np.zeros(0))
                elif token == "w2":
                    args.append(np.zeros((0, 0)))
                else:
                    args.append(values[token])
            fn(*args)


#: Every Kernel created so far, in any module (compile_all).
_REGISTRY: list[Kernel] = []


def _files_digest(paths: tuple[str, ...]) -> str:
    """A hash of the contents of ``paths`` (a missing file hashes as missing)."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.encode())
        try:
            digest.update(Path(path).read_bytes())
        except OSError:
            digest.update(b"missing")
    return digest.hexdigest()


def compile_all() -> int:
    """Compile or load every kernel created so far, whatever its layer (a module that
    defines kernels is covered once it is imported); returns their number.

    The layers' ``warm_up`` functions end with this, so that a kernel of a layer above
    the one whose ``warm_up`` was called is not left to its first call either.
    """
    for kernel in list(_REGISTRY):
        kernel.compile()
    return len(_REGISTRY)


def kernels() -> tuple[Kernel, ...]:
    """Every kernel created so far (the modules that define them are imported)."""
    return tuple(_REGISTRY)


@dataclass(frozen=True)
class CacheReport:
    """What :func:`compile_into_cache` did.

    Attributes:
        kernels: How many kernels were compiled or loaded.
        loaded: How many of them came from the cache (the rest were compiled).
        seconds: How long it took [s].
        cached: Whether every kernel is in numba's on-disk cache now (False: no
            writable cache directory, the kernels exist in this process only).
        marker: The marker file written (None when not cached).
    """

    kernels: int
    loaded: int
    seconds: float
    cached: bool
    marker: str | None


def cache_marker() -> Path:
    """The marker file for this installation (module docstring): in ``NUMBA_CACHE_DIR``
    when that is set, else in the user's cache directory; its name holds the fingerprint
    of the kernels' sources, numba and Python."""
    root = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if root:
        base = Path(root)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "egm-dmp"
    return base / f"egm-dmp-kernels-{_fingerprint()}.json"


def _fingerprint() -> str:
    """A hash of what decides whether numba's cache holds today's machine code."""
    from importlib import metadata

    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "none"
    parts = [sys.version, numba_version, os.environ.get("NUMBA_CACHE_DIR", "")]
    for kernel in sorted(_REGISTRY, key=lambda k: (k.source_file, k.name)):
        stamps = []
        for path in (kernel.source_file, *kernel.dependency_files()):
            try:
                st = os.stat(path)
                stamps.append(f"{path}:{st.st_mtime_ns}:{st.st_size}")
            except OSError:
                stamps.append(f"{path}:missing")
        parts.append(f"{kernel.name}:{kernel._signature}:{','.join(stamps)}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def cache_is_warm() -> bool:
    """Whether numba's cache holds every kernel's machine code for today's sources, as
    recorded by :func:`compile_into_cache` (no numba import: a few file checks)."""
    if not _REGISTRY:
        return False
    try:
        marker = json.loads(cache_marker().read_text(encoding="utf-8"))
        files = marker["index_files"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if not isinstance(files, list) or len(files) != len(_REGISTRY):
        return False
    return all(isinstance(f, str) and os.path.isfile(f) for f in files)


def compile_into_cache() -> CacheReport:
    """Compile (or load) every kernel created so far; when all are in numba's on-disk
    cache, write the marker of :func:`cache_is_warm`."""
    t0 = time.perf_counter()
    compile_all()
    seconds = time.perf_counter() - t0
    registry = list(_REGISTRY)
    files = [k.index_file() for k in registry]
    loaded = sum(1 for k in registry if k.cache_hits() > 0)
    cached = all(f is not None and os.path.isfile(f) for f in files)
    marker: str | None = None
    if cached:
        path = cache_marker()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps({"index_files": files}), encoding="utf-8")
            os.replace(tmp, path)
            marker = str(path)
        except OSError:
            cached = False
    return CacheReport(len(registry), loaded, seconds, cached, marker)


_OPTIONS: dict[str, Any] = {"nogil": True, "fastmath": False, "error_model": "numpy"}

_SIGNATURE = re.compile(r"^\s*(\w*)\s*\((.*)\)\s*$")


def _tokens(spec: str) -> list[str]:
    """The argument names of a signature string."""
    match = _SIGNATURE.match(spec)
    if match is None:
        raise ValueError(f"bad kernel signature {spec!r}")
    return [a.strip() for a in match.group(2).split(",") if a.strip()]


def _signature(t: Any, spec: str) -> Any:
    """A numba signature from ``"ret(arg, ...)"`` with these names: ``f8`` float64,
    ``i8`` int64, ``b1`` boolean, ``void``; ``ro1``/``ro2`` read-only float64 arrays of
    1 or 2 dimensions and any layout (they accept every float64 array), ``w1``/``w2``
    writable ones. Without the return name (``"(arg, ...)"``) numba infers the return type."""
    names = {
        "f8": t.float64,
        "i8": t.int64,
        "b1": t.boolean,
        "void": t.void,
        "ro1": t.Array(t.float64, 1, "A", readonly=True),
        "ro2": t.Array(t.float64, 2, "A", readonly=True),
        "w1": t.Array(t.float64, 1, "A"),
        "w2": t.Array(t.float64, 2, "A"),
    }
    match = _SIGNATURE.match(spec)
    if match is None:
        raise ValueError(f"bad kernel signature {spec!r}")
    ret, args = match.groups()
    arg_types = tuple(names[a.strip()] for a in args.split(",") if a.strip())
    return names[ret](*arg_types) if ret else arg_types


_MADV_PAGEOUT = 21  # Linux >= 5.4


def release_compiler_pages() -> int:
    """Let Linux reclaim the resident read-only pages of LLVM's library (module docstring).

    Only ``libllvmlite.so``'s read-only mappings are touched, never a page the control
    loop runs; without numba loaded, off Linux, or where the kernel refuses the advice,
    this does nothing.

    Returns:
        The bytes of mappings advised (0 if none).
    """
    import sys

    if "llvmlite.binding" not in sys.modules or not sys.platform.startswith("linux"):
        return 0
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
        madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        madvise.restype = ctypes.c_int
        with open("/proc/self/maps", encoding="ascii", errors="replace") as maps:
            lines = maps.readlines()
    except (OSError, AttributeError):
        return 0
    advised = 0
    for line in lines:
        parts = line.split()
        if len(parts) < 6 or "w" in parts[1] or not parts[5].endswith("libllvmlite.so"):
            continue
        start, end = (int(v, 16) for v in parts[0].split("-"))
        if madvise(start, end - start, _MADV_PAGEOUT) != 0:
            return advised  # EINVAL before Linux 5.4: an advice, not a requirement
        advised += end - start
    return advised


#: What numba imports for its BLAS; not importable while :func:`start_code_generator` runs.
_BLAS_MODULE = "scipy.linalg.cython_blas"


def start_code_generator() -> None:
    """Bring numba's code generator up in steps, before cached kernels are loaded, so that
    the process's peak resident size stays low (module docstring, "Memory").

    The steps: import numba (it maps LLVM), its array implementations (without SciPy's
    BLAS: ``np.dot`` and ``np.linalg`` cannot be compiled in this process afterwards, which
    no kernel of this package does), and its runtime, which it compiles at every start;
    after each, :func:`release_compiler_pages`. Idempotent; does nothing without numba.
    """
    if not _NUMBA_FOUND:
        return
    import numba  # maps LLVM

    release_compiler_pages()
    if "numba.np.arraymath" not in sys.modules:
        blocked = _BLAS_MODULE not in sys.modules
        if blocked:
            sys.modules[_BLAS_MODULE] = None  # type: ignore[assignment]
        try:
            import numba.np.arraymath  # noqa: F401
        finally:
            if blocked:
                del sys.modules[_BLAS_MODULE]
        release_compiler_pages()
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()  # the runtime (NRT), compiled by LLVM
    release_compiler_pages()


_T = TypeVar("_T")
_new = object.__new__


def assemble(cls: type[_T], fields: dict[str, Any]) -> _T:
    """An instance of the frozen dataclass ``cls`` holding ``fields``, built without its
    ``__init__``.

    A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``,
    which costs more than a compiled kernel's whole arithmetic; the results of the
    kernels are assembled this way instead. Only for dataclasses without
    ``__post_init__`` and with every field given (``tests/unit/dmp/test_compiled_kernels.py``
    checks both for the classes built so).
    """
    obj = _new(cls)
    obj.__dict__.update(fields)
    return obj
