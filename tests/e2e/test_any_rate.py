"""The detectors at the sample rates of other robots: calibrate and replay simulated logs at
30/10 Hz (the Husky bag), 50/50 Hz (the Jackal bag; also OpenMower's rates: IMU every 20 ms
in its low-level firmware, wheel ticks with the 50 Hz status in ``mower_comms``) and
100/20 Hz. At each rate every detector runs at the log's rate, fault-free minutes give at
most a few alarms, and the lifts of the smoke cases, standing and driving, are found."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mowerwatch.calibration import calibrate_logs, chunk_rates
from mowerwatch.detectors import REGISTRY
from mowerwatch.engine.replay import collect, replay
from mowerwatch.engine.setup import make_detectors, source_rates
from mowerwatch.rates import SampleRate
from mowerwatch.results import ReplayResult
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim import rate_overrides
from mowerwatch.sim.source import SimSource
from mowerwatch.sim.suites import CALIBRATION_SEEDS_FROM, FAULT_SEEDS_FROM, HELD_OUT_SEEDS_FROM
from mowerwatch.sinks.memory import MemorySink
from tests.detectors.detkit import assert_identical, random_cuts, run

RATES: tuple[tuple[float, float], ...] = ((30.0, 10.0), (50.0, 50.0), (100.0, 20.0))
"""(IMU Hz, wheel Hz) replayed."""

LIFTS: tuple[str, ...] = tuple(
    f"lift_{kind}_{mode}"
    for kind in ("whole", "front", "back", "side")
    for mode in ("standing", "driving")
)
"""The lift cases of the smoke suite (its seed, 20 s each)."""

MAX_FALSE_ALARMS = 2
"""Combined alarms allowed on a held-out minute of fault-free mowing."""


def _calibrated(imu_hz: float, wheel_hz: float) -> dict[str, Any]:
    ov = rate_overrides(imu_hz, wheel_hz)
    logs = [
        collect(SimSource("fault_free_mixed", 60.0, seed=CALIBRATION_SEEDS_FROM, **ov)),
        collect(SimSource("fault_free_standing", 15.0, seed=CALIBRATION_SEEDS_FROM, **ov)),
    ]
    return calibrate_logs(logs, strict=False)


def _replay(
    config: dict[str, Any], scenario: str, duration_s: float, seed: int, rates: tuple[float, float]
) -> tuple[ReplayResult, MemorySink]:
    src = SimSource(scenario, duration_s, seed=seed, **rate_overrides(*rates))
    dets, skipped = make_detectors(src.available, config, rates=source_rates(src))
    sink = MemorySink()
    return replay(src, dets, sink, skipped=skipped), sink


@pytest.fixture(scope="module", params=RATES, ids=lambda r: f"{r[0]:g}-{r[1]:g}Hz")
def rate_cal(request: pytest.FixtureRequest) -> tuple[tuple[float, float], dict[str, Any]]:
    rates: tuple[float, float] = request.param
    return rates, _calibrated(*rates)


def test_calibration_fits_every_detector_at_the_logs_rate(
    rate_cal: tuple[tuple[float, float], dict[str, Any]],
) -> None:
    (imu_hz, wheel_hz), cal = rate_cal
    assert sorted(cal) == sorted(REGISTRY)
    for name, table in cal.items():
        keys = REGISTRY[name].settings_type.names()
        if "imu_rate_hz" in keys:
            assert table["fit_imu_rate_hz"] == imu_hz
        if "wheel_rate_hz" in keys:
            assert table["fit_wheel_rate_hz"] == wheel_hz
    assert cal["frequency"]["windows_s"] == "0.56,1.11,1.67"
    n10 = round(1.11 * wheel_hz)  # the middle window in samples at this rate
    assert f"left_w{n10}_sigma_ln" in cal["frequency"]


def test_every_detector_runs_at_the_rate_and_fault_free_minutes_stay_quiet(
    rate_cal: tuple[tuple[float, float], dict[str, Any]],
) -> None:
    rates, cal = rate_cal
    res, sink = _replay(cal, "fault_free_mixed", 60.0, HELD_OUT_SEEDS_FROM, rates)
    assert res.skipped == {}
    assert sorted(res.detectors) == sorted(REGISTRY)
    assert not res.warnings  # calibrated at this very rate: no mismatch warning
    for name, det in res.detectors.items():
        for key, rate in det.rates.items():
            want = rates[0] if key == "imu_rate_hz" else rates[1]
            assert (rate.hz, rate.source) == (want, "log"), (name, key)
            assert getattr(det.config, key) == want
        out = sink.output(name)
        finite = [np.isfinite(r).sum() for r in out.residuals.values()]
        assert max(finite) > 0, name  # it evaluated samples (standstill: at the stops)
    assert len(res.alarms) <= MAX_FALSE_ALARMS, [a.to_dict() for a in res.alarms]


@pytest.mark.parametrize("case", LIFTS)
def test_the_smoke_lifts_are_found_at_the_rate(
    case: str, rate_cal: tuple[tuple[float, float], dict[str, Any]]
) -> None:
    rates, cal = rate_cal
    res, _ = _replay(cal, case, 20.0, FAULT_SEEDS_FROM, rates)
    (event,) = res.truth
    hits = [
        a
        for a in res.alarms
        if a.start_ns <= event.end_ns + 1_000_000_000 and a.end_ns >= event.start_ns
    ]
    assert hits, f"{case} at {rates}: no combined alarm over the lift"


def test_chunk_rates_are_those_the_simulation_ran_at() -> None:
    log = collect(SimSource("fault_free_standing", 5.0, seed=1, **rate_overrides(30, 10)))
    assert chunk_rates(log) == {Group.IMU: 30.0, Group.WHEELS: 10.0}


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_each_detector_at_other_rates_gives_the_same_output_however_the_log_is_cut(
    name: str, rate_cal: tuple[tuple[float, float], dict[str, Any]]
) -> None:
    rates, cal = rate_cal
    log = collect(
        SimSource("lift_side_driving", 20.0, seed=FAULT_SEEDS_FROM, **rate_overrides(*rates))
    )
    (det,), _ = make_detectors(
        {g: tuple(f) for g, f in GROUP_FIELDS.items()},
        cal,
        [name],
        rates={Group.IMU: SampleRate(rates[0], "log"), Group.WHEELS: SampleRate(rates[1], "log")},
    )
    whole = run(det, log)
    assert len(whole)
    assert_identical(whole, run(det, log, random_cuts(log, seed=7)))
