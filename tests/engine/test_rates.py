"""Sample rates: measured from the log the same way whatever its cut, plumbed into every
detector with where they came from (config > log > calibration > default), recorded in the
report, the recording's properties and the summary, and checked against the calibration's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.config import load_config
from mowerwatch.engine.setup import make_detectors, recording_properties, source_rates
from mowerwatch.rates import SampleRate, quantize_rate, rate_from_times
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim import rate_overrides
from mowerwatch.sim.source import SimSource
from mowerwatch.sim.writer import write_log
from mowerwatch.sources.rosbag_source import open_log

runner = CliRunner()
ALL = {g: tuple(f) for g, f in GROUP_FIELDS.items()}


def _jittered(rate_hz: float, n: int, seed: int) -> list[int]:
    """Sample times of a ``rate_hz`` stream with 0-200 us receive jitter and a 3 s gap."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * (1e9 / rate_hz) + rng.integers(0, 200_000, n)
    t[n // 3 :] += 3_000_000_000
    return [int(x) for x in t]


@pytest.mark.parametrize("rate_hz", [10.0, 18.0, 30.0, 50.0, 180.0])
def test_the_measured_rate_does_not_depend_on_where_the_log_is_cut(rate_hz: float) -> None:
    times = _jittered(rate_hz, 3000, seed=int(rate_hz))
    cuts = {rate_from_times(times[lo : lo + 600]) for lo in (0, 1, 137, 1000, 2399)}
    assert cuts == {rate_hz}


def test_too_few_samples_give_no_rate_and_bad_rates_are_refused() -> None:
    assert rate_from_times([5, 10]) is None
    assert rate_from_times([7, 7, 7, 7]) is None
    with pytest.raises(ValueError):
        quantize_rate(0.0)


@pytest.fixture(scope="module")
def husky_rate_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rates") / "standing_30_10.bag"
    write_log(path, "fault_free_standing", 12.0, seed=3, **rate_overrides(30, 10))
    return path


def test_a_log_file_measures_each_groups_rate(husky_rate_bag: Path) -> None:
    src = open_log(husky_rate_bag)
    try:
        rates = src.sample_rates()
    finally:
        src.raw.close()
    assert {g: r.hz for g, r in rates.items()} == {
        Group.IMU: 30.0,
        Group.WHEELS: 10.0,
        Group.CMD: 10.0,
    }
    assert {r.source for r in rates.values()} == {"log"}


def test_rates_in_force_config_over_log_over_calibration_over_default() -> None:
    log = {Group.IMU: SampleRate(30.0, "log"), Group.WHEELS: SampleRate(10.0, "log")}
    cfg = {"standstill": {"wheel_rate_hz": 12.0}}
    dets = {d.name: d for d in make_detectors(ALL, cfg, rates=log)[0]}
    st = dets["standstill"]
    assert (st.config.to_dict()["imu_rate_hz"], st.rates["imu_rate_hz"].source) == (30.0, "log")
    assert (st.config.to_dict()["wheel_rate_hz"], st.rates["wheel_rate_hz"].source) == (
        12.0,
        "config",
    )
    assert dets["frequency"].config.to_dict()["wheel_rate_hz"] == 10.0
    # no measured rate (a live feed): the calibration's fitted rate, else the default
    cal = {"frequency": {"fit_wheel_rate_hz": 50.0, "fit_wheel_rate_hz_unit": "Hz"}}
    dets = {d.name: d for d in make_detectors(ALL, cal)[0]}
    assert dets["frequency"].rates["wheel_rate_hz"] == SampleRate(
        50.0, "calibration", "[frequency] fit_wheel_rate_hz"
    )
    assert dets["standstill"].rates["imu_rate_hz"].source == "default"
    assert dets["standstill"].config.to_dict()["imu_rate_hz"] == 180.0


def test_a_calibration_at_another_rate_warns_and_refuses_the_arx_model() -> None:
    cal = {
        "frequency": {"fit_wheel_rate_hz": 18.0},
        "pitch_current_arx": {"na": 1, "a": [-0.5], "fit_wheel_rate_hz": 18.0},
    }
    log = {Group.IMU: SampleRate(50.0, "log"), Group.WHEELS: SampleRate(50.0, "log")}
    dets, skipped = make_detectors(ALL, cal, rates=log)
    by_name = {d.name: d for d in dets}
    (warning,) = by_name["frequency"].rate_warnings
    assert "calibrated with wheels at 18 Hz but runs at 50 Hz (log)" in warning
    assert "pitch_current_arx" not in by_name
    assert "orders are in samples" in skipped["pitch_current_arx"]
    # at the fitted rate (within 10 %) nothing is said
    near = {Group.WHEELS: SampleRate(18.5, "log")}
    dets, skipped = make_detectors(ALL, cal, rates=near)
    assert skipped == {} and not any(d.rate_warnings for d in dets)


def test_the_recording_properties_say_where_each_rate_came_from() -> None:
    src = SimSource("fault_free_standing", 2.0, seed=1, **rate_overrides(50, 50))
    dets, skipped = make_detectors(src.available, rates=source_rates(src))
    props = recording_properties(
        input_name="x", sha256=None, profile="default", detectors=dets, skipped=skipped
    )
    assert props["detector.frequency.wheel_rate_hz"] == "50.0"
    assert props["detector.frequency.wheel_rate_hz_source"] == "log"
    assert props["detector.standstill.imu_rate_hz_detail"] == "simulation"


def test_replay_reports_and_prints_the_rates_of_the_log(
    husky_rate_bag: Path, tmp_path: Path
) -> None:
    report = tmp_path / "report.json"
    result = runner.invoke(get_app(), ["replay", str(husky_rate_bag), "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert "sample rates differ from the reference mower's" in result.stdout
    assert "wheels 10 Hz (log: median 20-step period" in result.stdout
    doc = json.loads(report.read_text())
    rates = doc["detectors"]["odometry_kf"]["rates"]
    assert rates["imu_rate_hz"]["hz"] == 30.0 and rates["imu_rate_hz"]["source"] == "log"
    assert doc["detectors"]["odometry_kf"]["settings"]["wheel_rate_hz"] == 10.0


def test_calibrate_writes_the_rates_it_fitted_at(husky_rate_bag: Path, tmp_path: Path) -> None:
    drive = tmp_path / "mixed_30_10.bag"
    write_log(drive, "fault_free_mixed", 40.0, seed=4, **rate_overrides(30, 10))
    out = tmp_path / "mower.toml"
    result = runner.invoke(
        get_app(), ["calibrate", str(husky_rate_bag), str(drive), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    doc = load_config(out)
    assert doc["meta"]["sample_rates_hz"] == {"cmd": 10.0, "imu": 30.0, "wheels": 10.0}
    assert doc["odometry_kf"]["fit_imu_rate_hz"] == 30.0
    assert doc["odometry_kf"]["fit_wheel_rate_hz"] == 10.0
    assert "fit_imu_rate_hz" not in doc["frequency"]  # frequency has no IMU rate
    # the same robot's log replays with the calibration without a rate warning
    result = runner.invoke(get_app(), ["replay", str(drive), "--config", str(out), "--strict"])
    assert result.exit_code == 0, result.output


def test_logs_at_different_rates_are_refused_by_calibrate(
    husky_rate_bag: Path, tmp_path: Path
) -> None:
    other = tmp_path / "standing_50.bag"
    write_log(other, "fault_free_standing", 12.0, seed=3, **rate_overrides(50, 50))
    result = runner.invoke(
        get_app(), ["calibrate", str(husky_rate_bag), str(other), "--out", str(tmp_path / "m.toml")]
    )
    assert result.exit_code == 2
    assert "different imu rates" in result.stderr


def test_simulate_writes_other_rates_and_refuses_ones_it_cannot_run(tmp_path: Path) -> None:
    out = tmp_path / "jackal_rates.bag"
    args = ["simulate", "fault_free_standing", "-d", "3", "--out", str(out)]
    result = runner.invoke(get_app(), [*args, "--imu-rate", "50", "--wheel-rate", "50"])
    assert result.exit_code == 0, result.output
    src = open_log(out)
    try:
        assert {g: r.hz for g, r in src.sample_rates().items()}[Group.WHEELS] == 50.0
    finally:
        src.raw.close()
    result = runner.invoke(get_app(), [*args, "--force", "--imu-rate", "30", "--wheel-rate", "7"])
    assert result.exit_code == 2
    assert result.stderr.startswith("ERROR: imu_rate_hz = 30 must be a whole multiple")
