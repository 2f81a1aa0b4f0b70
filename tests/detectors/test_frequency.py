"""Frequency detector: band energy of short current windows, and its drop on a lifted wheel."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.config import split_detector_table
from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.common import SettingsError
from mowerwatch.detectors.frequency import (
    FrequencyDetector,
    hf_log_energy,
    parse_windows_s,
    window_samples,
)
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.signals import FAULT_CODES
from mowerwatch.sim import simulate
from tests.detectors.detkit import assert_identical, random_cuts, run
from tests.detectors.synth import make_arx_log


def test_band_energy_over_every_non_dc_bin_is_the_window_variance() -> None:
    x = np.random.default_rng(3).standard_normal(200)
    windows = np.lib.stride_tricks.sliding_window_view(x, 20)
    np.testing.assert_allclose(np.exp(hf_log_energy(x, 20, 18.0, 0.5)), windows.var(axis=1))


def test_a_sine_puts_its_energy_in_its_own_bin_only() -> None:
    t = np.arange(60) / 18.0
    x = 0.1 * np.sin(2 * np.pi * 6.0 * t)  # 6 Hz: bin 10 of a 30-sample window
    above = np.exp(hf_log_energy(x, 30, 18.0, 3.0))
    np.testing.assert_allclose(above, 0.1**2 / 2, rtol=1e-9)  # mean power of a sine
    assert np.exp(hf_log_energy(x, 30, 18.0, 7.0)).max() < 1e-9


def test_an_exactly_constant_window_has_no_residual() -> None:
    assert np.isnan(hf_log_energy(np.full(40, 0.3), 10, 18.0, 0.5)).all()


def test_windows_setting_is_in_seconds_and_checked_at_the_rate() -> None:
    assert parse_windows_s("1.67, 0.56,1.11") == (0.56, 1.11, 1.67)
    assert window_samples("0.56,1.11,1.67", 18.0) == (10, 20, 30)
    assert window_samples("0.56,1.11,1.67", 50.0) == (28, 56, 84)
    assert FrequencyDetector(wheel_rate_hz=10.0).statistic_names[:3] == (
        "left_w6",
        "left_w11",
        "left_w17",
    )
    with pytest.raises(ValueError, match="windows_s"):
        FrequencyDetector(windows_s="0.1")  # 2 samples at 18 Hz
    with pytest.raises(ValueError, match="4 samples"):
        FrequencyDetector(windows_s="0.3", wheel_rate_hz=10.0)


def test_the_former_windows_key_in_samples_is_refused_naming_windows_s() -> None:
    with pytest.raises(SettingsError, match="windows_s"):
        FrequencyDetector(windows="10,20,30")
    with pytest.raises(ConfigError, match=r"no longer a setting.*windows_s"):
        split_detector_table({"windows": "10,20,30"}, "frequency")


@pytest.fixture(scope="module")
def synth_cal() -> dict[str, object]:
    logs = [make_arx_log(seed=s, duration_s=90.0).chunks for s in (51, 52)]
    return FrequencyDetector.fit(CalibrationData(logs))


def test_fit_gives_each_wheel_and_window_its_spread(synth_cal: dict[str, object]) -> None:
    for wheel in ("left", "right"):
        sig = [float(synth_cal[f"{wheel}_w{n}_sigma_ln"]) for n in (10, 20, 30)]  # type: ignore[arg-type]
        assert sig[0] > sig[1] > sig[2] > 0  # longer windows average more bins
        assert synth_cal[f"{wheel}_w30_mean_ln_a2_unit"] == "ln(A^2)"


@pytest.mark.parametrize("fault, label", [("lift_side", "lift_side"), ("lift_whole", "lift_whole")])
def test_frequency_finds_a_flat_current_on_the_lifted_wheels(
    fault: str, label: str, synth_cal: dict[str, object]
) -> None:
    log = make_arx_log(seed=57, duration_s=35.0, fault=fault, fault_t_s=25.0, fault_s=4.0)
    out = run(FrequencyDetector(calibration=synth_cal), log.chunks)
    assert log.fault_start_ns is not None and log.fault_end_ns is not None
    alarm_t = out.t_ns[out.alarm]
    assert alarm_t.size and alarm_t[0] > log.fault_start_ns
    assert (alarm_t[0] - log.fault_start_ns) / 1e9 < 2.0  # within the longest window
    assert alarm_t[-1] < log.fault_end_ns + 2_000_000_000
    assert label in {FAULT_CODES[c] for c in out.fault_code[out.alarm]}


def test_frequency_stays_quiet_on_simulated_fault_free_mowing() -> None:
    res = simulate("fault_free_rough", 150.0, seed=9)
    out = run(FrequencyDetector(), res.groups)
    assert np.isfinite(out.residuals["left_w30_ln"]).sum() > 1000
    assert not out.alarm.any()


def test_fit_without_driving_names_what_is_missing() -> None:
    standing = simulate("fault_free_standing", 20.0, seed=1).groups
    with pytest.raises(CalibrationError, match="driving segment"):
        FrequencyDetector.fit(CalibrationData([standing]))


def test_frequency_output_does_not_depend_on_how_the_log_is_cut() -> None:
    log = make_arx_log(seed=58, duration_s=35.0, fault="lift_side", fault_t_s=20.0)
    whole = run(FrequencyDetector(), log.chunks)
    cut = run(FrequencyDetector(), log.chunks, random_cuts(log.chunks, seed=5))
    assert_identical(whole, cut)
