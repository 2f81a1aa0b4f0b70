"""``mowerwatch evaluate`` on small written logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from mowerwatch.cli import evaluate
from mowerwatch.truth import TruthEvent, save_truth
from tests.sources.bagutil import DEFAULT_TOPICS, T0_NS, default_messages, typestore, write_log


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """Test shell."""

    evaluate.register(app)
    return app


def _bag(tmp_path: Path, name: str = "drive.bag") -> Path:
    store = typestore("ros1")
    messages = default_messages(3.0, store=store)
    return write_log(tmp_path / name, "ros1", DEFAULT_TOPICS, messages, store=store)


def test_log_without_truth_gives_one_error_line_naming_the_file(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag = _bag(tmp_path)
    result = CliRunner().invoke(app, ["evaluate", str(bag)])
    assert result.exit_code == 2
    assert "ERROR:" in result.output and "drive.bag has no ground truth" in result.output
    assert "Traceback" not in result.output


def test_evaluate_writes_json_with_the_documented_schema(app: typer.Typer, tmp_path: Path) -> None:
    bag = _bag(tmp_path)
    event = TruthEvent("lift_front", "driving", T0_NS + 1_000_000_000, T0_NS + 1_500_000_000)
    save_truth(tmp_path / "drive.bag.truth.json", [event])
    out = tmp_path / "eval.json"
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--json", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["schema"] == "mowerwatch.evaluation"
    assert doc["logs"][0]["log"] == "drive.bag"
    assert doc["logs"][0]["duration_s"] == pytest.approx(3.0, abs=0.02)
    combined = doc["detectors"]["combined"]["cases"]["lift_front/driving"]
    assert combined["n_events"] == 1
    assert combined["fa_scope"] == "driving"  # the log has a command topic


def test_far_per_hour_without_fault_free_logs_asks_for_them(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag = _bag(tmp_path)
    event = TruthEvent("collision", "driving", T0_NS + 1_000_000_000, T0_NS + 1_200_000_000)
    save_truth(tmp_path / "drive.bag.truth.json", [event])
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--far-per-hour", "0.1"])
    assert result.exit_code == 2
    assert "--far-per-hour needs fault-free logs" in result.output


def test_far_per_hour_tunes_on_a_fault_free_log_and_reports_scales(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag = _bag(tmp_path)
    quiet = _bag(tmp_path, "quiet.bag")
    save_truth(tmp_path / "drive.bag.truth.json", [])
    save_truth(tmp_path / "quiet.bag.truth.json", [])
    out = tmp_path / "eval.json"
    result = CliRunner().invoke(
        app,
        [
            "evaluate",
            str(bag),
            "--far-per-hour",
            "0.1",
            "--tune-on",
            str(quiet),
            "--json",
            str(out),
            "--no-events",
        ],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["settings"]["far_per_hour"] == 0.1
    assert doc["settings"]["tuned_on"] == ["quiet.bag"]
    assert "events" not in doc


def test_far_per_hour_writes_the_rerun_scales_to_json_and_a_tuned_config(
    app: typer.Typer, tmp_path: Path
) -> None:
    from mowerwatch.config import load_config

    bag = _bag(tmp_path)
    quiet = _bag(tmp_path, "quiet.bag")
    save_truth(tmp_path / "drive.bag.truth.json", [])
    save_truth(tmp_path / "quiet.bag.truth.json", [])
    out, toml = tmp_path / "eval.json", tmp_path / "tuned.toml"
    result = CliRunner().invoke(
        app,
        [
            "evaluate",
            str(bag),
            "--far-per-hour",
            "0.1",
            "--tune-on",
            str(quiet),
            "--json",
            str(out),
            "--no-events",
            "--write-config",
            str(toml),
        ],
    )
    assert result.exit_code == 0, result.output
    scales = json.loads(out.read_text())["settings"]["threshold_scales"]
    assert scales and all(s["method"] == "rerun" and s["scale"] >= 1.0 for s in scales.values())
    tuned = load_config(toml)
    for name, s in scales.items():
        assert tuned[name]["threshold_scale"] == pytest.approx(s["scale"], rel=1e-6)


def test_write_config_without_far_per_hour_is_refused(app: typer.Typer, tmp_path: Path) -> None:
    bag = _bag(tmp_path)
    save_truth(tmp_path / "drive.bag.truth.json", [])
    result = CliRunner().invoke(
        app, ["evaluate", str(bag), "--write-config", str(tmp_path / "t.toml")]
    )
    assert result.exit_code == 2
    assert "--write-config needs --far-per-hour" in result.output
    assert not (tmp_path / "t.toml").exists()


def test_evaluate_prints_and_writes_first_labels_sizes_and_blind_time(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag = _bag(tmp_path)
    event = TruthEvent(
        "lift_front",
        "driving",
        T0_NS + 1_000_000_000,
        T0_NS + 1_500_000_000,
        size=6.0,
        size_unit="deg",
    )
    save_truth(tmp_path / "drive.bag.truth.json", [event])
    out = tmp_path / "eval.json"
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--json", str(out)])
    assert result.exit_code == 0, result.output
    for title in ("first label per case", "first label (rows: truth)", "by event size", "blind"):
        assert title in result.output
    combined = json.loads(out.read_text())["detectors"]["combined"]
    assert sum(combined["first_label_confusion"]["lift_front"].values()) == 1
    (row,) = combined["by_size"]
    assert (row["kind"], row["bin"], row["n_events"]) == ("lift_front", "< 8 deg", 1)
    assert {"within_0_5_s", "within_1_s", "p_within_0_5_s", "detected"} <= set(row)
    assert set(combined["blind_fraction"]) == {"all", "driving", "standing"}
    case = combined["cases"]["lift_front/driving"]
    assert {"first_label_correct", "first_label_rate", "delay_p95_s", "blind_fraction"} <= set(case)


def test_breakdown_of_an_unknown_detector_is_one_error_line(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag = _bag(tmp_path)
    save_truth(tmp_path / "drive.bag.truth.json", [])
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--breakdown", "nope"])
    assert result.exit_code == 2
    assert "ERROR: --breakdown nope: unknown detector" in result.output
