"""End to end: logs written with rosbags' own writers -> `mowerwatch replay` -> .rrd + report.

Checks that nothing is lost (recording rows == messages per topic), that the report's alarms
are the recording's alarm lane, that `rerun rrd verify` accepts the file, and that bad input
is one ERROR line and a non-zero exit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.sim.writer import write_log as write_sim_log
from tests import rrdutil
from tests.sources import bagutil

runner = CliRunner()
Replayed = tuple[Path, dict[str, Any]]

SIGNAL_ENTITIES = {
    "/imu/data": ["/signals/imu/accel", "/signals/imu/gyro", "/signals/imu/quat"],
    "/wheels/state": ["/signals/wheels/speed", "/signals/wheels/current"],
    "/cmd_vel": ["/signals/cmd/linear", "/signals/cmd/angular"],
}


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(get_app(), list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "lift_front_driving.bag"
    write_sim_log(path, "lift_front_driving", 20.0, seed=5)
    return path


@pytest.fixture(scope="module")
def replayed(
    sim_bag: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("out")
    rrd, report = out / "run.rrd", out / "report.json"
    code, stdout, stderr = run("replay", str(sim_bag), "--save", str(rrd), "--report", str(report))
    assert code == 0, stderr
    assert f"recording saved to {rrd}" in stdout
    return rrd, json.loads(report.read_text())


def test_every_input_message_is_a_row_in_the_recording(replayed: Replayed) -> None:
    rrd, report = replayed
    rows = rrdutil.entity_row_counts(rrd)
    for topic, entities in SIGNAL_ENTITIES.items():
        n = report["input"]["messages"][topic]
        assert n > 0
        for entity in entities:
            assert rows[entity] == n, (entity, rows.get(entity), n)
    for stream in report["streams"]:
        assert stream["received"] == stream["accepted"] + sum(stream["rejected"].values())
    for topic in report["topics"]:
        assert topic["read"] == topic["decoded"] + sum(topic["rejected"].values())


def lane_intervals(lane: list[tuple[int, str]], end_ns: int) -> list[tuple[int, int, str]]:
    """Alarm intervals of a state lane: each non-``none`` state until the next change."""
    out = []
    for k, (t, state) in enumerate(lane):
        if state != "none":
            out.append((t, lane[k + 1][0] if k + 1 < len(lane) else end_ns, state))
    return out


@pytest.fixture(scope="module")
def replayed_back(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A side lift while driving (uncalibrated): an onset labelled ``collision`` is renamed
    ``lift_side`` by the isolation step while the alarm lasts (on the front-lift log
    ``pitch_lift`` labels every onset right)."""
    out = tmp_path_factory.mktemp("side")
    bag, rrd, report = out / "lift_side_driving.bag", out / "run.rrd", out / "report.json"
    write_sim_log(bag, "lift_side_driving", 20.0, seed=7)
    code, _, stderr = run("replay", str(bag), "--save", str(rrd), "--report", str(report))
    assert code == 0, stderr
    return rrd, json.loads(report.read_text())


def test_report_alarms_match_the_recordings_alarm_lane(replayed_back: Replayed) -> None:
    rrd, report = replayed_back
    end = report["input"]["end_ns"]

    def as_tuples(alarms: list[dict[str, Any]]) -> list[tuple[int, int, str]]:
        return [(a["start_ns"], a["end_ns"], a["fault"]) for a in alarms]

    def as_lane(alarms: list[dict[str, Any]]) -> list[tuple[int, int, str]]:
        """What the combined lane shows: the onset label until the isolation named the
        class (if it did so before the interval ended), then the class; pieces that touch
        with the same label are one state."""
        pieces: list[tuple[int, int, str]] = []
        for a in alarms:
            t_r = a["label_refined_at_ns"]
            if t_r is not None and a["start_ns"] < t_r < a["end_ns"]:
                pieces += [(a["start_ns"], t_r, a["onset_fault"]), (t_r, a["end_ns"], a["fault"])]
            else:
                pieces.append((a["start_ns"], a["end_ns"], a["onset_fault"]))
        merged: list[tuple[int, int, str]] = []
        for p in pieces:
            if merged and merged[-1][1] == p[0] and merged[-1][2] == p[2]:
                merged[-1] = (merged[-1][0], p[1], p[2])
            else:
                merged.append(p)
        return merged

    assert report["alarms"]
    assert any(a["fault"] != a["onset_fault"] for a in report["alarms"])  # some were refined
    lane = lane_intervals(rrdutil.state_changes(rrd, "/alarms"), end)
    assert as_lane(report["alarms"]) == lane
    for name, det in report["detectors"].items():
        lane = rrdutil.state_changes(rrd, f"/detectors/{name}/alarm")
        assert as_tuples(det["alarms"]) == lane_intervals(lane, end), name


