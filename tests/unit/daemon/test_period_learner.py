"""The hybrid wait's period learner: the median of recent intervals, forgotten at a
session start, so that a stream that begins with a pause is learned within two datagrams."""

from __future__ import annotations

from egm_dmp.daemon.period import WINDOW, PeriodLearner

MS = 1_000_000


def _stream(learner: PeriodLearner, t0: int, intervals: list[int]) -> int:
    t = t0
    learner.note(t)
    for dt in intervals:
        t += dt
        learner.note(t)
    return t


def test_a_stream_that_starts_with_a_pause_is_learned_at_once() -> None:
    learner = PeriodLearner()
    # The robot's stream: a 62 ms pause after its first message, then 250 Hz.
    _stream(learner, 10 * MS, [62 * MS, 4 * MS])
    assert learner.period_ns == 4 * MS
    _stream(learner, 200 * MS, [4 * MS] * 40)
    assert learner.period_ns == 4 * MS


def test_a_few_late_or_lost_datagrams_do_not_move_the_period() -> None:
    learner = PeriodLearner()
    t = _stream(learner, MS, [4 * MS] * WINDOW)
    t = _stream(learner, t + 4 * MS, [8 * MS, 4 * MS, 4_300_000, 3_700_000, 60 * MS, 4 * MS])
    assert learner.period_ns == 4 * MS
    assert learner.last_ns == t


def test_gaps_and_bursts_outside_the_believed_range_are_left_out() -> None:
    learner = PeriodLearner()
    _stream(learner, MS, [2_000 * MS, 200_000, 500 * MS])  # a silence, a burst, a pause
    assert learner.period_ns == 0


def test_a_new_session_forgets_the_old_period() -> None:
    learner = PeriodLearner()
    t = _stream(learner, MS, [12 * MS] * (2 * WINDOW))
    assert learner.period_ns == 12 * MS
    learner.reset()
    assert (learner.period_ns, learner.last_ns) == (0, 0)
    # The first interval of the new session is measured from its first message.
    _stream(learner, t + 5_000 * MS, [60 * MS, 4 * MS, 4 * MS])
    assert learner.period_ns == 4 * MS


def test_a_changed_rate_is_followed_within_half_a_window() -> None:
    learner = PeriodLearner()
    t = _stream(learner, MS, [4 * MS] * (3 * WINDOW))
    _stream(learner, t, [8 * MS] * (WINDOW // 2 + 1))
    assert learner.period_ns == 8 * MS
