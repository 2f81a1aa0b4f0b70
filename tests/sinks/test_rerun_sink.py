"""RerunSink: what goes into the .rrd, read back with Rerun's own reader."""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.batching import make_chunk
from mowerwatch.errors import MowerwatchError
from mowerwatch.signals import (
    CMD_FIELDS,
    IMU_FIELDS,
    WHEEL_FIELDS,
    Group,
    GroupChunk,
    fault_code,
)
from mowerwatch.sinks.base import DetectorInfo, StreamIssues
from mowerwatch.sinks.rerun_sink import (
    ALARMS_PATH,
    EVENTS_PATH,
    TIMELINE,
    TRUTH_LOG_PATH,
    TRUTH_PATH,
    RerunSink,
    alarm_path,
    build_blueprint,
    issues_path,
    residual_path,
    save_blueprint,
    statistic_path,
    threshold_path,
    truth_transitions,
)
from mowerwatch.truth import TruthEvent
from tests import rrdutil

T0_NS = 1_700_000_000_123_456_789
"""An epoch-ns start with nanosecond digits, to prove times survive exactly."""

IMU_DT_NS = 5_555_556
WHEEL_DT_NS = 55_555_556
CMD_DT_NS = 100_000_000

STANDSTILL = DetectorInfo(
    name="standstill",
    title="Standstill",
    residuals=("accel_dev_m_s2", "speed_dev_rad_s"),
    statistics=("glr",),
)
PITCH = DetectorInfo(
    name="pitch_current_static",
    title="Static pitch-current residual",
    residuals=("current_a",),
    statistics=("abs_z",),
)
ALL_GROUPS: dict[Group, tuple[str, ...]] = {
    Group.IMU: IMU_FIELDS,
    Group.WHEELS: WHEEL_FIELDS,
    Group.CMD: CMD_FIELDS,
}
PROPS = {
    "tool.version": "0.1.0",
    "input.file": "field_run.bag",
    "input.sha256": "9f" * 32,
    "profile": "default",
    "config": "",
    "detector.standstill.k_sigma": "4.0",
    "detector.pitch_current_static.p_false_alarm": "1e-06",
}


def imu_chunk(
    start: int, n: int, rng: np.random.Generator, *, fields: tuple[str, ...] = IMU_FIELDS
) -> GroupChunk:
    t = T0_NS + (start + np.arange(n, dtype=np.int64)) * IMU_DT_NS
    cols = {f: rng.normal(size=n) for f in fields}
    return make_chunk(Group.IMU, t, cols)


def wheel_chunk(
    start: int, n: int, rng: np.random.Generator, *, fields: tuple[str, ...] = WHEEL_FIELDS
) -> GroupChunk:
    t = T0_NS + (start + np.arange(n, dtype=np.int64)) * WHEEL_DT_NS
    return make_chunk(Group.WHEELS, t, {f: rng.normal(size=n) for f in fields})


def cmd_chunk(start: int, n: int) -> GroupChunk:
    t = T0_NS + (start + np.arange(n, dtype=np.int64)) * CMD_DT_NS
    return make_chunk(Group.CMD, t, {"linear_m_s": np.full(n, 0.3), "angular_rad_s": np.zeros(n)})


def detector_output(
    start: int, codes: list[int] | np.ndarray, info: DetectorInfo
) -> DetectorOutput:
    n = len(codes)
    t = T0_NS + (start + np.arange(n, dtype=np.int64)) * WHEEL_DT_NS
    ramp = (start + np.arange(n)).astype(np.float64)
    return DetectorOutput(
        t_ns=t,
        residuals={r: ramp + i for i, r in enumerate(info.residuals)},
        statistics={s: ramp * 0.5 for s in info.statistics},
        thresholds={s: np.full(n, 7.0) for s in info.statistics},
        fault_code=np.asarray(codes, dtype=np.int8),
    )


