"""Session detection (seqno rules, wrap, silence) and the mode machine."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from egm_dmp.control.modes import Mode, ModeInputs, next_mode
from egm_dmp.egm.session import (
    UINT32_MODULUS,
    SeqnoKind,
    SessionObservation,
    SessionStart,
    SessionState,
    advance,
    classify_seqno,
    is_silent,
    observe,
)

WD = 0.1


def _feed(seqnos: list[int], dt: float = 0.004) -> list[SessionObservation]:
    state = SessionState()
    out: list[SessionObservation] = []
    for i, s in enumerate(seqnos):
        obs = observe(state, s, i * dt, WD)
        out.append(obs)
        state = obs.state
    return out


def test_first_message_starts_a_session() -> None:
    obs = _feed([352216])[0]
    assert obs.start is SessionStart.FIRST_MESSAGE
    assert obs.current
    assert obs.state.index == 1


def test_counting_up_stays_in_the_session() -> None:
    obs = _feed(list(range(100, 120)))
    assert [o.start for o in obs[1:]] == [SessionStart.NONE] * 19
    assert all(o.kind is SeqnoKind.NEXT for o in obs[1:])
    assert obs[-1].state.index == 1


def test_uint32_wrap_is_not_a_restart() -> None:
    top = UINT32_MODULUS - 2
    obs = _feed([top, top + 1, 1, 2])  # 0 lost in the wrap
    assert [o.start for o in obs] == [SessionStart.FIRST_MESSAGE] + [SessionStart.NONE] * 3
    assert obs[2].kind is SeqnoKind.GAP and obs[2].missed == 1


def test_seqno_zero_restarts() -> None:
    obs = _feed([5, 6, 7, 0, 1])
    assert obs[3].start is SessionStart.SEQNO_ZERO
    assert obs[3].state.index == 2
    assert obs[4].kind is SeqnoKind.NEXT


def test_large_decrease_restarts_small_one_is_stale() -> None:
    obs = _feed([1000, 1001, 1002, 999, 1003, 10])
    assert obs[3].kind is SeqnoKind.STALE and not obs[3].current
    assert obs[3].state.last_seqno == 1002
    assert obs[4].kind is SeqnoKind.NEXT
    assert obs[5].start is SessionStart.SEQNO_DECREASE


def test_duplicate_is_answered_but_not_current() -> None:
    obs = _feed([7, 8, 8, 9])
    assert obs[2].kind is SeqnoKind.DUPLICATE and not obs[2].current
    assert obs[3].kind is SeqnoKind.NEXT


def test_gap_counts_missed() -> None:
    obs = _feed([10, 11, 15])
    assert obs[2].kind is SeqnoKind.GAP and obs[2].missed == 3 and obs[2].current


def test_silence_starts_a_new_session() -> None:
    state = observe(SessionState(), 10, 0.0, WD).state
    assert not is_silent(state, 0.05, WD)
    assert is_silent(state, 0.2, WD)
    obs = observe(state, 11, 0.2, WD)
    assert obs.start is SessionStart.AFTER_SILENCE
    assert obs.state.index == 2
    assert obs.state.start_time == 0.2


@given(st.integers(0, UINT32_MODULUS - 1), st.integers(1, 1000))
def test_forward_steps_never_restart(start: int, step: int) -> None:
    seqno = (start + step) % UINT32_MODULUS
    kind, missed = classify_seqno(start, seqno)
    if seqno == 0:
        assert kind is SeqnoKind.RESTART
    else:
        assert kind in (SeqnoKind.NEXT, SeqnoKind.GAP)
        assert missed == step - 1


@given(st.integers(0, UINT32_MODULUS - 1), st.integers(9, 2**31 - 1))
def test_large_backward_steps_restart(start: int, back: int) -> None:
    kind, _ = classify_seqno(start, (start - back) % UINT32_MODULUS)
    assert kind is SeqnoKind.RESTART


def test_mode_machine_lifecycle() -> None:
    m = Mode.WAITING
    m = next_mode(m, ModeInputs(message=True, session_started=True))
    assert m is Mode.HOLDING
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=False))
    assert m is Mode.HOLDING
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True))
    assert m is Mode.RUNNING
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True, robot_ready=False))
    assert m is Mode.HOLDING  # motors off / RAPID stopped
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True))
    assert m is Mode.RUNNING
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True, converged=True))
    assert m is Mode.CONVERGED
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True, converged=True))
    assert m is Mode.CONVERGED
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True, diverged=True))
    assert m is Mode.RUNNING
    m = next_mode(m, ModeInputs(silent=True))
    assert m is Mode.WAITING
    m = next_mode(m, ModeInputs(message=True, hold_elapsed=True))
    assert m is Mode.HOLDING  # a returning robot is first held
    m = next_mode(m, ModeInputs(stop_requested=True))
    assert m is Mode.STOPPING
    assert next_mode(m, ModeInputs(message=True, session_started=True)) is Mode.STOPPING


def test_hold_only_never_runs() -> None:
    m = next_mode(Mode.WAITING, ModeInputs(message=True, session_started=True))
    for _ in range(5):
        m = next_mode(m, ModeInputs(message=True, hold_elapsed=True, has_motion=False))
    assert m is Mode.HOLDING


def test_new_session_always_holds_first() -> None:
    for mode in (Mode.RUNNING, Mode.CONVERGED, Mode.HOLDING):
        inputs = ModeInputs(message=True, session_started=True, hold_elapsed=True)
        assert next_mode(mode, inputs) is Mode.HOLDING


@given(
    st.integers(0, 5),
    st.none() | st.integers(0, UINT32_MODULUS - 1),
    st.none() | st.floats(0.0, 10.0),
    st.integers(0, UINT32_MODULUS - 1),
    st.floats(0.0, 10.5),
    st.booleans(),
)
def test_advance_is_observe_for_the_next_message_and_none_for_any_other(
    index: int,
    last: int | None,
    received: float | None,
    seqno: int,
    now: float,
    next_one: bool,
) -> None:
    """The loop's shortcut agrees with :func:`observe` on every message it takes, and
    leaves every other one (a start, a gap, a duplicate, a wrap, a silence) to it."""
    if next_one and last is not None:
        seqno = (last + 1) % UINT32_MODULUS
    state = SessionState(index, last, received, 0.5)
    obs = observe(state, seqno, now, WD)
    fast = advance(state, seqno, now, WD)
    common = obs.kind is SeqnoKind.NEXT and obs.current and not obs.start and not obs.missed
    assert (fast is not None) == common
    if fast is not None:
        assert fast == obs.state
