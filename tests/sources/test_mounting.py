"""The IMU's mounting rotation (mowerwatch.sources.mounting): calibrate finds it from gravity
at rest and from driving, writes it to mower.toml, and replay applies it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from mowerwatch.cli import _register_all, app
from mowerwatch.config import load_config
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim import simulate
from mowerwatch.sim.api import SimResult
from mowerwatch.sources.mounting import Mount, fit_mount
from tests.sources.bagutil import write_sim_default_log

TRUE_MOUNT = Rotation.from_euler("xyz", [90.0, 0.0, 90.0], degrees=True)
"""IMU frame -> body frame: an IMU on its side, turned a quarter."""


def _rotated(res: SimResult, mount: Rotation) -> dict[Group, object]:
    imu = res.groups[Group.IMU]
    vals = imu.values.copy()
    inv = mount.inv().as_matrix()
    vals[:, 0:3] = imu.values[:, 0:3] @ inv.T
    vals[:, 3:6] = imu.values[:, 3:6] @ inv.T
    return {"t": imu.t_ns, "v": vals}


def _write(path: Path, res: SimResult, mount: Rotation) -> Path:
    return write_sim_default_log(path, res, mount)


@pytest.fixture(scope="module")
def run() -> SimResult:
    return simulate("fault_free_turns", 90.0, seed=3)  # straight legs, turns and a 30 s stop


def test_fit_mount_recovers_a_sideways_quarter_turned_imu(run: SimResult) -> None:
    from mowerwatch.signals import GroupChunk

    rot = _rotated(run, TRUE_MOUNT)
    log = dict(run.groups)
    log[Group.IMU] = GroupChunk(Group.IMU, rot["t"], rot["v"])
    table = fit_mount([log])
    assert table["apply"] is True
    err = Mount.from_table(table).rotation * TRUE_MOUNT.inv()
    assert math.degrees(err.magnitude()) < 3.0
    assert table["n_drive"] >= 50 and table["yaw_deg_stderr"] < 3.0


def test_a_z_up_imu_is_left_alone(run: SimResult) -> None:
    table = fit_mount([run.groups])
    assert table["apply"] is False and table["tilt_at_rest_deg"] < 5.0


def test_calibrate_writes_the_mount_and_replay_applies_it(run: SimResult, tmp_path: Path) -> None:
    path = _write(tmp_path / "side.bag", run, TRUE_MOUNT)
    _register_all()
    cli = CliRunner()
    bare = cli.invoke(app, ["replay", str(path)])
    assert bare.exit_code == 0 and "not mounted z-up" in bare.output
    cfg = tmp_path / "mower.toml"
    cal = cli.invoke(app, ["calibrate", str(path), "--out", str(cfg)])
    assert cal.exit_code == 0, cal.output
    table = load_config(cfg)["imu_mount"]
    err = Mount.from_table(table).rotation * TRUE_MOUNT.inv()
    assert math.degrees(err.magnitude()) < 3.0
    rep = tmp_path / "r.json"
    done = cli.invoke(app, ["replay", str(path), "--config", str(cfg), "--report", str(rep)])
    assert done.exit_code == 0, done.output
    assert "not mounted z-up" not in done.output
    doc = json.loads(rep.read_text())
    assert not [w for w in doc["warnings"] if "z-up" in w]
    assert len(doc["alarms"]) <= 3  # fault-free: the mount is not read as a tilt


def test_mount_turns_the_imu_quaternion_into_the_body_orientation() -> None:
    body = Rotation.from_euler("xyz", [3.0, -5.0, 40.0], degrees=True)
    imu_q = body * TRUE_MOUNT  # world <- imu = world <- body <- imu
    row = np.zeros((1, len(GROUP_FIELDS[Group.IMU])))
    row[0, 0:3] = TRUE_MOUNT.inv().apply([0.0, 0.0, 9.82])
    x, y, z, w = imu_q.as_quat()
    row[0, 6:10] = [w, x, y, z]
    Mount(TRUE_MOUNT).apply(row)
    np.testing.assert_allclose(row[0, 0:3], [0.0, 0.0, 9.82], atol=1e-9)
    got = Rotation.from_quat(row[0, [7, 8, 9, 6]])
    assert math.degrees((got * body.inv()).magnitude()) < 1e-6


def test_a_bad_mount_table_is_one_error_line(run: SimResult, tmp_path: Path) -> None:
    path = write_sim_default_log(tmp_path / "z.bag", simulate("fault_free_standing", 5.0), None)
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[imu_mount]\napply = true\nroll_deg = "sideways"\n')
    _register_all()
    result = CliRunner().invoke(app, ["replay", str(path), "--config", str(cfg)])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ERROR: [imu_mount] needs numbers")
