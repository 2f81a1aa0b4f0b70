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
from mowerwatch.signals import GROUP_FIELDS, Group, GroupChunk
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
    # the error comes from the spread of six blocks of the driving: honest, not tiny
    assert table["n_drive"] >= 50 and table["yaw_deg_stderr"] < 15.0


@pytest.mark.parametrize("seed", [7, 8, 9])
def test_a_yaw_the_driving_does_not_pin_down_is_left_at_zero(run: SimResult, seed: int) -> None:
    """An IMU whose horizontal specific force does not follow the wheels' acceleration (here:
    replaced by seeded noise of the same size) gets no yaw, whatever angle the fit lands on."""
    from mowerwatch.signals import GroupChunk

    imu = run.groups[Group.IMU]
    vals = imu.values.copy()
    rng = np.random.default_rng(seed)
    size = float(np.std(vals[:, 0:2]))
    vals[:, 0:2] = rng.standard_normal((vals.shape[0], 2)) * size
    log = dict(run.groups)
    log[Group.IMU] = GroupChunk(Group.IMU, imu.t_ns, vals)
    table = fit_mount([log])
    assert table["yaw_source"].startswith("not estimated: the IMU's horizontal specific force")
    assert table["yaw_fit_agreement"] < 0.3
    assert table["apply"] is False and table["yaw_deg"] == pytest.approx(0.0, abs=3.0)


def test_a_slope_does_not_turn_a_straight_imu(run: SimResult) -> None:
    """Fault-free mowing on steep rough slopes with a straight IMU: the gravity the slopes add
    to the levelled specific force is high-passed away, so the yaw is 0 within a few
    degrees, with a small error, and agrees well with the wheels."""
    del run
    res = simulate("fault_free_mowing", 300.0, seed=100, terrain="steep_rough")
    table = fit_mount([res.groups])
    assert table["yaw_fit_agreement"] > 0.6
    assert abs(table["yaw_deg"]) < 3.0 and table["yaw_deg_stderr"] < 5.0
    assert table["apply"] is False


def test_a_z_up_imu_is_left_alone(run: SimResult) -> None:
    table = fit_mount([run.groups])
    assert table["apply"] is False and table["tilt_at_rest_deg"] < 5.0


@pytest.fixture(scope="module")
def side_calibrated(run: SimResult, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The sideways-IMU log and the mower.toml ``calibrate`` wrote for it."""
    tmp = tmp_path_factory.mktemp("side")
    path = _write(tmp / "side.bag", run, TRUE_MOUNT)
    _register_all()
    cfg = tmp / "mower.toml"
    cal = CliRunner().invoke(app, ["calibrate", str(path), "--out", str(cfg)])
    assert cal.exit_code == 0, cal.output
    return path, cfg


def test_calibrate_writes_the_mount_and_replay_applies_it(
    side_calibrated: tuple[Path, Path], tmp_path: Path
) -> None:
    path, cfg = side_calibrated
    cli = CliRunner()
    bare = cli.invoke(app, ["replay", str(path)])
    assert bare.exit_code == 0 and "not mounted z-up" in bare.output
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


def test_the_library_replay_and_clip_turn_the_imu_as_replay_does(
    side_calibrated: tuple[Path, Path], tmp_path: Path
) -> None:
    """``prepare_log_replay`` (what ``clip`` and library users call) applies the config's
    mount too: before, it did not, and a clip of a sideways IMU ran on unturned rows."""
    from mowerwatch.engine.setup import prepare_log_replay

    path, cfg = side_calibrated
    config = dict(load_config(cfg))
    turned = prepare_log_replay(path, config=config).run()
    assert not [w for w in turned.warnings if "z-up" in w]
    bare = prepare_log_replay(path).run()
    assert [w for w in bare.warnings if "z-up" in w]
    out = tmp_path / "bundle"
    done = CliRunner().invoke(
        app, ["clip", str(path), "--config", str(cfg), "--at", "40", "--out", str(out)]
    )
    assert done.exit_code == 0, done.output
    clip_doc = json.loads((out / "report.json").read_text())
    assert not [w for w in clip_doc["warnings"] if "z-up" in w]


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


def _first_s(log: dict[Group, GroupChunk], seconds: float) -> dict[Group, GroupChunk]:
    t0 = min(int(c.t_ns[0]) for c in log.values() if len(c))
    keep = {g: c.t_ns < t0 + int(seconds * 1e9) for g, c in log.items()}
    return {g: GroupChunk(g, c.t_ns[keep[g]], c.values[keep[g]]) for g, c in log.items()}


def test_the_public_bags_get_the_mount_their_driving_shows() -> None:
    """The Jackal's IMU is mounted straight (a launch reads +10 m/s^2 on its x while the wheels
    speed up): its first 30 s, once fitted at -66 deg and applied, now leave it unrotated.
    The Husky's IMU lies on its side (gravity on +y): the whole bag fits a yaw near -88 deg,
    its first and second 200 s agree within 20 deg of that. Skipped without the bags."""
    from mowerwatch.engine.replay import collect
    from mowerwatch.sources.rosbag_source import open_log
    from tests.sources.test_real_logs import HUSKY, JACKAL, real_log

    jackal = collect(open_log(real_log(JACKAL)))
    for log in (_first_s(jackal, 30.0), jackal):
        table = fit_mount([log])
        assert table["apply"] is False and abs(table["yaw_deg"]) < 1.0
        assert table["yaw_fit_agreement"] > 0.3
    husky = collect(open_log(real_log(HUSKY)))
    whole = fit_mount([husky])
    assert whole["apply"] is True and whole["yaw_deg"] == pytest.approx(-88.0, abs=5.0)
    first = fit_mount([_first_s(husky, 200.0)])
    assert first["yaw_deg"] == pytest.approx(whole["yaw_deg"], abs=20.0)


def test_evaluate_shows_each_logs_replay_warnings(
    side_calibrated: tuple[Path, Path], tmp_path: Path
) -> None:
    """A score of a log read with its IMU on its side means little: ``evaluate`` prints the
    replay's warnings per log and keeps them in its JSON (``logs[].warnings``)."""
    path, cfg = side_calibrated
    out = tmp_path / "ev.json"
    cli = CliRunner()
    bare = cli.invoke(app, ["evaluate", str(path), "--fault-free", "--json", str(out)])
    assert bare.exit_code == 0, bare.output
    assert f"warning: {path.name}: " in bare.output and "not mounted z-up" in bare.output
    (entry,) = json.loads(out.read_text())["logs"]
    assert any("z-up" in w for w in entry["warnings"])
    turned = cli.invoke(
        app, ["evaluate", str(path), "--fault-free", "--config", str(cfg), "--json", str(out)]
    )
    assert turned.exit_code == 0, turned.output
    assert "not mounted z-up" not in turned.output
    (entry,) = json.loads(out.read_text())["logs"]
    assert not [w for w in entry["warnings"] if "z-up" in w]
