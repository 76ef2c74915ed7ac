"""The bundled ABB YuMi (IRB 14000) robot description.

The URDF is package data, found through :mod:`importlib.resources`, so it is
located inside an installed wheel as well as in a source checkout, independent
of the working directory. See ``README.md`` next to this file for the sources,
frames and the (estimated) inertial parameters.
"""

from __future__ import annotations

import pathlib
from importlib import resources

__all__ = ["URDF_NAME", "urdf_path", "urdf_text"]

#: File name of the URDF inside this package.
URDF_NAME = "yumi.urdf"


def urdf_path() -> pathlib.Path:
    """Absolute path of the bundled YuMi URDF on the file system.

    Returns:
        The path of ``yumi.urdf``.

    Raises:
        FileNotFoundError: The package is not installed as plain files (for
            example imported from a zip archive), or the URDF is missing from
            the installation (package data not included).
    """
    resource = resources.files(__name__).joinpath(URDF_NAME)
    if not isinstance(resource, pathlib.Path):
        raise FileNotFoundError(
            f"{URDF_NAME} is not a plain file ({resource!r}); use urdf_text() instead"
        )
    if not resource.is_file():
        raise FileNotFoundError(f"{resource} is missing; was the package data installed?")
    return resource


def urdf_text() -> str:
    """The bundled YuMi URDF as a string (works from any importable location).

    Returns:
        The XML text of ``yumi.urdf``.
    """
    return resources.files(__name__).joinpath(URDF_NAME).read_text(encoding="utf-8")
