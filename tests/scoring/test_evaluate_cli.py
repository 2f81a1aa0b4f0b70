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


def test_evaluate_writes_json_with_the_documented_schema(
    app: typer.Typer, tmp_path: Path
) -> None:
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
        ["evaluate", str(bag), "--far-per-hour", "0.1", "--tune-on", str(quiet),
         "--json", str(out), "--no-events"],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["settings"]["far_per_hour"] == 0.1
    assert doc["settings"]["tuned_on"] == ["quiet.bag"]
    assert "events" not in doc
