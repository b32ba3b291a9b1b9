"""The supervisor-overhead benchmark's arithmetic: steps inside acquisition windows and the two rates."""

from __future__ import annotations

import pytest

from bench.runtime import StepLog, acquisition_rates, median_rate, rate, step_windows


def _log(period_outside: float, period_inside: float, window: tuple[float, float]) -> StepLog:
    """Steps every period_outside s, every period_inside s inside ``window``; 0..10 s."""
    ends, t, s = {}, 0.0, 0
    while t <= 10.0 + 1e-9:
        ends[s] = t
        s += 1
        t += period_inside if window[0] <= t < window[1] else period_outside
    return StepLog(ends)


def test_steps_in_windows_are_those_ending_inside():
    ends = {1: 0.5, 2: 1.0, 3: 1.5, 4: 2.5}
    assert step_windows([(1.0, 1.5, 0, 0)], ends) == {3}  # ends at t0 are outside, at t1 inside
    assert step_windows([(0.4, 1.0, 0, 0), (2.0, 3.0, 0, 0)], ends) == {1, 2, 4}


def test_acquisition_rates_recover_the_two_step_rates():
    log = _log(0.1, 0.2, (4.0, 6.0))  # 10 steps/s outside, 5 inside
    inside, outside, n_in, n_out = acquisition_rates([(4.0, 6.0, 0, 0)], log)
    assert inside == pytest.approx(5.0, rel=0.05)
    assert outside == pytest.approx(10.0, rel=0.05)
    assert n_in + n_out == len(log.ends) - 1


def test_rates_of_step_durations():
    log = StepLog({0: 0.0, 1: 0.1, 2: 0.3, 3: 0.4, 5: 1.0})
    d = log.durations([1, 2, 3, 4, 5])  # step 4 is missing: steps 4 and 5 have no duration
    assert d == pytest.approx([0.1, 0.2, 0.1])
    assert rate(d) == pytest.approx(3 / 0.4)
    assert median_rate(d) == pytest.approx(10.0)
