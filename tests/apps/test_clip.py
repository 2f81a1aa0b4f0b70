"""`mowerwatch clip`: a simulated log with a GPS topic (written with rosbags' own writers) is
clipped around an alarm; the bundle has every file, `clip.rrd` passes `rerun rrd verify`,
replaying `clip.mcap` with `config.toml` reproduces the alarm (same label, onset within one
sample), the GPS topic is left out, and the bundle stays under its size budget. Every alarm
of every detector in the shipped samples is reproduced by a clip that starts only the
declared warm-up before it. Bad input is one ERROR line, exit 2, and no bundle.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from mowerwatch.apps.clip import (
    METADATA_NAME,
    WARMUP_MARGIN_S,
    ClipError,
    ClipRequest,
    compare_alarms,
    declared_warmup_s,
    make_clip,
    parse_time,
    write_clip_mcap,
)
from mowerwatch.cli import get_app
from mowerwatch.engine.replay import ReplayResult
from mowerwatch.engine.setup import prepare_log_replay
from mowerwatch.sim.writer import write_log
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.truth import sidecar_path
from tests import rrdutil

runner = CliRunner()
SAMPLES = Path(__file__).resolve().parents[2] / "samples"
GPS_TOPIC = "/gps/fix"
BUNDLE_FILES = {"clip.mcap", "clip.rrd", "config.toml", "report.json", "README.md", "alarm.png"}
BUDGET_BYTES_PER_S = 150_000
"""Size budget of a bundle per second of clip (window + warm-up) of the default layout:
30 s of window is then at most ~6 MB ("a few MB")."""


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(get_app(), list(args))
    return result.exit_code, result.stdout, result.stderr


def _with_gps(plain: Path, path: Path) -> None:
    """Copy a bag and add a 5 Hz sensor_msgs/NavSatFix topic (a topic no profile maps)."""
    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    with Reader(plain) as rd, Writer(path) as wr:
        conns = {
            c.id: wr.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in rd.connections
        }
        gps = wr.add_connection(GPS_TOPIC, "sensor_msgs/msg/NavSatFix", typestore=store)
        t_gps = rd.start_time
        for c, log_ns, data in rd.messages():
            while t_gps <= log_ns:
                stamp = t["builtin_interfaces/msg/Time"](sec=t_gps // 10**9, nanosec=t_gps % 10**9)
                fix = t["sensor_msgs/msg/NavSatFix"](
                    header=t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="gps"),
                    status=t["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                    latitude=58.41,
                    longitude=15.62,
                    altitude=80.0,
                    position_covariance=np.zeros(9),
                    position_covariance_type=0,
                )
                wr.write(gps, t_gps, store.serialize_ros1(fix, "sensor_msgs/msg/NavSatFix"))
                t_gps += 200_000_000
            wr.write(conns[c.id], log_ns, data)


@pytest.fixture(scope="module")
def gps_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """50 s of lift_front_driving (two lifts, at ~9 s and ~32 s) plus a GPS topic."""
    folder = tmp_path_factory.mktemp("log")
    plain = folder / "plain.bag"
    write_log(plain, "lift_front_driving", 50.0, seed=1)
    path = folder / "field.bag"
    _with_gps(plain, path)
    return path


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 s of lift_front_driving (one lift at ~8 s): cheap to replay for bad-input tests."""
    path = tmp_path_factory.mktemp("small") / "small.bag"
    write_log(path, "lift_front_driving", 10.0, seed=1)
    return path


@pytest.fixture(scope="module")
def original(gps_log: Path) -> ReplayResult:
    return prepare_log_replay(gps_log).run()


