"""``mowerwatch info``: listing, found/missing signals, and one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from mowerwatch.cli import info as info_cli
from mowerwatch.sources.rosbag_source import log_info
from tests.sources.bagutil import DEFAULT_TOPICS, default_messages, typestore, write_log


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    application = typer.Typer(pretty_exceptions_enable=False)

    @application.callback()
    def _root() -> None:
        """test root"""

    info_cli.register(application)
    return application


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = typestore("ros1")
    path = tmp_path_factory.mktemp("info") / "run.bag"
    return write_log(path, "ros1", DEFAULT_TOPICS, default_messages(2.0, store=store), store=store)


def run(app: typer.Typer, *args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["info", *args])
    return result.exit_code, result.stdout, result.stderr


def test_info_lists_topics_rates_duration_and_found_signals(app: typer.Typer, log: Path) -> None:
    code, out, _ = run(app, str(log))
    assert code == 0
    assert "duration: 1.994 s" in out
    imu_line = next(line for line in out.splitlines() if line.startswith("/imu/data"))
    assert imu_line.split()[1:] == ["sensor_msgs/msg/Imu", "360", "180.00"]
    assert "profile: default" in out
    assert "found:   speed_left_rad_s, speed_right_rad_s, current_left_a, current_right_a" in out
    assert "missing" not in out


def test_info_with_auto_profile_shows_missing_currents(app: typer.Typer, tmp_path: Path) -> None:
    store = typestore("mcap")
    topics = {
        "/imu/data": DEFAULT_TOPICS["/imu/data"],
        "/joint_states": DEFAULT_TOPICS["/wheels/state"],
    }
    msgs = [m for m in default_messages(0.5, store=store) if m.topic != "/cmd_vel"]
    for m in msgs:
        if m.topic == "/wheels/state":
            m.topic = "/joint_states"
    path = write_log(tmp_path / "auto", "mcap", topics, msgs, store=store)
    code, out, _ = run(app, str(path))
    assert code == 0, out
    assert "profile: auto" in out
    assert "missing: current_left_a, current_right_a" in out
    assert "missing: linear_m_s, angular_rad_s" in out


@pytest.mark.parametrize("case", ["missing", "text", "profile", "misfit"])
def test_bad_input_gives_one_error_line_and_nonzero_exit(
    app: typer.Typer, log: Path, tmp_path: Path, case: str
) -> None:
    text_bag = tmp_path / "t.bag"
    text_bag.write_text("not a bag\n")
    args = {
        "missing": [str(tmp_path / "nope.bag")],
        "text": [str(text_bag)],
        "profile": [str(log), "--profile", "nosuch"],
        "misfit": [str(log), "--profile", "openmower"],
    }[case]
    code, _, err = run(app, *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ERROR: ")
    assert "Traceback" not in err


def test_log_info_counts_every_topic(log: Path) -> None:
    info = log_info(log)
    assert {t.topic: t.count for t in info.topics} == {
        "/imu/data": 360,
        "/wheels/state": 36,
        "/cmd_vel": 20,
    }
    assert info.profile_error == ""
