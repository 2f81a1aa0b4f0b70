"""Public robot bags (provenance and licences: tests/data/LICENSES.md).

The bags are not committed (files fetched from other repositories stay out of this one);
they are looked for in ``$MOWERWATCH_REAL_LOGS``, ``tests/data/real/`` and
``shared/data/real_logs/`` beside or above the checkout, and these tests skip when absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mowerwatch.engine.replay import ReplayResult, replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.signals import Group
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.rosbag_source import log_info, open_log

HUSKY = "robot_localization_test1.bag"
JACKAL = "robot_localization_test2.bag"
TURTLEBOT3 = "fuse_turtlebot3.bag"


def real_log(name: str) -> Path:
    """The path of a public bag, or skip the test when it is not on this machine."""
    here = Path(__file__).resolve().parents[2]
    dirs = (
        [Path(os.environ["MOWERWATCH_REAL_LOGS"])] if "MOWERWATCH_REAL_LOGS" in os.environ else []
    )
    dirs += [here / "tests" / "data" / "real"]
    dirs += [p / "shared" / "data" / "real_logs" for p in (here.parent, here.parent.parent)]
    for d in dirs:
        if (d / name).is_file():
            return d / name
    pytest.skip(f"public bag {name} not found (see tests/data/LICENSES.md)")


def _replay(path: Path) -> tuple[ReplayResult, MemorySink]:
    src = open_log(path)
    dets, skipped = make_detectors(src.available)
    sink = MemorySink()
    return replay(src, dets, sink, skipped=skipped), sink


def _check_nothing_lost(result: ReplayResult, sink: MemorySink) -> None:
    """Every message of a mapped topic is decoded or rejected with a reason; every decoded
    row reaches the order checks; every accepted row is in the recording."""
    for st in result.topic_stats:
        if st.group:
            assert st.read == st.decoded + sum(st.rejected.values()), st.topic
    for group, counts in result.streams.items():
        decoded = sum(s.decoded for s in result.topic_stats if s.group == group.value)
        assert counts.received == decoded
        assert counts.received == counts.accepted + sum(counts.rejected.values())
        assert sink.rows(group) == counts.accepted
    assert not [w for w in result.warnings if "rejected" in w or "no input" in w]


@pytest.mark.parametrize(
    ("name", "imu_hz", "wheel_hz", "n_imu", "n_wheels"),
    [(HUSKY, 30.0, 10.0, 11865, 3952), (JACKAL, 50.0, 50.0, 3061, 3060)],
)
def test_husky_and_jackal_replay_at_their_own_rates_with_nothing_lost(
    name: str, imu_hz: float, wheel_hz: float, n_imu: int, n_wheels: int
) -> None:
    result, sink = _replay(real_log(name))
    _check_nothing_lost(result, sink)
    imu, wheels = result.streams[Group.IMU], result.streams[Group.WHEELS]
    assert (imu.accepted, wheels.accepted) == (n_imu, n_wheels)
    assert not imu.rejected and not wheels.rejected
    assert imu.nominal_period_s == pytest.approx(1 / imu_hz, rel=0.05)
    assert wheels.nominal_period_s == pytest.approx(1 / wheel_hz, rel=0.05)
    assert "odometry_kf" in result.detectors and "standstill" in result.detectors


def test_turtlebot3_wheel_speeds_come_from_joint_positions() -> None:
    path = real_log(TURTLEBOT3)
    info = log_info(path)
    assert info.group_topics[Group.WHEELS] == ("/joint_states",)
    assert info.available[Group.WHEELS] == ("speed_left_rad_s", "speed_right_rad_s")
    result, sink = _replay(path)
    _check_nothing_lost(result, sink)
    js = next(s for s in result.topic_stats if s.topic == "/joint_states")
    assert (js.read, js.decoded, dict(js.rejected)) == (2741, 2740, {"first_position": 1})
    assert result.streams[Group.WHEELS].accepted == 2740
    cmd = result.streams[Group.CMD]
    assert dict(cmd.rejected) == {"superseded": 478}  # newer commands, not duplicates
    assert cmd.accepted + 478 == 2335


@pytest.mark.parametrize("name", [HUSKY, JACKAL])
def test_husky_and_jackal_calibrate_without_partial_then_replay_with_few_alarms(
    name: str, tmp_path: Path
) -> None:
    """Calibrated on the same (fault-free) bag: there is no second bag of either robot."""
    from typer.testing import CliRunner

    from mowerwatch.cli import _register_all, app

    path = real_log(name)
    _register_all()
    cfg, rep = tmp_path / "mower.toml", tmp_path / "report.json"
    cal = CliRunner().invoke(app, ["calibrate", str(path), "--out", str(cfg)])
    assert cal.exit_code == 0, cal.output
    assert "odometry_kf" in cal.output and "not calibrated: pitch_current_static" in cal.output
    run = CliRunner().invoke(app, ["replay", str(path), "--config", str(cfg), "--report", str(rep)])
    assert run.exit_code == 0, run.output
    import json

    doc = json.loads(rep.read_text())
    assert len(doc["alarms"]) <= 3
    assert doc["calibration"]["name"] == "mower.toml" and len(doc["calibration"]["sha256"]) == 64
    assert "uncalibrated" not in run.output
    bare = CliRunner().invoke(app, ["replay", str(path), "--report", str(rep)])
    assert "uncalibrated: defaults of the simulated reference mower" in bare.output
    assert json.loads(rep.read_text())["calibration"] == {
        "name": None,
        "path": None,
        "sha256": None,
    }
