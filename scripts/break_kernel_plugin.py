"""A pytest plugin that breaks one compiled kernel: every call raises ``TypeError``.

Used by ``scripts/check_kernel_fallbacks.py`` (``-p break_kernel_plugin`` with this folder
on ``PYTHONPATH`` and ``BREAK_KERNEL=<kernel name>``): the kernel's callers then fall back
to the Python reference, which the suite makes fatal, so the suite must fail.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from egm_dmp.dmp import jit

_NAME = os.environ["BREAK_KERNEL"]
_compile = jit.Kernel.compile


def _broken(*_args: Any) -> Any:
    raise TypeError(f"{_NAME} broken on purpose")


def _compile_broken(self: jit.Kernel) -> Callable[..., Any]:
    fn = _compile(self)
    if self.name == _NAME:
        self.fn = _broken
        return _broken
    return fn


jit.Kernel.compile = _compile_broken  # type: ignore[method-assign]
