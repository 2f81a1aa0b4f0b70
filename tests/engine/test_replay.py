"""The replay engine: order checks, merge, batching independence, combined decision."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mowerwatch.detectors.base import CalibrationData, Detector, DetectorOutput, SettingValue
from mowerwatch.engine.batching import make_chunk
from mowerwatch.engine.replay import replay
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import Batch, Fault, Group, GroupChunk, fault_code
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.arrays import ArraySource
from mowerwatch.sources.base import RawChunk

T0 = 1_700_000_000_000_000_000
IMU_DT = 5_555_556
WHEEL_DT = 55_555_556


class SpikeDetector(Detector):
    """Test detector: alarms while |accel_z - g| > 1 m/s², and keeps a running sum (state)."""

    name = "spike"
    title = "test spike"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {Group.IMU: ("accel_z_m_s2",)}

    def __init__(self, label: Fault = Fault.LIFT_WHOLE) -> None:
        self.label = label
        self.reset()

    def settings(self) -> dict[str, SettingValue]:
        return {"label": self.label.value}

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("accel_z_m_s2",)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("abs", "sum")

    @classmethod
    def fit(cls, data: CalibrationData) -> dict[str, Any]:
        raise CalibrationError(f"{cls.name} is a test double: nothing to fit")

    def reset(self) -> None:
        self._sum = 0.0
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def update(self, batch: Batch) -> DetectorOutput:
        imu = batch[Group.IMU]
        r = imu.col("accel_z_m_s2") - 9.82
        # cumsum over [carried sum, r...] repeats the same additions whatever the cut
        running = np.cumsum(np.concatenate([[self._sum], r]))[1:]
        if len(imu):
            self._sum = float(running[-1])
        code = np.where(np.abs(r) > 1.0, fault_code(self.label), 0).astype(np.int8)
        if len(code):
            self._alarm = bool(code[-1])
        return DetectorOutput(
            t_ns=imu.t_ns,
            residuals={"accel_z_m_s2": r},
            statistics={"abs": np.abs(r), "sum": running},
            thresholds={"abs": np.ones_like(r), "sum": np.full_like(r, np.inf)},
            fault_code=code,
        )


def imu_chunk(n: int, spikes: tuple[int, ...] = (), t0: int = T0) -> GroupChunk:
    t = t0 + np.arange(n, dtype=np.int64) * IMU_DT
    z = np.full(n, 9.82) + np.sin(np.arange(n)) * 0.01
    for s in spikes:
        z[s : s + 20] += 3.0
    return make_chunk(Group.IMU, t, {"accel_z_m_s2": z})


def wheel_chunk(n: int, t0: int = T0) -> GroupChunk:
    t = t0 + np.arange(n, dtype=np.int64) * WHEEL_DT
    return make_chunk(Group.WHEELS, t, {"speed_left_rad_s": np.ones(n)})


def test_replay_logs_every_accepted_row_and_alarm_intervals() -> None:
    data = {Group.IMU: imu_chunk(2000, spikes=(500, 1500)), Group.WHEELS: wheel_chunk(200)}
    src = ArraySource(data)
    sink = MemorySink()
    res = replay(src, [SpikeDetector()], sink)
    assert sink.rows(Group.IMU) == 2000 and sink.rows(Group.WHEELS) == 200
    assert res.streams[Group.IMU].accepted == 2000
    al = res.detector_alarms["spike"]
    assert [(a.start_ns, a.end_ns, a.fault) for a in al] == [
        (T0 + 500 * IMU_DT, T0 + 520 * IMU_DT, "lift_whole"),
        (T0 + 1500 * IMU_DT, T0 + 1520 * IMU_DT, "lift_whole"),
    ]
    assert [(a.start_ns, a.end_ns) for a in res.alarms] == [(a.start_ns, a.end_ns) for a in al]
    assert sink.closed


def test_replay_rejects_duplicates_and_out_of_order_rows_and_counts_gaps() -> None:
    c = imu_chunk(400)
    t = c.t_ns.copy()
    t[100] = t[99]  # duplicate
    t[200] = t[150]  # out of order
    t[300:] += 2_000_000_000  # a 2 s gap
    src = ArraySource({Group.IMU: GroupChunk(Group.IMU, t, c.values)})
    sink = MemorySink()
    res = replay(src, [], sink)
    counts = res.streams[Group.IMU]
    assert counts.received == 400
    assert counts.rejected == {"duplicate": 1, "out_of_order": 1}
    assert counts.accepted == 398 == sink.rows(Group.IMU)
    assert counts.gaps == 1 and counts.largest_gap_s == pytest.approx(2.0056, abs=1e-3)
    kinds = sorted(i.kind for i in sink.issues)
    assert kinds == ["duplicate", "gap", "out_of_order"]


def test_replay_rejects_rows_that_arrive_after_their_time_was_released() -> None:
    imu = imu_chunk(2000)
    late_wheels = wheel_chunk(5, t0=T0)  # served after 10 s of IMU: more than max_lag behind
    src = ArraySource({Group.IMU: imu}, chunk_rows=100)
    chunks = list(src.chunks())
    late = RawChunk(Group.WHEELS, late_wheels.t_ns, late_wheels.t_ns, late_wheels.values)

    class Feed(ArraySource):
        def chunks(self) -> Iterator[RawChunk]:
            yield from chunks
            yield late

    res = replay(Feed({Group.IMU: imu}), [], MemorySink(), batch_ns=10**9)
    assert res.streams[Group.WHEELS].rejected == {"late": 5}


def test_combined_decision_prefers_a_specific_label_over_external_force() -> None:
    src = ArraySource({Group.IMU: imu_chunk(1000, spikes=(300,))})
    a = SpikeDetector(Fault.EXTERNAL_FORCE)
    b = SpikeDetector(Fault.COLLISION)
    b.name = "spike2"  # type: ignore[misc]
    res = replay(src, [a, b], MemorySink())
    assert [x.fault for x in res.alarms] == ["collision"]


@settings(max_examples=15, deadline=None)
@given(
    batch_s=st.floats(min_value=0.01, max_value=30.0),
    chunk_rows=st.integers(min_value=1, max_value=3000),
)
def test_replay_output_does_not_depend_on_batch_or_chunk_size(
    batch_s: float, chunk_rows: int
) -> None:
    data = {Group.IMU: imu_chunk(3000, spikes=(700, 2100)), Group.WHEELS: wheel_chunk(300)}
    ref_sink = MemorySink()
    ref = replay(ArraySource(data), [SpikeDetector()], ref_sink, batch_ns=10**12)
    sink = MemorySink()
    res = replay(
        ArraySource(data, chunk_rows=chunk_rows),
        [SpikeDetector()],
        sink,
        batch_ns=int(batch_s * 1e9),
        batch_rows=10**9,
    )
    a, b = ref_sink.output("spike"), sink.output("spike")
    assert np.array_equal(a.t_ns, b.t_ns)
    assert np.array_equal(a.statistics["sum"], b.statistics["sum"])
    assert np.array_equal(a.fault_code, b.fault_code)
    assert res.alarms == ref.alarms


def test_a_detector_kept_for_comparison_does_not_raise_the_combined_alarm() -> None:
    class ComparisonOnly(SpikeDetector):
        name = "comparison_only"
        in_combined = False

    src = ArraySource({Group.IMU: imu_chunk(1000, spikes=(300,))})
    res = replay(src, [ComparisonOnly()], MemorySink())
    assert len(res.detector_alarms["comparison_only"]) == 1
    assert res.alarms == []


class WindowDetector(SpikeDetector):
    """Test detector: alarms with a fixed label for IMU samples with t in [on_ns, off_ns)."""

    def __init__(self, name: str, label: Fault, on_ns: int, off_ns: int) -> None:
        super().__init__(label)
        self.name = name  # type: ignore[misc]
        self.on_ns, self.off_ns = on_ns, off_ns

    def update(self, batch: Batch) -> DetectorOutput:
        t = batch[Group.IMU].t_ns
        on = (t >= self.on_ns) & (t < self.off_ns)
        return DetectorOutput(
            t_ns=t, fault_code=np.where(on, fault_code(self.label), 0).astype(np.int8)
        )


def _t(k: int) -> int:
    """Time of IMU sample k, ns."""
    return T0 + k * IMU_DT


def test_combined_label_follows_one_lead_detector_until_it_clears() -> None:
    src = ArraySource({Group.IMU: imu_chunk(1000)})
    t = _t
    side = WindowDetector("side", Fault.LIFT_SIDE, t(300), t(320))
    hit = WindowDetector("hit", Fault.COLLISION, t(310), t(340))
    back = WindowDetector("back", Fault.LIFT_BACK, t(330), t(335))  # later: no takeover
    vague = WindowDetector("vague", Fault.EXTERNAL_FORCE, t(500), t(520))
    late = WindowDetector("late", Fault.LIFT_WHOLE, t(510), t(530))
    res = replay(src, [side, hit, back, vague, late], MemorySink())
    assert [(a.start_ns, a.end_ns, a.fault) for a in res.alarms] == [
        (t(300), t(320), "lift_side"),  # side leads (first in priority) ...
        (t(320), t(340), "collision"),  # ... then hit, which still alarms, takes over
        (t(500), t(510), "external_force"),
        (t(510), t(530), "lift_whole"),  # a specific label replaces external_force
    ]


def test_replay_rejects_physically_impossible_samples_as_out_of_range() -> None:
    c = imu_chunk(400)
    v = c.values.copy()
    v[100, 0] = 1e30  # accel x: beyond 16 g
    v[200, 4] = np.inf  # gyro y
    v[300, 0] = -200.0  # -20 g
    src = ArraySource({Group.IMU: GroupChunk(Group.IMU, c.t_ns, v)})
    sink = MemorySink()
    res = replay(src, [], sink)
    counts = res.streams[Group.IMU]
    assert counts.rejected == {"out_of_range": 3}
    assert counts.accepted == 397 == sink.rows(Group.IMU)
    assert [i.kind for i in sink.issues] == ["out_of_range"]


def test_stream_counts_do_not_depend_on_how_rows_arrive_in_chunks() -> None:
    rng = np.random.default_rng(4)
    t = T0 + np.cumsum(rng.integers(4_000_000, 7_000_000, 400)).astype(np.int64)
    data = {Group.IMU: make_chunk(Group.IMU, t, {"accel_z_m_s2": np.ones(400)})}
    whole = replay(ArraySource(data), [])
    for rows in (1, 3, 31):  # a live source hands over a few rows at a time
        cut = replay(ArraySource(data, chunk_rows=rows), [])
        assert cut.streams[Group.IMU].to_dict() == whole.streams[Group.IMU].to_dict()
