"""The command channel's schema: every message and field number the daemon and clients rely on.

A field renumbered or retyped here would silently break a client built from an older copy
of ``proto/egm_dmp_control.proto``; the table below is the contract.
"""

from __future__ import annotations

import pytest
from google.protobuf import descriptor_pool
from google.protobuf.descriptor import FieldDescriptor

from egm_dmp.remote import control_pb2

D, U32, U64, B, S, BY = "double", "uint32", "uint64", "bool", "string", "bytes"
ONE, REP = "one", "rep"
COUNTERS = "map<string,uint64>"

FIELDS: dict[str, list[tuple[int, str, str, str]]] = {
    "Envelope": [(1, ONE, BY, "payload"), (2, ONE, BY, "mac")],
    "Request": [
        (1, ONE, U64, "id"),
        (2, ONE, U64, "counter"),
        (3, ONE, "Arm", "arm"),
        (10, ONE, "Status", "status"),
        (11, ONE, "List", "list"),
        (12, ONE, "Start", "start"),
        (13, ONE, "Goal", "goal"),
        (14, ONE, "Stop", "stop"),
        (15, ONE, "Queue", "queue"),
        (16, ONE, "Wait", "wait"),
        (17, ONE, "RestartSession", "restart_session"),
    ],
    "Status": [],
    "RestartSession": [],
    "List": [],
    "Start": [
        (1, ONE, S, "name"),
        (2, REP, D, "goal_position"),
        (3, REP, D, "goal_orientation"),
        (4, ONE, D, "duration"),
    ],
    "Goal": [(1, REP, D, "position"), (2, REP, D, "orientation")],
    "Stop": [],
    "Queue": [(1, REP, S, "names"), (2, ONE, D, "blend")],
    "Wait": [],
    "ArmStatus": [
        (1, ONE, S, "arm"),
        (2, ONE, S, "mode"),
        (3, ONE, S, "dmp"),
        (4, ONE, D, "phase"),
        (5, ONE, D, "tau_ratio"),
        (6, ONE, D, "tau_a"),
        (7, ONE, D, "tau"),
        (8, REP, D, "position"),
        (9, REP, D, "orientation"),
        (10, REP, D, "goal_position"),
        (11, REP, D, "goal_orientation"),
        (12, REP, D, "wrench"),
        (13, REP, S, "queue"),
        (14, ONE, U32, "session"),
        (15, ONE, B, "converged"),
        (16, REP, COUNTERS, "counters"),
    ],
    "DmpInfo": [
        (1, ONE, S, "name"),
        (2, ONE, D, "tau"),
        (3, REP, D, "start_position"),
        (4, REP, D, "start_orientation"),
        (5, REP, D, "goal_position"),
        (6, REP, D, "goal_orientation"),
        (7, ONE, S, "arm"),
    ],
    "Response": [
        (1, ONE, U64, "id"),
        (2, ONE, B, "ok"),
        (3, ONE, S, "reason"),
        (4, ONE, S, "detail"),
        (5, REP, "ArmStatus", "arms"),
        (6, REP, "DmpInfo", "library"),
        (7, ONE, B, "done"),
        (8, REP, COUNTERS, "counters"),
        (9, ONE, "Kernels", "kernels"),
        (10, ONE, "Rws", "rws"),
    ],
    "Rws": [
        (1, ONE, S, "state"),
        (2, ONE, U32, "restarts"),
        (3, ONE, S, "last_cause"),
        (4, ONE, "CutMovement", "cut_movement"),
    ],
    "CutMovement": [
        (1, ONE, S, "policy"),
        (2, ONE, S, "dmp"),
        (3, ONE, S, "action"),
        (4, REP, S, "arms"),
        (5, ONE, U32, "session"),
    ],
    "Kernels": [
        (1, ONE, S, "path"),
        (2, ONE, U64, "cycles_compiled"),
        (3, ONE, U64, "cycles_reference"),
        (4, ONE, U64, "fallbacks"),
        (5, ONE, D, "compile_seconds"),
    ],
}

SCALARS = {
    FieldDescriptor.TYPE_DOUBLE: D,
    FieldDescriptor.TYPE_UINT32: U32,
    FieldDescriptor.TYPE_UINT64: U64,
    FieldDescriptor.TYPE_BOOL: B,
    FieldDescriptor.TYPE_STRING: S,
    FieldDescriptor.TYPE_BYTES: BY,
}


def _describe(field: FieldDescriptor) -> tuple[int, str, str, str]:
    label = REP if field.is_repeated else ONE
    message = field.message_type
    if message is not None and message.GetOptions().map_entry:
        key, value = message.fields_by_name["key"], message.fields_by_name["value"]
        type_name = f"map<{SCALARS[key.type]},{SCALARS[value.type]}>"
    elif message is not None:
        type_name = message.name
    elif field.enum_type is not None:
        type_name = field.enum_type.name
    else:
        type_name = SCALARS[field.type]
    return field.number, label, type_name, field.name


def test_file_identity() -> None:
    assert control_pb2.DESCRIPTOR.name == "egm_dmp_control.proto"
    assert control_pb2.DESCRIPTOR.package == "egm_dmp.control"
    assert descriptor_pool.Default().FindFileByName("egm_dmp_control.proto") is (
        control_pb2.DESCRIPTOR
    )
    assert set(control_pb2.DESCRIPTOR.message_types_by_name) == set(FIELDS)


@pytest.mark.parametrize("message", sorted(FIELDS))
def test_fields(message: str) -> None:
    descriptor = control_pb2.DESCRIPTOR.message_types_by_name[message]
    assert sorted(_describe(f) for f in descriptor.fields) == sorted(FIELDS[message])


def test_compile_seconds_has_presence() -> None:
    """``compile_seconds`` is absent (not 0) when the kernels were not compiled."""
    kernels = control_pb2.Kernels(path="reference")
    assert not kernels.HasField("compile_seconds")
    kernels.compile_seconds = 0.0
    assert kernels.HasField("compile_seconds")


def test_the_blend_radius_has_presence() -> None:
    """``Queue.blend`` unset is stop-and-go; set to 0 it is a blend with the default radius."""
    queue = control_pb2.Queue(names=["a"])
    assert not queue.HasField("blend")
    queue.blend = 0.0
    assert queue.HasField("blend")


def test_commands_are_one_oneof() -> None:
    oneof = control_pb2.Request.DESCRIPTOR.oneofs_by_name["command"]
    assert sorted(f.name for f in oneof.fields) == sorted(
        ["status", "list", "start", "goal", "stop", "queue", "wait", "restart_session"]
    )


def test_arm_enum() -> None:
    values = {v.name: v.number for v in control_pb2.DESCRIPTOR.enum_types_by_name["Arm"].values}
    assert values == {"ARM_RIGHT": 0, "ARM_LEFT": 1, "ARM_BOTH": 2}


def test_a_request_on_the_wire() -> None:
    """A hand-encoded status request for the left arm, id 1, counter 2."""
    request = control_pb2.Request(
        id=1, counter=2, arm=control_pb2.ARM_LEFT, status=control_pb2.Status()
    )
    assert request.SerializeToString() == bytes.fromhex("0801100218015200")
