"""Robot Web Services: run the controller (modes, motors, RAPID, event log, signals) from the PC.

A protocol package like :mod:`egm_dmp.egm`: it knows HTTP and RWS, nothing of the maths, the
robot model or the control cycle, and it never runs in the 250 Hz loop's process.
"""

from egm_dmp.rws.client import (
    CODE_MASTERSHIP_HELD,
    DEFAULT_TASKS,
    ElogEntry,
    RwsClient,
    RwsError,
    RwsStatus,
    TaskState,
)

__all__ = [
    "CODE_MASTERSHIP_HELD",
    "DEFAULT_TASKS",
    "ElogEntry",
    "RwsClient",
    "RwsError",
    "RwsStatus",
    "TaskState",
]
