"""Window helpers of mowerwatch.detectors.running, against brute force."""

from __future__ import annotations

import numpy as np

from mowerwatch.detectors.running import WindowRange


def test_window_range_is_the_brute_force_range_over_the_time_window() -> None:
    rng = np.random.default_rng(7)
    t_ns = np.cumsum(rng.integers(10, 90, size=400)) * 1_000_000
    v = np.cumsum(rng.standard_normal(400))
    window_ns = 500_000_000
    w = WindowRange()
    got = [w.push(int(t), float(x), window_ns) for t, x in zip(t_ns, v, strict=True)]
    want = [
        float(
            v[(t_ns > t - window_ns) & (t_ns <= t)].max()
            - v[(t_ns > t - window_ns) & (t_ns <= t)].min()
        )
        for t in t_ns
    ]
    assert np.allclose(got, want, rtol=0.0, atol=0.0)
    w.reset()
    assert w.push(0, 3.0, window_ns) == 0.0
