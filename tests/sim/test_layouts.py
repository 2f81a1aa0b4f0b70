"""Simulated logs in other topic layouts (mowerwatch.sim.layouts): the same run, read back
with the layout's profile; the OpenMower ESC fields; the CLI and suites."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.engine.replay import replay
from mowerwatch.errors import SimulationError
from mowerwatch.signals import Group
from mowerwatch.sim import simulate
from mowerwatch.sim.layouts import (
    ESC_LEFT_TOPIC,
    LAYOUTS,
    RAD_S_TO_RPM,
    get_layout,
    rpm_int16,
)
from mowerwatch.sim.suites import SUITE_FILE, write_suite
from mowerwatch.sim.writer import write_log
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.rosbag_source import open_log
from mowerwatch.truth import load_truth, sidecar_path


def _read_rows(
    path: Path, profile: str
) -> tuple[dict[Group, np.ndarray], dict[Group, np.ndarray], str]:
    src = open_log(path, profile)
    sink = MemorySink()
    replay(src, [], sink)
    rows = {g: np.concatenate([c.values for c in sink.inputs[g]]) for g in sink.inputs}
    times = {g: np.concatenate([c.t_ns for c in sink.inputs[g]]) for g in sink.inputs}
    return rows, times, src.orientation_source


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("fmt", ["bag", "mcap"])
def test_every_layout_carries_the_same_run_and_the_same_truth(
    tmp_path: Path, layout: str, fmt: str
) -> None:
    path = tmp_path / f"{layout}.{fmt}"
    summary = write_log(path, "mowing_lift_back", 30.0, 4, layout=layout, terrain="rough")
    res = simulate("mowing_lift_back", 30.0, seed=4, terrain="rough")
    spec = get_layout(layout)
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert spec.topics().items() <= types.items()
    assert summary.messages[spec.imu_topic] == 30 * 180
    assert load_truth(sidecar_path(path)) == res.truth == summary.truth
    rows, rows_t, orientation = _read_rows(path, spec.profile)
    imu = res.groups[Group.IMU].values
    np.testing.assert_array_equal(rows[Group.IMU][:, 0:6], imu[:, 0:6])
    if layout == "default":
        assert orientation == "log"
        np.testing.assert_array_equal(rows[Group.IMU][:, 6:10], imu[:, 6:10])
    else:
        assert orientation.startswith("estimated: VQF")
    wheels = res.groups[Group.WHEELS].values
    got = rows[Group.WHEELS]
    if layout == "openmower":  # one row per cycle of both ESCs, at the right one's time
        np.testing.assert_array_equal(src_t := rows_t[Group.WHEELS], res.log_ns[Group.WHEELS] + 1)
        assert src_t.shape[0] == wheels.shape[0]
        step = 1.0 / RAD_S_TO_RPM  # one rpm in rad/s
        assert np.abs(got[:, 0:2] - wheels[:, 0:2]).max() <= step / 2 + 1e-9
        np.testing.assert_allclose(got[:, 2:4], wheels[:, 2:4], atol=1e-6)  # float32 A
    else:
        np.testing.assert_array_equal(got, wheels)


def test_the_same_arguments_give_a_byte_identical_openmower_log(tmp_path: Path) -> None:
    a, b = tmp_path / "a.bag", tmp_path / "b.bag"
    for p in (a, b):
        write_log(p, "collision_driving", 10.0, 3, layout="openmower")
    assert a.read_bytes() == b.read_bytes()


def test_esc_rpm_is_rounded_and_clipped_to_int16() -> None:
    rad_s = np.array([0.0, 1.0 / RAD_S_TO_RPM * 2.4, -2.6 / RAD_S_TO_RPM, 1e9, np.nan])
    np.testing.assert_array_equal(rpm_int16(rad_s), [0, 2, -3, 32767, 0])
    assert rpm_int16(rad_s).dtype == np.int16


def test_openmower_esc_tacho_counts_the_wheel_turns(tmp_path: Path) -> None:
    path = write_log(tmp_path / "om.bag", "fault_free_flat", 20.0, 1, layout="openmower").path
    res = simulate("fault_free_flat", 20.0, seed=1)
    tacho = []
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == ESC_LEFT_TOPIC]
        for conn, _t, raw in reader.messages(connections=conns):
            tacho.append(reader.deserialize(raw, conn.msgtype).tacho)
    w = res.groups[Group.WHEELS]
    turned = float(np.sum(np.abs(w.values[1:, 0]) * np.diff(w.t_ns) * 1e-9)) / (2 * np.pi)
    assert turned > 1.0  # it drove
    assert tacho[-1] == pytest.approx(turned * 90, abs=2)
    assert all(b >= a for a, b in itertools.pairwise(tacho))


def test_an_unknown_layout_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match="unknown layout 'ros3'; known: default"):
        write_log(tmp_path / "x.bag", "fault_free_flat", 5.0, 0, layout="ros3")
    assert not list(tmp_path.iterdir())
    runner = CliRunner()
    bad = runner.invoke(
        get_app(),
        ["simulate", "fault_free_flat", "--layout", "ros3", "--out", str(tmp_path / "y.bag")],
    )
    assert bad.exit_code == 2 and "ERROR: unknown layout 'ros3'" in bad.output
    assert not list(tmp_path.iterdir())


def test_cli_writes_a_layout_and_a_suite_records_it(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "om.mcap"
    ok = runner.invoke(
        get_app(),
        ["simulate", "lift_front_driving", "-d", "10", "--layout", "openmower", "--out", str(out)],
    )
    assert ok.exit_code == 0, ok.output
    assert "openmower layout" in ok.output
    with AnyReader([out]) as reader:
        assert "/ll/imu/data_raw" in {c.topic for c in reader.connections}
    listing = runner.invoke(get_app(), ["simulate", "--list"])
    assert "openmower" in listing.output and "raw-imu" in listing.output
    suite = write_suite("smoke", tmp_path / "s", layout="raw-imu", compression=None)
    doc = json.loads(suite.read_text())
    assert doc["layout"] == "raw-imu"
    first = tmp_path / "s" / doc["logs"][0]["path"]
    assert open_log(first, "default").orientation_source.startswith("estimated")
    assert suite.name == SUITE_FILE
