"""Exact threshold-scale search against the ratio-rescaling estimate (evaluation.tuning)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from mowerwatch.alarms import intervals_from_codes
from mowerwatch.detectors.base import CalibrationData, Detector, DetectorOutput, SettingValue
from mowerwatch.detectors.evaluation import Hold, check_threshold_scale
from mowerwatch.engine.batching import make_chunk
from mowerwatch.errors import CalibrationError
from mowerwatch.evaluation.matching import NS_PER_S, score_log
from mowerwatch.evaluation.ratios import RatioSeries
from mowerwatch.evaluation.tuning import (
    TuningError,
    config_with_scales,
    search_threshold_scales,
    tune_threshold_scale,
)
from mowerwatch.signals import Batch, Group, GroupChunk
from tests.detectors.detkit import run

RATE_HZ = 10.0
T0_NS = 1_700_000_000 * NS_PER_S
CLUSTER_PEAKS = (2.0, 3.0, 4.0, 5.0, 6.0)
"""Five noise clusters of three spikes 1 s apart; spike height in threshold units."""


class HeldSpike(Detector):
    """Alarm while ``|current_left_a| > threshold_scale`` (threshold 1 A), held for 1.5 s.

    The hold bridges the spikes of a cluster into one alarm; rescaling the recorded ratio
    cannot know that, since the held samples have statistic / threshold < 1.
    """

    name: ClassVar[str] = "held_spike"
    title: ClassVar[str] = "held spike (test)"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {Group.WHEELS: ("current_left_a",)}

    def __init__(self, threshold_scale: float = 1.0) -> None:
        self.threshold_scale = check_threshold_scale(threshold_scale)
        self._hold = Hold(round(1.5 * NS_PER_S))
        self._alarm = False

    def settings(self) -> dict[str, SettingValue]:
        return {"threshold_scale": self.threshold_scale}

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("current_a",)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("current",)

    @classmethod
    def fit(cls, data: CalibrationData) -> dict[str, Any]:
        raise CalibrationError(f"{cls.name} is a test double: nothing to fit")

    def reset(self) -> None:
        self._hold.reset()
        self._alarm = False

    def update(self, batch: Batch) -> DetectorOutput:
        w = batch[Group.WHEELS]
        stat = np.abs(w.col("current_left_a"))
        thr = np.full(stat.shape, self.threshold_scale)
        level = self._hold.update(w.t_ns, stat > thr)
        if level.shape[0]:
            self._alarm = bool(level[-1])
        return DetectorOutput(
            t_ns=w.t_ns,
            residuals={"current_a": stat},
            statistics={"current": stat},
            thresholds={"current": thr},
            fault_code=np.where(level, 1, 0).astype(np.int8),
        )

    @property
    def alarm(self) -> bool:
        return self._alarm


def _log(hours: float = 1.01) -> dict[Group, GroupChunk]:
    n = int(hours * 3600 * RATE_HZ)
    t = T0_NS + (np.arange(n) * (NS_PER_S / RATE_HZ)).astype(np.int64)
    x = np.zeros(n)
    for k, peak in enumerate(CLUSTER_PEAKS):
        start = int((k + 1) * 600 * RATE_HZ)
        x[start : start + 3 * int(RATE_HZ) : int(RATE_HZ)] = peak
    zeros = np.zeros(n)
    wheels = make_chunk(
        Group.WHEELS,
        t,
        {
            "speed_left_rad_s": zeros,
            "speed_right_rad_s": zeros,
            "current_left_a": x,
            "current_right_a": zeros,
        },
    )
    return {Group.WHEELS: wheels}


def _false_alarms(out: DetectorOutput, t_end_ns: int) -> tuple[int, float]:
    sc = score_log(intervals_from_codes(out.t_ns, out.fault_code, t_end_ns), [], T0_NS, t_end_ns)
    return len(sc.false_alarms), sc.fault_free_ns / (3600 * NS_PER_S)


def test_exact_search_finds_the_scale_of_a_holding_detector_where_the_ratio_method_is_wrong() -> (
    None
):
    data = _log()
    t_end = int(data[Group.WHEELS].t_ns[-1]) + 1
    target_per_h = 2.0  # two of the five clusters may alarm
    at_one = run(HeldSpike(), data)
    fa1, ff_h = _false_alarms(at_one, t_end)
    assert fa1 == 5  # the hold makes each cluster one alarm

    ratio = tune_threshold_scale(
        [
            RatioSeries(
                at_one.t_ns,
                at_one.statistics["current"] / at_one.thresholds["current"],
                at_one.fault_code,
                T0_NS,
                t_end,
            )
        ],
        target_per_h,
    )
    # rescaled, each spike is its own alarm (3 per cluster): all five clusters must go
    assert ratio.scale == pytest.approx(6.0, rel=1e-3)

    calls: list[Mapping[str, float]] = []

    def false_alarms_at(trial: Mapping[str, float]) -> dict[str, int]:
        calls.append(dict(trial))
        return {"held_spike": _false_alarms(run(HeldSpike(trial["held_spike"]), data), t_end)[0]}

    choice = search_threshold_scales(
        false_alarms_at,
        ["held_spike"],
        target_per_h,
        ff_h,
        at_one={"held_spike": fa1},
        start={"held_spike": ratio.scale},
    )["held_spike"]
    # re-run: a cluster alarms once while its peak exceeds the scale -> scale 4 keeps 2
    assert 4.0 <= choice.scale <= 4.0 * 1.03 and choice.lower < 4.0
    assert choice.false_alarms == 2 and choice.estimate == pytest.approx(6.0, rel=1e-3)
    assert choice.check_scale == pytest.approx(1.5 * choice.scale)
    assert choice.check_false_alarms == 0
    assert choice.runs == len(calls)
    assert _false_alarms(run(HeldSpike(choice.scale), data), t_end)[0] <= target_per_h * ff_h


def test_search_gives_up_with_a_clear_error_when_nothing_silences_a_detector() -> None:
    with pytest.raises(TuningError, match="stuck"):
        search_threshold_scales(lambda trial: {"stuck": 3}, ["stuck"], 0.1, 1.0, max_rounds=3)


def test_a_detector_quiet_at_scale_one_keeps_scale_one() -> None:
    choice = search_threshold_scales(
        lambda trial: {"quiet": 0}, ["quiet"], 0.1, 10.0, at_one={"quiet": 0}
    )["quiet"]
    assert choice.scale == 1.0 and choice.false_alarms == 0


def test_config_with_scales_sets_the_key_and_keeps_the_calibration() -> None:
    cfg: dict[str, dict[str, Any]] = {
        "meta": {"tool": "mowerwatch"},
        "pitch_current_static": {"a": 0.013, "f": 0.28},
    }
    out = config_with_scales(cfg, {"pitch_current_static": 1.5, "standstill": 2.0})
    assert out["pitch_current_static"] == {"a": 0.013, "f": 0.28, "threshold_scale": 1.5}
    assert out["standstill"] == {"threshold_scale": 2.0}
    assert "threshold_scale" not in cfg["pitch_current_static"]  # the input is not changed
    with pytest.raises(ValueError):
        config_with_scales(cfg, {"standstill": 0.0})


def test_threshold_scale_round_trips_through_mower_toml_into_the_detectors(
    tmp_path: Path,
) -> None:
    from mowerwatch.config import load_config, split_detector_table, write_config
    from mowerwatch.engine.setup import make_detectors
    from mowerwatch.signals import GROUP_FIELDS

    cfg = {"meta": {"tool": "mowerwatch"}, "standstill": {"gyro_x_sigma": 0.004}}
    path = tmp_path / "mower.toml"
    write_config(path, config_with_scales(cfg, {"standstill": 1.75, "pitch_current_static": 3}))
    back = load_config(path)
    assert back["standstill"] == {"gyro_x_sigma": 0.004, "threshold_scale": 1.75}
    assert split_detector_table(back["pitch_current_static"], "pitch_current_static") == (
        None,
        {"threshold_scale": 3.0},
    )
    available = {g: tuple(f) for g, f in GROUP_FIELDS.items()}
    dets = {d.name: d for d in make_detectors(available, back)[0]}
    assert dets["standstill"].settings()["threshold_scale"] == 1.75
    assert dets["standstill"].settings()["gyro_x_sigma"] == 0.004  # calibration still read
    # a table holding only the setting leaves the detector uncalibrated, not broken
    assert dets["pitch_current_static"].settings()["threshold_scale"] == 3.0
    assert dets["pitch_current_static"].settings()["calibrated"] is False
    assert dets["odometry"].settings()["threshold_scale"] == 1.0


@pytest.mark.parametrize("bad", [0, -2.0, "2", True, float("nan")])
def test_a_bad_threshold_scale_in_mower_toml_is_a_config_error(bad: object) -> None:
    from mowerwatch.config import split_detector_table
    from mowerwatch.errors import ConfigError

    with pytest.raises(ConfigError, match=r"\[standstill\] threshold_scale"):
        split_detector_table({"threshold_scale": bad}, "standstill")
