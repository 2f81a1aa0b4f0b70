"""Mower variants: the IMU off the rear axle (rigid-body kinematics), the knobs, variant files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from mowerwatch.cli import app
from mowerwatch.errors import SimulationError
from mowerwatch.signals import Group
from mowerwatch.sim import MowerParams, simulate
from mowerwatch.sim.params import load_variant, parse_param_assignments
from mowerwatch.sim.writer import TF_STATIC_TOPIC, write_log
from mowerwatch.truth import sidecar_path

IDEAL: dict[str, Any] = {"noise_scale": 0.0, "terrain_scale": 0.0}


def _turns(**offset: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(specific force (n, 3), gyro (n, 3), true yaw rate (n,)) of 60 s of turns on flat grass."""
    res = simulate("fault_free_turns", 60.0, seed=3, terrain="flat", **IDEAL, **offset)
    imu = res.groups[Group.IMU].values
    return imu[:, 0:3], imu[:, 3:6], res.states["yaw_rate_rad_s"]


def test_imu_ahead_of_the_axle_feels_minus_x_omega_squared_and_x_times_yaw_acceleration() -> None:
    f0, g0, wz = _turns()
    f1, g1, wz1 = _turns(imu_offset_x_m=0.10)
    np.testing.assert_array_equal(wz, wz1)  # the IMU's place does not change the physics
    np.testing.assert_allclose(g1, g0, atol=1e-9)  # the gyro is the same anywhere on the body
    df = f1 - f0
    # the second difference at sample i is the acceleration at sample i-1
    w = wz[:-1]
    dw = np.gradient(wz, 1.0 / 180.0)[:-1]
    turning = np.abs(w) > 0.3
    assert turning.sum() > 500  # the run has real turns
    # centripetal: -x w^2 along x (a 0.5 rad/s turn: -0.025 m/s^2)
    np.testing.assert_allclose(df[1:, 0][turning], -0.10 * w[turning] ** 2, atol=2e-3)
    assert float(np.mean(df[1:, 0][turning])) < -0.01
    # tangential: x dw/dt along y, visible when the turns start and stop
    big = np.abs(dw) > 0.5
    assert big.sum() > 20
    corr = np.corrcoef(df[1:, 1][big], 0.10 * dw[big])[0, 1]
    assert corr > 0.95
    np.testing.assert_allclose(df[1:, 2], 0.0, atol=2e-3)  # level ground: nothing on z


def test_imu_to_the_left_feels_minus_y_omega_squared_along_y() -> None:
    f0, _, wz = _turns()
    f1, _, _ = _turns(imu_offset_y_m=0.08)
    w = wz[:-1]
    turning = np.abs(w) > 0.3
    np.testing.assert_allclose((f1 - f0)[1:, 1][turning], -0.08 * w[turning] ** 2, atol=2e-3)


def test_imu_ahead_of_the_axle_rises_in_a_front_lift() -> None:
    res = simulate("lift_front_standing", 30.0, seed=2, **IDEAL, imu_offset_x_m=0.10)
    pitch = res.states["pitch_rad"]
    rise = res.states["imu_z_m"] - res.states["z_m"]
    # nose up (pitch < 0) about the rear axle lifts a point 0.10 m ahead by 0.10 sin(-pitch)
    np.testing.assert_allclose(rise, -0.10 * np.sin(pitch), atol=1e-9)
    assert float(rise.max()) > 0.01


def test_mass_range_is_eleven_kg_plus_minus_thirty_percent() -> None:
    MowerParams(mass_kg=7.7)
    MowerParams(mass_kg=14.3)
    MowerParams(mass_kg=0.7 * 11.0)  # 7.6999...: the -30 % variant itself
    with pytest.raises(SimulationError, match="mass"):
        MowerParams(mass_kg=7.6)
    with pytest.raises(SimulationError, match="imu_offset_x_m"):
        MowerParams(imu_offset_x_m=0.8)
    with pytest.raises(SimulationError, match="wheel_ticks_per_rev"):
        MowerParams(wheel_ticks_per_rev=0)


