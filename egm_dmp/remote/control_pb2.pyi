from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Arm(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ARM_RIGHT: _ClassVar[Arm]
    ARM_LEFT: _ClassVar[Arm]
    ARM_BOTH: _ClassVar[Arm]
ARM_RIGHT: Arm
ARM_LEFT: Arm
ARM_BOTH: Arm

class Envelope(_message.Message):
    __slots__ = ("payload", "mac")
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    MAC_FIELD_NUMBER: _ClassVar[int]
    payload: bytes
    mac: bytes
    def __init__(self, payload: _Optional[bytes] = ..., mac: _Optional[bytes] = ...) -> None: ...

class Request(_message.Message):
    __slots__ = ("id", "counter", "arm", "status", "list", "start", "goal", "stop", "queue", "wait", "restart_session")
    ID_FIELD_NUMBER: _ClassVar[int]
    COUNTER_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    LIST_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    GOAL_FIELD_NUMBER: _ClassVar[int]
    STOP_FIELD_NUMBER: _ClassVar[int]
    QUEUE_FIELD_NUMBER: _ClassVar[int]
    WAIT_FIELD_NUMBER: _ClassVar[int]
    RESTART_SESSION_FIELD_NUMBER: _ClassVar[int]
    id: int
    counter: int
    arm: Arm
    status: Status
    list: List
    start: Start
    goal: Goal
    stop: Stop
    queue: Queue
    wait: Wait
    restart_session: RestartSession
    def __init__(self, id: _Optional[int] = ..., counter: _Optional[int] = ..., arm: _Optional[_Union[Arm, str]] = ..., status: _Optional[_Union[Status, _Mapping]] = ..., list: _Optional[_Union[List, _Mapping]] = ..., start: _Optional[_Union[Start, _Mapping]] = ..., goal: _Optional[_Union[Goal, _Mapping]] = ..., stop: _Optional[_Union[Stop, _Mapping]] = ..., queue: _Optional[_Union[Queue, _Mapping]] = ..., wait: _Optional[_Union[Wait, _Mapping]] = ..., restart_session: _Optional[_Union[RestartSession, _Mapping]] = ...) -> None: ...

class Status(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class RestartSession(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class List(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Start(_message.Message):
    __slots__ = ("name", "goal_position", "goal_orientation", "duration")
    NAME_FIELD_NUMBER: _ClassVar[int]
    GOAL_POSITION_FIELD_NUMBER: _ClassVar[int]
    GOAL_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    name: str
    goal_position: _containers.RepeatedScalarFieldContainer[float]
    goal_orientation: _containers.RepeatedScalarFieldContainer[float]
    duration: float
    def __init__(self, name: _Optional[str] = ..., goal_position: _Optional[_Iterable[float]] = ..., goal_orientation: _Optional[_Iterable[float]] = ..., duration: _Optional[float] = ...) -> None: ...

class Goal(_message.Message):
    __slots__ = ("position", "orientation")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    orientation: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, position: _Optional[_Iterable[float]] = ..., orientation: _Optional[_Iterable[float]] = ...) -> None: ...

class Stop(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Queue(_message.Message):
    __slots__ = ("names", "blend")
    NAMES_FIELD_NUMBER: _ClassVar[int]
    BLEND_FIELD_NUMBER: _ClassVar[int]
    names: _containers.RepeatedScalarFieldContainer[str]
    blend: float
    def __init__(self, names: _Optional[_Iterable[str]] = ..., blend: _Optional[float] = ...) -> None: ...

class Wait(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ArmStatus(_message.Message):
    __slots__ = ("arm", "mode", "dmp", "phase", "tau_ratio", "tau_a", "tau", "position", "orientation", "goal_position", "goal_orientation", "wrench", "queue", "session", "converged", "counters")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    ARM_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    DMP_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    TAU_RATIO_FIELD_NUMBER: _ClassVar[int]
    TAU_A_FIELD_NUMBER: _ClassVar[int]
    TAU_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    GOAL_POSITION_FIELD_NUMBER: _ClassVar[int]
    GOAL_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    WRENCH_FIELD_NUMBER: _ClassVar[int]
    QUEUE_FIELD_NUMBER: _ClassVar[int]
    SESSION_FIELD_NUMBER: _ClassVar[int]
    CONVERGED_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    arm: str
    mode: str
    dmp: str
    phase: float
    tau_ratio: float
    tau_a: float
    tau: float
    position: _containers.RepeatedScalarFieldContainer[float]
    orientation: _containers.RepeatedScalarFieldContainer[float]
    goal_position: _containers.RepeatedScalarFieldContainer[float]
    goal_orientation: _containers.RepeatedScalarFieldContainer[float]
    wrench: _containers.RepeatedScalarFieldContainer[float]
    queue: _containers.RepeatedScalarFieldContainer[str]
    session: int
    converged: bool
    counters: _containers.ScalarMap[str, int]
    def __init__(self, arm: _Optional[str] = ..., mode: _Optional[str] = ..., dmp: _Optional[str] = ..., phase: _Optional[float] = ..., tau_ratio: _Optional[float] = ..., tau_a: _Optional[float] = ..., tau: _Optional[float] = ..., position: _Optional[_Iterable[float]] = ..., orientation: _Optional[_Iterable[float]] = ..., goal_position: _Optional[_Iterable[float]] = ..., goal_orientation: _Optional[_Iterable[float]] = ..., wrench: _Optional[_Iterable[float]] = ..., queue: _Optional[_Iterable[str]] = ..., session: _Optional[int] = ..., converged: _Optional[bool] = ..., counters: _Optional[_Mapping[str, int]] = ...) -> None: ...

class DmpInfo(_message.Message):
    __slots__ = ("name", "tau", "start_position", "start_orientation", "goal_position", "goal_orientation", "arm")
    NAME_FIELD_NUMBER: _ClassVar[int]
    TAU_FIELD_NUMBER: _ClassVar[int]
    START_POSITION_FIELD_NUMBER: _ClassVar[int]
    START_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    GOAL_POSITION_FIELD_NUMBER: _ClassVar[int]
    GOAL_ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    name: str
    tau: float
    start_position: _containers.RepeatedScalarFieldContainer[float]
    start_orientation: _containers.RepeatedScalarFieldContainer[float]
    goal_position: _containers.RepeatedScalarFieldContainer[float]
    goal_orientation: _containers.RepeatedScalarFieldContainer[float]
    arm: str
    def __init__(self, name: _Optional[str] = ..., tau: _Optional[float] = ..., start_position: _Optional[_Iterable[float]] = ..., start_orientation: _Optional[_Iterable[float]] = ..., goal_position: _Optional[_Iterable[float]] = ..., goal_orientation: _Optional[_Iterable[float]] = ..., arm: _Optional[str] = ...) -> None: ...

class Response(_message.Message):
    __slots__ = ("id", "ok", "reason", "detail", "arms", "library", "done", "counters", "kernels", "rws")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    ID_FIELD_NUMBER: _ClassVar[int]
    OK_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    ARMS_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    KERNELS_FIELD_NUMBER: _ClassVar[int]
    RWS_FIELD_NUMBER: _ClassVar[int]
    id: int
    ok: bool
    reason: str
    detail: str
    arms: _containers.RepeatedCompositeFieldContainer[ArmStatus]
    library: _containers.RepeatedCompositeFieldContainer[DmpInfo]
    done: bool
    counters: _containers.ScalarMap[str, int]
    kernels: Kernels
    rws: Rws
    def __init__(self, id: _Optional[int] = ..., ok: _Optional[bool] = ..., reason: _Optional[str] = ..., detail: _Optional[str] = ..., arms: _Optional[_Iterable[_Union[ArmStatus, _Mapping]]] = ..., library: _Optional[_Iterable[_Union[DmpInfo, _Mapping]]] = ..., done: _Optional[bool] = ..., counters: _Optional[_Mapping[str, int]] = ..., kernels: _Optional[_Union[Kernels, _Mapping]] = ..., rws: _Optional[_Union[Rws, _Mapping]] = ...) -> None: ...

class Rws(_message.Message):
    __slots__ = ("state", "restarts", "last_cause", "cut_movement")
    STATE_FIELD_NUMBER: _ClassVar[int]
    RESTARTS_FIELD_NUMBER: _ClassVar[int]
    LAST_CAUSE_FIELD_NUMBER: _ClassVar[int]
    CUT_MOVEMENT_FIELD_NUMBER: _ClassVar[int]
    state: str
    restarts: int
    last_cause: str
    cut_movement: CutMovement
    def __init__(self, state: _Optional[str] = ..., restarts: _Optional[int] = ..., last_cause: _Optional[str] = ..., cut_movement: _Optional[_Union[CutMovement, _Mapping]] = ...) -> None: ...

class CutMovement(_message.Message):
    __slots__ = ("policy", "dmp", "action", "arms", "session")
    POLICY_FIELD_NUMBER: _ClassVar[int]
    DMP_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    ARMS_FIELD_NUMBER: _ClassVar[int]
    SESSION_FIELD_NUMBER: _ClassVar[int]
    policy: str
    dmp: str
    action: str
    arms: _containers.RepeatedScalarFieldContainer[str]
    session: int
    def __init__(self, policy: _Optional[str] = ..., dmp: _Optional[str] = ..., action: _Optional[str] = ..., arms: _Optional[_Iterable[str]] = ..., session: _Optional[int] = ...) -> None: ...

class Kernels(_message.Message):
    __slots__ = ("path", "cycles_compiled", "cycles_reference", "fallbacks", "compile_seconds")
    PATH_FIELD_NUMBER: _ClassVar[int]
    CYCLES_COMPILED_FIELD_NUMBER: _ClassVar[int]
    CYCLES_REFERENCE_FIELD_NUMBER: _ClassVar[int]
    FALLBACKS_FIELD_NUMBER: _ClassVar[int]
    COMPILE_SECONDS_FIELD_NUMBER: _ClassVar[int]
    path: str
    cycles_compiled: int
    cycles_reference: int
    fallbacks: int
    compile_seconds: float
    def __init__(self, path: _Optional[str] = ..., cycles_compiled: _Optional[int] = ..., cycles_reference: _Optional[int] = ..., fallbacks: _Optional[int] = ..., compile_seconds: _Optional[float] = ...) -> None: ...
