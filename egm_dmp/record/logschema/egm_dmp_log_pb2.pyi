from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MODE_WAITING: _ClassVar[Mode]
    MODE_HOLDING: _ClassVar[Mode]
    MODE_RUNNING: _ClassVar[Mode]
    MODE_CONVERGED: _ClassVar[Mode]
    MODE_STOPPING: _ClassVar[Mode]
MODE_WAITING: Mode
MODE_HOLDING: Mode
MODE_RUNNING: Mode
MODE_CONVERGED: Mode
MODE_STOPPING: Mode

class CycleTelemetry(_message.Message):
    __slots__ = ("t_robot", "seqno", "arm", "mode", "cycle", "latency", "compute_time", "rx_interval", "pos_error", "vel_error", "d_ac", "ang_vel_error", "e", "x", "yc_minus_g", "z", "d_cg", "omega_z", "tau_a", "wrench", "contact", "disturbance", "ydd_r", "wd_r", "q_ref", "qd_ref", "q_meas", "y_a", "q_a", "y_c", "q_c", "saturated", "near_singular", "rejected_count", "late_count", "watchdog_count", "kernels_compiled", "kernel_fallbacks", "limit_ratio", "limit_bound", "tau_ratio", "torque")
    T_ROBOT_FIELD_NUMBER: _ClassVar[int]
    SEQNO_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    CYCLE_FIELD_NUMBER: _ClassVar[int]
    LATENCY_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_TIME_FIELD_NUMBER: _ClassVar[int]
    RX_INTERVAL_FIELD_NUMBER: _ClassVar[int]
    POS_ERROR_FIELD_NUMBER: _ClassVar[int]
    VEL_ERROR_FIELD_NUMBER: _ClassVar[int]
    D_AC_FIELD_NUMBER: _ClassVar[int]
    ANG_VEL_ERROR_FIELD_NUMBER: _ClassVar[int]
    E_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    YC_MINUS_G_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    D_CG_FIELD_NUMBER: _ClassVar[int]
    OMEGA_Z_FIELD_NUMBER: _ClassVar[int]
    TAU_A_FIELD_NUMBER: _ClassVar[int]
    WRENCH_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FIELD_NUMBER: _ClassVar[int]
    DISTURBANCE_FIELD_NUMBER: _ClassVar[int]
    YDD_R_FIELD_NUMBER: _ClassVar[int]
    WD_R_FIELD_NUMBER: _ClassVar[int]
    Q_REF_FIELD_NUMBER: _ClassVar[int]
    QD_REF_FIELD_NUMBER: _ClassVar[int]
    Q_MEAS_FIELD_NUMBER: _ClassVar[int]
    Y_A_FIELD_NUMBER: _ClassVar[int]
    Q_A_FIELD_NUMBER: _ClassVar[int]
    Y_C_FIELD_NUMBER: _ClassVar[int]
    Q_C_FIELD_NUMBER: _ClassVar[int]
    SATURATED_FIELD_NUMBER: _ClassVar[int]
    NEAR_SINGULAR_FIELD_NUMBER: _ClassVar[int]
    REJECTED_COUNT_FIELD_NUMBER: _ClassVar[int]
    LATE_COUNT_FIELD_NUMBER: _ClassVar[int]
    WATCHDOG_COUNT_FIELD_NUMBER: _ClassVar[int]
    KERNELS_COMPILED_FIELD_NUMBER: _ClassVar[int]
    KERNEL_FALLBACKS_FIELD_NUMBER: _ClassVar[int]
    LIMIT_RATIO_FIELD_NUMBER: _ClassVar[int]
    LIMIT_BOUND_FIELD_NUMBER: _ClassVar[int]
    TAU_RATIO_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    t_robot: float
    seqno: int
    arm: int
    mode: Mode
    cycle: int
    latency: float
    compute_time: float
    rx_interval: float
    pos_error: _containers.RepeatedScalarFieldContainer[float]
    vel_error: _containers.RepeatedScalarFieldContainer[float]
    d_ac: _containers.RepeatedScalarFieldContainer[float]
    ang_vel_error: _containers.RepeatedScalarFieldContainer[float]
    e: _containers.RepeatedScalarFieldContainer[float]
    x: float
    yc_minus_g: _containers.RepeatedScalarFieldContainer[float]
    z: _containers.RepeatedScalarFieldContainer[float]
    d_cg: _containers.RepeatedScalarFieldContainer[float]
    omega_z: _containers.RepeatedScalarFieldContainer[float]
    tau_a: float
    wrench: _containers.RepeatedScalarFieldContainer[float]
    contact: bool
    disturbance: _containers.RepeatedScalarFieldContainer[float]
    ydd_r: _containers.RepeatedScalarFieldContainer[float]
    wd_r: _containers.RepeatedScalarFieldContainer[float]
    q_ref: _containers.RepeatedScalarFieldContainer[float]
    qd_ref: _containers.RepeatedScalarFieldContainer[float]
    q_meas: _containers.RepeatedScalarFieldContainer[float]
    y_a: _containers.RepeatedScalarFieldContainer[float]
    q_a: _containers.RepeatedScalarFieldContainer[float]
    y_c: _containers.RepeatedScalarFieldContainer[float]
    q_c: _containers.RepeatedScalarFieldContainer[float]
    saturated: bool
    near_singular: bool
    rejected_count: int
    late_count: int
    watchdog_count: int
    kernels_compiled: bool
    kernel_fallbacks: int
    limit_ratio: _containers.RepeatedScalarFieldContainer[float]
    limit_bound: int
    tau_ratio: float
    torque: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, t_robot: _Optional[float] = ..., seqno: _Optional[int] = ..., arm: _Optional[int] = ..., mode: _Optional[_Union[Mode, str]] = ..., cycle: _Optional[int] = ..., latency: _Optional[float] = ..., compute_time: _Optional[float] = ..., rx_interval: _Optional[float] = ..., pos_error: _Optional[_Iterable[float]] = ..., vel_error: _Optional[_Iterable[float]] = ..., d_ac: _Optional[_Iterable[float]] = ..., ang_vel_error: _Optional[_Iterable[float]] = ..., e: _Optional[_Iterable[float]] = ..., x: _Optional[float] = ..., yc_minus_g: _Optional[_Iterable[float]] = ..., z: _Optional[_Iterable[float]] = ..., d_cg: _Optional[_Iterable[float]] = ..., omega_z: _Optional[_Iterable[float]] = ..., tau_a: _Optional[float] = ..., wrench: _Optional[_Iterable[float]] = ..., contact: _Optional[bool] = ..., disturbance: _Optional[_Iterable[float]] = ..., ydd_r: _Optional[_Iterable[float]] = ..., wd_r: _Optional[_Iterable[float]] = ..., q_ref: _Optional[_Iterable[float]] = ..., qd_ref: _Optional[_Iterable[float]] = ..., q_meas: _Optional[_Iterable[float]] = ..., y_a: _Optional[_Iterable[float]] = ..., q_a: _Optional[_Iterable[float]] = ..., y_c: _Optional[_Iterable[float]] = ..., q_c: _Optional[_Iterable[float]] = ..., saturated: _Optional[bool] = ..., near_singular: _Optional[bool] = ..., rejected_count: _Optional[int] = ..., late_count: _Optional[int] = ..., watchdog_count: _Optional[int] = ..., kernels_compiled: _Optional[bool] = ..., kernel_fallbacks: _Optional[int] = ..., limit_ratio: _Optional[_Iterable[float]] = ..., limit_bound: _Optional[int] = ..., tau_ratio: _Optional[float] = ..., torque: _Optional[_Iterable[float]] = ...) -> None: ...