def test_recording_carries_truth_properties_and_passes_rerun_verify(
    replayed: Replayed, sim_bag: Path
) -> None:
    rrd, report = replayed
    props = rrdutil.properties(rrd)
    assert any(v == sim_bag.name for v in props.values())
    assert report["input"]["sha256"] in props.values()
    assert rrdutil.state_changes(rrd, "/truth")
    assert report["truth"] and report["truth"][0]["kind"] == "lift_front"
    assert rrdutil.blueprint_view_names(rrd)
    proc = rrdutil.verify(rrd)
    assert proc.returncode == 0, proc.stderr


def test_the_seeded_front_lift_is_flagged_while_it_happens(replayed: Replayed) -> None:
    _, report = replayed
    event = report["truth"][0]
    hits = [
        a
        for a in report["alarms"]
        if a["start_ns"] < event["end_ns"] and a["end_ns"] > event["start_ns"]
    ]
    assert hits, report["alarms"]
    assert hits[0]["start_ns"] - event["start_ns"] < 1_000_000_000


def test_ros2_mcap_with_a_custom_message_type_replays_without_registration(tmp_path: Path) -> None:
    store = bagutil.typestore("mcap")
    c = bagutil.Classes(store)
    msgs = []
    for k in range(900):  # 5 s of 180 Hz IMU
        t = bagutil.T0_NS + k * 5_555_556
        msgs.append(
            bagutil.Msg(
                "ll/imu/data_raw",
                t,
                c.imu(t, (0.0, 0.0, 9.82), (0.0, 0.0, 0.0), (1, 0, 0, 0), orientation=False),
            )
        )
    for j in range(90):  # 18 Hz ESC status per side
        t = bagutil.T0_NS + j * 55_555_556 + 3
        msgs.append(bagutil.Msg("ll/diff_drive/left_esc_status", t, c.esc(300, 0.28)))
        msgs.append(bagutil.Msg("ll/diff_drive/right_esc_status", t + 1, c.esc(300, 0.29)))
    msgs.sort(key=lambda m: m.log_ns)
    topics = {
        "ll/imu/data_raw": bagutil.IMU_T,
        "ll/diff_drive/left_esc_status": bagutil.ESC_TYPE,
        "ll/diff_drive/right_esc_status": bagutil.ESC_TYPE,
    }
    log = bagutil.write_log(tmp_path / "om", "mcap", topics, msgs, store)
    rrd, report = tmp_path / "om.rrd", tmp_path / "om.json"
    code, _stdout, stderr = run(
        "replay", str(log), "--profile", "openmower", "--save", str(rrd), "--report", str(report)
    )
    assert code == 0, stderr
    rep = json.loads(report.read_text())
    rows = rrdutil.entity_row_counts(rrd)
    assert rows["/signals/imu/accel"] == 900
    wheels = next(s for s in rep["streams"] if s["group"] == "wheels")
    # one row per left/right cycle (docs/profiles.md, "Several topics per group"); every
    # message of both ESC topics is decoded into one of them
    assert rows["/signals/wheels/current"] == wheels["accepted"] == 90
    esc = [t for t in rep["topics"] if "esc_status" in t["topic"]]
    assert [t["decoded"] for t in esc] == [90, 90], esc
    assert rrdutil.verify(rrd).returncode == 0


