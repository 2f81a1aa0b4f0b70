"""`watch` against a real Foxglove WebSocket server (the foxglove-sdk package's), not a mock.

Each test starts a server on 127.0.0.1 (a free port), publishes the raw messages of a labelled
log (read with rosbags: bytes + message definitions) faster than real time, and checks that
`watch` finds the alarms `replay` finds in the same log, that `replay` of what `watch`
recorded gives the same alarms and counts, that a dropped connection is reconnected and the
gap counted, and that a topic with an unknown schema is reported while the others go on.
Every server and thread a test starts is stopped when it ends.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, cast

import pytest
from typer.testing import CliRunner

foxglove = pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from mowerwatch.apps.watch import live_report, watch  # noqa: E402
from mowerwatch.cli import get_app  # noqa: E402
from mowerwatch.engine.replay import replay  # noqa: E402
from mowerwatch.engine.setup import make_detectors  # noqa: E402
from mowerwatch.errors import MowerwatchError  # noqa: E402
from mowerwatch.results import ReplayResult  # noqa: E402
from mowerwatch.signals import Group  # noqa: E402
from mowerwatch.sim.holes import HoledSource  # noqa: E402
from mowerwatch.sim.writer import write_log  # noqa: E402
from mowerwatch.sources.foxglove import FoxgloveSource, open_foxglove  # noqa: E402
from mowerwatch.sources.mounting import apply_config_mount  # noqa: E402
from mowerwatch.sources.rosbag_source import open_log  # noqa: E402

SAMPLES = Path(__file__).resolve().parents[2] / "samples"
SPEED = 16.0
"""Publishing pace, times real time."""
BACKLOG = 1 << 17
"""Messages the test server buffers per client (foxglove-sdk's default, 1024, is 0.3 s of this
log at 16 times real time: a client slowed by a loaded machine lost the oldest ones, and the
live alarms then differed from the file's). These tests check what the client does with
what it gets; ``test_messages_the_server_drops_show_as_gaps_and_restart_the_detectors``
checks what it does when the server drops."""


def read_log(path: Path) -> tuple[list[tuple[str, str, str, str]], list[tuple[str, int, bytes]]]:
    """Connections ``(topic, msgtype, schema encoding, definition)`` and messages
    ``(topic, log_ns, bytes)`` of a log, with rosbags."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        enc = "ros2msg" if reader.is2 else "ros1msg"
        conns = [(c.topic, c.msgtype, enc, c.msgdef.data) for c in reader.connections]
        msgs = [(c.topic, int(t), bytes(d)) for c, t, d in reader.messages()]
    return conns, msgs


class LogServer:
    """A foxglove-sdk WebSocket server publishing a log's messages from a thread, at
    ``speed`` times real time from when a client has subscribed to all of its topics.

    ``drop_after``: stop the server after this many messages and start a new one on the same
    port ``down_s`` later (a bridge restart). ``extra``: more channels
    ``(topic, schema name, schema encoding, schema text, message encoding)`` advertised
    and published five times a second (junk payload). ``late``: topics of the log that are
    advertised only 2.5 s after the server starts. ``unmapped``: topics of the log the
    client does not subscribe to (publishing does not wait for them). ``backlog``: messages
    the server buffers per client before it drops the oldest. ``holes_s``: spans
    ``[start, end)`` (s after the first message) in which the messages of ``hole_topics`` are
    not published (lost before the bridge; counted in :attr:`lost`).
    """

    def __init__(
        self,
        path: Path,
        *,
        speed: float = SPEED,
        drop_after: int | None = None,
        down_s: float = 1.0,
        extra: tuple[tuple[str, str, str, str, str], ...] = (),
        late: tuple[str, ...] = (),
        unmapped: tuple[str, ...] = (),
        backlog: int = BACKLOG,
        holes_s: tuple[tuple[float, float], ...] = (),
        hole_topics: tuple[str, ...] = ("/imu/data",),
    ) -> None:
        self.conns, self.msgs = read_log(path)
        self.backlog = backlog
        self.holes_s = holes_s
        self.hole_topics = hole_topics
        self.unmapped = unmapped
        self.speed = speed
        self.drop_after = drop_after
        self.down_s = down_s
        self.extra = extra
        self.late = late
        self.sent = 0
        self.lost = 0
        self.dropped: list[int] = []
        self.done = threading.Event()
        self._stop = threading.Event()
        self._open(port=0)
        self.port = self.server.port
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def _open(self, port: int) -> None:
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(
            host="127.0.0.1", port=port, context=self.ctx, message_backlog_size=self.backlog
        )
        self.channels = {}
        self._add_channels(skip=self.late)
        for topic, name, schema_enc, text, msg_enc in self.extra:
            self.channels[topic] = foxglove.Channel(
                topic,
                message_encoding=msg_enc,
                schema=foxglove.Schema(name=name, encoding=schema_enc, data=text.encode()),
                context=self.ctx,
            )

    def _add_channels(
        self, skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None
    ) -> None:
        for topic, msgtype, enc, text in self.conns:
            if topic in skip or (only is not None and topic not in only):
                continue
            self.channels[topic] = foxglove.Channel(
                topic,
                message_encoding="cdr" if enc == "ros2msg" else "ros1",
                schema=foxglove.Schema(name=msgtype, encoding=enc, data=text.encode()),
                context=self.ctx,
            )

    def _wait_subscribed(self, topics: list[str], timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            if all(self.channels[t].has_sinks() for t in topics):
                return
            time.sleep(0.01)

    def _publish(self) -> None:
        mapped = [t for t, *_ in self.conns if t not in self.unmapped]
        if self.late:  # topics of nodes that start after the bridge
            if self._stop.wait(2.5):
                return
            self._add_channels(only=self.late)
        self._wait_subscribed(mapped)
        t0_log = self.msgs[0][1]
        wall0 = time.monotonic()
        last_extra = 0.0
        for i, (topic, log_ns, data) in enumerate(self.msgs):
            if self._stop.is_set():
                return
            if self.drop_after is not None and i == self.drop_after:
                self.dropped.append(i)
                self.server.stop()
                if self._stop.wait(self.down_s):
                    return
                self._open(port=self.port)
                self._wait_subscribed(mapped)
            due = wall0 + (log_ns - t0_log) * 1e-9 / self.speed
            if self.dropped and due < time.monotonic() - 0.05:
                self.lost += 1  # due while the bridge was down: the robot went on without us
                continue
            rel_s = (log_ns - t0_log) * 1e-9
            if topic in self.hole_topics and any(a <= rel_s < b for a, b in self.holes_s):
                self.lost += 1
                continue
            wait = due - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                return
            self.channels[topic].log(data, log_time=log_ns)
            self.sent += 1
            now = time.monotonic()
            if self.extra and now - last_extra > 0.2:
                last_extra = now
                for topic_x, *_ in self.extra:
                    self.channels[topic_x].log(b"\x00\x01\x02", log_time=log_ns)
        self.done.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.server.stop()


@pytest.fixture
def serve() -> Iterator[Any]:
    servers: list[LogServer] = []

    def make(path: Path, **kwargs: Any) -> LogServer:
        srv = LogServer(path, **kwargs)
        servers.append(srv)
        return srv

    yield make
    for srv in servers:
        srv.close()
        assert not srv._thread.is_alive()
    clients = [t for t in threading.enumerate() if t.name == "mowerwatch-foxglove"]
    assert not clients, "a watch client thread outlived its test"


def run_live(
    srv: LogServer,
    source: FoxgloveSource,
    tmp: Path,
    record: str,
    settle_s: float = 0.5,
    config: Mapping[str, Any] | None = None,
) -> Any:
    """Watch until every published message has arrived (or 60 s), recording to ``record``;
    ``config``: a ``mower.toml`` mapping, used as ``watch --config`` uses it."""
    apply_config_mount(source, config)
    detectors, skipped = make_detectors(source.available, config)
    expected = sum(1 for t, *_ in srv.msgs if t not in srv.unmapped)

    def received() -> int:
        return sum(s.read for s in source.topic_stats())

    since: list[float] = []  # when everything had arrived

    def until() -> bool:
        if not srv.done.is_set() or received() < expected - srv_lost(srv):
            return False
        if not since:
            since.append(time.monotonic())
        return time.monotonic() - since[0] > settle_s

    source.until = until
    lines: list[str] = []
    run = watch(
        source,
        detectors,
        None,
        skipped=skipped,
        record=tmp / record,
        duration_s=60.0,
        print_line=lines.append,
    )
    run.extra["lines"] = lines
    return run


def srv_lost(srv: LogServer) -> int:
    """Messages the client cannot have had: those in holes, all if the connection was
    dropped."""
    return srv.lost if not srv.dropped else len(srv.msgs)


def replay_file(path: Path, config: Mapping[str, Any] | None = None) -> ReplayResult:
    src = open_log(path)
    apply_config_mount(src, config)  # as ``replay --config`` does
    detectors, skipped = make_detectors(src.available, config)
    return replay(src, detectors, None, skipped=skipped)


def alarms(result: ReplayResult) -> list[tuple[int, int, str]]:
    return [(a.start_ns, a.end_ns, a.fault) for a in result.alarms]


def stream_counts(result: ReplayResult) -> dict[str, Any]:
    return {g.value: c.to_dict() for g, c in result.streams.items()}


@pytest.fixture(scope="module")
def sim_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated, labelled ROS 2 log (CDR)."""
    path = tmp_path_factory.mktemp("sim") / "lift_side_driving.mcap"
    write_log(path, "lift_side_driving", 20.0, seed=3)
    return path


@pytest.mark.parametrize(
    ("log", "record"),
    [("lift_front_driving.bag", "live.bag"), ("sim_mcap", "live.mcap")],
    ids=["ros1", "ros2"],
)
def test_watch_finds_the_alarms_replay_finds_and_its_recording_replays_the_same(
    serve: Any, tmp_path: Path, log: str, record: str, request: pytest.FixtureRequest
) -> None:
    path = request.getfixturevalue(log) if log == "sim_mcap" else SAMPLES / log
    srv = serve(path)
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, record)
    live = run.result
    offline = replay_file(path)
    assert offline.alarms, "the labelled log must raise an alarm"
    assert {a.fault for a in live.alarms} == {a.fault for a in offline.alarms}
    assert alarms(live) == alarms(offline)
    assert stream_counts(live) == stream_counts(offline)
    assert run.recorded_messages == len(srv.msgs)
    again = replay_file(tmp_path / record)
    assert alarms(again) == alarms(live)
    assert stream_counts(again) == stream_counts(live)
    assert {n: [a.to_dict() for a in v] for n, v in again.detector_alarms.items()} == {
        n: [a.to_dict() for a in v] for n, v in live.detector_alarms.items()
    }
    assert [e.kind for e in live.truth] == [e.kind for e in offline.truth]
    # every alarm start was printed with its label, and its latency measured
    starts = [ln for ln in run.extra["lines"] if " ALARM " in ln]
    assert len(starts) == len(live.alarms)
    # printed as it starts: the fast (onset) label; the isolation may rename it 0.2 s later
    onsets = [a.onset_fault or a.fault for a in live.alarms]
    assert all(f"ALARM  {f} " in ln for f, ln in zip(onsets, starts, strict=True)), starts
    rep = live_report(run)
    assert rep["alarm_latency_s"]["n"] == len(live.alarms)
    assert 0.0 <= rep["alarm_latency_s"]["median"] <= rep["alarm_latency_s"]["p99"] < 5.0
    assert rep["outages"] == [] and rep["connections"] == 1


def test_watch_reconnects_after_the_bridge_restarts_and_counts_the_gap(
    serve: Any, tmp_path: Path
) -> None:
    path = SAMPLES / "lift_front_driving.bag"
    srv = serve(path, drop_after=1200, down_s=1.0)
    source = open_foxglove(srv.url, retry_s=0.2)
    run = run_live(srv, source, tmp_path, "live.bag", settle_s=1.5)
    rep = live_report(run)
    assert srv.dropped == [1200]
    assert rep["connections"] == 2
    assert len(rep["outages"]) == 1 and rep["outages"][0]["duration_s"] >= 0.9
    assert any("lost" in ln for ln in run.extra["lines"])
    assert any("reconnected" in ln for ln in run.extra["lines"])
    imu = run.result.streams[Group.IMU]
    assert imu.gaps >= 1 and imu.largest_gap_s > 0.5  # the outage shows as a gap in the data
    got = sum(s.read for s in source.topic_stats())
    assert srv.lost > 100  # what was due during the outage never arrived
    # all but the few in flight when the server stopped
    assert len(srv.msgs) - srv.lost - 50 <= got <= len(srv.msgs) - srv.lost
    assert got == run.recorded_messages
    again = replay_file(tmp_path / "live.bag")
    assert alarms(again) == alarms(run.result)
    assert stream_counts(again) == stream_counts(run.result)


def test_a_topic_with_an_unknown_schema_is_reported_and_the_others_go_on(
    serve: Any, tmp_path: Path
) -> None:
    extra = (
        ("/camera/meta", "foo.Meta", "protobuf", "not a ros schema", "protobuf"),
        ("/diag/bad", "bad_msgs/Broken", "ros1msg", "int32 x\nNoSuchType y\n!!!", "ros1"),
    )
    path = SAMPLES / "lift_front_driving.bag"
    srv = serve(path, extra=extra)
    source = open_foxglove(srv.url)
    assert set(source.unreadable) == {"/camera/meta", "/diag/bad"}
    assert "/camera/meta" not in source.subscribed
    run = run_live(srv, source, tmp_path, "live.bag")
    assert any("/camera/meta" in w and "protobuf" in w for w in run.result.warnings)
    assert live_report(run)["unreadable_topics"].keys() == {"/camera/meta", "/diag/bad"}
    assert alarms(run.result) == alarms(replay_file(path))


def test_messages_the_server_drops_show_as_gaps_and_restart_the_detectors(
    serve: Any, tmp_path: Path
) -> None:
    """An IMU hole of 0.8 s (messages a bridge dropped): the live run counts the gap, prints
    which detectors restarted, and gives the alarms and restarts a file replay with the same
    hole gives."""
    path = SAMPLES / "lift_front_driving.bag"
    srv = serve(path, holes_s=((3.0, 3.8),))
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, "live.bag")
    assert srv.lost > 100
    assert run.result.streams[Group.IMU].gaps == 1
    gap_lines = [ln for ln in run.extra["lines"] if "  GAP    imu" in ln]
    assert len(gap_lines) == 1 and "restarted" in gap_lines[0] and "odometry_kf" in gap_lines[0]
    src = HoledSource(open_log(path), [Group.IMU], [(3.0, 3.8)], origin_ns=srv.msgs[0][1])
    detectors, skipped = make_detectors(src.available, None)
    offline = replay(src, detectors, None, skipped=skipped)
    assert offline.restarts and run.result.restarts == offline.restarts
    assert alarms(run.result) == alarms(offline)


def test_a_silent_topic_is_reported_stalled_and_does_not_hold_the_others(
    serve: Any, tmp_path: Path
) -> None:
    path = SAMPLES / "lift_front_driving.bag"
    srv = serve(path)
    srv.msgs = [m for m in srv.msgs if not (m[0] == "/cmd_vel" and m[1] > srv.msgs[0][1] + 5e9)]
    source = open_foxglove(srv.url, stall_s=0.5)
    run = run_live(srv, source, tmp_path, "live.bag")
    stalled = [s for s in source.stalls if s.topic == "/cmd_vel"]
    assert stalled and stalled[0].duration_s is None  # never resumed
    assert any("/cmd_vel stalled" in ln for ln in run.extra["lines"])
    imu = run.result.streams[Group.IMU]
    assert imu.accepted == sum(1 for m in srv.msgs if m[0] == "/imu/data")


def test_watch_command_runs_for_its_duration_and_writes_the_report(
    serve: Any, tmp_path: Path
) -> None:
    path = SAMPLES / "lift_front_driving.bag"
    srv = serve(path, speed=20.0)
    report, rrd = tmp_path / "live.json", tmp_path / "live.rrd"
    res = CliRunner().invoke(
        get_app(),
        ["watch", srv.url, "--duration", "4", "--report", str(report), "--save", str(rrd)],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(report.read_text())
    assert doc["schema"] == "mowerwatch.report/1"
    assert doc["live"]["stopped_by"] == "duration"
    assert doc["interrupted"] is None
    offline = replay_file(path)
    assert [a["fault"] for a in doc["alarms"]] == [a.fault for a in offline.alarms]
    assert [(a["start_ns"], a["end_ns"]) for a in doc["alarms"]] == [
        (a.start_ns, a.end_ns) for a in offline.alarms
    ]
    assert doc["live"]["alarm_latency_s"]["n"] == len(offline.alarms)
    for a in offline.alarms:
        assert f" ALARM  {a.fault}" in res.stdout and f" END    {a.fault}" in res.stdout
    assert "alarm latency: median" in res.stdout
    assert rrd.stat().st_size > 10_000


def test_watch_command_fails_with_one_line_when_nothing_listens(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = CliRunner().invoke(get_app(), ["watch", f"ws://127.0.0.1:{port}", "--duration", "1"])
    assert res.exit_code == 2
    assert res.stderr.startswith("ERROR: cannot connect to")
    assert len(res.stderr.strip().splitlines()) == 1


def test_open_foxglove_rejects_a_url_that_is_not_a_websocket() -> None:
    with pytest.raises(MowerwatchError, match="not a WebSocket URL"):
        open_foxglove("http://robot:8765")


def test_sigterm_ends_watch_cleanly_with_recording_and_report(
    serve: Any, tmp_path: Path, start_process: Callable[..., subprocess.Popen[Any]]
) -> None:
    srv = serve(SAMPLES / "lift_front_driving.bag", speed=2.0)
    report, record = tmp_path / "live.json", tmp_path / "live.bag"
    cmd = [sys.executable, "-c", "from mowerwatch.cli import main; main()", "watch", srv.url]
    cmd += ["--report", str(report), "--record", str(record)]
    proc = start_process(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while srv.sent < 1000 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert srv.sent >= 1000, proc.stderr.read() if proc.stderr else ""
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    doc = json.loads(report.read_text())
    assert doc["live"]["stopped_by"] == "SIGTERM" and doc["interrupted"] == "SIGTERM"
    recorded = doc["live"]["recording"]["messages"]
    assert 1000 <= recorded < len(srv.msgs)
    src = open_log(record)
    assert sum(src.message_counts.values()) == recorded
    assert f"{recorded} messages recorded" in out


def test_recording_a_ros1_bridge_to_mcap_is_refused_with_one_line(
    serve: Any, tmp_path: Path
) -> None:
    srv = serve(SAMPLES / "lift_front_driving.bag")
    out = tmp_path / "live.mcap"
    res = CliRunner().invoke(get_app(), ["watch", srv.url, "--record", str(out)])
    assert res.exit_code == 2
    assert res.stderr.startswith("ERROR: the bridge sends ros1 messages")
    assert "record to a .bag file" in res.stderr
    assert not out.exists()


def test_watch_waits_for_the_topics_of_nodes_that_start_after_the_bridge(
    serve: Any, tmp_path: Path
) -> None:
    srv = serve(SAMPLES / "lift_front_driving.bag", late=("/imu/data",))
    with pytest.raises(MowerwatchError, match="does not fit"):
        open_foxglove(srv.url, "default", wait_s=0.0)
    source = open_foxglove(srv.url, wait_s=10.0)
    assert "/imu/data" in source.subscribed
    run = run_live(srv, source, tmp_path, "live.bag")
    # the lift is found and named; setting the mower down again may raise a second alarm
    # (nose down; the isolation's set-down rule names it as the lift, docs/detectors.md)
    assert run.result.alarms and run.result.alarms[0].fault == "lift_front"
    truth = run.result.truth[0]
    assert all(a.start_ns < truth.end_ns for a in run.result.alarms), run.result.alarms


def test_a_custom_message_type_from_the_bridge_schema_decodes_as_in_replay(
    serve: Any, tmp_path: Path
) -> None:
    from tests.sources.bagutil import IMU_T, T0_NS, Classes, Msg, typestore
    from tests.sources.bagutil import write_log as write_bag
    from tests.sources.test_rosbag_source import OPENMOWER_TOPICS

    store = typestore("ros1")  # mower_msgs/ESCStatus is known to the writer only
    c = Classes(store)
    msgs = []
    for k in range(540):  # 3 s
        t = T0_NS + k * 5_555_556
        msgs.append(Msg("ll/imu/data_raw", t, c.imu(t, (0, 0, 9.8), (0, 0, 0), (1, 0, 0, 0))))
        if k % 10 == 0:
            msgs.append(Msg("/ll/diff_drive/left_esc_status", t + 1, c.esc(60 + k, 1.25)))
            msgs.append(Msg("ll/diff_drive/right_esc_status", t + 2, c.esc(-30, 2.5)))
            msgs.append(Msg("ll/diff_drive/measured_twist", t + 3, c.twist_stamped(t, 0.1, 0.0)))
    # the last left ESC status has no right partner: a log's end gives its row, so must the
    # end of the stream (before, live lost it)
    msgs.append(Msg("/ll/diff_drive/left_esc_status", t + 4, c.esc(700, 1.0)))
    assert OPENMOWER_TOPICS["ll/imu/data_raw"] == IMU_T
    path = write_bag(tmp_path / "om.bag", "ros1", OPENMOWER_TOPICS, msgs, store=store)
    srv = serve(path, unmapped=("ll/diff_drive/measured_twist",))  # OpenMower's own estimate
    source = open_foxglove(srv.url)
    assert source.profile_name == "openmower"
    run = run_live(srv, source, tmp_path, "live.bag")
    offline = replay_file(path)
    # the raw IMU's attitude is estimated live as in replay, at the rate its messages show
    offline_source = open_log(path)
    assert source.available == offline_source.available
    assert offline_source.orientation_source.endswith("because the profile maps no orientation")
    assert source.orientation_source.startswith(offline_source.orientation_source.split(",")[0])
    stats = {s.topic: s for s in source.topic_stats()}
    esc = stats["/ll/diff_drive/left_esc_status"]
    assert esc.msgtype == "mower_msgs/msg/ESCStatus"
    assert esc.read == esc.decoded == 55 and not esc.rejected
    assert stream_counts(run.result) == stream_counts(offline)
    assert "current_left_a" in source.available[Group.WHEELS]
    again = replay_file(tmp_path / "live.bag")
    assert stream_counts(again) == stream_counts(run.result)


@pytest.fixture(scope="module")
def raw_imu_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated, labelled ROS 2 log whose Imu has no orientation (the ``raw-imu`` layout:
    REP-145 ``orientation_covariance[0] = -1``)."""
    path = tmp_path_factory.mktemp("raw") / "lift_side_driving_raw.mcap"
    write_log(path, "lift_side_driving", 20.0, seed=3, layout="raw-imu")
    return path


def test_a_raw_imu_gets_the_estimated_attitude_live_as_in_replay(
    serve: Any, tmp_path: Path, raw_imu_mcap: Path
) -> None:
    """Before, the live source took the missing orientation as it came: every detector that
    needs ``imu.quat_*`` was skipped, while ``replay`` of the same log estimates it (VQF) and
    runs them all."""
    srv = serve(raw_imu_mcap)
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, "live.mcap")
    offline_source = open_log(raw_imu_mcap)
    assert offline_source.orientation_source.startswith("estimated")
    assert source.available == offline_source.available
    # the same filter at the same period: from the receive times of the first IMU messages
    assert source.orientation_source.startswith(offline_source.orientation_source.split(",")[0])
    assert "receive times" in source.orientation_source
    assert "orientation_covariance[0] = -1" in source.orientation_source
    live, offline = run.result, replay_file(raw_imu_mcap)
    assert offline.alarms, "the labelled log must raise an alarm"
    assert sorted(live.detectors) == sorted(offline.detectors)
    assert live.skipped == offline.skipped
    assert alarms(live) == alarms(offline)
    assert stream_counts(live) == stream_counts(offline)
    assert {n: [a.to_dict() for a in v] for n, v in live.detector_alarms.items()} == {
        n: [a.to_dict() for a in v] for n, v in offline.detector_alarms.items()
    }
    again = replay_file(tmp_path / "live.mcap")
    assert alarms(again) == alarms(live)


@pytest.fixture(scope="module")
def sideways(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A labelled lift (front, while driving) logged by an IMU mounted on its side and turned
    a quarter, the same run logged by a z-up IMU, and a ``mower.toml`` whose ``[imu_mount]``
    was fitted (as ``calibrate`` fits and writes it) on a fault-free log of that IMU."""
    from mowerwatch.config import write_config
    from mowerwatch.engine.replay import collect
    from mowerwatch.sim import simulate
    from mowerwatch.sources.mounting import fit_mount
    from tests.sources.bagutil import write_sim_default_log
    from tests.sources.test_mounting import TRUE_MOUNT

    tmp = tmp_path_factory.mktemp("sideways")
    fault_free = simulate("fault_free_turns", 90.0, seed=3)  # straight legs, turns, a stop
    cal = write_sim_default_log(tmp / "fault_free_side.bag", fault_free, TRUE_MOUNT)
    table = fit_mount([collect(open_log(cal))])
    assert table["apply"] is True
    cfg = tmp / "mower.toml"
    write_config(cfg, {"imu_mount": table})
    lift = simulate("lift_front_driving", 20.0, seed=3)
    side = write_sim_default_log(tmp / "lift_side.bag", lift, TRUE_MOUNT)
    straight = write_sim_default_log(tmp / "lift_straight.bag", lift, None)
    return side, straight, cfg


def test_a_sideways_imu_is_turned_by_the_configs_mount_live_as_in_replay(
    serve: Any, tmp_path: Path, sideways: tuple[Path, Path, Path]
) -> None:
    """Before, ``watch --config`` ran every detector on the unturned rows of a sideways IMU
    (the mount read as a tilt: wrong labels) while ``replay --config`` turns them."""
    from mowerwatch.config import load_config

    side, straight, cfg_path = sideways
    config = load_config(cfg_path)
    offline = replay_file(side, config)
    assert [a.fault for a in offline.alarms] == [a.fault for a in replay_file(straight).alarms]
    assert offline.alarms and {a.fault for a in offline.alarms} == {"lift_front"}
    srv = serve(side)
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, "live.bag", config=config)
    live = run.result
    assert alarms(live) == alarms(offline)
    assert stream_counts(live) == stream_counts(offline)
    assert not [w for w in live.warnings if "z-up" in w]
    again = replay_file(tmp_path / "live.bag", config)
    assert alarms(again) == alarms(live)


def test_a_sideways_imu_without_a_config_is_warned_about_live_as_in_replay(
    serve: Any, tmp_path: Path, sideways: tuple[Path, Path, Path]
) -> None:
    side, _, _ = sideways
    offline = replay_file(side)
    assert [w for w in offline.warnings if "not mounted z-up" in w]
    srv = serve(side)
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, "live.bag")
    live = run.result
    assert alarms(live) == alarms(offline)  # the mount read as a tilt, as replay reads it
    mount_lines = [w for w in live.warnings if "not mounted z-up" in w]
    assert len(mount_lines) == 1 and mount_lines[0].startswith(f"{srv.url}: gravity at rest")
    assert (
        mount_lines[0].split(": ", 1)[1]
        == next(w for w in offline.warnings if "not mounted z-up" in w).split(": ", 1)[1]
    )
    assert any("not mounted z-up" in ln for ln in run.extra["lines"])  # shown as it is found


def test_watch_command_turns_the_imu_with_the_configs_mount(
    serve: Any, tmp_path: Path, sideways: tuple[Path, Path, Path]
) -> None:
    side, _, cfg = sideways
    done = tmp_path / "replayed.json"
    cli = CliRunner()
    rep = cli.invoke(get_app(), ["replay", str(side), "--config", str(cfg), "--report", str(done)])
    assert rep.exit_code == 0, rep.output
    srv = serve(side, speed=20.0)
    report = tmp_path / "live.json"
    res = cli.invoke(
        get_app(),
        ["watch", srv.url, "--config", str(cfg), "--duration", "4", "--report", str(report)],
    )
    assert res.exit_code == 0, res.output
    assert "not mounted z-up" not in res.output
    doc, offline = json.loads(report.read_text()), json.loads(done.read_text())
    assert doc["alarms"] and doc["alarms"] == offline["alarms"]


def test_the_live_imu_period_comes_from_receive_times_else_the_config_else_the_default() -> None:
    from mowerwatch.sources.foxglove import config_imu_rate_hz, imu_period_s

    times = [k * 20_000_000 for k in range(12)]  # 50 Hz
    period, how = imu_period_s(times, 100.0, 3.0)
    assert period == pytest.approx(0.02) and "12 IMU messages' receive times" in how
    period, how = imu_period_s(times[:1], 100.0, 3.0)
    assert period == pytest.approx(0.01) and "the config's imu_rate_hz" in how
    period, how = imu_period_s([], None, 3.0)
    assert period == pytest.approx(1 / 180) and "reference mower" in how and "0 IMU" in how
    fitted = {"odometry_kf": {"fit_imu_rate_hz": 50.0}}
    assert config_imu_rate_hz(fitted) == 50.0
    assert config_imu_rate_hz({**fitted, "pitch_lift": {"imu_rate_hz": 30}}) == 30.0
    assert config_imu_rate_hz({"imu_mount": {"imu_rate_hz": 30.0}}) is None  # not a detector
    assert config_imu_rate_hz({"impact": {"imu_rate_hz": True}}) is None
    assert config_imu_rate_hz(None) is None


class _Arrivals:
    """Stands in for a source's arrival record: every sample arrived at ``t_ns`` * 1e-9 s."""

    def arrival_s(self, t_ns: int) -> float:
        return t_ns * 1e-9


def test_alarm_printer_prints_start_label_change_and_end_with_exact_latency() -> None:
    import numpy as np

    from mowerwatch.apps.watch import AlarmPrinter
    from mowerwatch.signals import FAULT_CODES

    lines: list[str] = []
    printer = AlarmPrinter(None, cast(FoxgloveSource, _Arrivals()), lines.append, lambda: 12.5)
    code = FAULT_CODES.index
    t = np.array([10_000_000_000, 11_000_000_000, 12_000_000_000], dtype=np.int64)
    c = np.array([code("lift_front"), code("lift_whole"), 0], dtype=np.int8)
    printer.log_combined(t[:1], c[:1])  # as the engine does: the event texts follow
    printer.log_events([int(t[0])], ["ALARM lift_front"], ["WARN"])
    printer.log_combined(t[1:], c[1:])
    printer.log_events([int(x) for x in t[1:]], ["ALARM lift_whole", "alarm cleared"], ["WARN"] * 2)
    assert [ln.split()[1:3] for ln in lines] == [
        ["ALARM", "lift_front"],
        ["END", "lift_front"],
        ["ALARM", "lift_whole"],
        ["END", "lift_whole"],
    ]
    assert printer.start_latencies_s == [2.5, 1.5]  # 12.5 s printed - 10 s / 11 s arrived
    assert "(2.50 s after its message arrived)" in lines[0]


def test_alarm_printer_prints_a_rename_by_the_isolation_as_a_label_not_a_new_alarm() -> None:
    import numpy as np

    from mowerwatch.apps.watch import AlarmPrinter
    from mowerwatch.signals import FAULT_CODES

    lines: list[str] = []
    printer = AlarmPrinter(None, cast(FoxgloveSource, _Arrivals()), lines.append, lambda: 12.5)
    code = FAULT_CODES.index
    t = np.array([10_000_000_000, 10_200_000_000, 11_000_000_000], dtype=np.int64)
    c = np.array([code("lift_back"), code("lift_front"), 0], dtype=np.int8)
    printer.log_combined(t, c)
    texts = ["ALARM lift_back", "ALARM label lift_front (isolation)", "alarm cleared"]
    printer.log_events([int(x) for x in t], texts, ["WARN"] * 3)
    assert [ln.split()[1:3] for ln in lines] == [
        ["ALARM", "lift_back"],
        ["LABEL", "lift_front"],
        ["END", "lift_front"],
    ]
    assert "(isolation; onset lift_back)" in lines[1]
    assert printer.start_latencies_s == [2.5]  # the rename is not an alarm start


def test_a_header_clock_that_jumps_back_is_counted_live_as_in_replay(
    serve: Any, tmp_path: Path
) -> None:
    """Like the ROS 2 bag whose IMU stamps jump back 34 s: the decoders re-anchor the clock
    live as in replay, and the jump is counted (``streams[].clock_jumps``) in both; before,
    live re-anchored it without counting it."""
    from tests.sources.bagutil import IMU_T, T0_NS, Classes, Msg, typestore
    from tests.sources.bagutil import write_log as write_bag

    c = Classes(typestore("ros1"))
    n = 4 * 50  # 4 s at 50 Hz
    msgs = []
    for k in range(n):
        t = T0_NS + k * 20_000_000
        stamp = t - 1_000_000 - (34_000_000_000 if k >= 2 * n // 3 else 0)
        msgs.append(Msg("/imu/data", t, c.imu(stamp, (0, 0, 9.82), (0, 0, 0), (1, 0, 0, 0))))
        if k % 5 == 0:
            msgs.append(Msg("/odom", t + 3, c.odometry(t + 2, 0.5, 0.1)))
    path = write_bag(
        tmp_path / "jump.bag", "ros1", {"/imu/data": IMU_T, "/odom": "nav_msgs/msg/Odometry"}, msgs
    )
    srv = serve(path)
    source = open_foxglove(srv.url)
    run = run_live(srv, source, tmp_path, "live.bag")
    offline = replay_file(path)
    assert offline.streams[Group.IMU].clock_jumps == 1
    assert stream_counts(run.result) == stream_counts(offline)


def test_a_lost_connection_or_server_warning_during_startup_is_reported() -> None:
    """What arrives while ``open_foxglove`` waits (for the advertisements, the first
    messages) is kept for the source, not dropped: before, an outage in the first seconds
    was never an outage."""
    import queue

    from mowerwatch.sources.foxglove import (
        Advertised,
        Arrival,
        Disconnected,
        FoxgloveClient,
        ServerStatus,
        _drain_until,
    )

    client = FoxgloveClient("ws://127.0.0.1:9")  # never started: items are put by hand
    items: list[Any] = [
        Advertised(1, "/imu/data", "ros1", "sensor_msgs/Imu", "", "ros1msg"),
        Arrival("/imu/data", 5, b"", 1.0),
        ServerStatus(1, "topic /odom is not published"),
        Disconnected(2.0, "reset"),
    ]
    for item in items:
        client.items.put(item)
    pending: list[Arrival] = []
    channels: dict[str, Advertised] = {}
    _drain_until(client, pending, channels, lambda: client.items.empty(), 1.0)
    assert list(channels) == ["/imu/data"] and pending == [items[1]]
    assert client.early == items[2:]
    assert isinstance(client.items, queue.Queue) and client.items.empty()


def test_the_source_reports_what_came_before_it_ran(serve: Any, tmp_path: Path) -> None:
    from mowerwatch.sources.foxglove import ServerStatus

    srv = serve(SAMPLES / "lift_front_driving.bag")
    source = open_foxglove(srv.url)
    source.client.early.append(ServerStatus(1, "topic /odom is not published"))
    run = run_live(srv, source, tmp_path, "live.bag")
    assert any("server: topic /odom is not published" in ln for ln in run.extra["lines"])