class Event(_message.Message):
    __slots__ = ("level", "kind", "arm", "text", "mode_from", "mode_to")
    class Level(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        LEVEL_UNKNOWN: _ClassVar[Event.Level]
        LEVEL_DEBUG: _ClassVar[Event.Level]
        LEVEL_INFO: _ClassVar[Event.Level]
        LEVEL_WARNING: _ClassVar[Event.Level]
        LEVEL_ERROR: _ClassVar[Event.Level]
        LEVEL_FATAL: _ClassVar[Event.Level]
    LEVEL_UNKNOWN: Event.Level
    LEVEL_DEBUG: Event.Level
    LEVEL_INFO: Event.Level
    LEVEL_WARNING: Event.Level
    LEVEL_ERROR: Event.Level
    LEVEL_FATAL: Event.Level
    class Kind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        KIND_GENERIC: _ClassVar[Event.Kind]
        KIND_MODE_CHANGE: _ClassVar[Event.Kind]
        KIND_REJECTION: _ClassVar[Event.Kind]
        KIND_WATCHDOG: _ClassVar[Event.Kind]
        KIND_SESSION: _ClassVar[Event.Kind]
        KIND_SAFETY: _ClassVar[Event.Kind]
        KIND_RECORDER: _ClassVar[Event.Kind]
        KIND_KERNELS: _ClassVar[Event.Kind]
    KIND_GENERIC: Event.Kind
    KIND_MODE_CHANGE: Event.Kind
    KIND_REJECTION: Event.Kind
    KIND_WATCHDOG: Event.Kind
    KIND_SESSION: Event.Kind
    KIND_SAFETY: Event.Kind
    KIND_RECORDER: Event.Kind
    KIND_KERNELS: Event.Kind
    LEVEL_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    MODE_FROM_FIELD_NUMBER: _ClassVar[int]
    MODE_TO_FIELD_NUMBER: _ClassVar[int]
    level: Event.Level
    kind: Event.Kind
    arm: int
    text: str
    mode_from: Mode
    mode_to: Mode
    def __init__(self, level: _Optional[_Union[Event.Level, str]] = ..., kind: _Optional[_Union[Event.Kind, str]] = ..., arm: _Optional[int] = ..., text: _Optional[str] = ..., mode_from: _Optional[_Union[Mode, str]] = ..., mode_to: _Optional[_Union[Mode, str]] = ...) -> None: ...

class RecorderStats(_message.Message):
    __slots__ = ("recorded", "written", "dropped", "rejected", "lost", "ring_capacity", "ring_high_water", "flushes", "max_flush_time", "last_error")
    RECORDED_FIELD_NUMBER: _ClassVar[int]
    WRITTEN_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    REJECTED_FIELD_NUMBER: _ClassVar[int]
    LOST_FIELD_NUMBER: _ClassVar[int]
    RING_CAPACITY_FIELD_NUMBER: _ClassVar[int]
    RING_HIGH_WATER_FIELD_NUMBER: _ClassVar[int]
    FLUSHES_FIELD_NUMBER: _ClassVar[int]
    MAX_FLUSH_TIME_FIELD_NUMBER: _ClassVar[int]
    LAST_ERROR_FIELD_NUMBER: _ClassVar[int]
    recorded: int
    written: int
    dropped: int
    rejected: int
    lost: int
    ring_capacity: int
    ring_high_water: int
    flushes: int
    max_flush_time: float
    last_error: str
    def __init__(self, recorded: _Optional[int] = ..., written: _Optional[int] = ..., dropped: _Optional[int] = ..., rejected: _Optional[int] = ..., lost: _Optional[int] = ..., ring_capacity: _Optional[int] = ..., ring_high_water: _Optional[int] = ..., flushes: _Optional[int] = ..., max_flush_time: _Optional[float] = ..., last_error: _Optional[str] = ...) -> None: ...
