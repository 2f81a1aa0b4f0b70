"""``in_combined`` as a per-detector setting: ``[<name>] in_combined = false`` in mower.toml
takes a detector out of (or puts it into) the combined decision, in replay and evaluation."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.detectors import REGISTRY
from mowerwatch.engine.setup import make_detectors
from mowerwatch.errors import ConfigError
from mowerwatch.evaluation.runs import run_source, score_runs
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.truth import save_truth
from tests.evaluation.test_evaluate_runs import EVENTS, StepDetector, make_source
from tests.sources.bagutil import DEFAULT_TOPICS, default_messages, typestore, write_log

AVAILABLE: dict[Group, tuple[str, ...]] = {g: tuple(f) for g, f in GROUP_FIELDS.items()}


def test_the_setting_overrides_the_class_default_per_instance() -> None:
    config = {
        "pitch_current_static": {"in_combined": True},
        "odometry": {"in_combined": True},
        "standstill": {"in_combined": False},
    }
    names = ["pitch_current_static", "odometry", "pitch_current_arx", "standstill", "pitch_lift"]
    dets, _ = make_detectors(AVAILABLE, config, names)
    got = {d.name: d.in_combined for d in dets}
    assert got == {
        "pitch_current_static": True,
        "odometry": True,
        "pitch_current_arx": False,
        "standstill": False,
        "pitch_lift": True,
    }
    assert REGISTRY["odometry"].in_combined is False  # the class defaults are untouched
    assert REGISTRY["pitch_current_static"].in_combined is False
    assert REGISTRY["standstill"].in_combined is True
    by_name = {d.name: d for d in dets}
    assert by_name["pitch_current_static"].settings()["in_combined"] is True  # reported
    assert by_name["standstill"].settings()["in_combined"] is False
    assert "in_combined" not in by_name["pitch_current_arx"].settings()  # left out: default


def test_the_pitch_current_family_is_out_of_the_combined_decision_by_default() -> None:
    """docs/detectors.md, "The pitch-current family and the combined decision": on the
    mowing_tune suite the same events are found without them, with 8 fewer false alarms."""
    dets, _ = make_detectors(AVAILABLE, {}, ["pitch_current_static", "pitch_current_arx"])
    assert [d.in_combined for d in dets] == [False, False]


@pytest.mark.parametrize("value", ["no", 0, 1.0])
def test_a_wrong_type_is_refused_naming_the_detector_and_the_key(value: object) -> None:
    with pytest.raises(ConfigError) as err:
        make_detectors(AVAILABLE, {"standstill": {"in_combined": value}}, ["standstill"])
    msg = str(err.value)
    assert msg.startswith(f"[standstill] in_combined = {value!r} is not allowed")
    assert "true or false" in msg and "\n" not in msg


def test_evaluate_refuses_a_wrong_type_with_one_error_line(tmp_path: Path) -> None:
    app = get_app()
    store = typestore("ros1")
    bag = write_log(
        tmp_path / "d.bag", "ros1", DEFAULT_TOPICS, default_messages(2.0, store=store), store=store
    )
    save_truth(tmp_path / "d.bag.truth.json", [])
    toml = tmp_path / "mower.toml"
    toml.write_text('[pitch_current_static]\nin_combined = "off"\n', encoding="utf-8")
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--config", str(toml)])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1 and "[pitch_current_static] in_combined = 'off'" in errors[0]
    assert "Traceback" not in result.output


def test_a_run_and_its_rescored_combined_follow_the_instance_setting() -> None:
    out = StepDetector()
    out.in_combined = False  # what the setting does to a built detector
    src = make_source(7, EVENTS, duration_s=450.0)
    run = run_source(src, [out], keep_series=True)
    assert run.in_combined == ()
    assert len(run.detector_alarms["step_stand_in"]) > 2
    assert run.combined == []  # the Combiner left it out
    for scales in (None, {"step_stand_in": 1.0}):  # engine alarms, and rescored series
        combined = score_runs([run], scales=scales).detectors["combined"].all
        assert combined.detected == 0 and combined.false_alarms == 0
    kept = run_source(make_source(7, EVENTS, duration_s=450.0), [StepDetector()], keep_series=True)
    assert kept.in_combined == ("step_stand_in",)
    for scales in (None, {"step_stand_in": 1.0}):
        assert score_runs([kept], scales=scales).detectors["combined"].all.detected == 2
