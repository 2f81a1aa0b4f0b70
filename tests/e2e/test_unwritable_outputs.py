"""An output path that cannot be written fails with one ``ERROR:`` line before any work:
no replay, no connection, no partial output (replay, evaluate, calibrate, watch, scan)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from tests.sources.bagutil import DEFAULT_TOPICS, default_messages, typestore, write_log


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = typestore("ros1")
    folder = tmp_path_factory.mktemp("log")
    return write_log(
        folder / "drive.bag", "ros1", DEFAULT_TOPICS, default_messages(3.0, store=store), store
    )


def _blocked(tmp_path: Path, name: str) -> Path:
    """A path whose folder is a regular file: it can never be created."""
    (tmp_path / "not_a_folder").write_text("x")
    return tmp_path / "not_a_folder" / name


def _one_error_before_work(output: str, option: str) -> None:
    errors = [line for line in output.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1, output
    assert f"cannot write {option}" in errors[0] and "is not a folder" in errors[0]
    assert "Traceback" not in output
    assert "replayed" not in output and "replaying" not in output  # no replay ran


@pytest.mark.parametrize("option", ["--report", "--save"])
def test_replay_refuses_an_unwritable_output_before_replaying(
    bag: Path, tmp_path: Path, option: str
) -> None:
    good = tmp_path / "good.rrd"
    other = ["--save", str(good)] if option == "--report" else ["--report", str(good)]
    target = _blocked(tmp_path, "out.rrd" if option == "--save" else "report.json")
    args = ["replay", str(bag), option, str(target), *other]
    result = CliRunner().invoke(get_app(), args)
    assert result.exit_code == 2
    _one_error_before_work(result.output, option)
    assert not good.exists()  # the other output was not opened either


def test_evaluate_refuses_an_unwritable_json_before_replaying(bag: Path, tmp_path: Path) -> None:
    target = _blocked(tmp_path, "eval.json")
    args = ["evaluate", str(bag), "--fault-free", "--json", str(target)]
    result = CliRunner().invoke(get_app(), args)
    assert result.exit_code == 2
    _one_error_before_work(result.output, "--json")


def test_calibrate_refuses_an_unwritable_out_before_reading(bag: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        get_app(), ["calibrate", str(bag), "--out", str(_blocked(tmp_path, "m.toml"))]
    )
    assert result.exit_code == 2
    _one_error_before_work(result.output, "--out")


def test_watch_refuses_an_unwritable_report_before_connecting(tmp_path: Path) -> None:
    # nothing listens on port 9: a connection attempt would fail with another message
    args = ["watch", "ws://127.0.0.1:9", "--report", str(_blocked(tmp_path, "r.json"))]
    result = CliRunner().invoke(get_app(), args)
    assert result.exit_code == 2
    _one_error_before_work(result.output, "--report")


def test_scan_refuses_an_unwritable_index_before_scanning(bag: Path, tmp_path: Path) -> None:
    args = ["scan", str(bag), "--out", str(_blocked(tmp_path, "index")), "--jobs", "1"]
    result = CliRunner().invoke(get_app(), args)
    assert result.exit_code == 2
    _one_error_before_work(result.output, "--out")