def test_param_assignments_are_converted_and_checked() -> None:
    got = parse_param_assignments(["mass_kg=12.5", "wheel_ticks_per_rev=512"])
    assert got == {"mass_kg": 12.5, "wheel_ticks_per_rev": 512}
    assert isinstance(got["wheel_ticks_per_rev"], int)
    with pytest.raises(SimulationError, match=r"unknown simulator parameter.*wheels"):
        parse_param_assignments(["wheels=4"])
    with pytest.raises(SimulationError, match="NAME=VALUE"):
        parse_param_assignments(["mass_kg"])
    with pytest.raises(SimulationError, match="whole number"):
        parse_param_assignments(["wheel_ticks_per_rev=51.5"])
    with pytest.raises(SimulationError, match="must be a number"):
        parse_param_assignments(["mass_kg=heavy"])


def test_variant_file_is_a_sim_table_with_one_line_errors(tmp_path: Path) -> None:
    good = tmp_path / "v.toml"
    good.write_text("[sim]\nmass_kg = 14\nimu_offset_x_m = 0.1\n")
    assert load_variant(good) == {"mass_kg": 14.0, "imu_offset_x_m": 0.1}
    cases = {
        "[sim]\nmas_kg = 12\n": "unknown simulator parameter",
        "[mower]\nmass_kg = 12\n": "unknown table",
        "mass_kg = 12\n": "unknown table",
        "[sim]\nmass_kg = 'x'\n": "must be a number",
        "[sim]\nmass_kg = 30\n": "mass",
        "[sim\n": "not valid TOML",
    }
    for text, match in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(SimulationError, match=match) as err:
            load_variant(bad)
        assert "\n" not in str(err.value)
    with pytest.raises(SimulationError, match="cannot read"):
        load_variant(tmp_path / "missing.toml")


def test_the_documented_example_variant_loads() -> None:
    example = Path(__file__).resolve().parents[2] / "docs" / "mower_variant_example.toml"
    got = load_variant(example)
    assert got["imu_offset_x_m"] == 0.10 and got["wheel_ticks_per_rev"] == 512
    MowerParams().with_overrides(**got)


def test_simulate_cli_writes_the_variant_into_the_log_and_its_metadata(tmp_path: Path) -> None:
    variant = tmp_path / "v.toml"
    variant.write_text("[sim]\nmass_kg = 13.5\nimu_offset_x_m = 0.10\nwheel_ticks_per_rev = 512\n")
    out = tmp_path / "v.bag"
    result = CliRunner().invoke(
        app,
        [
            "simulate",
            "fault_free_flat",
            "-d",
            "3",
            "--out",
            str(out),
            "--mower",
            str(variant),
            "--param",
            "imu_offset_z_m=0.05",
        ],
    )
    assert result.exit_code == 0, result.output
    meta = json.loads(sidecar_path(out).read_text())["meta"]
    assert meta["imu_offset_m"] == [0.10, 0.0, 0.05]
    assert meta["params"] == {
        "mass_kg": 13.5,
        "imu_offset_x_m": 0.10,
        "imu_offset_z_m": 0.05,
        "wheel_ticks_per_rev": 512,
    }
    assert meta["mass_kg"] == 13.5
    store = get_typestore(Stores.ROS1_NOETIC)
    with AnyReader([out], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == TF_STATIC_TOPIC]
        msgs: list[Any] = [
            reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)
        ]
    assert len(msgs) == 1
    tf = msgs[0].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("base_link", "imu_link")
    assert (tf.transform.translation.x, tf.transform.translation.z) == (0.10, 0.05)


def test_simulate_cli_rejects_an_unknown_parameter_in_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["simulate", "fault_free_flat", "--out", str(tmp_path / "x.bag"), "-p", "wheels=4"],
    )
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ERROR: --param: unknown simulator")
    assert not (tmp_path / "x.bag").exists()


def test_default_mower_writes_no_tf_static(tmp_path: Path) -> None:
    out = tmp_path / "d.bag"
    summary = write_log(out, "fault_free_flat", 2.0, 0)
    assert TF_STATIC_TOPIC not in summary.messages
    meta = json.loads(sidecar_path(out).read_text())["meta"]
    assert meta["imu_offset_m"] == [0.0, 0.0, 0.0]
    assert meta["params"] == {}
