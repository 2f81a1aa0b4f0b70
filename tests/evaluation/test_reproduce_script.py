"""The results page of scripts/reproduce_thesis.py, rendered from hand-made scores."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from mowerwatch.alarms import AlarmInterval
from mowerwatch.evaluation.aggregate import aggregate
from mowerwatch.evaluation.matching import score_log
from mowerwatch.truth import TruthEvent, save_truth

S = 1_000_000_000
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "reproduce_thesis.py"


@pytest.fixture(scope="module")
def script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("reproduce_thesis", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_thesis"] = module
    spec.loader.exec_module(module)
    return module


def _events() -> list[TruthEvent]:
    return [
        TruthEvent("lift_front", "driving", 10 * S, 12 * S),
        TruthEvent("lift_back", "driving", 30 * S, 32 * S),
    ]


def test_matrix_lists_cases_down_and_detectors_across(script: ModuleType) -> None:
    alarms = [AlarmInterval(10 * S + S // 4, 11 * S, "lift_front")]
    scores = [
        score_log(alarms, _events(), 0, 60 * S, driving=[(0, 60 * S)], log="a", detector=d)
        for d in ("pitch_current_static", "frequency")
    ]
    text = script.matrix_markdown(aggregate(scores))
    assert "| case | `pitch_current_static` | `frequency` |" in text
    assert "| lift_front/driving | 1/1 (1) 0.25/0.25 s | 1/1 (1) 0.25/0.25 s |" in text
    assert "| lift_back/driving | 0/1 (0) | 0/1 (0) |" in text


def test_checks_say_back_lifts_are_lost_first_when_they_are(script: ModuleType) -> None:
    alarms = [AlarmInterval(10 * S + S // 4, 11 * S, "lift_front")]
    ev = aggregate(
        [score_log(alarms, _events(), 0, 60 * S, log="a", detector="pitch_current_static")]
    )
    checks = " ".join(script.thesis_checks(ev, ev))
    assert "front+whole lifts 1/1 (100 %), back lifts 0/1 (0 %)" in checks
    assert "agrees with the thesis (back lifts are lost first)" in checks


def test_suite_split_keeps_fault_free_logs_apart(script: ModuleType, tmp_path: Path) -> None:
    names = [
        "lift_back_driving_s0.bag",
        "fault_free_mixed_s0.bag",
        "fault_free_mixed_s1.bag",
        "fault_free_slopes_s0.bag",
    ]
    for name in names:
        (tmp_path / name).write_bytes(b"")
        save_truth(tmp_path / f"{name}.truth.json", _events() if "lift" in name else [])
    suite = script.split_suite(script.find_logs(tmp_path))
    assert [p.name for p in suite.fault] == ["lift_back_driving_s0.bag"]
    assert [p.name for p in suite.calibration] == [
        "fault_free_mixed_s0.bag",
        "fault_free_slopes_s0.bag",
    ]
    assert [p.name for p in suite.held_out] == ["fault_free_mixed_s1.bag"]
    assert not suite.shared_fault_free


def test_placeholders_fill_the_note_from_the_run(script: ModuleType) -> None:
    alarms = [AlarmInterval(10 * S + S // 4, 11 * S, "lift_front")]
    ev = aggregate(
        [
            score_log(
                alarms,
                _events(),
                0,
                3600 * S,
                driving=[(0, 3600 * S)],
                log="a",
                detector="pitch_current_static",
            )
        ]
    )
    peaks = script.Peaks(
        {("pitch_current_static", "lift_back/driving"): [0.0, 3.5, 4.5]},
        {"pitch_current_static": (6.25, "rough.bag", 1248.8)},
    )
    choice = script.ExactChoice(6.25, 6.08, 0, 2.17, 6.25, 5)
    text = (
        "{{tuned:pitch_current_static:lift_front/driving+lift_back/driving:det}} "
        "{{tuned:pitch_current_static:lift_front/driving:delay}} "
        "{{peak:pitch_current_static:lift_back/driving}} {{scale:pitch_current_static}} "
        "{{ffpeak:pitch_current_static}} {{cal:pitch_current_static:a}}"
    )
    out = script.resolve_placeholders(
        text,
        {"tuned": ev},
        {"pitch_current_static": choice},
        peaks,
        {"pitch_current_static": {"a": 0.012972}},
    )
    assert out == "1/2 0.25 s 3.50 x6.25 6.25 (`rough.bag` at 1249 s) 0.01297"


def test_unknown_placeholder_stops_the_script(script: ModuleType) -> None:
    ev = aggregate([score_log([], _events(), 0, 60 * S, log="a", detector="frequency")])
    with pytest.raises(SystemExit, match="bad placeholder"):
        script.resolve_placeholders(
            "{{tuned:nosuch:all:det}}", {"tuned": ev}, {}, script.Peaks({}, {}), {}
        )


def test_find_logs_takes_the_suite_listing_not_leftovers_in_the_folder(
    script: ModuleType, tmp_path: Path
) -> None:
    import json

    for name in ("fault_free_mixed_s100.bag", "fault_free_mixed_s0.bag"):  # s0: left over
        (tmp_path / name).write_bytes(b"")
        save_truth(tmp_path / (name + ".truth.json"), [])
    (tmp_path / "suite.json").write_text(
        json.dumps({"logs": [{"path": "fault_free_mixed_s100.bag"}]})
    )
    assert [p.name for p in script.find_logs(tmp_path)] == ["fault_free_mixed_s100.bag"]
    (tmp_path / "suite.json").unlink()
    assert len(script.find_logs(tmp_path)) == 2
