"""The vendored EGM schema: descriptor vs. ABB's field table, generated code freshness, vectors.

The field table below is ABB's RobotWare 7.16 layout, from the EGM application manual
(3HAC073318-001 rev. K) and the descriptor of the public ABB-EGM-Python package; the
schema must match it exactly (no missing, no extra fields).
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf import __version__ as protobuf_version
from google.protobuf import descriptor_pool
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import EncodeError

from egm_dmp.egm import egm_pb2

REPO = Path(__file__).resolve().parents[3]
GENERATED = [
    REPO / "egm_dmp" / package / f"{stem}_pb2.{suffix}"
    for package, stem in (
        ("egm", "egm"),
        ("record/logschema", "egm_dmp_log"),
        ("remote", "control"),
    )
    for suffix in ("py", "pyi")
]

D, U32, U64, B = "double", "uint32", "uint64", "bool"
OPT, REQ, REP = "opt", "req", "rep"

# message -> [(number, label, type or message/enum name, field name)]
FIELD_TABLE: dict[str, list[tuple[int, str, str, str]]] = {
    "EgmHeader": [(1, OPT, U32, "seqno"), (2, OPT, U32, "tm"), (3, OPT, "MessageType", "mtype")],
    "EgmCartesian": [(1, REQ, D, "x"), (2, REQ, D, "y"), (3, REQ, D, "z")],
    "EgmQuaternion": [(1, REQ, D, "u0"), (2, REQ, D, "u1"), (3, REQ, D, "u2"), (4, REQ, D, "u3")],
    "EgmEuler": [(1, REQ, D, "x"), (2, REQ, D, "y"), (3, REQ, D, "z")],
    "EgmClock": [(1, REQ, U64, "sec"), (2, REQ, U64, "usec")],
    "EgmTimestamp": [(1, OPT, U64, "sec"), (2, OPT, U64, "nsec")],
    "EgmPose": [
        (1, OPT, "EgmCartesian", "pos"),
        (2, OPT, "EgmQuaternion", "orient"),
        (3, OPT, "EgmEuler", "euler"),
    ],
    "EgmCartesianSpeed": [(1, REP, D, "value")],
    "EgmJoints": [(1, REP, D, "joints")],
    "EgmExternalJoints": [(1, REP, D, "joints")],
    "EgmPlanned": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmPose", "cartesian"),
        (3, OPT, "EgmJoints", "externalJoints"),
        (4, OPT, "EgmClock", "time"),
        (5, OPT, "EgmTimestamp", "timeStamp"),
    ],
    "EgmSpeedRef": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmCartesianSpeed", "cartesians"),
        (3, OPT, "EgmJoints", "externalJoints"),
    ],
    "EgmPathCorr": [(1, REQ, "EgmCartesian", "pos"), (2, REQ, U32, "age")],
    "EgmFeedBack": [
        (1, OPT, "EgmJoints", "joints"),
        (2, OPT, "EgmPose", "cartesian"),
        (3, OPT, "EgmJoints", "externalJoints"),
        (4, OPT, "EgmClock", "time"),
        (5, OPT, "EgmTimestamp", "timeStamp"),
    ],
    "EgmMotorState": [(1, REQ, "MotorStateType", "state")],
    "EgmMCIState": [(1, REQ, "MCIStateType", "state")],
    "EgmRapidCtrlExecState": [(1, REQ, "RapidCtrlExecStateType", "state")],
    "EgmTestSignals": [(1, REP, D, "signals")],
    "EgmMeasuredForce": [(1, OPT, B, "fcActive"), (2, REP, D, "force")],
    "EgmCollisionInfo": [(1, OPT, B, "collsionTriggered"), (2, REP, D, "collDetQuota")],
    "EgmRAPIDdata": [(1, OPT, B, "digVal"), (2, REP, D, "dnum")],
    "EgmRobot": [
        (1, OPT, "EgmHeader", "header"),
        (2, OPT, "EgmFeedBack", "feedBack"),
        (3, OPT, "EgmPlanned", "planned"),
        (4, OPT, "EgmMotorState", "motorState"),
        (5, OPT, "EgmMCIState", "mciState"),
        (6, OPT, B, "mciConvergenceMet"),
        (7, OPT, "EgmTestSignals", "testSignals"),
        (8, OPT, "EgmRapidCtrlExecState", "rapidExecState"),
        (9, OPT, "EgmMeasuredForce", "measuredForce"),
        (10, OPT, D, "utilizationRate"),
        (11, OPT, U32, "moveIndex"),
        (12, OPT, "EgmCollisionInfo", "CollisionInfo"),
        (13, OPT, "EgmRAPIDdata", "RAPIDfromRobot"),
        (14, OPT, "EgmJoints", "torqueRef"),
    ],
    "EgmSensor": [
        (1, OPT, "EgmHeader", "header"),
        (2, OPT, "EgmPlanned", "planned"),
        (3, OPT, "EgmSpeedRef", "speedRef"),
        (4, OPT, "EgmRAPIDdata", "RAPIDtoRobot"),
    ],
    "EgmSensorPathCorr": [(1, OPT, "EgmHeader", "header"), (2, OPT, "EgmPathCorr", "pathCorr")],
}

ENUMS = {
    "EgmHeader.MessageType": {
        "MSGTYPE_UNDEFINED": 0,
        "MSGTYPE_COMMAND": 1,
        "MSGTYPE_DATA": 2,
        "MSGTYPE_CORRECTION": 3,
        "MSGTYPE_PATH_CORRECTION": 4,
    },
    "EgmMotorState.MotorStateType": {"MOTORS_UNDEFINED": 0, "MOTORS_ON": 1, "MOTORS_OFF": 2},
    "EgmMCIState.MCIStateType": {
        "MCI_UNDEFINED": 0,
        "MCI_ERROR": 1,
        "MCI_STOPPED": 2,
        "MCI_RUNNING": 3,
    },
    "EgmRapidCtrlExecState.RapidCtrlExecStateType": {
        "RAPID_UNDEFINED": 0,
        "RAPID_STOPPED": 1,
        "RAPID_RUNNING": 2,
    },
}

SCALAR_NAMES = {
    FieldDescriptor.TYPE_DOUBLE: D,
    FieldDescriptor.TYPE_UINT32: U32,
    FieldDescriptor.TYPE_UINT64: U64,
    FieldDescriptor.TYPE_BOOL: B,
}

VECTOR_SENSOR = bytes.fromhex(
    "0a040801180312430a36099a9999999999b93f099a9999999999b93f099a9999999999b93f099a9999999999"
    "b93f099a9999999999b93f099a9999999999b93f1a09099a9999999999c93f"
)
VECTOR_ROBOT = bytes.fromhex(
    "0a07080510d209180212490a3609000000000000f03f090000000000000040090000000000000840090000"
    "0000000010400900000000000014400900000000000018401a09090000000000001e40220408641005220208"
    "012a020803300042020802"
)


def _describe(field: FieldDescriptor) -> tuple[int, str, str, str]:
    label = REP if field.is_repeated else REQ if field.is_required else OPT
    if field.message_type is not None:
        type_name = field.message_type.name
    elif field.enum_type is not None:
        type_name = field.enum_type.name
    else:
        type_name = SCALAR_NAMES.get(field.type, f"type{field.type}")
    return field.number, label, type_name, field.name


def test_file_identity() -> None:
    assert egm_pb2.DESCRIPTOR.name == "egm.proto"
    assert egm_pb2.DESCRIPTOR.package == "abb.egm"
    # One registration per process, and it is ours.
    assert descriptor_pool.Default().FindFileByName("egm.proto") is egm_pb2.DESCRIPTOR
    assert set(egm_pb2.DESCRIPTOR.message_types_by_name) == set(FIELD_TABLE)


@pytest.mark.parametrize("message", sorted(FIELD_TABLE))
def test_fields_match_abb_table(message: str) -> None:
    descriptor: Descriptor = egm_pb2.DESCRIPTOR.message_types_by_name[message]
    actual = sorted(_describe(f) for f in descriptor.fields)
    assert actual == sorted(FIELD_TABLE[message])
    assert descriptor.full_name == f"abb.egm.{message}"


@pytest.mark.parametrize("enum", sorted(ENUMS))
def test_enums(enum: str) -> None:
    message, name = enum.split(".")
    enum_descriptor = egm_pb2.DESCRIPTOR.message_types_by_name[message].enum_types_by_name[name]
    assert {v.name: v.number for v in enum_descriptor.values} == ENUMS[enum]


def test_presence_and_defaults() -> None:
    robot = egm_pb2.EgmRobot()
    assert robot.header.mtype == egm_pb2.EgmHeader.MSGTYPE_UNDEFINED
    assert robot.mciState.state == egm_pb2.EgmMCIState.MCI_UNDEFINED
    assert robot.rapidExecState.state == egm_pb2.EgmRapidCtrlExecState.RAPID_UNDEFINED
    robot.mciConvergenceMet = False
    assert robot.HasField("mciConvergenceMet")  # proto2 scalars have presence, even False


def test_required_fields_enforced_on_serialize() -> None:
    sensor = egm_pb2.EgmSensor()
    sensor.planned.cartesian.pos.x = 1.0
    with pytest.raises(EncodeError, match=r"planned\.cartesian\.pos\.y"):
        sensor.SerializeToString()


def test_sensor_vector_both_ways() -> None:
    sensor = egm_pb2.EgmSensor()
    sensor.header.seqno = 1
    sensor.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    sensor.planned.joints.joints.extend([0.1] * 6)
    sensor.planned.externalJoints.joints.append(0.2)
    assert sensor.SerializeToString() == VECTOR_SENSOR
    assert len(VECTOR_SENSOR) == 75

    parsed = egm_pb2.EgmSensor.FromString(VECTOR_SENSOR)
    assert parsed.header.seqno == 1
    assert not parsed.header.HasField("tm")
    assert parsed.header.mtype == egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    assert list(parsed.planned.joints.joints) == [0.1] * 6
    assert list(parsed.planned.externalJoints.joints) == [0.2]
    assert not parsed.HasField("speedRef")


def test_robot_vector_both_ways() -> None:
    robot = egm_pb2.EgmRobot()
    robot.header.seqno = 5
    robot.header.tm = 1234
    robot.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    robot.feedBack.joints.joints.extend([1, 2, 3, 4, 5, 6])
    robot.feedBack.externalJoints.joints.append(7.5)
    robot.feedBack.time.sec = 100
    robot.feedBack.time.usec = 5
    robot.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    robot.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    robot.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    robot.mciConvergenceMet = False
    assert robot.SerializeToString() == VECTOR_ROBOT
    assert len(VECTOR_ROBOT) == 98
    assert egm_pb2.EgmRobot.FromString(VECTOR_ROBOT) == robot


def test_generated_code_stamp_is_compatible_with_runtime() -> None:
    text = GENERATED[0].read_text()
    stamp = re.search(r"Protobuf Python Version: (\d+)\.(\d+)\.(\d+)", text)
    assert stamp is not None
    generated = tuple(int(g) for g in stamp.groups())
    runtime = tuple(int(p) for p in protobuf_version.split(".")[:3])
    assert generated == (7, 35, 1)  # grpcio-tools 1.86.0, the pinned generator
    assert generated <= runtime and runtime[0] == generated[0]


def test_committed_code_is_freshly_generated(tmp_path: Path) -> None:
    if importlib.util.find_spec("grpc_tools") is None:
        pytest.skip("grpc_tools (grpcio-tools, test extra) is not installed: cannot regenerate")
    subprocess.run(
        [sys.executable, str(REPO / "proto" / "generate.py"), "--out", str(tmp_path)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    for committed in GENERATED:
        fresh = tmp_path / committed.relative_to(REPO)
        assert fresh.read_bytes() == committed.read_bytes(), (
            f"{committed.name} is stale: run `python proto/generate.py`"
        )
