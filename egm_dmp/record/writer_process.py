"""``python -m egm_dmp.record.writer_process``: the session log's writer in an
interpreter of its own.

:class:`egm_dmp.record.recorder.SessionRecorder` starts this module with the interpreter
it runs in and writes the pickled :class:`~egm_dmp.record.ring.WriterConfig` (the
shared-memory ring's name and every setting of the writer) to its standard input; the
module reads it, closes the pipe and runs :func:`egm_dmp.record.writer.run_writer`.

Unlike a ``multiprocessing`` child, nothing of the parent is imported here, above all
not the user's ``__main__`` script, which Python's spawn and forkserver start methods
run again in the child (a script without an ``if __name__ == "__main__":`` guard would
then do its work twice). Exit status 0 once the file is finished, 2 for an unreadable
configuration.
"""

from __future__ import annotations

import pickle
import sys

__all__ = ["main"]


def main() -> int:
    """Read the configuration from stdin and run the writer; returns the exit status."""
    from egm_dmp.record.ring import WriterConfig

    data = sys.stdin.buffer.read()
    sys.stdin.close()
    try:
        config = pickle.loads(data)
    except Exception as exc:
        print(f"egm-dmp: session log writer: bad configuration: {exc}", file=sys.stderr)
        return 2
    if not isinstance(config, WriterConfig):
        print("egm-dmp: session log writer: bad configuration", file=sys.stderr)
        return 2
    from egm_dmp.record.writer import run_writer

    run_writer(config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