@pytest.fixture(scope="module")
def replay(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    """One recording written in uneven chunks with a small flush size (several flushes)."""
    path = tmp_path_factory.mktemp("rrd") / "replay.rrd"
    rng = np.random.default_rng(7)
    sink = RerunSink(recording_name="replay of field_run.bag", save=path, flush_rows=1_000)
    sink.begin(dict(PROPS), ALL_GROUPS, [STANDSTILL, PITCH])
    imu_sizes = [1, 179, 2_000, 37, 1_500]
    imu_parts: list[GroupChunk] = []
    start = 0
    for n in imu_sizes:
        imu_parts.append(imu_chunk(start, n, rng))
        sink.log_inputs(imu_parts[-1])
        start += n
    sink.log_inputs(GroupChunk.empty(Group.IMU))
    for s0, n in [(0, 100), (100, 271)]:
        sink.log_inputs(wheel_chunk(s0, n, rng))
    sink.log_inputs(cmd_chunk(0, 200))
    lift = fault_code("lift_front")
    # standstill: the lift that starts in batch a goes on into batch b (no new transition at
    # the edge), clears, comes back, turns into a collision that lasts through batch c.
    codes_a = [0] * 50 + [lift] * 30
    codes_b = [lift] * 10 + [0] * 20 + [lift] * 5 + [fault_code("collision")] * 5
    codes_c = [fault_code("collision")] * 40
    sink.log_detector("standstill", detector_output(0, codes_a, STANDSTILL))
    sink.log_detector("standstill", detector_output(80, codes_b, STANDSTILL))
    sink.log_detector("standstill", detector_output(120, codes_c, STANDSTILL))
    sink.log_detector("pitch_current_static", detector_output(0, [0] * 160, PITCH))
    t_comb = T0_NS + np.arange(160, dtype=np.int64) * WHEEL_DT_NS
    sink.log_combined(t_comb, np.asarray(codes_a + codes_b + codes_c, dtype=np.int8))
    sink.log_issues(StreamIssues(Group.IMU, "out_of_order", np.asarray([T0_NS + 5, T0_NS + 9])))
    sink.log_issues(StreamIssues(Group.WHEELS, "gap", np.asarray([T0_NS + 10**9])))
    sink.log_events(
        [T0_NS + 50 * WHEEL_DT_NS, T0_NS + 100 * WHEEL_DT_NS],
        ["standstill: alarm lift_front", "standstill: alarm cleared"],
        ["WARN", "INFO"],
    )
    truth = [
        TruthEvent(
            "lift_front",
            "standing",
            T0_NS + 2 * 10**9,
            T0_NS + 4 * 10**9,
            size=12.0,
            size_unit="deg",
        ),
        TruthEvent("collision", "driving", T0_NS + 6 * 10**9, T0_NS + 7 * 10**9),
    ]
    sink.log_truth(truth)
    sink.close()
    sink.close()  # idempotent
    expected = {
        "imu_t": np.concatenate([c.t_ns for c in imu_parts]),
        "imu_v": np.concatenate([c.values for c in imu_parts]),
        "codes": codes_a + codes_b + codes_c,
        "rows_sent": dict(sink.rows_sent),
    }
    return path, expected


def test_every_input_row_is_in_the_recording_once(replay: tuple[Path, dict[str, object]]) -> None:
    path, _ = replay
    counts = rrdutil.entity_row_counts(path)
    imu_rows = 1 + 179 + 2_000 + 37 + 1_500
    for entity in ("/signals/imu/accel", "/signals/imu/gyro", "/signals/imu/quat"):
        assert counts[entity] == imu_rows
    assert counts["/signals/wheels/speed"] == counts["/signals/wheels/current"] == 371
    assert counts["/signals/cmd/linear"] == counts["/signals/cmd/angular"] == 200


def test_rows_sent_bookkeeping_matches_what_the_file_holds(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, expected = replay
    assert rrdutil.entity_row_counts(path) == expected["rows_sent"]


def test_three_axis_signal_is_one_entity_with_exact_values_and_times(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, expected = replay
    t, v = rrdutil.scalar_column(path, "/signals/imu/accel")
    imu_t = expected["imu_t"]
    imu_v = expected["imu_v"]
    assert isinstance(imu_t, np.ndarray) and isinstance(imu_v, np.ndarray)
    np.testing.assert_array_equal(t, imu_t)
    assert v.shape == (imu_t.shape[0], 3)
    np.testing.assert_array_equal(v, imu_v[:, :3])
    _, quat = rrdutil.scalar_column(path, "/signals/imu/quat")
    np.testing.assert_array_equal(quat, imu_v[:, 6:10])


def test_only_the_log_clock_timeline_is_recorded(replay: tuple[Path, dict[str, object]]) -> None:
    path, _ = replay
    timelines = {
        name for c in RrdReader(path).stream() if not c.is_static for name in c.timeline_names
    }
    assert timelines == {TIMELINE}
    t, _ = rrdutil.scalar_column(path, "/signals/cmd/linear")
    assert int(t[0]) == T0_NS  # ns digits kept: the times are the log's own clock


def test_detector_series_have_one_row_per_evaluation_and_thresholds_their_steps(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    counts = rrdutil.entity_row_counts(path)
    for info in (STANDSTILL, PITCH):
        for r in info.residuals:
            assert counts[residual_path(info.name, r)] == 160
        for s in info.statistics:
            assert counts[statistic_path(info.name, s)] == 160
            # a constant threshold needs only the ends of each block the sink wrote
            assert 2 <= counts[threshold_path(info.name, s)] < 160
    _, v = rrdutil.scalar_column(path, residual_path("standstill", "speed_dev_rad_s"))
    np.testing.assert_array_equal(v[:, 0], np.arange(160) + 1.0)
    _, thr = rrdutil.scalar_column(path, threshold_path("standstill", "glr"))
    assert np.all(thr == 7.0)


def test_step_points_redraw_the_same_step_series_and_nan_runs_keep_their_head() -> None:
    from mowerwatch.sinks.rerun_sink import nan_run_heads, step_points

    v = np.array([1.0, 1.0, 1.0, 2.0, 2.0, np.nan, np.nan, 3.0, 3.0, 3.0])
    keep = step_points(v)
    idx = np.flatnonzero(keep)
    held = v[idx[np.searchsorted(idx, np.arange(v.size), side="right") - 1]]
    np.testing.assert_array_equal(held, v)  # StepAfter through the kept rows gives v back
    assert keep.sum() < v.size
    r = np.array([np.nan, np.nan, np.nan, 1.0, np.nan, np.nan, 2.0])
    np.testing.assert_array_equal(nan_run_heads(r), [1, 0, 0, 1, 1, 0, 1])


def test_alarm_lane_holds_only_transitions_across_batch_edges(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    t = [T0_NS + k * WHEEL_DT_NS for k in (0, 50, 90, 110, 115)]
    expected = list(zip(t, ["none", "lift_front", "none", "lift_front", "collision"], strict=True))
    assert rrdutil.state_changes(path, alarm_path("standstill")) == expected
    assert rrdutil.state_changes(path, ALARMS_PATH) == expected
    assert rrdutil.state_changes(path, alarm_path("pitch_current_static")) == [(T0_NS, "none")]


def test_truth_is_a_state_lane_and_one_text_line_per_event(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    s = 10**9
    assert rrdutil.state_changes(path, TRUTH_PATH) == [
        (T0_NS, "none"),  # the lane starts with the log's first sample
        (T0_NS + 2 * s, "lift_front"),
        (T0_NS + 4 * s, "none"),
        (T0_NS + 6 * s, "collision"),
        (T0_NS + 7 * s, "none"),
    ]
    lines = rrdutil.text_log(path, TRUTH_LOG_PATH)
    assert [t for t, _, _ in lines] == [T0_NS + 2 * s, T0_NS + 6 * s]
    assert "lift_front" in lines[0][2] and "12 deg" in lines[0][2]


def test_overlapping_truth_events_show_both_kinds() -> None:
    a = TruthEvent("lift_front", "standing", 0, 10)
    b = TruthEvent("collision", "standing", 5, 20)
    assert truth_transitions([a, b]) == (
        [0, 5, 10, 20],
        ["lift_front", "collision+lift_front", "collision", "none"],
    )


def test_events_and_stream_issues_are_text_logs_with_levels(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    events = rrdutil.text_log(path, EVENTS_PATH)
    assert [(lv, tx) for _, lv, tx in events] == [
        ("WARN", "standstill: alarm lift_front"),
        ("INFO", "standstill: alarm cleared"),
    ]
    issues = rrdutil.text_log(path, issues_path(Group.IMU))
    assert [t for t, _, _ in issues] == [T0_NS + 5, T0_NS + 9]
    assert all("out-of-order" in tx for _, _, tx in issues)
    assert len(rrdutil.text_log(path, issues_path(Group.WHEELS))) == 1


def test_every_property_and_the_recording_name_round_trip(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    props = rrdutil.properties(path)
    for key, value in PROPS.items():
        assert props[key] == value
    assert props["RecordingInfo:name"] == "replay of field_run.bag"


def test_default_blueprint_is_embedded_with_a_view_per_detector(
    replay: tuple[Path, dict[str, object]],
) -> None:
    path, _ = replay
    names = rrdutil.blueprint_view_names(path)
    assert "Alarms and ground truth" in names
    assert "Events" in names
    assert "Standstill: statistic vs threshold" in names
    assert "Static pitch-current residual: residuals" in names
    assert "IMU specific force" in names


def test_recording_passes_rerun_rrd_verify(replay: tuple[Path, dict[str, object]]) -> None:
    path, _ = replay
    result = rrdutil.verify(path)
    assert result.returncode == 0, result.stderr + result.stdout


def test_unavailable_fields_are_not_logged(tmp_path: Path) -> None:
    path = tmp_path / "odom_only.rrd"
    rng = np.random.default_rng(1)
    imu_fields = IMU_FIELDS[:6]  # no orientation
    wheel_fields = ("speed_left_rad_s", "speed_right_rad_s")  # no currents
    with RerunSink(recording_name="odom", save=path) as sink:
        sink.begin({}, {Group.IMU: imu_fields, Group.WHEELS: wheel_fields}, [])
        sink.log_inputs(imu_chunk(0, 300, rng, fields=imu_fields))
        sink.log_inputs(wheel_chunk(0, 30, rng, fields=wheel_fields))
    counts = rrdutil.entity_row_counts(path)
    assert counts == {
        "/signals/imu/accel": 300,
        "/signals/imu/gyro": 300,
        "/signals/wheels/speed": 30,
    }
    names = rrdutil.blueprint_view_names(path)
    assert "Motor current" not in names and "IMU orientation quaternion" not in names


def test_saved_blueprint_file_is_a_valid_rerun_blueprint(tmp_path: Path) -> None:
    path = tmp_path / "bp" / "default.rbl"
    save_blueprint(path, ALL_GROUPS, [STANDSTILL, PITCH])
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1 and reader.recordings() == []
    assert rrdutil.verify(path).returncode == 0


def test_blueprint_without_detectors_still_builds() -> None:
    bp = build_blueprint({Group.CMD: CMD_FIELDS}, [])
    assert bp.root_container is not None


def test_sink_needs_a_destination() -> None:
    with pytest.raises(ValueError, match="at least one"):
        RerunSink(recording_name="nowhere")


def test_bad_viewer_url_is_a_one_line_error() -> None:
    with pytest.raises(MowerwatchError, match="bad Rerun viewer URL"):
        RerunSink(recording_name="x", connect="http://localhost:9876")


def test_logging_before_begin_is_refused(tmp_path: Path) -> None:
    sink = RerunSink(recording_name="x", save=tmp_path / "x.rrd")
    with pytest.raises(RuntimeError, match="begin"):
        sink.log_inputs(cmd_chunk(0, 3))
    sink.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_connect_streams_the_recording_to_a_running_rerun_server(
    tmp_path: Path, start_process: Callable[..., subprocess.Popen[bytes]]
) -> None:
    """A headless ``rerun --save`` server stands in for a viewer. ``rerun`` is a wrapper that
    runs the viewer binary as its child: ``start_process`` ends both when the test ends."""
    port = _free_port()
    received = tmp_path / "received.rrd"
    start_process(
        [rrdutil.rerun_cli(), "--port", str(port), "--save", str(received)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    with RerunSink(recording_name="live", connect=f"rerun+http://127.0.0.1:{port}/proxy") as sink:
        sink.begin({"profile": "default"}, {Group.CMD: CMD_FIELDS}, [])
        sink.log_inputs(cmd_chunk(0, 250))
    counts: dict[str, int] = {}
    while time.monotonic() < deadline:
        if received.exists() and received.stat().st_size:
            try:
                counts = rrdutil.entity_row_counts(received)
            except Exception:  # partially written; read again
                counts = {}
            if counts.get("/signals/cmd/linear") == 250:
                break
        time.sleep(0.2)
    assert counts.get("/signals/cmd/linear") == 250
    assert rrdutil.properties(received)["profile"] == "default"


@pytest.mark.slow
def test_unreachable_viewer_is_reported_after_the_file_is_finished(tmp_path: Path) -> None:
    path = tmp_path / "kept.rrd"
    sink = RerunSink(
        recording_name="x", save=path, connect=f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    )
    sink.begin({}, {Group.CMD: CMD_FIELDS}, [])
    sink.log_inputs(cmd_chunk(0, 40))
    with pytest.raises(MowerwatchError, match="could not stream to the Rerun viewer"):
        sink.close()
    assert rrdutil.entity_row_counts(path)["/signals/cmd/linear"] == 40
    assert rrdutil.verify(path).returncode == 0


def test_events_stamped_before_the_log_are_shown_at_its_first_sample(tmp_path: Path) -> None:
    path = tmp_path / "skipped.rrd"
    with RerunSink(recording_name="x", save=path) as sink:
        sink.begin({}, {Group.CMD: CMD_FIELDS}, [])
        sink.log_events(
            [0], ["detector pitch_current_static skipped: no wheels.current_left_a"], ["WARN"]
        )
        sink.log_inputs(cmd_chunk(0, 10))
    assert [t for t, _, _ in rrdutil.text_log(path, EVENTS_PATH)] == [T0_NS]


def test_an_alarm_lane_known_only_from_its_first_alarm_starts_with_none_at_the_log_start(
    tmp_path: Path,
) -> None:
    path = tmp_path / "late_alarm.rrd"
    with RerunSink(recording_name="x", save=path) as sink:
        sink.begin({}, {Group.CMD: CMD_FIELDS}, [])
        sink.log_inputs(cmd_chunk(0, 50))
        t_alarm = T0_NS + 20 * CMD_DT_NS
        sink.log_combined(np.asarray([t_alarm]), np.asarray([fault_code("wheel_slip")], np.int8))
    assert rrdutil.state_changes(path, ALARMS_PATH) == [(T0_NS, "none"), (t_alarm, "wheel_slip")]
