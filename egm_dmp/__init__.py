"""egm-dmp: temporally coupled Cartesian DMPs for the ABB YuMi over EGM.

Inside this package every quantity is SI (m, rad, s, N, N·m) and every
quaternion is a unit quaternion stored as a NumPy array ``(w, x, y, z)``.
ABB units (mm, degrees, ABB axis order) exist only in :mod:`egm_dmp.egm.codec`,
and Pinocchio's ``(x, y, z, w)`` order only in :mod:`egm_dmp.robot.kinematics`.

The names below are the public Python API; each is imported on first use, so
that ``import egm_dmp`` costs neither NumPy nor Pinocchio:

* learning: :func:`learn`, :class:`DmpParameters`, :func:`read_demo_csv`,
  :func:`load_dmp`, :func:`save_dmp`;
* offline: :func:`simulate` (the paper's ideal robot), :func:`get_setup` (the
  paper's setups 1-3), :class:`ArmModel` (YuMi kinematics);
* on a robot: :func:`load_config`, :class:`Config`, :class:`Daemon`;
* session logs: :func:`read_session`;
* commands to a running daemon: :class:`Client` (raises :class:`CommandRefused`,
  :class:`NoAnswer`, and from :meth:`Client.wait` :class:`WaitTimeout`);
* errors: :class:`EgmDmpError` and its subclasses (:class:`AddressError`: an address
  of the configuration that cannot be bound or resolved, also an :class:`OSError`).

The daemon logs through :mod:`logging` (logger ``egm_dmp.daemon``, status line
``egm_dmp.daemon.status``); the package logger has a ``NullHandler``, so nothing
is printed unless the program configures logging.
"""

from __future__ import annotations

import importlib
import logging
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from egm_dmp.config import Config, load_config
    from egm_dmp.daemon.loop import Daemon
    from egm_dmp.dmp.primitive import DmpParameters, learn
    from egm_dmp.dmp.primitive import load as load_dmp
    from egm_dmp.dmp.primitive import save as save_dmp
    from egm_dmp.dmp.trajectory_io import read_demo_csv
    from egm_dmp.errors import (
        AddressError,
        ConfigError,
        DemonstrationError,
        DmpFileError,
        EgmDmpError,
        ModelError,
        ProtocolError,
        SessionLogError,
    )
    from egm_dmp.offline.setups import get_setup
    from egm_dmp.offline.simulator import simulate
    from egm_dmp.record.reader import read_session
    from egm_dmp.remote.client import Client, CommandRefused, NoAnswer, WaitTimeout
    from egm_dmp.robot.kinematics import ArmModel

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

#: public name -> (module, attribute)
_EXPORTS: dict[str, tuple[str, str]] = {
    "learn": ("egm_dmp.dmp.primitive", "learn"),
    "DmpParameters": ("egm_dmp.dmp.primitive", "DmpParameters"),
    "read_demo_csv": ("egm_dmp.dmp.trajectory_io", "read_demo_csv"),
    "load_dmp": ("egm_dmp.dmp.primitive", "load"),
    "save_dmp": ("egm_dmp.dmp.primitive", "save"),
    "simulate": ("egm_dmp.offline.simulator", "simulate"),
    "get_setup": ("egm_dmp.offline.setups", "get_setup"),
    "ArmModel": ("egm_dmp.robot.kinematics", "ArmModel"),
    "load_config": ("egm_dmp.config", "load_config"),
    "Config": ("egm_dmp.config", "Config"),
    "Daemon": ("egm_dmp.daemon.loop", "Daemon"),
    "read_session": ("egm_dmp.record.reader", "read_session"),
    "Client": ("egm_dmp.remote.client", "Client"),
    "CommandRefused": ("egm_dmp.remote.client", "CommandRefused"),
    "NoAnswer": ("egm_dmp.remote.client", "NoAnswer"),
    "WaitTimeout": ("egm_dmp.remote.client", "WaitTimeout"),
    "EgmDmpError": ("egm_dmp.errors", "EgmDmpError"),
    "AddressError": ("egm_dmp.errors", "AddressError"),
    "ConfigError": ("egm_dmp.errors", "ConfigError"),
    "DemonstrationError": ("egm_dmp.errors", "DemonstrationError"),
    "DmpFileError": ("egm_dmp.errors", "DmpFileError"),
    "ModelError": ("egm_dmp.errors", "ModelError"),
    "ProtocolError": ("egm_dmp.errors", "ProtocolError"),
    "SessionLogError": ("egm_dmp.errors", "SessionLogError"),
}

__all__ = [
    "AddressError",
    "ArmModel",
    "Client",
    "CommandRefused",
    "Config",
    "ConfigError",
    "Daemon",
    "DemonstrationError",
    "DmpFileError",
    "DmpParameters",
    "EgmDmpError",
    "ModelError",
    "NoAnswer",
    "ProtocolError",
    "SessionLogError",
    "WaitTimeout",
    "__version__",
    "get_setup",
    "learn",
    "load_config",
    "load_dmp",
    "read_demo_csv",
    "read_session",
    "save_dmp",
    "simulate",
]


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562) and keep it in the module."""
    try:
        module_name, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module_name), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
