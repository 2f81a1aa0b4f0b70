"""Contract tests run over every registered detector (the Detector interface's promises)."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mowerwatch.detectors  # noqa: F401  (registers every built-in detector)
from mowerwatch.config import dumps_toml, split_detector_table
from mowerwatch.detectors.base import REGISTRY, CalibrationData, Detector, DetectorOutput
from mowerwatch.detectors.common import MowerGeometry, SettingsError
from mowerwatch.engine.batching import make_chunk
from mowerwatch.engine.setup import make_detectors, recording_properties
from mowerwatch.errors import ConfigError
from mowerwatch.signals import FAULT_CODES, G_M_S2, GROUP_FIELDS, Batch, Group, GroupChunk
from tests.detectors.detkit import NS, assert_identical, run, sim_log
from tests.detectors.synth import make_log

NAMES = sorted(REGISTRY)


@lru_cache(maxsize=4)
def _synth(fault: str, t_s: float) -> dict[Group, GroupChunk]:
    return make_log(30.0, seed=5, drive=((4.0, 18.0),), fault=fault, fault_t_s=t_s)[0]


def _logs() -> list[dict[Group, GroupChunk]]:
    return [
        _synth("lift_front", 12.0),
        _synth("lift_back", 23.0),
        sim_log("fault_free_mixed", 40.0, 2)[0],
    ]


def _constant_log(driving: bool, seconds: float = 20.0) -> dict[Group, GroupChunk]:
    n = int(seconds * 180)
    t = np.arange(n, dtype=np.int64) * NS // 180
    ones, zeros = np.ones(n), np.zeros(n)
    imu = make_chunk(
        Group.IMU,
        t,
        {
            "accel_x_m_s2": zeros,
            "accel_y_m_s2": zeros,
            "accel_z_m_s2": ones * G_M_S2,
            "gyro_x_rad_s": zeros,
            "gyro_y_rad_s": zeros,
            "gyro_z_rad_s": zeros,
            "quat_w": ones,
            "quat_x": zeros,
            "quat_y": zeros,
            "quat_z": zeros,
        },
    )
    wt = t[::10]
    m = wt.shape[0]
    spd = np.full(m, 2.449 if driving else 0.0)
    cur = np.full(m, 0.2827 if driving else 0.0)
    wheels = make_chunk(
        Group.WHEELS,
        wt,
        {
            "speed_left_rad_s": spd,
            "speed_right_rad_s": spd,
            "current_left_a": cur,
            "current_right_a": cur,
        },
    )
    ct = t[::18]
    cmd = make_chunk(
        Group.CMD,
        ct,
        {
            "linear_m_s": np.full(ct.shape[0], 0.3 if driving else 0.0),
            "angular_rad_s": np.zeros(ct.shape[0]),
        },
    )
    return {Group.IMU: imu, Group.WHEELS: wheels, Group.CMD: cmd}


def _check_shape(out: DetectorOutput) -> None:
    n = len(out)
    assert out.t_ns.dtype == np.int64 and out.fault_code.dtype == np.int8
    assert np.all(np.diff(out.t_ns) > 0)
    assert set(out.statistics) == set(out.thresholds)
    for arrays in (out.residuals, out.statistics, out.thresholds):
        for v in arrays.values():
            assert v.shape == (n,) and v.dtype == np.float64
    assert np.all((out.fault_code >= 0) & (out.fault_code < len(FAULT_CODES)))


@pytest.mark.parametrize("name", NAMES)
def test_detector_declares_its_interface(name: str) -> None:
    cls = REGISTRY[name]
    assert cls.name == name and cls.title and cls.requires
    for group, fields in cls.requires.items():
        assert set(fields) <= set(GROUP_FIELDS[group])
    det = cls()
    assert all(isinstance(v, float | int | str | bool) for v in det.settings().values())
    assert det.alarm is False
    assert isinstance(cls.warmup_s, float) and 0.0 <= cls.warmup_s < 60.0
    assert cls.calibration_type.detector == name == cls.settings_type.detector
    assert det.residual_names and det.statistic_names
    assert set(det.setting_units()) <= set(cls.settings_type.names()) | set(det.settings())


@pytest.mark.parametrize("name", NAMES)
def test_reset_restores_the_start_state_and_runs_are_deterministic(name: str) -> None:
    for data in _logs():
        det = REGISTRY[name]()
        first = run(det, data)
        _check_shape(first)
        again = run(det, data)  # run() resets first
        assert_identical(first, again)
        assert_identical(first, run(REGISTRY[name](), data))


@pytest.mark.parametrize("name", NAMES)
@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cuts_s=st.lists(st.floats(0.0, 40.0, allow_nan=False), max_size=25), which=st.integers(0, 2))
def test_output_does_not_depend_on_how_the_log_is_cut(
    name: str, cuts_s: list[float], which: int
) -> None:
    data = _logs()[which]
    t0 = min(int(c.t_ns[0]) for c in data.values() if len(c))
    cuts = sorted({t0 + int(c * NS) for c in cuts_s})
    det = REGISTRY[name]()
    assert_identical(run(det, data), run(det, data, cuts))


@pytest.mark.parametrize("name", NAMES)
def test_output_is_the_same_when_fed_in_small_slices(name: str) -> None:
    data = _synth("lift_front", 12.0)
    cuts = list(range(0, 30 * NS, 37 * NS // 1000))  # every 37 ms, across every group
    det = REGISTRY[name]()
    assert_identical(run(det, data), run(det, data, cuts))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("driving", [False, True])
def test_constant_input_raises_nothing(name: str, driving: bool) -> None:
    det = REGISTRY[name]()
    out = run(det, _constant_log(driving))
    _check_shape(out)
    assert not out.alarm.any()


@pytest.mark.parametrize("name", NAMES)
def test_all_nan_inputs_give_nan_residuals_and_no_alarm(name: str) -> None:
    data = {
        g: GroupChunk(g, c.t_ns, np.full_like(c.values, np.nan))
        for g, c in _synth("lift_front", 12.0).items()
    }
    out = run(REGISTRY[name](), data)
    _check_shape(out)
    assert not out.alarm.any()
    for v in out.residuals.values():
        assert np.isnan(v).all()


@pytest.mark.parametrize("name", NAMES)
def test_an_empty_batch_gives_an_empty_output(name: str) -> None:
    det: Detector = REGISTRY[name]()
    out = det.update(Batch(0, 10, {g: GroupChunk.empty(g) for g in GROUP_FIELDS}))
    assert len(out) == 0
    _check_shape(out)


# --------------------------------------------------------------------------- settings, fit


def _other_value(det: Detector, key: str) -> object:
    """A valid value of setting ``key`` that differs from the default."""
    field = next(f for f in dataclasses.fields(det.config) if f.name == key)
    meta, default = field.metadata, field.default
    if meta["choices"]:
        return next(c for c in meta["choices"] if c != default)
    if meta["kind"] is bool:
        return not default
    if key == "windows_s":
        return "0.5,1.0"
    if key == "alpha":
        return 0.01
    if default is None:
        return 0.8  # mass_kg, inertia_kg, pitch_filter_s: any positive value is valid
    assert isinstance(default, float)
    return default * 1.5 if default else 0.25


def _available() -> dict[Group, tuple[str, ...]]:
    return {g: tuple(f) for g, f in GROUP_FIELDS.items()}


@pytest.mark.parametrize("name", NAMES)
def test_every_setting_round_trips_toml_detector_report_toml(name: str) -> None:
    cls = REGISTRY[name]
    plain = cls()
    table = {k: _other_value(plain, k) for k in cls.settings_type.names()}
    doc = tomllib.loads(dumps_toml({name: table}))
    (det,), _ = make_detectors(_available(), doc, [name])
    assert det.config.to_dict() == table  # every setting reached the detector
    report = json.loads(json.dumps(det.settings()))  # as report.json stores it
    units = det.setting_units()
    for key in table:
        assert key in report, f"{key} missing from the report"
    assert {k for k, u in units.items() if u} >= {
        k for k in table if not isinstance(table[k], bool) and k != "evaluation"
    }
    back = {k: v for k, v in report.items() if k in cls.settings_type.names()}
    doc2 = tomllib.loads(dumps_toml({name: back}))
    (det2,), _ = make_detectors(_available(), doc2, [name])
    assert det2.config == det.config
    assert det2.settings() == det.settings()


@pytest.mark.parametrize("name", NAMES)
def test_unknown_and_bad_settings_are_refused_naming_the_detector_and_the_key(
    name: str,
) -> None:
    with pytest.raises(ConfigError, match=rf"\[{name}\] unknown key no_such_key; known"):
        make_detectors(_available(), {name: {"no_such_key": 1.0}}, [name])
    with pytest.raises(SettingsError, match=rf"\[{name}\] unknown setting no_such_key; known"):
        REGISTRY[name](no_such_key=1.0)
    with pytest.raises(ConfigError, match=rf"\[{name}\] threshold_scale = -1.0 .*> 0"):
        make_detectors(_available(), {name: {"threshold_scale": -1.0}}, [name])
    with pytest.raises(ValueError, match=rf"\[{name}\] false_alarms_per_hour = nan"):
        REGISTRY[name](false_alarms_per_hour=float("nan"))


@pytest.mark.parametrize("name", NAMES)
def test_with_settings_is_a_validated_copy(name: str) -> None:
    det = REGISTRY[name]()
    other = det.with_settings(threshold_scale=2.0)
    assert type(other) is type(det) and other is not det
    assert other.config.threshold_scale == 2.0 and det.config.threshold_scale == 1.0
    assert other.config == dataclasses.replace(det.config, threshold_scale=2.0)
    with pytest.raises(ValueError):
        det.with_settings(threshold_scale=0.0)


@lru_cache(maxsize=1)
def _fault_free() -> CalibrationData:
    # a log with standing periods (9 and 18 s) and straight driving
    return CalibrationData(logs=[sim_log("fault_free_mixed", 120.0, 102)[0]], mass_kg=11.0)


@pytest.mark.parametrize("name", NAMES)
def test_fit_on_fault_free_data_gives_a_table_the_detector_reads(name: str) -> None:
    cls = REGISTRY[name]
    table = cls.fit(_fault_free())
    assert table["n_samples"] > 0
    doc = tomllib.loads(dumps_toml({name: table}))
    cal, settings = split_detector_table(doc[name], name)  # every key is known
    assert cal is not None
    typed = cls.calibration_type.from_table(cal)
    assert typed.to_table() == cal  # the dataclass round-trips the table
    assert typed.given or getattr(typed, "keyed", None)  # and read parameters from it
    det = cls(calibration=typed, **settings)
    assert det.calibrated and det.settings()["calibrated"] is True
    out = run(det, _synth("lift_front", 12.0))
    _check_shape(out)
    assert_identical(out, run(cls(calibration=cal, **settings), _synth("lift_front", 12.0)))


@pytest.mark.parametrize("name", NAMES)
def test_declared_names_are_the_output_names_and_reach_the_recording(name: str) -> None:
    from mowerwatch.engine.replay import replay
    from mowerwatch.sinks.memory import MemorySink
    from mowerwatch.sources.arrays import ArraySource

    det = REGISTRY[name]()
    out = run(det, _synth("lift_front", 12.0))
    assert tuple(out.residuals) == det.residual_names
    assert tuple(out.statistics) == det.statistic_names
    sink = MemorySink()
    replay(ArraySource(_synth("lift_front", 12.0)), [det], sink)
    (info,) = sink.detectors
    assert info.residuals == det.residual_names and info.statistics == det.statistic_names
    props = recording_properties(
        input_name="x.bag", sha256=None, profile="default", detectors=[det], skipped={}
    )
    for key, value in det.settings().items():
        assert props[f"detector.{name}.{key}"] == str(value)
    assert props[f"detector.{name}.units.threshold_scale"] == "1"
    assert props[f"detector.{name}.units.wheel_radius_m"] == "m"


def test_the_mower_table_reaches_every_detector_that_uses_the_geometry() -> None:
    config = {"mower": {"wheel_radius_m": 0.1, "track_width_m": 0.5}}
    dets, _ = make_detectors(_available(), config)
    assert {d.geometry for d in dets} == {MowerGeometry(wheel_radius_m=0.1, track_width_m=0.5)}
    kf = next(d for d in dets if d.name == "odometry_kf")
    assert kf.settings()["wheel_radius_m"] == 0.1
    with pytest.raises(ConfigError, match=r"\[mower\] unknown key radius; known: wheel_radius_m"):
        make_detectors(_available(), {"mower": {"radius": 0.1}})
    with pytest.raises(ConfigError, match=r"unknown table \[standstil\]"):
        make_detectors(_available(), {"standstil": {}})


def test_the_profile_geometry_reaches_the_detectors_unless_the_config_overrides_it() -> None:
    from mowerwatch.engine.setup import mower_geometry
    from mowerwatch.sources.profiles import default_profile

    profile = dataclasses.replace(default_profile(), wheel_radius_m=0.15, track_width_m=0.4)
    (det,), _ = make_detectors(_available(), None, ["odometry_kf"], profile=profile)
    assert (det.geometry.wheel_radius_m, det.geometry.track_width_m) == (0.15, 0.4)
    over = mower_geometry({"mower": {"track_width_m": 0.5}}, profile)
    assert (over.wheel_radius_m, over.track_width_m) == (0.15, 0.5)


def test_the_settings_reference_in_the_docs_is_the_one_the_code_declares() -> None:
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location(
        "settings_ref", root / "scripts/settings_reference.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = (root / "docs" / "detectors.md").read_text(encoding="utf-8")
    assert mod.reference() in doc, "run: python scripts/settings_reference.py --write"


def test_a_log_source_hands_its_profile_geometry_to_make_detectors() -> None:
    from pathlib import Path

    from mowerwatch.engine.setup import source_profile
    from mowerwatch.sources.rosbag_source import open_log

    sample = Path(__file__).resolve().parents[2] / "samples" / "collision_driving.bag"
    source = open_log(sample, None)
    try:
        profile = source_profile(source)
        assert profile is not None and profile.wheel_radius_m > 0
        dets, _ = make_detectors(source.available, None, profile=profile)
        assert all(d.geometry.wheel_radius_m == profile.wheel_radius_m for d in dets)
    finally:
        close = getattr(source, "close", None)
        if callable(close):
            close()


def test_the_imu_mount_table_is_not_taken_for_a_detector_table() -> None:
    from mowerwatch.config import IMU_MOUNT_TABLE
    from mowerwatch.sources.mounting import MOUNT_TABLE

    assert IMU_MOUNT_TABLE == MOUNT_TABLE
    dets, _ = make_detectors(_available(), {MOUNT_TABLE: {"apply": False}, "meta": {}})
    assert dets
