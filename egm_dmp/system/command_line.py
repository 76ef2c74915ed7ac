"""What ``egm-dmp`` and ``egm-sim`` share on the command line: the argument parser's idea of
a negative number, and a quiet end when the reader of the output goes away.

:class:`ArgumentParser` takes any argument that starts with a minus sign followed by a
digit (or ``.digit``, ``inf``, ``nan``) for a value, never for an option, so that
``--orientation -0.5,0.5,0.5,0.5``, ``--home -1.2,...`` and ``--tool-mass -1e-3`` work
as well as the ``--orientation=-0.5,...`` form. Plain argparse only takes ``-1`` and
``-0.5`` for numbers and stops with "expected one argument" at a comma list, an
exponent or ``-inf``. No option of either program looks like a negative number, so
nothing else changes; the option's own type check then judges the value.

:func:`quiet_broken_pipe` runs a command's ``main`` so that ``egm-dmp inspect S.mcap |
head`` ends without a ``BrokenPipeError`` traceback. Standard library only.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["BROKEN_PIPE_EXIT", "NEGATIVE_NUMBER", "ArgumentParser", "quiet_broken_pipe"]

#: An argument that is a value however it goes on: ``-1``, ``-0.5,0.5,0.5,0.5``,
#: ``-.5``, ``-1e-3``, ``-inf``, ``-nan,0`` (matched at the start of the argument).
NEGATIVE_NUMBER = re.compile(r"-(?:\.?\d|(?:inf(?:inity)?|nan)(?:,|$))", re.IGNORECASE)

#: Exit code when standard output was closed by its reader (a failure: not all of the
#: output was delivered; the shell's pipeline status is the reader's anyway).
BROKEN_PIPE_EXIT = 1


class ArgumentParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` that reads a negative number list as a value.

    The sub-parsers it makes (``add_subparsers``) are of this class too.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # argparse consults this pattern when an argument starts with "-" and is no
        # known option: a match makes it a positional value (or an option's argument).
        self._negative_number_matcher = NEGATIVE_NUMBER


def quiet_broken_pipe(main: Callable[[], int]) -> int:
    """``main()``'s exit code, or :data:`BROKEN_PIPE_EXIT` if standard output was closed.

    Standard output is flushed on the way out (a ``SystemExit`` of ``--help`` included),
    so that a closed pipe shows here and not as an "Exception ignored" message at
    interpreter exit; after a broken pipe it is pointed at the null device, for the
    same reason.
    """
    try:
        try:
            code = main()
        finally:
            sys.stdout.flush()
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # no file descriptor behind sys.stdout
            pass
        return BROKEN_PIPE_EXIT
    return code
