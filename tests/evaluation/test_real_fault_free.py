"""``evaluate --fault-free`` on the public robot bags (no ground truth), calibrated on the
whole log and on its first part with the rest held out; skipped when the bags are absent
(see tests/sources/test_real_logs.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mowerwatch.calibration import calibrate, write_calibration
from mowerwatch.evaluation.aggregate import COMBINED, Evaluation
from mowerwatch.evaluation.job import evaluate_logs
from tests.sources.test_real_logs import HUSKY, JACKAL, TURTLEBOT3, real_log


def _evaluate(
    log: Path, config: Path | None, time_range_s: tuple[float | None, float | None] | None
) -> Evaluation:
    ev, _ = evaluate_logs(
        [log], config_path=config, fault_free_without_truth=True, time_range_s=time_range_s
    )
    return ev


def _calibrate(log: Path, out: Path, end_s: float | None = None) -> Path:
    write_calibration(out, calibrate([log], strict=False, time_range_s=(None, end_s)))
    return out


@pytest.mark.parametrize(("name", "split_s"), [(HUSKY, 200.0), (JACKAL, 30.0), (TURTLEBOT3, 45.0)])
def test_a_public_bag_is_scored_fault_free_on_its_held_out_part(
    name: str, split_s: float, tmp_path: Path
) -> None:
    log = real_log(name)
    whole = _evaluate(log, None, None)
    config = _calibrate(log, tmp_path / "first_part.toml", end_s=split_s)
    held = _evaluate(log, config, (split_s, None))
    for ev in (whole, held):
        assert ev.settings["fault_free_assumed"] == [name]
        assert ev.logs[0]["truth"] == "assumed fault-free"
    assert held.logs[0]["time_range_s"] == [split_s, None]
    assert held.logs[0]["duration_s"] == pytest.approx(
        whole.logs[0]["duration_s"] - split_s, abs=0.2
    )
    for ev in (whole, held):
        summary = ev.detectors[COMBINED]
        assert summary.all.n_events == 0
        parts = [summary.situation(m) for m in ("driving", "standing")]
        assert all(p is not None for p in parts)  # the motion is known from the wheels
        assert sum(p[0] for p in parts if p) == summary.all.false_alarms
        assert summary.blind_fraction() is not None


def test_the_husky_calibrated_on_itself_raises_fewer_false_alarms_than_uncalibrated(
    tmp_path: Path,
) -> None:
    # its IMU is mounted 90 deg off z-up: evaluate must apply the fitted [imu_mount] as
    # replay does, or the tilt reads as lifts (pitch_lift alone raised 21 before)
    log = real_log(HUSKY)
    uncalibrated = _evaluate(log, None, None).detectors
    calibrated = _evaluate(log, _calibrate(log, tmp_path / "husky.toml"), None).detectors
    assert calibrated["pitch_lift"].all.false_alarms < uncalibrated["pitch_lift"].all.false_alarms
    assert calibrated[COMBINED].all.false_alarms < uncalibrated[COMBINED].all.false_alarms
