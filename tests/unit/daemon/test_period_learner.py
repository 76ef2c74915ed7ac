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


def test_the_due_time_follows_the_robot_s_clock_not_its_late_datagrams() -> None:
    """A robot on its own 4 ms clock, nine datagrams in ten up to 50 us late and one in ten
    up to 0.5 ms late (never early): the due time, a period after the grid, stays within
    -0.03 and +0.08 ms of the robot's clock (the wait wakes 0.15 ms early and stays awake
    0.1 ms past it); a period after the last receive time was up to 0.5 ms late."""
    import random

    rng = random.Random(3)
    learner = PeriodLearner()
    t0 = 50 * MS
    errors, naive = [], []
    for k in range(2000):
        late = rng.randrange(0, 50_000) if rng.random() < 0.9 else rng.randrange(0, 500_000)
        learner.note(t0 + k * 4 * MS + late)
        if k >= WINDOW:
            truth = t0 + (k + 1) * 4 * MS
            errors.append(learner.due_ns - truth)
            naive.append(learner.last_ns + learner.period_ns - truth)
    errors.sort()
    assert errors[len(errors) // 100] >= -30_000 and errors[-len(errors) // 100] <= 80_000
    assert sorted(naive)[-len(naive) // 100] > 400_000  # what the wait went by before


def test_the_grid_creeps_after_a_robot_whose_period_is_longer_than_learned() -> None:
    learner = PeriodLearner()
    _stream(learner, 10 * MS, [4 * MS] * 20)
    # From here the robot's period is 4.004 ms: the grid creeps after it by at most
    # CREEP_NS per datagram until the median has it, then is on it again.
    t = learner.grid_ns
    for _ in range(50):
        t += 4_004_000
        learner.note(t)
        assert t - learner.grid_ns <= 4_000 * WINDOW
    assert learner.period_ns == 4_004_000
    assert learner.grid_ns == t and learner.due_ns == t + 4_004_000


def test_the_grid_starts_afresh_after_a_pause_and_at_a_reset() -> None:
    learner = PeriodLearner()
    t = _stream(learner, 10 * MS, [4 * MS] * 20)
    learner.note(t + 250 * MS)  # a pause beyond MAX_PERIOD_NS
    assert learner.grid_ns == t + 250 * MS
    learner.reset()
    assert (learner.grid_ns, learner.last_ns, learner.period_ns) == (0, 0, 0)