@pytest.fixture(scope="module")
def bundle(gps_log: Path, original: ReplayResult, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The clip of the last combined alarm (its window starts well after the log's start)."""
    assert len(original.alarms) >= 2, "the fixture log should have a later alarm"
    out = tmp_path_factory.mktemp("bundles") / "bug-1"
    n = len(original.alarms)
    code, stdout, stderr = run("clip", str(gps_log), "--alarm", str(n), "--out", str(out))
    assert code == 0, stderr
    assert "reproduces it" in stdout
    return out


def _replay(path: Path, config: Path) -> tuple[ReplayResult, MemorySink]:
    from mowerwatch.config import load_config

    mem = MemorySink()
    result = prepare_log_replay(path, config=load_config(config)).run(mem)
    return result, mem


def _onset_samples(mem: MemorySink, names: list[str], a_ns: int, b_ns: int) -> int:
    t = np.unique(np.concatenate([mem.output(n).t_ns for n in names]))
    i, j = np.searchsorted(t, [a_ns, b_ns])
    return abs(int(i) - int(j))


# --------------------------------------------------------------------------- the bundle


def test_bundle_has_every_file(bundle: Path) -> None:
    assert {p.name for p in bundle.iterdir()} == BUNDLE_FILES
    assert all((bundle / f).stat().st_size > 0 for f in BUNDLE_FILES)


def test_clip_rrd_passes_rerun_rrd_verify(bundle: Path) -> None:
    done = rrdutil.verify(bundle / "clip.rrd")
    assert done.returncode == 0, done.stderr + done.stdout


def test_replaying_clip_mcap_reproduces_the_alarm(bundle: Path, original: ReplayResult) -> None:
    target = original.alarms[-1]
    result, mem = _replay(bundle / "clip.mcap", bundle / "config.toml")
    same = [a for a in result.alarms if a.fault == target.fault]
    assert same, f"no {target.fault} alarm in the clip's replay: {result.alarms}"
    names = [n for n, d in result.detectors.items() if d.in_combined]
    best = min(_onset_samples(mem, names, a.start_ns, target.start_ns) for a in same)
    assert best <= 1


def test_clip_starts_after_the_log_start_by_the_warm_up(
    bundle: Path, original: ReplayResult
) -> None:
    report = json.loads((bundle / "report.json").read_text())
    assert original.t_start_ns is not None
    clip = report["clip"]
    assert clip["clip_start_ns"] > original.t_start_ns  # a real cut, not the whole log
    assert clip["window_start_ns"] - clip["clip_start_ns"] == round(clip["warmup_s"] * 1e9)
    assert report["input"]["start_ns"] >= clip["clip_start_ns"] - 1_000_000_000


def test_gps_topic_is_left_out_and_counted(bundle: Path, gps_log: Path) -> None:
    with (bundle / "clip.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert GPS_TOPIC not in topics
    assert {"/imu/data", "/wheels/state", "/cmd_vel"} <= topics
    report = json.loads((bundle / "report.json").read_text())
    assert report["clip"]["left_out_topics"] == {GPS_TOPIC: 250}
    assert GPS_TOPIC in (bundle / "README.md").read_text()


def test_clip_mcap_keeps_ros1_bytes_definitions_zstd_and_metadata(
    bundle: Path, gps_log: Path
) -> None:
    with Reader(gps_log) as rd:
        by_time = {
            (c.topic, t): bytes(d) for c, t, d in rd.messages() if c.topic == "/wheels/state"
        }
        defs = {c.topic: c.msgdef.data for c in rd.connections}
    with (bundle / "clip.mcap").open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        assert reader.get_header().profile == "ros1"
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        schemas = {s.id: s for s in summary.schemas.values()}
        for ch in summary.channels.values():
            assert ch.message_encoding == "ros1"
            assert schemas[ch.schema_id].encoding == "ros1msg"
            assert schemas[ch.schema_id].data.decode() == defs[ch.topic]
        n = 0
        for _schema, channel, message in reader.iter_messages(topics=["/wheels/state"]):
            assert by_time[(channel.topic, message.log_time)] == message.data
            n += 1
        assert n > 0
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    from mowerwatch.sources.rawlog import open_raw

    raw = open_raw(bundle / "clip.mcap")  # ROS1 messages in MCAP: our reader, not rosbags'
    assert (raw.kind, raw.cdr) == ("ros1-mcap", False)
    assert {c.msgtype for c in raw.connections} >= {"sensor_msgs/msg/Imu"}
    raw.close()
    info = meta[METADATA_NAME]
    assert info["source_file"] == "field.bag"
    assert len(info["source_sha256"]) == 64
    assert int(info["source_start_ns"]) < int(info["clip_start_ns"])
    assert info["profile"] == "default"
    assert info["tool_version"]


def test_bundle_stays_under_its_size_budget(bundle: Path) -> None:
    report = json.loads((bundle / "report.json").read_text())
    span_s = (report["clip"]["window_end_ns"] - report["clip"]["clip_start_ns"]) / 1e9
    total = sum(p.stat().st_size for p in bundle.iterdir())
    assert total <= BUDGET_BYTES_PER_S * span_s, (total, span_s)


def test_recording_names_versions_source_and_settings(bundle: Path, gps_log: Path) -> None:
    props = rrdutil.properties(bundle / "clip.rrd")
    for key in ("python_version", "rerun_sdk_version", "rosbags_version", "platform"):
        assert props[key]
    assert props["command_line"].startswith("mowerwatch ")
    assert props["clip.source_file"] == gps_log.name
    assert len(props["clip.source_sha256"]) == 64
    assert props["profile"] == "default"
    assert any(k.startswith("detector.odometry_kf.") for k in props)


def test_recording_opens_on_the_window_with_the_alarm_selected(bundle: Path) -> None:
    from rerun.chunk import RrdReader

    report = json.loads((bundle / "report.json").read_text())
    w0, w1 = report["clip"]["window_start_ns"], report["clip"]["window_end_ns"]
    onset = report["clip"]["moment"]["t_ns"]
    reader = RrdReader(bundle / "clip.rrd")
    selections: list[Any] = []
    ranges: list[Any] = []
    assert len(list(reader.blueprints())) == 1  # the focused layout only
    for store in reader.blueprints():
        for c in reader.stream(store=store):
            b = c.to_record_batch()
            if "TimePanelBlueprint:time_selection" in b.schema.names:
                selections += b.column("TimePanelBlueprint:time_selection").to_pylist()
            if "TimeAxis:view_range" in b.schema.names:
                ranges += b.column("TimeAxis:view_range").to_pylist()
    assert len(selections) == 1 and selections[0][0]["min"] == onset
    assert ranges and all(r[0] == {"start": w0, "end": w1} for r in ranges)


def test_readme_says_what_happened_and_how_to_reproduce(bundle: Path) -> None:
    text = (bundle / "README.md").read_text()
    assert "lift_front" in text
    assert "statistic against threshold" in text
    assert "mowerwatch replay clip.mcap --config config.toml" in text
    assert "![signals and statistics around the moment](alarm.png)" in text


def test_include_topic_keeps_the_gps_and_zip_gives_one_file(gps_log: Path, tmp_path: Path) -> None:
    code, _, stderr = run(
        "clip", str(gps_log), "--at", "32", "--before", "2", "--after", "2",
        "--include-topic", GPS_TOPIC, "--out", str(tmp_path / "b"), "--zip",
    )  # fmt: skip
    assert code == 0, stderr
    assert [p.name for p in tmp_path.iterdir()] == ["b.zip"]
    with zipfile.ZipFile(tmp_path / "b.zip") as zf:
        assert {Path(n).name for n in zf.namelist()} == BUNDLE_FILES
        zf.extractall(tmp_path / "x")
    with (tmp_path / "x" / "b" / "clip.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert GPS_TOPIC in {c.topic for c in summary.channels.values()}


def test_clip_from_a_report_needs_no_second_replay_and_checks_log_and_config(
    gps_log: Path, tmp_path: Path
) -> None:
    cfg = tmp_path / "mower.toml"
    cfg.write_text("# tuned\n[odometry_kf]\nthreshold_scale = 0.9\n")
    rep = tmp_path / "report.json"
    code, _, stderr = run("replay", str(gps_log), "--config", str(cfg), "--report", str(rep))
    assert code == 0, stderr
    code, stdout, stderr = run(
        "clip", "--report", str(rep), "--config", str(cfg), "--alarm", "odometry_kf:1",
        "--before", "3", "--after", "1", "--out", str(tmp_path / "b"),
    )  # fmt: skip
    assert code == 0, stderr
    assert "reproduces it" in stdout
    assert (tmp_path / "b" / "config.toml").read_bytes() == cfg.read_bytes()
    clip_report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert clip_report["detectors"]["odometry_kf"]["settings"]["threshold_scale"] == 0.9
    code, _, stderr = run(
        "clip", "--report", str(rep), "--alarm", "1", "--out", str(tmp_path / "c")
    )  # the replay ran with mower.toml, this clip without it
    assert code == 2 and "other settings" in stderr and "--config" in stderr
    other = tmp_path / "other.bag"
    write_log(other, "lift_front_driving", 6.0, seed=9)
    code, _, stderr = run(
        "clip", str(other), "--report", str(rep), "--config", str(cfg), "--alarm", "1",
        "--out", str(tmp_path / "c"),
    )  # fmt: skip
    assert code == 2
    assert stderr.startswith("ERROR: ") and "sha256" in stderr
    assert not (tmp_path / "c").exists()


def test_truth_from_a_sidecar_goes_to_the_clips_sidecar(small_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "no_topic.bag"
    with Reader(small_log) as rd, Writer(log) as wr:
        conns = {
            c.id: wr.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in rd.connections
            if c.topic != "/mowerwatch/truth"
        }
        for c, t, data in rd.messages():
            if c.id in conns:
                wr.write(conns[c.id], t, data)
    shutil.copyfile(sidecar_path(small_log), sidecar_path(log))
    code, _, stderr = run("clip", str(log), "--alarm", "1", "--out", str(tmp_path / "b"))
    assert code == 0, stderr
    clip = tmp_path / "b" / "clip.mcap"
    assert sidecar_path(clip).exists()
    result = prepare_log_replay(clip).run()
    assert [e.kind for e in result.truth] == ["lift_front"]


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--at", "999"], "outside the log"),
        (["--at", "-5"], "outside the log"),
        (["--at", "yesterday"], "not a time"),
        (["--alarm", "99"], "combined alarms"),
        (["--alarm", "standstill:1"], "standstill alarm"),
        (["--alarm", "nosuch:1"], "no detector"),
        (["--alarm", "0"], "from 1"),
        (["--alarm", "1", "--at", "3"], "exactly one"),
        (["--alarm", "1", "--include-topic", "/camera"], "--include-topic"),
        (["--alarm", "1", "--before", "-1"], "--before"),
    ],
)
def test_bad_input_is_one_error_line_exit_2_and_no_bundle(
    small_log: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    out = tmp_path / "b"
    code, _, stderr = run("clip", str(small_log), *args, "--out", str(out))
    assert code == 2
    assert stderr.startswith("ERROR: ") and stderr.count("\n") == 1, stderr
    assert needle in stderr
    assert list(tmp_path.iterdir()) == []  # no bundle, no temp folder


def test_unreadable_log_is_one_error_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 40)
    code, _, stderr = run("clip", str(bad), "--at", "1", "--out", str(tmp_path / "b"))
    assert code == 2
    assert stderr.startswith("ERROR: ") and stderr.count("\n") == 1, stderr
    assert [p.name for p in tmp_path.iterdir()] == ["bad.bag"]


def test_existing_non_empty_output_is_refused_unless_force(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "b"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    args = ["clip", str(small_log), "--at", "5", "--before", "1", "--after", "1"]
    code, _, stderr = run(*args, "--out", str(out))
    assert code == 2 and "--force" in stderr
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    code, _, stderr = run(*args, "--out", str(out), "--force")
    assert code == 0, stderr
    assert {p.name for p in out.iterdir()} == BUNDLE_FILES
    assert [p.name for p in tmp_path.iterdir()] == ["b"]


def test_an_output_holding_the_input_is_refused_even_with_force(tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    folder.mkdir()
    log = folder / "small.bag"
    write_log(log, "lift_front_driving", 6.0, seed=1)
    code, _, stderr = run("clip", str(log), "--at", "3", "--out", str(folder), "--force")
    assert code == 2 and "holds the input" in stderr
    assert log.exists()


def test_time_is_seconds_iso_or_ns() -> None:
    t0 = 1_700_000_000_000_000_000
    assert parse_time("83.5", t0) == t0 + 83_500_000_000
    assert parse_time("83:20", t0) == t0 + 5_000_000_000_000
    assert parse_time("1:23:20.5", t0) == t0 + 5_000_500_000_000
    assert parse_time("1700000009111111111", t0) == 1_700_000_009_111_111_111
    assert parse_time("1700000009111111111ns", t0) == 1_700_000_009_111_111_111
    assert parse_time("2023-11-14T22:13:29.5Z", t0) == 1_700_000_009_500_000_000
    assert parse_time("2023-11-14T22:13:29.5", t0) == 1_700_000_009_500_000_000
    with pytest.raises(ClipError):
        parse_time("soon", t0)


# --------------------------------------------------------------------------- warm-up


KNOWN_NEEDS_MORE_WARMUP = {
    ("lift_whole_standing.bag", "odometry_kf", 3),
    ("lift_whole_standing.bag", "odometry_kf", 5),
}
"""Alarms that a clip starting the declared warm-up before them does not reproduce. Both
are odometry_kf alarms during a long standstill: its bias is learned at the start of a
standstill, so its state depends on where the standstill began, however long ago (measured
when they were alarms 3 and 2: the one at 18.06 s comes back only from the log's start, the
one at 13.44 s from a 5 s warm-up but not from 12 s). They are alarms 5 and 3 since
odometry_kf skips its wheel update in free fall, which splits the lift's first alarm in two
(9.33 s and 9.72 s) and the put-down's (13.44 s and 13.61 s).
The clip's fallback (doubling the warm-up up to the log's start) must reproduce them."""


def test_declared_warm_up_reproduces_every_detector_alarm_of_the_samples(
    tmp_path: Path,
) -> None:
    """Each alarm is clipped 1 s before its onset plus the declared warm-up and margin
    (no doubling): the clip's replay must give the same label with an onset within one
    sample, except the known cases, which ``make_clip``'s fallback must then reproduce."""
    failures: list[str] = []
    missed: list[tuple[str, str, int]] = []
    cut = 0
    cases = 0
    for log in sorted([*SAMPLES.glob("*.bag"), *SAMPLES.glob("*.mcap")]):
        prep = prepare_log_replay(log)
        result = prep.run()
        assert result.t_start_ns is not None and result.t_end_ns is not None
        topics = {t for ts in prep.source.group_topics.values() for t in ts}
        warmup_s = max(declared_warmup_s(d) for d in prep.detectors) + WARMUP_MARGIN_S
        for name, alarms in result.detector_alarms.items():
            for k, alarm in enumerate(alarms, 1):
                cases += 1
                start = max(result.t_start_ns, alarm.start_ns - round((1.0 + warmup_s) * 1e9))
                cut += start > result.t_start_ns
                end = min(result.t_end_ns, alarm.start_ns + 1_000_000_000)
                clip = tmp_path / f"{log.stem}_{name}_{k}.mcap"
                write_clip_mcap(log, clip, topics, start, end, {})
                mem = MemorySink()
                clip_result = prepare_log_replay(clip).run(mem)
                (rep,) = compare_alarms(
                    [], {name: [alarm]}, clip_result, mem, (alarm.start_ns, alarm.start_ns)
                )
                if rep.ok:
                    continue
                missed.append((log.name, name, k))
                if (log.name, name, k) not in KNOWN_NEEDS_MORE_WARMUP:
                    failures.append(
                        f"{log.name} {name}:{k} {alarm.fault} at "
                        f"{(alarm.start_ns - result.t_start_ns) / 1e9:.3f} s: clip gave "
                        f"{rep.clip} ({rep.onset_samples} samples apart)"
                    )
    assert cases >= 20
    # with the declared warm-ups (1-5 s) most clips start after the log's start; with the
    # conservative default for undeclared ones (10 s) fewer do, but never none
    assert cut >= 1, "every clip started at the log's start: the test would prove nothing"
    assert not failures, "needs more warm-up than declared:\n" + "\n".join(failures)
    for log_name, name, k in missed:  # the fallback reproduces the known cases
        res = make_clip(
            ClipRequest(
                out=tmp_path / f"b_{name}_{k}",
                log=SAMPLES / log_name,
                alarm=f"{name}:{k}",
                before_s=1.0,
                after_s=1.0,
                picture=False,
            )
        )
        assert res.reproduced, (log_name, name, k, res.warnings)
