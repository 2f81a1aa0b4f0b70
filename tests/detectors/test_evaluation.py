"""Residual evaluation: Gaussian test, two-sided CUSUM, debounce and hold."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mowerwatch.detectors.evaluation import (
    Cusum,
    Debounce,
    Evaluated,
    GaussianTest,
    Hold,
    alpha_for_false_alarm_rate,
    cusum_threshold_for_arl,
    evaluate_segments,
    long_run_sigma,
    make_evaluator,
    siegmund_arl,
)


def _naive_cusum(z: np.ndarray, k: float, ceiling: float) -> np.ndarray:
    up = down = 0.0
    out = []
    for v in z:
        if np.isfinite(v):
            up = min(ceiling, max(0.0, up + v - k))
            down = min(ceiling, max(0.0, down - v - k))
        out.append(max(up, down) if np.isfinite(v) else np.nan)
    return np.array(out)


def test_gaussian_threshold_is_1_96_at_five_percent() -> None:
    assert GaussianTest(alpha=0.05).threshold == pytest.approx(1.959964, abs=1e-6)


def test_gaussian_test_standardises_with_mean_and_sigma() -> None:
    test = GaussianTest(mean=0.28, sigma=0.05, alpha=0.05)
    out = test.update(np.array([0.28, 0.28 + 0.05 * 2.0, 0.28 - 0.05 * 2.5, np.nan]))
    np.testing.assert_allclose(out.statistic[:3], [0.0, 2.0, 2.5])
    assert out.alarm.tolist() == [False, True, True, False]
    assert out.side.tolist() == [0, 1, -1, 0]


def test_per_sample_threshold_for_one_alarm_per_ten_hours_at_18_hz_is_4_81() -> None:
    alpha = alpha_for_false_alarm_rate(18.0, 0.1)
    assert GaussianTest(alpha=alpha).threshold == pytest.approx(4.81, abs=0.01)


def test_siegmund_arl_matches_the_textbook_value_for_k_half_h_eight() -> None:
    assert siegmund_arl(8.0, 0.5) == pytest.approx(19_112, rel=1e-3)
    # two-sided: each side alarms half as often
    assert cusum_threshold_for_arl(19_112 / 2, 0.5) == pytest.approx(8.0, abs=1e-3)


def test_cusum_threshold_grows_with_the_target_run_length() -> None:
    h = [Cusum.for_false_alarm_rate(1.0, 18.0, r).threshold for r in (100.0, 1.0, 0.01)]
    assert h[0] < h[1] < h[2]


def test_cusum_equals_the_clamped_page_recursion() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 1.0, 5000)
    z[1000:1100] += 3.0  # a shift that drives it into the ceiling
    z[3000:3050] -= 4.0
    z[rng.integers(0, 5000, 200)] = np.nan
    cusum = Cusum(sigma=1.0, drift_sigma=0.5, threshold_sigma=6.0)
    out = cusum.update(z)
    np.testing.assert_allclose(out.statistic, _naive_cusum(z, 0.5, 8.0), atol=1e-9)
    assert out.side[1099] == 1 and out.side[3049] == -1


def test_cusum_finds_a_two_sigma_shift_within_a_few_samples() -> None:
    cusum = Cusum(sigma=0.1, drift_sigma=0.5, threshold_sigma=8.0)
    out = cusum.update(np.full(20, 0.2))  # 2 sigma
    assert int(np.argmax(out.alarm)) == 5  # g = 1.5 n > 8 first at n = 6


def test_cusum_in_control_run_length_matches_siegmund() -> None:
    h = cusum_threshold_for_arl(250.0, 0.5)  # two-sided ARL of 250 samples
    rng = np.random.default_rng(11)
    first = []
    for _ in range(300):
        out = Cusum(sigma=1.0, drift_sigma=0.5, threshold_sigma=h).update(rng.normal(size=4000))
        first.append(int(np.argmax(out.alarm)) + 1 if out.alarm.any() else 4000)
    assert np.mean(first) == pytest.approx(250.0, rel=0.2)


def test_alarm_clears_soon_after_the_residual_returns_to_normal() -> None:
    cusum = Cusum(sigma=1.0, drift_sigma=0.5, threshold_sigma=8.0)
    out = cusum.update(np.concatenate([np.full(200, 5.0), np.zeros(20)]))
    assert out.alarm[199] and not out.alarm[200 + 4]  # (U - h) / k = 4 samples


def test_nan_samples_hold_the_cusum_state() -> None:
    a = Cusum(threshold_sigma=5.0).update(np.array([2.0, 2.0, np.nan, np.nan, 2.0]))
    b = Cusum(threshold_sigma=5.0).update(np.array([2.0, 2.0, 2.0]))
    assert np.isnan(a.statistic[2]) and not a.alarm[2]
    assert a.statistic[4] == b.statistic[2]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 3000),
    cuts=st.lists(st.integers(0, 3000), max_size=12),
    seed=st.integers(0, 2**16),
)
def test_cusum_output_does_not_depend_on_how_the_input_is_cut(
    n: int, cuts: list[int], seed: int
) -> None:
    rng = np.random.default_rng(seed)
    r = rng.normal(0.0, 0.05, n) + np.where(rng.random(n) < 0.05, 0.4, 0.0)
    r[rng.random(n) < 0.1] = np.nan
    whole = Cusum(sigma=0.05, threshold_sigma=4.0).update(r)
    cusum = Cusum(sigma=0.05, threshold_sigma=4.0)
    bounds = [0, *sorted(c for c in cuts if c < n), n]
    parts = Evaluated.concat([cusum.update(r[lo:hi]) for lo, hi in itertools.pairwise(bounds)])
    assert np.array_equal(whole.statistic, parts.statistic, equal_nan=True)
    assert np.array_equal(whole.alarm, parts.alarm)
    assert np.array_equal(whole.side, parts.side)


def test_reset_restores_a_fresh_cusum() -> None:
    cusum = Cusum(threshold_sigma=3.0)
    first = cusum.update(np.array([1.0, 3.0, 3.0, -1.0]))
    cusum.reset()
    again = cusum.update(np.array([1.0, 3.0, 3.0, -1.0]))
    assert np.array_equal(first.statistic, again.statistic)


def test_evaluate_segments_restarts_the_state_at_each_segment_start() -> None:
    cusum = Cusum(threshold_sigma=100.0)
    r = np.array([2.0, 2.0, 2.0, 2.0])
    out = evaluate_segments(cusum, r, np.array([True, False, True, False]))
    assert out.statistic.tolist() == [1.5, 3.0, 1.5, 3.0]


def test_make_evaluator_builds_either_kind_and_rejects_others() -> None:
    g = make_evaluator("gaussian", sigma=0.06, sample_rate_hz=18.0, alpha=0.05)
    c = make_evaluator("cusum", sigma=0.06, sample_rate_hz=18.0, false_alarms_per_hour=0.1)
    assert isinstance(g, GaussianTest) and isinstance(c, Cusum)
    assert c.threshold == pytest.approx(cusum_threshold_for_arl(18 * 3600 / 0.1))
    with pytest.raises(ValueError, match="choose one of"):
        make_evaluator("bayes", sigma=1.0, sample_rate_hz=18.0)


def test_debounce_raises_only_after_the_alarm_held_long_enough() -> None:
    d = Debounce(min_duration_ns=100)
    t = np.arange(0, 400, 50, dtype=np.int64)
    raw = np.array([0, 1, 1, 1, 0, 1, 1, 0], dtype=bool)
    assert d.update(t, raw).tolist() == [False, False, False, True, False, False, False, False]


def test_hold_bridges_short_gaps_and_ends_after_the_hold_time() -> None:
    h = Hold(hold_ns=100)
    t = np.arange(0, 500, 50, dtype=np.int64)
    raw = np.array([0, 1, 0, 0, 1, 0, 0, 0, 0, 0], dtype=bool)
    assert h.update(t, raw).tolist() == [
        False,
        True,
        True,
        True,
        True,
        True,
        True,
        False,
        False,
        False,
    ]


@settings(max_examples=40, deadline=None)
@given(
    raw=st.lists(st.booleans(), min_size=1, max_size=200),
    cut=st.integers(0, 200),
    hold=st.integers(0, 300),
)
def test_debounce_and_hold_do_not_depend_on_the_cut(raw: list[bool], cut: int, hold: int) -> None:
    r = np.array(raw)
    t = np.arange(r.shape[0], dtype=np.int64) * 37
    for make in (lambda: Debounce(hold), lambda: Hold(hold)):
        whole = make().update(t, r)
        obj = make()
        parts = np.concatenate([obj.update(t[:cut], r[:cut]), obj.update(t[cut:], r[cut:])])
        assert np.array_equal(whole, parts)


def test_long_run_sigma_of_an_ar1_residual_exceeds_its_sigma_by_the_textbook_factor() -> None:
    rng = np.random.default_rng(11)
    rho, n = 0.5, 20_000
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    for i in range(1, n):
        x[i] = rho * x[i - 1] + e[i]
    runs = list(np.split(x, 4))
    sigma = float(x.std())
    # Bartlett weights at lag 36 shave ~2 % off sqrt((1 + rho) / (1 - rho)) = sqrt(3)
    assert long_run_sigma(runs, lag_max=36) == pytest.approx(sigma * np.sqrt(3.0), rel=0.05)
    white = list(np.split(e, 4))
    assert long_run_sigma(white, lag_max=36) == pytest.approx(float(e.std()), rel=0.05)
    assert long_run_sigma([np.ones(5)], lag_max=3) == 0.0  # no spread
