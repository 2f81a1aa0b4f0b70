"""`mowerwatch scan`: a folder of simulated logs (and two bad ones) -> a Parquet index.

The index must have a row per readable log and an error row per bad one, alarm rows equal
to each log's own `replay --report`, skip everything on a second run, survive Ctrl-C and a
crash between part writes, and be the same on a Dask cluster as on the local process pool.
"""

from __future__ import annotations

import json
import shutil
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from mowerwatch.apps import scan as app_scan
from mowerwatch.cli import get_app
from mowerwatch.sim.writer import write_log
from tests.processes import run_group

runner = CliRunner()

GOOD = {  # name -> (scenario, seconds, seed): short, but long enough for a labelled event
    "lift_front_standing.bag": ("lift_front_standing", 12.0, 3),
    "collision_driving.mcap": ("collision_driving", 12.0, 4),
    "quiet.bag": ("fault_free_flat", 4.0, 5),
}
BAD = ("truncated.bag", "notes.bag")
VOLATILE = {"row_id", "log_row_id", "wall_s", "cpu_s", "worker", "worker_max_rss_mib", "scanned_at"}


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(get_app(), list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fleet")
    for name, (scenario, seconds, seed) in GOOD.items():
        write_log(folder / name, scenario, seconds, seed)
    whole = (folder / "lift_front_standing.bag").read_bytes()
    (folder / "truncated.bag").write_bytes(whole[: len(whole) // 2])
    (folder / "notes.bag").write_text("not a bag, just notes from the test lawn\n")
    return folder


@pytest.fixture(scope="module")
def index(logs: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The fleet folder scanned by the real command with a pool of 2 worker processes (in a
    process of its own, so the pool's forkserver ends with it)."""
    out = tmp_path_factory.mktemp("index") / "idx"
    cmd = [sys.executable, "-c", "from mowerwatch.cli import main; main()"]
    done = run_group([*cmd, "scan", str(logs), "--out", str(out), "--jobs", "2"], timeout_s=300)
    assert done.returncode == 0, done.stderr
    return out, done.stdout


def rows(out: Path, kind: str) -> list[dict[str, Any]]:
    logs_t, alarms_t = app_scan.read_index(out)
    table = logs_t if kind == "logs" else alarms_t
    return table.to_pylist()


def by_name(out: Path) -> dict[str, dict[str, Any]]:
    return {r["name"]: r for r in rows(out, "logs")}


def comparable(out: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Index rows without what differs between runs (ids, timings, worker names)."""
    logs_t, alarms_t = app_scan.read_index(out)
    lr = [{k: v for k, v in r.items() if k not in VOLATILE} for r in logs_t.to_pylist()]
    ar = [{k: v for k, v in r.items() if k not in VOLATILE} for r in alarms_t.to_pylist()]
    lr.sort(key=lambda r: r["path"])
    ar.sort(key=lambda r: (r["log_path"], r["alarm_index"]))
    return lr, ar


def test_the_index_has_a_row_per_readable_log_and_an_error_row_per_bad_one(
    index: tuple[Path, str],
) -> None:
    out, stdout = index
    got = by_name(out)
    assert sorted(got) == sorted([*GOOD, *BAD])
    for name in GOOD:
        r = got[name]
        assert r["status"] == "ok" and r["error"] is None, r["error"]
        assert r["messages"] > 0 and r["duration_s"] > 3.0 and r["profile"] == "default"
        assert len(r["sha256"]) == 64 and r["tool_version"] and r["config_hash"]
        assert r["start_utc"] is not None and r["wall_s"] > 0
    assert "truncated or corrupt" in got["truncated.bag"]["error"]
    assert "not a ROS1 bag" in got["notes.bag"]["error"]
    for name in BAD:
        assert got[name]["status"] == "error" and got[name]["error_kind"] == "LogReadError"
        assert "\n" not in got[name]["error"]
    assert "scanned 3 log(s)" in stdout and "2 failed" in stdout


def test_alarm_rows_agree_with_each_logs_own_replay_report(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    out, _ = index
    got = by_name(out)
    alarms = rows(out, "alarms")
    total = 0
    for name in GOOD:
        report_path = tmp_path / f"{name}.json"
        code, _, stderr = run("replay", str(logs / name), "--report", str(report_path))
        assert code == 0, stderr
        report = json.loads(report_path.read_text())
        row = got[name]
        mine = sorted(
            (a for a in alarms if a["log_row_id"] == row["row_id"]), key=lambda a: a["alarm_index"]
        )
        assert [(a["start_ns"], a["end_ns"], a["fault"]) for a in mine] == [
            (a["start_ns"], a["end_ns"], a["fault"]) for a in report["alarms"]
        ]
        assert row["alarms"] == len(report["alarms"])
        assert dict(row["alarms_by_detector"]) == {
            n: len(d["alarms"]) for n, d in report["detectors"].items()
        }
        assert row["sha256"] == report["input"]["sha256"]
        assert row["start_ns"] == report["input"]["start_ns"]
        assert row["end_ns"] == report["input"]["end_ns"]
        assert dict(row["messages_by_topic"]) == report["input"]["messages"]
        for a in mine:  # every detector alarm listed is one of the report's own
            for d in a["detector_alarms"]:
                own = report["detectors"][d["detector"]]["alarms"]
                assert {k: d[k] for k in ("start_ns", "end_ns", "fault")} in own
            lead = report["detectors"][a["lead_detector"]]["alarms"]
            onset = report["alarms"][a["alarm_index"]].get("onset_fault", a["fault"])
            assert any(
                x["fault"] == onset and x["start_ns"] <= a["start_ns"] < x["end_ns"] for x in lead
            ), (name, a)
            assert a["peak_detector"] in report["detectors"]
            assert a["peak_ratio"] is not None and a["peak_ratio"] > 0
            assert a["start_utc"].timestamp() == pytest.approx(a["start_ns"] * 1e-9, abs=1e-6)
        total += len(mine)
    assert total >= 2, "the labelled logs should raise alarms"
    assert total == len(alarms)


def test_a_second_run_skips_every_log_and_says_so(logs: Path, index: tuple[Path, str]) -> None:
    out, _ = index
    before = sorted(p.name for p in (out / "logs").iterdir())
    code, stdout, stderr = run("scan", str(logs), "--out", str(out), "--jobs", "2")
    assert code == 0, stderr
    assert "nothing to do: all 5 log(s) are in the index already" in stdout
    assert sorted(p.name for p in (out / "logs").iterdir()) == before


def test_a_copied_or_touched_log_is_recognised_by_its_content(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    out = tmp_path / "idx"
    shutil.copytree(index[0], out)
    extra = tmp_path / "more"
    extra.mkdir()
    shutil.copy(logs / "quiet.bag", extra / "quiet_copy.bag")
    stats = app_scan.scan([logs, extra], out, ThreadPoolExecutor(1))
    assert (stats.to_scan, stats.skipped, stats.ok, stats.failed) == (1, 6, 0, 0)
    assert len(rows(out, "logs")) == 5


def test_ctrl_c_leaves_a_valid_index_of_the_logs_finished_and_a_rerun_goes_on(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    out = tmp_path / "idx"
    seen: list[int] = []

    def interrupt_after_two(stats: app_scan.ScanStats) -> None:
        seen.append(stats.done)
        if stats.ok + stats.failed == 2:
            raise KeyboardInterrupt

    stats = app_scan.scan(
        [logs], out, ThreadPoolExecutor(1), batch_logs=1, progress=interrupt_after_two
    )
    assert stats.interrupted and stats.ok + stats.failed == 2 and stats.exit_code == 130
    assert len(rows(out, "logs")) == 2
    for part in (out / "logs").glob("*.parquet"):
        pq.read_table(part)  # every committed file is whole
    assert not list(out.rglob(".*.partial"))
    again = app_scan.scan([logs], out, ThreadPoolExecutor(1))
    assert (again.skipped, again.ok + again.failed) == (2, 3)
    assert comparable(out) == comparable(index[0])


def test_a_stop_request_starts_no_more_logs_and_writes_the_running_ones(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    out = tmp_path / "idx"
    finished: list[int] = []

    def note(stats: app_scan.ScanStats) -> None:
        finished.append(stats.ok + stats.failed)

    def sigterm_after_first() -> str | None:
        return "SIGTERM" if finished and finished[-1] >= 1 else None

    with ThreadPoolExecutor(1) as ex:
        stats = app_scan.scan([logs], out, ex, progress=note, stop=sigterm_after_first)
    assert stats.interrupted and stats.stop_reason == "SIGTERM" and stats.exit_code == 0
    assert 1 <= stats.ok + stats.failed < 5
    assert len(rows(out, "logs")) == stats.ok + stats.failed  # the running one was kept
    with ThreadPoolExecutor(1) as ex:
        again = app_scan.scan([logs], out, ex)
    assert again.skipped == stats.ok + stats.failed and not again.interrupted
    assert comparable(out) == comparable(index[0])


def test_an_alarms_part_without_its_logs_part_is_ignored_and_removed(
    index: tuple[Path, str], tmp_path: Path
) -> None:
    out = tmp_path / "idx"
    shutil.copytree(index[0], out)
    part = next((out / "alarms").glob("part-*.parquet"))
    orphan = out / "alarms" / "part-29991231T000000-1-00001.parquet"
    shutil.copy(part, orphan)  # as if the scan died between the alarms and the logs write
    (out / "logs" / ".part-x.parquet.partial").write_bytes(b"half a file")
    assert comparable(out) == comparable(index[0])
    assert app_scan.ScanIndex(out).recover() == 2
    assert not orphan.exists() and comparable(out) == comparable(index[0])


def test_another_config_scans_again_and_the_summary_takes_the_newest_row(
    logs: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "one"
    folder.mkdir()
    shutil.copy(logs / "lift_front_standing.bag", folder / "a.bag")
    out = tmp_path / "idx"
    first = app_scan.scan([folder], out, ThreadPoolExecutor(1))
    cfg = {"standstill": {"threshold_scale": 50.0}}
    stricter = app_scan.ScanSettings(config=cfg, config_path="strict.toml")
    second = app_scan.scan([folder], out, ThreadPoolExecutor(1), stricter)
    assert (first.ok, second.ok, second.skipped) == (1, 1, 0)
    all_logs, _ = app_scan.read_index(out, latest=False)
    newest, _ = app_scan.read_index(out)
    assert all_logs.num_rows == 2 and newest.num_rows == 1
    assert newest["calibration"].to_pylist() == ["strict.toml"]
    assert len(set(all_logs["config_hash"].to_pylist())) == 2


def test_summary_prints_alarms_per_hour_by_fault_and_by_log_and_the_failed_logs(
    index: tuple[Path, str],
) -> None:
    out, _ = index
    code, stdout, stderr = run("scan", "--summary", str(out))
    assert code == 0, stderr
    summary = app_scan.summarize_index(out)
    alarms = rows(out, "alarms")
    assert summary.alarms == len(alarms) and summary.logs_ok == 3 and summary.logs_failed == 2
    hours = sum(r["duration_s"] for r in rows(out, "logs")) / 3600
    assert summary.log_h == pytest.approx(hours)
    for fault, n, per_h in summary.by_fault:
        assert n == sum(a["fault"] == fault for a in alarms)
        assert per_h == pytest.approx(n / hours)
        assert f"  {fault:<16} {n:>7}  {per_h:8.2f}/h" in stdout
    worst = summary.by_log[0]
    assert worst[3] == max(x[3] for x in summary.by_log) and worst[0] in stdout
    assert "failed logs: 2" in stdout and "truncated.bag" in stdout and "notes.bag" in stdout


def test_folders_globs_and_ros2_bag_folders_are_found(tmp_path: Path) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "x.bag").write_bytes(b"")
    (tmp_path / "a" / "x.bag.truth.json").write_text("{}")
    (tmp_path / "a" / "b" / "y.mcap").write_bytes(b"")
    ros2 = tmp_path / "a" / "run1"
    ros2.mkdir()
    (ros2 / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (ros2 / "run1_0.mcap").write_bytes(b"")
    found = app_scan.discover_logs([tmp_path / "a"])
    assert [p.relative_to(tmp_path).as_posix() for p in found] == [
        "a/b/y.mcap",
        "a/run1",
        "a/x.bag",
    ]
    assert app_scan.discover_logs([str(tmp_path / "**" / "*.mcap")]) == [
        (tmp_path / "a" / "b" / "y.mcap").resolve(),
        (ros2 / "run1_0.mcap").resolve(),
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["scan", "/no/such/folder", "--out", "x"], "no such file or folder"),
        (["scan", "/no/such/*.bag", "--out", "x"], "the pattern matches no file"),
        (["scan", "--summary", "/no/such/index"], "is not a scan index"),
        (["scan", "."], "--out INDEX_DIR is required"),
        (["scan", ".", "--out", "x", "--executor", "mpi"], "unknown executor"),
        (["scan", ".", "--out", "x", "--jobs", "0"], "--jobs must be >= 1"),
    ],
)
def test_bad_input_is_one_error_line_and_exit_2(args: list[str], message: str) -> None:
    code, _stdout, stderr = run(*args)
    assert code == 2
    assert stderr.startswith("ERROR: ") and message in stderr and stderr.count("\n") == 1


DASK_SCAN = """
import os, sys
from dask.distributed import LocalCluster
from mowerwatch.cli import main

if __name__ == "__main__":
    print(os.getpid(), flush=True)
    logs, out = sys.argv[1], sys.argv[2]
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        sys.argv = ["mowerwatch", "scan", logs, "--out", out, "--executor", f"dask://{address}"]
        main()
"""


def test_a_dask_local_cluster_gives_the_process_pool_index(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    pytest.importorskip("dask.distributed")
    script = tmp_path / "dask_scan.py"
    script.write_text(DASK_SCAN)
    out = tmp_path / "idx"
    # the cluster runs in a process of its own, ended as a group (no worker outlives it)
    done = run_group([sys.executable, str(script), str(logs), str(out)], timeout_s=300)
    assert done.returncode == 0, done.stderr
    client_pid = int(done.stdout.split()[0])
    workers = {r["worker"] for r in rows(out, "logs")}
    assert comparable(out) == comparable(index[0])
    assert all(int(w.rsplit(":", 1)[1]) != client_pid for w in workers)  # ran on the workers


def test_ray_gives_the_process_pool_index(
    logs: Path, index: tuple[Path, str], tmp_path: Path
) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        with app_scan.open_executor("ray") as ex:
            app_scan.scan([logs], tmp_path / "idx", ex)
    finally:
        ray.shutdown()
    assert comparable(tmp_path / "idx") == comparable(index[0])


def test_a_second_scan_into_an_index_being_written_is_refused(logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "idx"
    with app_scan.ScanIndex(out).locked():
        code, _, stderr = run("scan", str(logs / "quiet.bag"), "--out", str(out), "--jobs", "1")
    assert code == 2 and "another scan is writing the index" in stderr


def test_progress_shows_logs_hours_of_log_rate_and_time_left() -> None:
    import io

    from rich.console import Console

    from mowerwatch.cli.scan import _Progress

    buf = io.StringIO()
    bar = _Progress(Console(file=buf, width=160, force_terminal=True))
    stats = app_scan.ScanStats(found=6, to_scan=5, skipped=1, bytes_to_scan=1000)
    bar(stats)
    stats.ok, stats.failed, stats.log_s, stats.wall_s, stats.bytes_done = 2, 1, 7200.0, 36.0, 600
    bar(stats)
    text = bar.bar.get_renderable()
    console = Console(file=buf, width=160)
    console.print(text)
    shown = buf.getvalue()
    assert "3/5 logs (1 failed)" in shown and "2.00 h of log" in shown
    assert "200 h of log/h" in shown and "left" in shown


def test_a_log_with_a_data_gap_counts_its_restarts(tmp_path: Path) -> None:
    from tests.sources.bagutil import holed_copy

    folder = tmp_path / "gappy"
    folder.mkdir()
    plain = tmp_path / "plain.bag"
    write_log(plain, "fault_free_flat", 12.0, 6)
    holed_copy(plain, folder / "gappy.bag", "/imu/data", (5.0, 6.0))
    # in a process of its own, as the index fixture, so that the pool's workers end with it
    cmd = [sys.executable, "-c", "from mowerwatch.cli import main; main()"]
    args = ["scan", str(folder), "--out", str(tmp_path / "idx"), "--jobs", "1"]
    done = run_group([*cmd, *args], timeout_s=300)
    assert done.returncode == 0, done.stderr
    (row,) = rows(tmp_path / "idx", "logs")
    assert row["status"] == "ok" and row["restarts"] == 1 and row["gaps"] >= 1
    assert any("restarted" in w for w in row["warnings"])
