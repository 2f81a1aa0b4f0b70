"""End to end: a failed replay keeps the old recording, inputs survive any output path, and
two replays of one log give recordings that `mowerwatch diff` calls equal."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.sim.writer import write_log as write_sim_log

runner = CliRunner()


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(get_app(), list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "lift_side_driving.bag"
    write_sim_log(path, "lift_side_driving", 12.0, seed=3)
    return path


def test_a_failed_replay_leaves_the_existing_recording_as_it_was(
    sim_bag: Path, tmp_path: Path
) -> None:
    good = tmp_path / "good.rrd"
    code, _, stderr = run("replay", str(sim_bag), "--save", str(good))
    assert code == 0, stderr
    before = good.read_bytes()
    broken = tmp_path / "broken.bag"
    data = sim_bag.read_bytes()
    broken.write_bytes(data[: len(data) * 2 // 3])
    code, _, stderr = run("replay", str(broken), "--save", str(good))
    assert code == 2 and stderr.startswith("ERROR: "), stderr
    assert good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.bag", "good.rrd"]


@pytest.mark.parametrize("option", ["--report", "--save"])
def test_the_input_log_survives_being_named_as_an_output(
    sim_bag: Path, tmp_path: Path, option: str
) -> None:
    log = tmp_path / ("in.rrd" if option == "--save" else "in.bag")
    log.write_bytes(sim_bag.read_bytes())
    code, _, stderr = run("replay", str(log), option, str(log))
    assert code == 2 and "is the input" in stderr, stderr
    assert log.read_bytes() == sim_bag.read_bytes()


def test_two_replays_of_one_log_are_equal_recordings_and_another_log_is_not(
    sim_bag: Path, tmp_path: Path
) -> None:
    a, b, c = tmp_path / "a.rrd", tmp_path / "b.rrd", tmp_path / "c.rrd"
    for out in (a, b):
        assert run("replay", str(sim_bag), "--save", str(out))[0] == 0
    other = tmp_path / "other.bag"
    write_sim_log(other, "lift_side_driving", 12.0, seed=4)
    assert run("replay", str(other), "--save", str(c))[0] == 0
    code, stdout, _ = run("diff", str(a), str(b))
    assert code == 0 and stdout.startswith("equal:"), stdout
    code, stdout, _ = run("diff", str(a), str(c), "--most", "1000")
    assert code == 1 and "/signals/imu/accel" in stdout, stdout
    code, _, stderr = run("diff", str(a), str(sim_bag))
    assert code == 2 and stderr.startswith("ERROR: "), stderr


def test_strict_turns_a_warning_into_exit_1_and_a_clean_log_passes(
    sim_bag: Path, tmp_path: Path
) -> None:
    assert run("replay", str(sim_bag), "--strict")[0] == 0
    broken = tmp_path / "broken.bag"
    data = sim_bag.read_bytes()
    broken.write_bytes(data[: len(data) * 2 // 3])
    code, _, stderr = run("replay", str(broken), "--salvage", "--strict")
    assert code == 1 and "--strict" in stderr, stderr


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"\xff\xfe[\x00a\x00]\x00", "not UTF-8"),  # UTF-16
        (bytes(range(256)), "not UTF-8"),  # binary
        (b"[standstill]\nthreshold_scale = nan\n", "threshold_scale"),
        (b"[standstill]\nthreshold_scale = -1.0\n", "threshold_scale"),
        (b"[standstill]\nno_such_key = 1\n", "no_such_key"),
        (b"[no_such_table]\nx = 1\n", "no_such_table"),
    ],
)
def test_a_bad_config_is_one_error_line_naming_what_is_wrong(
    sim_bag: Path, tmp_path: Path, content: bytes, needle: str
) -> None:
    cfg = tmp_path / "mower.toml"
    cfg.write_bytes(content)
    code, stdout, stderr = run("replay", str(sim_bag), "--config", str(cfg))
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("ERROR: "), stderr
    assert needle in lines[0] and "Traceback" not in stdout + stderr


def test_sample_limits_come_from_the_config_and_a_bad_one_is_refused(
    sim_bag: Path, tmp_path: Path
) -> None:
    cfg = tmp_path / "mower.toml"
    cfg.write_bytes(b"[limits]\naccel_z_m_s2 = 5.0\n")  # below gravity: every IMU row is out
    report = tmp_path / "r.json"
    code, _, stderr = run("replay", str(sim_bag), "--config", str(cfg), "--report", str(report))
    assert code == 0, stderr
    rep = json.loads(report.read_text())
    imu = next(s for s in rep["streams"] if s["group"] == "imu")
    assert imu["rejected"].get("out_of_range", 0) == imu["received"] > 0
    cfg.write_bytes(b"[limits]\nno_such_field = 5.0\n")
    code, _, stderr = run("replay", str(sim_bag), "--config", str(cfg))
    assert code == 2 and "no_such_field" in stderr, stderr
