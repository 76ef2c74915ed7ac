"""EGM session detection, as pure functions.

EGM has no connect or disconnect message (see ``docs/egm-protocol.md``): a
session is simply the stream of ``EgmRobot`` messages that follows the first
one. We start a new session

* on the first message ever seen,
* on ``seqno == 0`` (what LIBEGM does, the robot's counter restarted),
* on a ``seqno`` decrease that is not a uint32 wrap and is larger than the
  reordering window (the controller restarted with another counter), and
* after a silence longer than the watchdog timeout.

A small decrease (at most ``reorder_window``) is a late, reordered datagram and
a repeated ``seqno`` a duplicate: both are answered, but no control cycle is
computed from them, because they carry an older state than the one we have.

The daemon's mode machine, which reacts to these sessions, is
:mod:`egm_dmp.control.modes`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "UINT32_MODULUS",
    "SeqnoKind",
    "SessionObservation",
    "SessionStart",
    "SessionState",
    "advance",
    "classify_seqno",
    "is_silent",
    "observe",
]

UINT32_MODULUS = 1 << 32
_HALF_RANGE = 1 << 31


class SeqnoKind(IntEnum):
    """How a message's ``seqno`` relates to the last one of the session."""

    FIRST = 0
    """No previous message in this session."""
    NEXT = 1
    """Previous + 1 (modulo 2³²)."""
    GAP = 2
    """Forward by more than 1: messages were lost."""
    DUPLICATE = 3
    """Same ``seqno`` as the last one."""
    STALE = 4
    """Backward within the reordering window: a late datagram."""
    RESTART = 5
    """Backward beyond the window (not a wrap), or back to 0: a new counter."""


class SessionStart(IntEnum):
    """Why a session started (0 = it did not)."""

    NONE = 0
    FIRST_MESSAGE = 1
    SEQNO_ZERO = 2
    SEQNO_DECREASE = 3
    AFTER_SILENCE = 4


def classify_seqno(last: int | None, seqno: int, reorder_window: int = 8) -> tuple[SeqnoKind, int]:
    """Classify a ``seqno`` against the previous one, handling the uint32 wrap.

    Args:
        last: Previous ``seqno`` of the session, or None for the first message.
        seqno: This message's ``seqno`` (uint32).
        reorder_window: Largest backward step still taken as reordering.

    Returns:
        ``(kind, missed)``; ``missed`` is the number of skipped ``seqno`` values
        for :attr:`SeqnoKind.GAP` and 0 otherwise.
    """
    if last is None:
        return SeqnoKind.FIRST, 0
    forward = (seqno - last) % UINT32_MODULUS
    if forward == 0:
        return SeqnoKind.DUPLICATE, 0
    if seqno == 0:
        # A wrap from 2³²-1 lands on 0 as well; LIBEGM restarts there too, which costs
        # one held cycle every 199 days and catches every real counter reset.
        return SeqnoKind.RESTART, 0
    if forward < _HALF_RANGE:
        return (SeqnoKind.NEXT, 0) if forward == 1 else (SeqnoKind.GAP, forward - 1)
    backward = UINT32_MODULUS - forward
    if backward <= reorder_window:
        return SeqnoKind.STALE, 0
    return SeqnoKind.RESTART, 0


@dataclass(frozen=True, slots=True)
class SessionState:
    """Session bookkeeping of one channel.

    Attributes:
        index: Number of sessions started so far (0 = none yet).
        last_seqno: Newest ``seqno`` accepted as current, or None.
        last_receive: Receive time of the last valid message [s], or None.
        start_time: Receive time of the session's first message [s].
    """

    index: int = 0
    last_seqno: int | None = None
    last_receive: float | None = None
    start_time: float = 0.0


@dataclass(frozen=True, slots=True)
class SessionObservation:
    """Result of :func:`observe`.

    Attributes:
        state: The updated session state.
        kind: The message's ``seqno`` class (FIRST for a new session).
        start: Why a new session starts with this message (NONE if it does not).
        missed: ``seqno`` values skipped before this message.
        current: True if the message is newer than everything seen, so that a
            control cycle may be computed from it (not a duplicate or stale one).
    """

    state: SessionState
    kind: SeqnoKind
    start: SessionStart
    missed: int
    current: bool


def observe(
    state: SessionState,
    seqno: int,
    now: float,
    watchdog_timeout: float,
    reorder_window: int = 8,
) -> SessionObservation:
    """Account for one valid message (pure).

    Args:
        state: Session state before the message.
        seqno: The message's ``seqno``.
        now: Its receive time [s] (any monotonic clock).
        watchdog_timeout: Silence that ends a session [s].
        reorder_window: See :func:`classify_seqno`.
    """
    start = SessionStart.NONE
    if state.last_seqno is None:
        start = SessionStart.FIRST_MESSAGE
    elif is_silent(state, now, watchdog_timeout):
        start = SessionStart.AFTER_SILENCE
    kind, missed = classify_seqno(
        None if start else state.last_seqno, seqno, reorder_window=reorder_window
    )
    if kind is SeqnoKind.RESTART:
        start = SessionStart.SEQNO_ZERO if seqno == 0 else SessionStart.SEQNO_DECREASE
        kind = SeqnoKind.FIRST
    if start:
        new_state = SessionState(
            index=state.index + 1, last_seqno=seqno, last_receive=now, start_time=now
        )
        return SessionObservation(new_state, SeqnoKind.FIRST, start, 0, True)
    current = kind in (SeqnoKind.NEXT, SeqnoKind.GAP)
    new_state = SessionState(
        index=state.index,
        last_seqno=seqno if current else state.last_seqno,
        last_receive=now,
        start_time=state.start_time,
    )
    return SessionObservation(new_state, kind, SessionStart.NONE, missed, current)


def advance(
    state: SessionState, seqno: int, now: float, watchdog_timeout: float
) -> SessionState | None:
    """The state after the session's next message, or None for any other message (pure).

    The common case of :func:`observe`, without its observation: for a ``seqno`` one past
    the session's last (not a wrap to 0) within ``watchdog_timeout`` of the last valid
    message, ``observe(state, seqno, now, watchdog_timeout).state`` (kind NEXT, current,
    nothing missed, no session start); for anything else None, and the caller observes.
    """
    last = state.last_seqno
    if last is None or seqno != last + 1 or is_silent(state, now, watchdog_timeout):
        return None
    return SessionState(state.index, seqno, now, state.start_time)


def is_silent(state: SessionState, now: float, watchdog_timeout: float) -> bool:
    """True if a session exists and no valid message came for ``watchdog_timeout`` [s]."""
    return state.last_receive is not None and now - state.last_receive > watchdog_timeout
