"""Evaluation through the replay engine, with a local stand-in detector (not registered)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData, Detector, DetectorOutput, SettingValue
from mowerwatch.errors import CalibrationError
from mowerwatch.evaluation.ratios import scaled_alarms
from mowerwatch.evaluation.runs import NoTruthError, run_source, score_runs
from mowerwatch.evaluation.tuning import tune_scales
from mowerwatch.signals import (
    G_M_S2,
    GROUP_FIELDS,
    Batch,
    F64Array,
    Group,
    GroupChunk,
    fault_code,
)
from mowerwatch.sources.arrays import ArraySource
from mowerwatch.truth import TruthEvent, save_truth

S = 1_000_000_000
IMU_HZ = 180.0
NOISE_SIGMA_M_S2 = 0.1


class StepDetector(Detector):
    """Stand-in: alarms ``lift_whole`` where |accel_z - g| / sigma exceeds 3."""

    name: ClassVar[str] = "step_stand_in"
    title: ClassVar[str] = "test stand-in"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {Group.IMU: ("accel_z_m_s2",)}

    def __init__(self) -> None:
        self._alarm = False

    def settings(self) -> dict[str, SettingValue]:
        return {"threshold_sigma": 3.0}

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ()

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("z",)

    @classmethod
    def fit(cls, data: CalibrationData) -> dict[str, Any]:
        raise CalibrationError(f"{cls.name} is a test double: nothing to fit")

    def reset(self) -> None:
        self._alarm = False

    def update(self, batch: Batch) -> DetectorOutput:
        imu = batch[Group.IMU]
        z = np.abs(imu.col("accel_z_m_s2") - G_M_S2) / NOISE_SIGMA_M_S2
        thr = np.full(z.shape, 3.0)
        codes = np.where(z > thr, fault_code("lift_whole"), 0).astype(np.int8)
        if len(codes):
            self._alarm = bool(codes[-1])
        return DetectorOutput(
            t_ns=imu.t_ns, statistics={"z": z}, thresholds={"z": thr}, fault_code=codes
        )

    @property
    def alarm(self) -> bool:
        return self._alarm


def make_source(seed: int, events: list[TruthEvent], duration_s: float = 600.0) -> ArraySource:
    rng = np.random.default_rng(seed)
    t = (np.arange(int(duration_s * IMU_HZ)) * (S / IMU_HZ)).astype(np.int64) + 5 * S
    imu = np.full((t.shape[0], len(GROUP_FIELDS[Group.IMU])), np.nan)
    az: F64Array = np.asarray(G_M_S2 + NOISE_SIGMA_M_S2 * rng.standard_normal(t.shape[0]))
    for e in events:
        az[(t >= e.start_ns) & (t < e.end_ns)] += 1.0
    imu[:, GROUP_FIELDS[Group.IMU].index("accel_z_m_s2")] = az
    t_cmd = t[::10]
    cmd = np.zeros((t_cmd.shape[0], 2))
    cmd[:, 0] = np.where(t_cmd < 305 * S, 0.3, 0.0)  # drives the first 300 s, then stands
    return ArraySource(
        {Group.IMU: GroupChunk(Group.IMU, t, imu), Group.CMD: GroupChunk(Group.CMD, t_cmd, cmd)},
        name=f"seed{seed}",
        truth=events,
    )


EVENTS = [
    TruthEvent("lift_whole", "driving", 100 * S, 101 * S, size=0.05, size_unit="m"),
    TruthEvent("lift_whole", "standing", 400 * S, 401 * S, size=0.05, size_unit="m"),
]


def test_run_scores_events_and_counts_noise_alarms_by_mode() -> None:
    run = run_source(make_source(1, EVENTS), [StepDetector()])
    assert run.driving is not None
    assert run.driving[0][0] == 5 * S and abs(run.driving[0][1] - 305 * S) < S // 10
    ev = score_runs([run])
    summary = ev.detectors["step_stand_in"]
    for case in ("lift_whole/driving", "lift_whole/standing"):
        cs = summary.cases[case]
        assert cs.detected == 1 and cs.label_correct == 1
        assert 0 <= cs.delays_ns[0] < S // 50  # first sample of the step
    # 3-sigma at 180 Hz: ~0.27 % of samples cross, so hundreds of false alarm episodes
    assert summary.all.false_alarms > 100
    d = summary.cases["lift_whole/driving"]
    s = summary.cases["lift_whole/standing"]
    assert d.false_alarms + s.false_alarms == summary.all.false_alarms
    assert d.fault_free_ns + s.fault_free_ns == summary.all.fault_free_ns
    assert "combined" in ev.detectors


def test_scale_tuned_on_fault_free_run_silences_noise_and_keeps_the_steps() -> None:
    quiet = run_source(make_source(2, []), [StepDetector()], keep_series=True)
    faulty = run_source(make_source(3, EVENTS), [StepDetector()], keep_series=True)
    choice = tune_scales([quiet], target_per_h=0.1)["step_stand_in"]
    assert choice.false_alarms == 0
    assert 1.2 < choice.scale < 2.0  # max |z| of ~108k normal samples is ~4.5 sigma
    ev = score_runs([faulty], scales={"step_stand_in": choice.scale})
    cs = ev.detectors["step_stand_in"].all
    assert cs.detected == 2
    assert cs.false_alarms <= 2
    base = score_runs([faulty]).detectors["step_stand_in"].all
    assert base.false_alarms > 50 * max(cs.false_alarms, 1)


def test_log_without_truth_names_the_file(tmp_path: Path) -> None:
    source = make_source(4, [], duration_s=5.0)
    log = tmp_path / "field.bag"
    with pytest.raises(NoTruthError, match=r"field\.bag has no ground truth"):
        run_source(source, [StepDetector()], truth_path=log)


def test_sidecar_with_no_events_marks_a_fault_free_log(tmp_path: Path) -> None:
    log = tmp_path / "quiet.bag"
    save_truth(tmp_path / "quiet.bag.truth.json", [])
    run = run_source(make_source(5, [], duration_s=5.0), [StepDetector()], truth_path=log)
    assert run.truth == [] and run.log == "quiet.bag"


def test_kept_series_reproduce_the_engine_alarms_at_scale_one() -> None:
    run = run_source(make_source(6, EVENTS, duration_s=120.0), [StepDetector()], keep_series=True)
    series = run.series["step_stand_in"]
    assert series.t_ns.shape[0] < 0.05 * 120 * IMU_HZ  # only alarm runs are kept
    assert scaled_alarms(series, 1.0) == run.detector_alarms["step_stand_in"]


def test_run_settings_fill_every_detector_table_but_the_file_wins() -> None:
    from mowerwatch.detectors import REGISTRY
    from mowerwatch.evaluation.runs import RunSpec, build_detectors, config_with_settings
    from mowerwatch.signals import GROUP_FIELDS

    config = {"meta": {"tool": "mowerwatch"}, "standstill": {"alpha": 0.01, "gyro_x_sigma": 0.004}}
    filled = config_with_settings(config, {"evaluation": "gaussian", "alpha": 0.05})
    assert filled["standstill"] == {"alpha": 0.01, "gyro_x_sigma": 0.004, "evaluation": "gaussian"}
    assert all(
        filled[n] == {"evaluation": "gaussian", "alpha": 0.05}
        for n in REGISTRY
        if n != "standstill"
    )
    assert filled["meta"] == {"tool": "mowerwatch"} and "evaluation" not in config["standstill"]
    available = {g: tuple(f) for g, f in GROUP_FIELDS.items()}
    spec = RunSpec(config=config, settings={"evaluation": "gaussian", "alpha": 0.05})
    dets = {d.name: d.settings() for d in build_detectors(available, spec)[0]}
    assert dets.keys() == set(REGISTRY)
    assert dets["standstill"]["alpha"] == 0.01 and dets["standstill"]["gyro_x_sigma"] == 0.004
    assert all(s["evaluation"] == "gaussian" for s in dets.values())
    assert all(s["alpha"] == 0.05 for n, s in dets.items() if n != "standstill")
