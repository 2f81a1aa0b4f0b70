"""Logs without ground truth: ``evaluate --fault-free``, time ranges (``--start/--end``) for
``evaluate`` and ``calibrate``, and the false alarms by situation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.config import load_config
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.evaluation.runs import NoTruthError, RunSpec, run_log, score_runs
from mowerwatch.sim.api import simulate
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.rosbag_source import open_log
from mowerwatch.truth import TruthEvent, save_truth
from tests.sources.bagutil import (
    DEFAULT_TOPICS,
    T0_NS,
    default_messages,
    typestore,
    write_log,
    write_sim_default_log,
)

S = 1_000_000_000


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    return get_app()


def _bag(folder: Path, name: str = "drive.bag", seconds: float = 6.0) -> Path:
    store = typestore("ros1")
    return write_log(
        folder / name, "ros1", DEFAULT_TOPICS, default_messages(seconds, store=store), store=store
    )


@pytest.fixture(scope="module")
def mowing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """120 s of simulated fault-free mowing written without any truth (no topic, no
    sidecar), as a user's own log would be."""
    path = tmp_path_factory.mktemp("own") / "own_mower.bag"
    return write_sim_default_log(path, simulate("fault_free_mowing", 120.0, seed=3))


def test_a_log_without_truth_is_refused_with_one_line_naming_the_flag(
    app: typer.Typer, tmp_path: Path
) -> None:
    result = CliRunner().invoke(app, ["evaluate", str(_bag(tmp_path))])
    assert result.exit_code == 2
    errors = [line for line in result.output.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1 and "drive.bag has no ground truth" in errors[0]
    assert "--fault-free" in errors[0]
    assert "Traceback" not in result.output


def test_fault_free_flag_scores_the_log_and_names_it_in_tables_and_json(
    app: typer.Typer, tmp_path: Path
) -> None:
    bag, out = _bag(tmp_path), tmp_path / "eval.json"
    result = CliRunner().invoke(app, ["evaluate", str(bag), "--fault-free", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "taken as fault-free (no ground truth; --fault-free): 1 log(s): drive.bag" in (
        result.output
    )
    assert "false alarms by situation" in result.output
    assert "confusion" not in result.output  # no events: no first-label tables
    doc = json.loads(out.read_text())
    assert doc["settings"]["fault_free_assumed"] == ["drive.bag"]
    assert doc["settings"]["fault_free_without_truth"] is True
    assert doc["logs"][0]["truth"] == "assumed fault-free"
    combined = doc["detectors"]["combined"]
    assert combined["all"]["n_events"] == 0
    assert combined["all"]["fault_free_h"] == pytest.approx(6.0 / 3600, rel=0.02)
    by_mode = combined["false_alarms_by_mode"]
    assert by_mode["all"]["fault_free_h"] == combined["all"]["fault_free_h"]
    assert by_mode["driving"]["fault_free_h"] + by_mode["standing"]["fault_free_h"] == (
        pytest.approx(by_mode["all"]["fault_free_h"], abs=1e-6)
    )
    assert set(combined["blind_fraction"]) == {"all", "driving", "standing"}


def test_only_the_logs_without_truth_are_listed_as_taken_fault_free(
    app: typer.Typer, tmp_path: Path
) -> None:
    labelled, own = _bag(tmp_path, "labelled.bag"), _bag(tmp_path, "own.bag")
    lift = TruthEvent("lift_front", "driving", T0_NS + 2 * S, T0_NS + 3 * S)
    save_truth(tmp_path / "labelled.bag.truth.json", [lift])
    out = tmp_path / "eval.json"
    refused = CliRunner().invoke(app, ["evaluate", str(labelled), str(own)])
    assert refused.exit_code == 2 and "own.bag has no ground truth" in refused.output
    args = ["evaluate", str(labelled), str(own), "--fault-free", "--json", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["settings"]["fault_free_assumed"] == ["own.bag"]
    assert {d["log"]: d["truth"] for d in doc["logs"]} == {
        "labelled.bag": "given",
        "own.bag": "assumed fault-free",
    }
    assert doc["detectors"]["combined"]["all"]["n_events"] == 1


def test_a_run_without_truth_is_marked_only_when_asked_for(tmp_path: Path) -> None:
    bag = _bag(tmp_path)
    with pytest.raises(NoTruthError, match="--fault-free"):
        run_log(bag, RunSpec(names=("standstill",)))
    run = run_log(bag, RunSpec(names=("standstill",), fault_free_without_truth=True))
    assert run.fault_free_assumed and run.truth == []
    save_truth(tmp_path / "drive.bag.truth.json", [])
    given = run_log(bag, RunSpec(names=("standstill",), fault_free_without_truth=True))
    assert not given.fault_free_assumed  # an empty sidecar is truth: fault-free by label
    assert "fault_free_assumed" not in score_runs([given]).settings


def test_a_time_range_reads_only_that_part_and_counts_the_rest_as_rejected(
    tmp_path: Path,
) -> None:
    bag = _bag(tmp_path)
    inside = TruthEvent("collision", "driving", T0_NS + 2 * S, T0_NS + 2 * S + S // 5)
    outside = TruthEvent("collision", "driving", T0_NS + 5 * S, T0_NS + 5 * S + S // 5)
    save_truth(tmp_path / "drive.bag.truth.json", [inside, outside])
    source = open_log(bag, time_range_s=(1.0, 3.0))
    detectors, skipped = make_detectors(source.available)
    result = replay(source, detectors, MemorySink(), skipped=skipped)
    assert result.t_start_ns is not None and result.t_end_ns is not None
    assert (result.t_start_ns - T0_NS) / S == pytest.approx(1.0, abs=0.01)
    assert (result.t_end_ns - result.t_start_ns) / S == pytest.approx(2.0, abs=0.06)
    assert result.truth == [inside]
    in_log = open_log(bag).message_counts
    for st in result.topic_stats:
        if st.group in ("imu", "wheels", "cmd"):
            assert st.read == in_log[st.topic]  # every message of the log is accounted for
            assert st.read == st.decoded + sum(st.rejected.values()), st.topic
            assert st.rejected["outside_time_range"] > st.decoded  # 4 s of 6 s left out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--start", "10"], "--start 10 s is at or after the log's end"),
        (["--start", "3", "--end", "2"], "needs 0 <= --start < --end"),
        (["--start", "-1"], "needs 0 <= --start < --end"),
    ],
)
def test_a_bad_time_range_is_one_error_line(
    app: typer.Typer, tmp_path: Path, args: list[str], message: str
) -> None:
    bag = _bag(tmp_path)
    for command in (["evaluate", str(bag), "--fault-free"], ["calibrate", str(bag)]):
        out = ["--out", str(tmp_path / "m.toml")] if command[0] == "calibrate" else []
        result = CliRunner().invoke(app, [*command, *args, *out])
        assert result.exit_code == 2, result.output
        assert "ERROR:" in result.output and message in result.output
        assert "Traceback" not in result.output


def test_calibrate_on_one_part_and_evaluate_the_held_out_part_of_one_log(
    app: typer.Typer, mowing: Path, tmp_path: Path
) -> None:
    toml, out = tmp_path / "mower.toml", tmp_path / "held_out.json"
    cal = CliRunner().invoke(app, ["calibrate", str(mowing), "--end", "60", "--out", str(toml)])
    assert cal.exit_code == 0, cal.output
    meta = load_config(toml)["meta"]
    assert meta["end_s"] == 60.0 and "start_s" not in meta
    args = ["evaluate", str(mowing), "--start", "60", "--config", str(toml), "--fault-free"]
    result = CliRunner().invoke(app, [*args, "--json", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    log = doc["logs"][0]
    assert log["truth"] == "assumed fault-free"
    assert log["time_range_s"] == [60.0, None]
    assert log["duration_s"] == pytest.approx(60.0, abs=0.2)
    assert doc["settings"]["time_range_s"] == [60.0, None]
    for name, summary in doc["detectors"].items():
        situations = summary["false_alarms_by_mode"]
        assert situations["driving"]["fault_free_h"] > 0, name  # the log mows: motion known
        assert (
            situations["driving"]["false_alarms"] + situations["standing"]["false_alarms"]
            == (situations["all"]["false_alarms"])
        )
        assert summary["blind_fraction"]["all"] is not None
    # pitch-current cannot decide while standing or turning: its blind time shows it
    pcs = doc["detectors"]["pitch_current_static"]["blind_fraction"]
    assert pcs["standing"] > 0.9 and 0.0 < pcs["driving"] < 1.0
