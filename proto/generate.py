"""Regenerate the Python protobuf code for ABB's EGM schema.

Runs the pinned generator ``python -m grpc_tools.protoc`` (grpcio-tools 1.86.0,
which stamps "Protobuf Python Version: 7.35.1") on ``proto/egm.proto`` and
writes ``egm_pb2.py`` and ``egm_pb2.pyi`` into ``egm_dmp/egm/`` (or ``--out``).

The include root is ``proto/`` so that the file registered in the descriptor
pool is ``egm.proto``, whatever Python package the output lands in.

Usage::

    python proto/generate.py            # rewrite the committed files
    python proto/generate.py --out DIR  # write elsewhere (used by the tests)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

PROTO_DIR = Path(__file__).resolve().parent
REPO_ROOT = PROTO_DIR.parent
DEFAULT_OUT = REPO_ROOT / "egm_dmp" / "egm"
PROTO_FILE = "egm.proto"


def generate(out_dir: Path) -> list[Path]:
    """Run protoc on ``egm.proto``.

    Args:
        out_dir: Directory that receives ``egm_pb2.py`` and ``egm_pb2.pyi``.

    Returns:
        The two generated files.

    Raises:
        subprocess.CalledProcessError: If protoc fails.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            f"--proto_path={PROTO_DIR}",
            f"--python_out={out_dir}",
            f"--pyi_out={out_dir}",
            PROTO_FILE,
        ],
        check=True,
        cwd=PROTO_DIR,
    )
    return [out_dir / "egm_pb2.py", out_dir / "egm_pb2.pyi"]


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory")
    args = parser.parse_args()
    for path in generate(args.out):
        print(path)


if __name__ == "__main__":
    main()
