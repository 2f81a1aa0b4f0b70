"""The evaluator's matching rules on hand-made alarm and event lists."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.evaluation.aggregate import aggregate, delay_stats_s
from mowerwatch.evaluation.matching import NS_PER_H, MatchRules, merge_alarms, score_log
from mowerwatch.evaluation.ratios import RatioSeries, ratio_of, scaled_codes
from mowerwatch.evaluation.render import evaluation_markdown
from mowerwatch.evaluation.spans import level_spans
from mowerwatch.evaluation.tuning import tune_threshold_scale
from mowerwatch.truth import TruthEvent

S = 1_000_000_000


def ev(
    kind: str, start_s: float, end_s: float, mode: str = "driving", side: str = ""
) -> TruthEvent:
    return TruthEvent(kind, mode, round(start_s * S), round(end_s * S), side=side)


def al(start_s: float, end_s: float, fault: str = "lift_front") -> AlarmInterval:
    return AlarmInterval(round(start_s * S), round(end_s * S), fault)


def test_alarms_closer_than_merge_gap_form_one_episode() -> None:
    eps = merge_alarms([al(1.0, 1.2), al(1.6, 2.0, "lift_back"), al(2.6, 3.0)], S // 2)
    assert [(e.start_ns, e.end_ns) for e in eps] == [(1 * S, 2 * S), (round(2.6 * S), 3 * S)]
    assert eps[0].faults == ("lift_front", "lift_back")


def test_gap_of_exactly_merge_gap_does_not_merge() -> None:
    eps = merge_alarms([al(1.0, 1.5), al(2.0, 2.5)], S // 2)
    assert len(eps) == 2


def test_chattering_in_fault_free_time_counts_as_one_false_alarm() -> None:
    alarms = [al(10.0 + 0.3 * k, 10.1 + 0.3 * k) for k in range(10)]
    score = score_log(alarms, [], 0, 3600 * S)
    assert len(score.false_alarms) == 1
    assert score.false_alarms[0].end_ns == round(12.8 * S)


def test_alarm_onset_inside_event_detects_it_with_signed_delay() -> None:
    score = score_log([al(20.25, 21.0)], [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    (m,) = score.matches
    assert m.detected and m.label_correct
    assert m.delay_ns == round(0.25 * S)
    assert score.false_alarms == []


def test_alarm_just_before_event_start_is_within_tolerance_and_has_negative_delay() -> None:
    score = score_log([al(19.95, 21.0)], [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    assert score.matches[0].delay_ns == -round(0.05 * S)
    assert score.false_alarms == []


def test_alarm_too_early_is_a_false_alarm_and_the_event_is_missed() -> None:
    score = score_log([al(19.5, 23.0)], [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    (m,) = score.matches
    assert not m.detected
    assert m.alarm_active_at_start
    assert len(score.false_alarms) == 1


def test_late_alarm_within_grace_detects_and_after_grace_is_false() -> None:
    event = ev("lift_back", 20.0, 22.0)
    within = score_log([al(22.9, 23.5, "lift_back")], [event], 0, 60 * S)
    assert within.matches[0].delay_ns == round(2.9 * S)
    assert within.false_alarms == []
    after = score_log([al(23.2, 23.5, "lift_back")], [event], 0, 60 * S)
    assert not after.matches[0].detected
    assert len(after.false_alarms) == 1


def test_earliest_onset_in_window_is_the_detecting_one() -> None:
    alarms = [al(21.0, 21.2, "external_force"), al(20.5, 20.6, "lift_back")]
    score = score_log(alarms, [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    m = score.matches[0]
    assert m.delay_ns == round(0.5 * S)
    assert m.alarm_fault == "lift_back"


def test_wrong_label_detects_but_is_not_label_correct() -> None:
    score = score_log([al(20.2, 21.0, "lift_back")], [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    m = score.matches[0]
    assert m.detected and not m.label_correct
    assert m.label_delay_ns is None


def test_label_correct_delay_uses_first_onset_with_the_right_label() -> None:
    alarms = [al(20.1, 20.4, "external_force"), al(20.4, 21.0, "lift_front")]
    score = score_log(alarms, [ev("lift_front", 20.0, 22.0)], 0, 60 * S)
    m = score.matches[0]
    assert m.delay_ns == round(0.1 * S)
    assert m.label_delay_ns == round(0.4 * S)


def test_one_alarm_spanning_two_events_detects_only_the_first() -> None:
    events = [ev("lift_front", 20.0, 21.0), ev("lift_front", 25.0, 26.0)]
    score = score_log([al(20.3, 26.5)], events, 0, 60 * S)
    first, second = score.matches
    assert first.detected
    assert not second.detected and second.alarm_active_at_start
    assert score.false_alarms == []


def test_onset_in_overlapping_windows_detects_both_events() -> None:
    events = [ev("lift_front", 20.0, 21.0), ev("collision", 21.5, 22.0)]
    score = score_log([al(21.45, 21.8)], events, 0, 60 * S)
    assert [m.detected for m in score.matches] == [True, True]
    assert score.matches[1].delay_ns == -round(0.05 * S)


def test_fault_free_time_excludes_event_windows_with_grace_and_tolerance() -> None:
    events = [ev("lift_front", 100.0, 102.0), ev("lift_back", 102.5, 104.0)]
    score = score_log([], events, 0, 1000 * S)
    # windows [99.9, 103.0] and [102.4, 105.0] merge into [99.9, 105.0]
    assert score.fault_free_ns == 1000 * S - round(5.1 * S)


def test_event_windows_are_clipped_to_the_log() -> None:
    score = score_log([], [ev("lift_front", 0.0, 2.0)], 0, 10 * S)
    assert score.fault_free_ns == 7 * S


def test_false_alarms_per_hour_arithmetic() -> None:
    # 2 h log, one 1 s event (window 2.1 s), 3 false alarms.
    alarms = [al(10.0, 10.5), al(2000.0, 2001.0), al(5000.0, 5000.2), al(3600.05, 3600.5)]
    score = score_log(alarms, [ev("lift_front", 3600.0, 3601.0)], 0, 7200 * S)
    evaluation = aggregate([score])
    row = evaluation.detectors[""].all
    assert row.false_alarms == 3
    assert row.fault_free_ns == 7200 * S - round(2.1 * S)
    assert row.false_alarms_per_h == pytest.approx(3 / ((7200 - 2.1) / 3600))


def test_empty_inputs_give_zero_counts_and_no_rate_without_fault_free_time() -> None:
    score = score_log([], [], 5 * S, 5 * S)
    assert score.matches == [] and score.false_alarms == [] and score.fault_free_ns == 0
    row = aggregate([score]).detectors[""].all
    assert row.n_events == 0 and row.missed == 0
    assert row.false_alarms_per_h is None
    assert aggregate([]).detectors == {}


def test_log_ending_before_start_is_rejected() -> None:
    with pytest.raises(ValueError, match="before it starts"):
        score_log([], [], 10, 5)


def test_false_alarms_and_fault_free_time_split_by_mode() -> None:
    driving = [(0, 1800 * S)]  # drives the first half hour, then stands
    alarms = [al(100.0, 100.5), al(2000.0, 2000.5), al(3000.0, 3000.5)]
    events = [
        ev("lift_front", 600.0, 601.0, "driving"),
        ev("lift_back", 2400.0, 2401.0, "standing"),
    ]
    score = score_log(alarms, events, 0, 3600 * S, driving=driving, log="a", detector="d")
    assert [fa.mode for fa in score.false_alarms] == ["driving", "standing", "standing"]
    assert score.fault_free_ns_by_mode["driving"] == 1800 * S - round(2.1 * S)
    assert score.fault_free_ns_by_mode["standing"] == 1800 * S - round(2.1 * S)
    cases = aggregate([score]).detectors["d"].cases
    assert cases["lift_front/driving"].false_alarms == 1
    assert cases["lift_back/standing"].false_alarms == 2
    assert cases["lift_back/standing"].fa_scope == "standing"


def test_aggregation_pools_logs_and_keeps_lift_side_sides() -> None:
    a = score_log(
        [al(10.2, 11.0, "lift_side")],
        [ev("lift_side", 10.0, 12.0, side="left"), ev("lift_side", 30.0, 32.0, side="right")],
        0,
        60 * S,
        log="a",
        detector="d",
    )
    b = score_log(
        [al(5.6, 6.0, "lift_side")],
        [ev("lift_side", 5.0, 7.0, side="right")],
        0,
        60 * S,
        log="b",
        detector="d",
    )
    cs = aggregate([a, b]).detectors["d"].cases["lift_side/driving"]
    assert (cs.n_events, cs.detected, cs.missed) == (3, 2, 1)
    assert cs.sides == {"left": [1, 1, 1], "right": [2, 1, 1]}
    d = cs.to_dict()
    assert d["delay_median_s"] == pytest.approx(0.4)
    assert d["delay_max_s"] == pytest.approx(0.6)
    assert d["sides"]["right"] == {"n_events": 2, "detected": 1, "label_correct": 1}


def test_delay_percentiles() -> None:
    stats = delay_stats_s([int(x * S) for x in (0.1, 0.2, 0.3, 0.4, 1.4)])
    assert stats == {
        "median": 0.3,
        "p90": pytest.approx(1.0),
        "p95": pytest.approx(1.2),
        "max": 1.4,
    }
    assert delay_stats_s([]) == {"median": None, "p90": None, "p95": None, "max": None}


def test_json_form_is_serialisable_and_has_the_documented_fields() -> None:
    score = score_log(
        [al(20.2, 21.0)], [ev("lift_front", 20.0, 22.0)], 0, 60 * S, log="x.bag", detector="d"
    )
    doc = json.loads(json.dumps(aggregate([score], MatchRules()).to_dict()))
    assert doc["schema"] == "mowerwatch.evaluation" and doc["schema_version"] == 1
    assert doc["rules"] == {"merge_gap_s": 0.5, "tolerance_before_s": 0.1, "grace_s": 1.0}
    row = doc["detectors"]["d"]["cases"]["lift_front/driving"]
    assert row["detected"] == 1 and row["delay_median_s"] == pytest.approx(0.2)
    assert doc["events"][0]["delay_s"] == pytest.approx(0.2)
    assert "| d | lift_front/driving | 1 | 1 | 0 | 1 |" in evaluation_markdown(aggregate([score]))


def test_driving_spans_follow_the_held_level() -> None:
    t = np.array([0, 1, 2, 3, 4, 5], dtype=np.int64) * S
    moving = [False, True, True, False, True, True]
    assert level_spans(t, moving, 6 * S) == [(1 * S, 3 * S), (4 * S, 6 * S)]


def _series(ratio: list[float], codes: list[int], dt_s: float = 1.0) -> RatioSeries:
    t = (np.arange(len(ratio)) * dt_s * S).astype(np.int64)
    return RatioSeries(
        t, np.asarray(ratio), np.asarray(codes, dtype=np.int8), 0, int(len(ratio) * dt_s * S)
    )


def test_ratio_is_largest_statistic_over_threshold() -> None:
    out = DetectorOutput(
        t_ns=np.arange(3, dtype=np.int64),
        statistics={"a": np.array([1.0, 4.0, np.nan]), "b": np.array([3.0, 1.0, 1.0])},
        thresholds={"a": np.array([2.0, 2.0, 2.0]), "b": np.array([2.0, 2.0, 2.0])},
        fault_code=np.zeros(3, dtype=np.int8),
    )
    np.testing.assert_allclose(ratio_of(out), [1.5, 2.0, 0.5])
    assert np.isinf(ratio_of(DetectorOutput(t_ns=np.arange(2, dtype=np.int64)))).all()


def test_scaled_codes_keep_only_alarms_above_the_scaled_threshold() -> None:
    codes = np.array([0, 1, 1, 1], dtype=np.int8)
    ratio = np.array([0.5, 1.2, 2.5, 1.1])
    assert scaled_codes(codes, ratio, 2.0).tolist() == [0, 0, 1, 0]
    assert scaled_codes(codes, ratio, 1.0).tolist() == [0, 1, 1, 1]
    with pytest.raises(ValueError):
        scaled_codes(codes, ratio, 0.5)


def test_tuned_scale_silences_fault_free_data_when_target_allows_none() -> None:
    # one hour at 1 Hz; three excursions of ratio 1.5, 2 and 3 (all alarming at scale 1)
    ratio = np.full(3600, 0.5)
    ratio[[100, 1000, 2000]] = [1.5, 2.0, 3.0]
    codes = (ratio > 1).astype(int).tolist()
    choice = tune_threshold_scale([_series(ratio.tolist(), codes)], target_per_h=0.1)
    assert 3.0 <= choice.scale < 3.03 and choice.false_alarms == 0
    assert choice.fault_free_h == pytest.approx(1.0)
    # a target of 2 per hour allows two false alarms: the scale need only pass the 1.5 peak
    relaxed = tune_threshold_scale([_series(ratio.tolist(), codes)], target_per_h=2.0)
    assert 1.5 <= relaxed.scale < 2.0 and relaxed.false_alarms == 2


def test_tuning_reaches_many_hours_of_data_arithmetic() -> None:
    # 20 h at 0.1 Hz with exactly two alarms: 0.1 FA/h allows both.
    n = 20 * 360
    ratio = np.full(n, 0.2)
    ratio[[10, 5000]] = 1.8
    codes = (ratio > 1).astype(int).tolist()
    choice = tune_threshold_scale([_series(ratio.tolist(), codes, dt_s=10.0)], 0.1)
    assert choice.scale == 1.0 and choice.false_alarms == 2
    assert choice.false_alarms_per_h == pytest.approx(2 / (n * 10 * S / NS_PER_H))


def test_latched_alarm_is_one_false_alarm_but_on_most_of_the_fault_free_time() -> None:
    # on from 10 s to the end of a 100 s log with one event at 50-51 s (window 49.9-52 s)
    events = [ev("lift_front", 50.0, 51.0)]
    score = score_log([al(10.0, 100.0)], events, 0, 100 * S, driving=[(0, 30 * S)])
    assert len(score.false_alarms) == 1 and not score.matches[0].detected
    assert score.alarm_on_ns == 90 * S - round(2.1 * S)
    assert score.alarm_on_ns_by_mode == {"driving": 20 * S, "standing": 70 * S - round(2.1 * S)}
    row = aggregate([score]).detectors[""].all
    assert row.alarm_on_fraction == pytest.approx((90 - 2.1) / (100 - 2.1))
    assert row.to_dict()["alarm_on_fraction"] == pytest.approx((90 - 2.1) / (100 - 2.1))


def test_the_former_scoring_module_hands_out_the_library_objects() -> None:
    import mowerwatch.scoring as old
    from mowerwatch.evaluation import matching, ratios, spans

    assert old.score_log is matching.score_log and old.match_event is matching.match_event
    assert old.ratio_of is ratios.ratio_of and old.driving_spans is spans.level_spans
    assert all(hasattr(old, name) for name in old.__all__)
