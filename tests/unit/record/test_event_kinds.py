"""Event kinds and levels have one definition: the log schema's ``egm_dmp.log.Event``
enums; the recorder's enums and the daemon's log names follow them."""

from __future__ import annotations

from egm_dmp.daemon import events
from egm_dmp.record.logschema.egm_dmp_log_pb2 import Event
from egm_dmp.record.ring import EventKind, Level


def test_the_event_kinds_are_the_schemas() -> None:
    schema = {name.removeprefix("KIND_"): number for name, number in Event.Kind.items()}
    assert {k.name: int(k) for k in EventKind} == schema


def test_the_event_levels_are_the_schemas() -> None:
    schema = {name.removeprefix("LEVEL_"): number for name, number in Event.Level.items()}
    schema.pop("UNKNOWN")  # the schema's default, never written
    assert {lv.name: int(lv) for lv in Level} == schema


def test_every_kind_the_daemon_writes_has_a_log_name() -> None:
    written = {
        EventKind.GENERIC,
        EventKind.MODE_CHANGE,
        EventKind.REJECTION,
        EventKind.WATCHDOG,
        EventKind.SESSION,
        EventKind.KERNELS,
    }
    names = events.LOG_KINDS
    assert written <= set(names)
    assert names[EventKind.GENERIC] == "contact"  # the daemon's generic events: contact
    assert len(set(names.values())) == len(names)
