"""Blind time of real detectors on a simulated mowing log with known straight/turn shares, and
the smoke suite's confusion matrix and size bins against its per-event records."""

from __future__ import annotations

import json
from typing import Any

import pytest

from mowerwatch.calibration import calibrate_logs
from mowerwatch.engine.replay import collect
from mowerwatch.evaluation.aggregate import COMBINED
from mowerwatch.evaluation.runs import RunSpec, build_detectors, run_source, score_runs
from mowerwatch.sim.source import SimSource

DURATION_S = 90.0


@pytest.fixture(scope="module")
def config() -> dict[str, Any]:
    log = collect(SimSource("fault_free_mowing", 60.0, 100, terrain="gentle"))
    return calibrate_logs([log], names=["cal"], strict=False)


def _straight_share(src: SimSource) -> float:
    """Share of the plan commanded to drive straight (forward speed, no turn)."""
    segs = src.plan.cmd
    total = 0.0
    for seg, nxt in zip(segs, [*segs[1:], None], strict=True):
        end = DURATION_S if nxt is None else min(nxt.t0_s, DURATION_S)
        if seg.linear_m_s != 0.0 and seg.angular_rad_s == 0.0:
            total += max(0.0, end - seg.t0_s)
    return total / DURATION_S


def test_pitch_current_is_blind_outside_straight_driving_odometry_never(
    config: dict[str, Any],
) -> None:
    src = SimSource("fault_free_mowing", DURATION_S, 7, terrain="gentle")
    straight = _straight_share(src)
    assert 0.2 < straight < 0.9  # the log has both straight legs and turns/pauses
    names = ("pitch_current_static", "odometry")
    # pitch-current put back into the combined decision (out by default), odometry left out
    pcs = {**config.get("pitch_current_static", {}), "in_combined": True}
    spec = RunSpec(config={**config, "pitch_current_static": pcs}, names=names)
    detectors, skipped = build_detectors(src.available, spec)
    assert not skipped
    run = run_source(src, detectors, skipped=skipped, require_truth=False)
    ev = score_runs([run])
    pitch = ev.detectors["pitch_current_static"].blind_fraction()
    odo = ev.detectors["odometry"].blind_fraction()
    assert pitch is not None and odo is not None
    # pitch-current decides only on straight legs (after each leg's settling), so it is blind
    # at least where the mower is not driving straight, and not everywhere
    assert 1.0 - straight - 0.02 <= pitch < 0.95
    assert odo < 0.01  # decides at every IMU sample from the first
    # combined (pitch-current its only member): blind where pitch-current is
    assert ev.detectors[COMBINED].blind_fraction() == pytest.approx(pitch)
    js = ev.to_dict()["detectors"]["pitch_current_static"]
    assert set(js["blind_fraction"]) == {"all", "driving", "standing"}
    assert js["blind_fraction"]["standing"] > 0.99


def test_smoke_suite_confusion_matrix_agrees_with_the_events(
    config: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> None:
    from mowerwatch.evaluation.breakdown import MISSED
    from mowerwatch.evaluation.runs import run_logs
    from mowerwatch.sim.suites import write_suite

    out = tmp_path_factory.mktemp("smoke")
    doc = json.loads(write_suite("smoke", out).read_text())
    paths = [out / e["path"] for e in doc["logs"]]
    ev = score_runs(run_logs(paths, RunSpec(config=config)))
    events = ev.to_dict()["events"]
    for name, s in ev.detectors.items():
        mine = [e for e in events if e["detector"] == name]
        expected: dict[str, dict[str, int]] = {}
        for e in mine:
            row = expected.setdefault(e["case"].split("/")[0], {})
            label = e["alarm_fault"] or MISSED
            row[label] = row.get(label, 0) + 1
        assert s.confusion == {k: dict(sorted(v.items())) for k, v in sorted(expected.items())}
        diagonal = sum(row.get(kind, 0) for kind, row in s.confusion.items())
        assert s.all.first_label_correct == diagonal
        assert sum(r.n_events for r in s.by_size) == s.all.n_events == 12
        assert sum(r.detected for r in s.by_size) == s.all.detected
        blind = s.blind_fraction()
        assert blind is not None and 0.0 <= blind <= 1.0
