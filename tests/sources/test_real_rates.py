"""The public Husky (30 Hz IMU, 10 Hz odometry) and Jackal (50/50 Hz) bags: their rates are
measured, the detectors run at them, and once calibrated at them the bags replay with few
alarms. Skipped when the bags are not on this machine (see tests/sources/test_real_logs.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mowerwatch.calibration import calibrate
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors, source_rates
from mowerwatch.signals import Group
from mowerwatch.sources.mounting import MOUNT_TABLE, Mount
from mowerwatch.sources.rosbag_source import open_log
from tests.sources.test_real_logs import HUSKY, JACKAL, real_log

BAGS: dict[str, tuple[tuple[str, ...], dict[Group, float]]] = {
    "husky": ((HUSKY, "husky_test1.bag"), {Group.IMU: 30.0, Group.WHEELS: 10.0}),
    "jackal": ((JACKAL, "jackal_test2.bag"), {Group.IMU: 50.0, Group.WHEELS: 50.0}),
}


def _bag(names: tuple[str, ...]) -> Path:
    for name in names[1:]:  # a local copy under another name
        here = Path(__file__).resolve().parents[2] / "tests" / "data" / "real" / name
        if here.is_file():
            return here
    return real_log(names[0])


@pytest.mark.parametrize("robot", sorted(BAGS))
def test_a_real_bag_replays_at_its_own_rates_and_calibrated_with_few_alarms(robot: str) -> None:
    names, want = BAGS[robot]
    path = _bag(names)
    src = open_log(path)
    rates = source_rates(src)
    src.raw.close()
    assert {g: rates[g].hz for g in want} == want
    doc = calibrate([path], strict=False)
    for name in ("odometry_kf",):
        assert doc[name]["fit_imu_rate_hz"] == want[Group.IMU]
        assert doc[name]["fit_wheel_rate_hz"] == want[Group.WHEELS]
    src = open_log(path)
    mount = doc.get(MOUNT_TABLE)
    if mount is not None and mount.get("apply"):
        src.set_mount(Mount.from_table(mount))  # as `replay --config` does
    dets, skipped = make_detectors(src.available, doc, rates=source_rates(src))
    result = replay(src, dets, None, skipped=skipped)
    assert all(
        d.config.to_dict()["imu_rate_hz"] == want[Group.IMU]
        for d in dets
        if "imu_rate_hz" in d.rates
    )
    assert not [w for w in result.warnings if "calibrated with" in w]
    assert len(result.alarms) <= 3, [a.to_dict() for a in result.alarms]
