"""First-label confusion matrix, detection by event size and blind time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.evaluation.aggregate import aggregate
from mowerwatch.evaluation.blind import BlindTracker, blind_of_combined, undecided
from mowerwatch.evaluation.breakdown import MISSED, bin_label, confusion_columns, size_bin
from mowerwatch.evaluation.matching import score_log
from mowerwatch.evaluation.render import confusion_rows, size_rows
from mowerwatch.truth import TruthEvent

S = 1_000_000_000


def _ev(kind: str, start_s: float, size: float = 10.0, unit: str = "deg") -> TruthEvent:
    return TruthEvent(
        kind, "driving", int(start_s * S), int((start_s + 1) * S), size=size, size_unit=unit
    )


def _alarm(fault: str, start_s: float) -> AlarmInterval:
    return AlarmInterval(int(start_s * S), int((start_s + 0.3) * S), fault)


def test_confusion_matrix_counts_first_labels_by_hand() -> None:
    # lift_back at 10 s: first onset collision, then lift_back -> first label collision
    # lift_back at 20 s: lift_back first -> right; lift_back at 30 s: nothing -> missed
    # collision at 40 s: collision -> right
    events = [
        _ev("lift_back", 10),
        _ev("lift_back", 20),
        _ev("lift_back", 30),
        _ev("collision", 40),
    ]
    alarms = [
        _alarm("collision", 10.05),
        _alarm("lift_back", 10.5),
        _alarm("lift_back", 20.2),
        _alarm("collision", 40.1),
    ]
    ev = aggregate([score_log(alarms, events, 0, 60 * S, detector="d")])
    s = ev.detectors["d"]
    assert s.confusion == {
        "collision": {"collision": 1},
        "lift_back": {"collision": 1, "lift_back": 1, MISSED: 1},
    }
    assert confusion_columns(s.confusion) == ["collision", "lift_back", MISSED]
    assert confusion_rows(ev, "d") == [["collision", "1", "0", "0"], ["lift_back", "1", "1", "1"]]
    back = s.cases["lift_back/driving"]
    # some onset with the own label counts for label_correct, only the first for first_label
    assert (back.detected, back.label_correct, back.first_label_correct) == (2, 2, 1)
    assert s.all.first_label_correct == 2
    d = back.to_dict()
    assert d["first_label_correct"] == 1 and d["first_label_rate"] == pytest.approx(1 / 3)


def test_size_bins_are_per_unit_with_an_open_last_bin() -> None:
    assert size_bin("deg", 5.0) == (0.0, 8.0)
    assert size_bin("deg", 8.0) == (8.0, 12.0)
    assert size_bin("deg", 34.0) == (20.0, None)
    assert size_bin("m", 0.03) == (0.0, 0.06)
    assert size_bin("m", 0.3) == (0.2, None)
    assert size_bin("furlong", 3.0) == (0.0, None)
    assert bin_label("deg", 8.0, 12.0) == "8-12 deg"
    assert bin_label("deg", 0.0, 8.0) == "< 8 deg"
    assert bin_label("m", 0.2, None) == ">= 0.2 m"


def test_detection_by_size_counts_within_half_and_one_second() -> None:
    events = [
        _ev("lift_front", 10, 6.0),  # onset +0.2 s: within 0.5 s
        _ev("lift_front", 20, 7.0),  # onset +0.8 s: within 1 s only
        _ev("lift_front", 30, 7.5),  # onset +1.5 s: in the window (end + 1 s), later than 1 s
        _ev("lift_front", 40, 25.0),  # missed
        _ev("lift_whole", 50, 0.04, "m"),  # onset -0.05 s (tolerance before): within 0.5 s
    ]
    alarms = [
        _alarm("lift_front", 10.2),
        _alarm("lift_front", 20.8),
        _alarm("lift_front", 31.5),
        _alarm("lift_whole", 49.95),
    ]
    ev = aggregate([score_log(alarms, events, 0, 60 * S, detector="d")])
    rows = {(r.kind, r.label): r for r in ev.detectors["d"].by_size}
    small = rows[("lift_front", "< 8 deg")]
    assert (small.n_events, small.within, small.detected) == (3, (1, 2), 3)
    big = rows[("lift_front", ">= 20 deg")]
    assert (big.n_events, big.within, big.detected) == (1, (0, 0), 0)
    whole = rows[("lift_whole", "< 0.06 m")].to_dict()
    assert whole["within_0_5_s"] == 1 and whole["p_within_1_s"] == 1.0
    assert size_rows(ev, "d", ("lift_whole",)) == [
        ["lift_whole", "< 0.06 m", "1", "1 (100 %)", "1 (100 %)", "1 (100 %)"]
    ]


def _out(t_ns: list[int], stat: list[float]) -> DetectorOutput:
    t = np.asarray(t_ns, dtype=np.int64)
    s = np.asarray(stat)
    return DetectorOutput(
        t, {"r": s.copy()}, {"s": s}, {"s": np.ones_like(s)}, np.zeros(len(t), np.int8)
    )


def test_undecided_is_every_statistic_nan() -> None:
    out = DetectorOutput(
        np.arange(3, dtype=np.int64),
        statistics={"a": np.array([np.nan, 1.0, np.nan]), "b": np.array([np.nan, np.nan, 2.0])},
    )
    assert undecided(out).tolist() == [True, False, False]
    assert undecided(DetectorOutput(np.arange(2, dtype=np.int64))).tolist() == [False, False]
    only_res = DetectorOutput(
        np.arange(2, dtype=np.int64), residuals={"r": np.array([np.nan, 0.0])}
    )
    assert undecided(only_res).tolist() == [True, False]


def test_blind_spans_hold_each_instant_and_count_gaps_and_the_edges() -> None:
    tr = BlindTracker(max_hold_ns=100)
    tr.update(np.array([10, 20, 30, 40]), np.array([False, True, False, False]))
    tr.update(np.array([300, 310]), np.array([False, True]))
    # before the first instant; 20-30 undecided; 40+100 .. 300 a silent gap; 310 to the end
    assert tr.spans(0, 400) == [(0, 10), (20, 30), (140, 300), (310, 400)]
    always = BlindTracker(max_hold_ns=100)
    always.update(np.array([0, 50, 100]), np.zeros(3, dtype=bool))
    assert always.spans(0, 150) == []
    assert BlindTracker().spans(0, 5) == [(0, 5)]


@given(
    st.lists(st.tuples(st.integers(1, 300), st.booleans()), min_size=1, max_size=40),
    st.lists(st.integers(0, 40), max_size=4),
)
def test_blind_spans_do_not_depend_on_where_the_stream_is_cut(
    steps: list[tuple[int, bool]], cuts: list[int]
) -> None:
    t = np.cumsum([d for d, _ in steps]).astype(np.int64)
    u = np.array([b for _, b in steps], dtype=bool)
    whole = BlindTracker(max_hold_ns=100)
    whole.update(t, u)
    parts = BlindTracker(max_hold_ns=100)
    edges = sorted({0, len(t), *(min(c, len(t)) for c in cuts)})
    for a, b in itertools.pairwise(edges):
        parts.update(t[a:b], u[a:b])
    end = int(t[-1]) + 500
    assert parts.spans(0, end) == whole.spans(0, end)


def test_combined_is_blind_only_where_every_detector_is() -> None:
    a = [(0, 10), (20, 40)]
    b = [(5, 25)]
    assert blind_of_combined([a, b], 0, 50) == [(5, 10), (20, 25)]
    assert blind_of_combined([], 0, 50) == [(0, 50)]


def test_blind_time_is_the_fault_free_share_split_by_mode() -> None:
    # 100 s log, driving 0-50 s, one event window 60-62.1 s (1 s event + tolerance + grace)
    event = TruthEvent("collision", "standing", 60 * S, 61 * S)
    sc = score_log(
        [], [event], 0, 100 * S, driving=[(0, 50 * S)], blind=[(40 * S, 70 * S)], detector="d"
    )
    window_ns = int(2.1 * S)
    assert sc.blind_ns == 30 * S - window_ns
    assert sc.blind_ns_by_mode == {"driving": 10 * S, "standing": 20 * S - window_ns}
    ev = aggregate([sc])
    s = ev.detectors["d"]
    assert s.blind_fraction("driving") == pytest.approx(10 / 50)
    assert s.blind_fraction("standing") == pytest.approx((20 - 2.1) / (50 - 2.1))
    assert s.to_dict()["blind_fraction"]["all"] == pytest.approx((30 - 2.1) / (100 - 2.1), abs=1e-6)
    # without blind spans nothing is claimed
    assert (
        aggregate([score_log([], [], 0, S, detector="d")]).detectors["d"].blind_fraction() is None
    )
