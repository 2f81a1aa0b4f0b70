"""The restart after a data gap (:mod:`mowerwatch.engine.step`): a wheel or IMU hole longer
than the restart gap resets exactly the detectors that read the group, each then gives what a
fresh detector started there gives, and the restart is in the events, the warnings and the
report; short holes and a silent command topic restart nothing; the output does not depend on
the batch size."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.engine.step import RESTART_GAP_S
from mowerwatch.results import ReplayResult
from mowerwatch.signals import Group
from mowerwatch.sim.holes import HoledSource
from mowerwatch.sim.source import SimSource
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sinks.report import build_report

DURATION_S = 40.0


def _source(groups: tuple[Group, ...], holes: list[tuple[float, float]]) -> HoledSource:
    sim = SimSource("fault_free_mowing", DURATION_S, 3, terrain="rough")
    return HoledSource(sim, groups, holes)


def _run(src: HoledSource, **kwargs: object) -> tuple[ReplayResult, MemorySink, list[str]]:
    sink = MemorySink()
    detectors, skipped = make_detectors(src.available, None)
    result = replay(src, detectors, sink, skipped=skipped, **kwargs)  # type: ignore[arg-type]
    return result, sink, [d.name for d in detectors if Group.IMU in d.requires]


@pytest.fixture(scope="module")
def imu_hole() -> tuple[ReplayResult, MemorySink, list[str], HoledSource]:
    src = _source((Group.IMU,), [(20.0, 21.0)])
    result, sink, imu_readers = _run(src)
    return result, sink, imu_readers, src


def test_an_imu_hole_restarts_the_detectors_that_read_the_imu_and_only_them(
    imu_hole: tuple[ReplayResult, MemorySink, list[str], HoledSource],
) -> None:
    result, sink, imu_readers, src = imu_hole
    assert src.dropped[Group.IMU] > 170  # 1 s at 180 Hz
    assert imu_readers and len(imu_readers) < len(result.detectors)  # some read no IMU
    assert sorted(r.detector for r in result.restarts) == sorted(imu_readers)
    t_imu = np.concatenate([c.t_ns for c in sink.inputs[Group.IMU]])
    (after_gap,) = np.flatnonzero(np.diff(t_imu) > RESTART_GAP_S * 1e9) + 1
    first_after = int(t_imu[after_gap])
    for r in result.restarts:
        assert r.group is Group.IMU
        assert r.t_ns == first_after
        assert r.gap_s == pytest.approx(1.0, abs=0.02)
    restarted = [(t, level) for t, text, level in sink.events if " restarted: " in text]
    assert restarted == [(first_after, "WARN")] * len(imu_readers)
    (line,) = [w for w in result.warnings if w.startswith("imu: ")]
    assert line.startswith("imu: 1 gap(s) longer than 0.35 s (largest 1.01 s) restarted impact")
    report = build_report(result, input_path=None, sha256=None)
    for name, entry in report["detectors"].items():
        expected = 1 if name in imu_readers else 0
        assert len(entry["restarts"]) == expected, name
        if expected:
            assert entry["restarts"][0]["group"] == "imu"
            assert entry["restarts"][0]["t_ns"] == first_after


def _after(out: DetectorOutput, t_ns: int) -> DetectorOutput:
    keep = out.t_ns >= t_ns
    return DetectorOutput(
        t_ns=out.t_ns[keep],
        residuals={k: v[keep] for k, v in out.residuals.items()},
        statistics={k: v[keep] for k, v in out.statistics.items()},
        thresholds={k: v[keep] for k, v in out.thresholds.items()},
        fault_code=out.fault_code[keep],
    )


def test_after_a_restart_each_detector_gives_what_a_fresh_one_gives_from_there(
    imu_hole: tuple[ReplayResult, MemorySink, list[str], HoledSource],
) -> None:
    result, sink, imu_readers, _ = imu_hole
    t_r = result.restarts[0].t_ns
    first_chunk = next(iter(_source((), []).chunks()))  # the holes count from its first row
    start_s = (t_r - int(first_chunk.log_ns[0]) - 1) * 1e-9
    _, fresh, _ = _run(_source(tuple(Group), [(-1.0, start_s)]))  # all from the restart on
    for name in imu_readers:
        mine, theirs = _after(sink.output(name), t_r), fresh.output(name)
        assert len(mine) > 0, name
        np.testing.assert_array_equal(mine.t_ns, theirs.t_ns, err_msg=name)
        np.testing.assert_array_equal(mine.fault_code, theirs.fault_code, err_msg=name)
        for key in mine.statistics:
            np.testing.assert_allclose(
                mine.statistics[key], theirs.statistics[key], rtol=1e-9, err_msg=f"{name} {key}"
            )


def test_short_holes_a_silent_command_topic_and_no_restart_gap_restart_nothing() -> None:
    short = RESTART_GAP_S * 0.6
    result, _, _ = _run(_source((Group.IMU, Group.WHEELS), [(10.0, 10.0 + short)]))
    assert result.streams[Group.IMU].gaps >= 1  # counted as a gap, not restarted
    assert result.restarts == []
    result, _, _ = _run(_source((Group.CMD,), [(10.0, 14.0)]))
    assert result.restarts == []
    result, _, _ = _run(_source((Group.IMU,), [(20.0, 21.0)]), restart_gap_ns=None)
    assert result.restarts == [] and not [w for w in result.warnings if w.startswith("imu: ")]


def test_restarts_and_outputs_do_not_depend_on_the_batch_size(tmp_path: Path) -> None:
    holes = [(8.0, 8.6), (20.0, 21.0), (30.0, 30.4)]
    groups = (Group.IMU, Group.WHEELS)
    big, big_sink, _ = _run(_source(groups, holes))
    small, small_sink, _ = _run(_source(groups, holes), batch_ns=370_000_000, batch_rows=97)
    assert big.restarts == small.restarts and len(big.restarts) > 0
    assert {r.group for r in big.restarts} == {Group.IMU, Group.WHEELS}
    assert [(a.start_ns, a.end_ns, a.fault) for a in big.alarms] == [
        (a.start_ns, a.end_ns, a.fault) for a in small.alarms
    ]
    for name in big.detectors:
        a, b = big_sink.output(name), small_sink.output(name)
        np.testing.assert_array_equal(a.t_ns, b.t_ns, err_msg=name)
        np.testing.assert_array_equal(a.fault_code, b.fault_code, err_msg=name)
