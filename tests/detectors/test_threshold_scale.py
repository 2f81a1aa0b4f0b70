"""threshold_scale: one documented factor on every threshold of every registered detector."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import mowerwatch.detectors  # noqa: F401  (registers every built-in detector)
from mowerwatch.detectors.base import REGISTRY
from mowerwatch.detectors.evaluation import Cusum, GaussianTest, make_evaluator
from mowerwatch.detectors.standstill import LEARN_GYRO_SIGMA
from tests.detectors.detkit import assert_identical, run, sim_log

NAMES = sorted(REGISTRY)
VARIANTS = {"default": {}, "thesis": {"evaluation": "gaussian", "alpha": 0.05}}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_threshold_scale_two_doubles_every_threshold_series(name: str, variant: str) -> None:
    cls: Any = REGISTRY[name]  # every registered detector takes threshold_scale
    seen_finite: set[str] = set()
    for scenario in ("lift_front_driving", "lift_whole_standing"):
        data = sim_log(scenario, 40.0, 3)[0]
        one = run(cls(**VARIANTS[variant]), data)
        two_det = cls(**VARIANTS[variant], threshold_scale=2.0)
        two = run(two_det, data)
        assert two_det.settings()["threshold_scale"] == 2.0
        assert one.thresholds.keys() == two.thresholds.keys() and one.thresholds
        np.testing.assert_array_equal(one.t_ns, two.t_ns)
        for key, thr in one.thresholds.items():
            # where both runs evaluate (standstill re-learns its reference after each alarm,
            # so fewer alarms at scale 2 move its learning windows, where thresholds are NaN)
            both = np.isfinite(thr) & np.isfinite(two.thresholds[key])
            if name == "standstill":
                # its gyros are also tested while the reference is learned (LEARN_GYRO_SIGMA,
                # scaled too): compare where both runs are learning, or both evaluating
                learning_one = thr == LEARN_GYRO_SIGMA
                learning_two = two.thresholds[key] == 2.0 * LEARN_GYRO_SIGMA
                both &= learning_one == learning_two
                assert not (two.thresholds[key] == LEARN_GYRO_SIGMA).any(), key
            if both.any():
                seen_finite.add(key)
            np.testing.assert_array_equal(two.thresholds[key][both], 2.0 * thr[both], key)
            if name != "standstill":
                np.testing.assert_array_equal(np.isfinite(two.thresholds[key]), np.isfinite(thr))
        if name != "standstill":  # the residuals do not depend on the threshold
            for key, res in one.residuals.items():
                np.testing.assert_array_equal(two.residuals[key], res, err_msg=key)
        assert two.alarm.sum() <= one.alarm.sum()
    assert seen_finite == set(one.thresholds)  # every series was exercised somewhere


@pytest.mark.parametrize("name", NAMES)
def test_threshold_scale_one_is_bit_identical_to_the_default(name: str) -> None:
    data = sim_log("lift_front_driving", 40.0, 3)[0]
    cls: Any = REGISTRY[name]  # every registered detector takes threshold_scale
    for kwargs in VARIANTS.values():
        assert_identical(run(cls(**kwargs), data), run(cls(**kwargs, threshold_scale=1.0), data))
    assert cls().settings()["threshold_scale"] == 1.0


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_a_threshold_scale_that_is_not_a_positive_number_is_refused(name: str, bad: float) -> None:
    with pytest.raises(ValueError, match="threshold_scale"):
        cls: Any = REGISTRY[name]
        cls(threshold_scale=bad)


def test_evaluators_multiply_their_threshold_and_report_the_scale() -> None:
    g = GaussianTest(sigma=1.0, alpha=0.05, threshold_scale=1.5)
    assert g.threshold == pytest.approx(1.5 * 1.959963984540054, rel=1e-15)
    assert g.settings()["threshold_scale"] == 1.5
    c = Cusum(threshold_sigma=4.0, threshold_scale=2.0)
    assert c.threshold == 8.0 and c.ceiling_sigma == 10.0  # ceiling keeps its margin of 2
    assert Cusum(threshold_sigma=4.0, ceiling_sigma=5.0, threshold_scale=2.0).ceiling_sigma == 9.0
    for kind in ("gaussian", "cusum"):
        base = make_evaluator(kind, sigma=1.0, sample_rate_hz=18.0)
        scaled = make_evaluator(kind, sigma=1.0, sample_rate_hz=18.0, threshold_scale=3.0)
        assert scaled.threshold == 3.0 * base.threshold
        with pytest.raises(ValueError, match="threshold_scale"):
            make_evaluator(kind, sigma=1.0, sample_rate_hz=18.0, threshold_scale=0.0)


def test_gaussian_threshold_stays_finite_for_a_tiny_alpha() -> None:
    # 1 - 1e-17 / 2 rounds to 1.0, where Phi^-1 is infinite; -Phi^-1(alpha / 2) is not
    assert GaussianTest(alpha=1e-17).threshold == pytest.approx(8.5739, abs=1e-4)
    assert GaussianTest(alpha=1e-12).threshold == pytest.approx(7.1305068, abs=1e-6)