def test_a_robot_bag_without_currents_replays_and_names_what_is_missing(tmp_path: Path) -> None:
    store = bagutil.typestore("ros1", custom=False)
    c = bagutil.Classes(store)
    msgs = []
    for k in range(200):  # 40 Hz IMU, 5 s
        t = bagutil.T0_NS + k * 25_000_000
        msgs.append(
            bagutil.Msg(
                "/mobile_base/imu", t, c.imu(t, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), (1, 0, 0, 0))
            )
        )
    for j in range(100):  # 20 Hz odometry
        t = bagutil.T0_NS + j * 50_000_000 + 1
        msgs.append(bagutil.Msg("/odom", t, c.odometry(t, 0.4, 0.0)))
    msgs.sort(key=lambda m: m.log_ns)
    topics = {"/mobile_base/imu": bagutil.IMU_T, "/odom": "nav_msgs/msg/Odometry"}
    log = bagutil.write_log(tmp_path / "robot.bag", "ros1", topics, msgs, store)
    code, stdout, stderr = run("replay", str(log), "--report", str(tmp_path / "r.json"))
    assert code == 0, stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["skipped_detectors"]
    assert all(why.startswith("missing input ") for why in rep["skipped_detectors"].values())
    assert any("current" in why for why in rep["skipped_detectors"].values())
    assert "skipped detector" in stdout


def test_a_truncated_bag_is_one_error_line_and_salvage_replays_the_rest(
    sim_bag: Path, tmp_path: Path
) -> None:
    broken = tmp_path / "broken.bag"
    data = sim_bag.read_bytes()
    broken.write_bytes(data[: len(data) * 2 // 3])
    code, stdout, stderr = run("replay", str(broken), "--save", str(tmp_path / "b.rrd"))
    assert code != 0
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("ERROR: "), stderr
    assert "Traceback" not in stderr + stdout
    code, stdout, stderr = run(
        "replay",
        str(broken),
        "--salvage",
        "--save",
        str(tmp_path / "b.rrd"),
        "--report",
        str(tmp_path / "b.json"),
    )
    assert code == 0, stderr
    rep = json.loads((tmp_path / "b.json").read_text())
    assert rep["warnings"]
    imu = next(s for s in rep["streams"] if s["group"] == "imu")
    assert 0 < imu["accepted"] < 20 * 180
    assert rrdutil.entity_row_counts(tmp_path / "b.rrd")["/signals/imu/accel"] == imu["accepted"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["replay", "does/not/exist.bag", "--save", "x.rrd"], "does/not/exist.bag"),
        (["replay", "README.md", "--save", "x.rrd"], "README.md"),
        (["replay", "samples/lift_front_driving.bag", "--profile", "nosuch"], "nosuch"),
        (["replay", "samples/lift_front_driving.bag", "--save", "x.txt"], ".rrd"),
        (["replay", "samples/lift_front_driving.bag", "--detector", "nosuch"], "nosuch"),
        (["info", "does/not/exist.bag"], "does/not/exist.bag"),
    ],
)
def test_bad_input_is_one_error_line_and_a_nonzero_exit(args: list[str], needle: str) -> None:
    code, stdout, stderr = run(*args)
    assert code != 0
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("ERROR: ") and needle in lines[0], stderr
    assert "Traceback" not in stderr + stdout


def test_a_mapping_that_fails_names_the_topics_the_log_has(tmp_path: Path) -> None:
    store = bagutil.typestore("ros1", custom=False)
    c = bagutil.Classes(store)
    msgs = [bagutil.Msg("/chatter", bagutil.T0_NS + i, c.string("hi")) for i in range(3)]
    log = bagutil.write_log(
        tmp_path / "chatter.bag", "ros1", {"/chatter": "std_msgs/msg/String"}, msgs, store
    )
    code, _, stderr = run("replay", str(log), "--profile", "default")
    assert code != 0
    assert "/chatter" in stderr and stderr.startswith("ERROR: ")


def test_the_same_log_gives_the_same_report(sim_bag: Path, tmp_path: Path) -> None:
    reports = []
    for i in range(2):
        path = tmp_path / f"r{i}.json"
        code, _, stderr = run("replay", str(sim_bag), "--report", str(path))
        assert code == 0, stderr
        reports.append(json.loads(path.read_text()))
    assert reports[0] == reports[1]
