"""End to end: `mowerwatch compare` on a simulated front lift.

Variant B (odometry_kf with a five times higher threshold) misses the lift that A (the
built-in settings) finds: the table, compare.json and the Markdown list exactly that
difference; the recording holds both variants' lanes with the rows of their own single
replays; --fail-if-worse exits 1 for B against A and 0 for A against itself; bad variants
are one ERROR line, exit 2, and no output file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.sim.writer import write_log as write_sim_log
from tests import rrdutil

runner = CliRunner()
DET = "odometry_kf"
A = f"A=default,detectors={DET}"
B = f"B=default,detectors={DET},{DET}.threshold_scale=5"


def run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(get_app(), list(args))
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "lift.bag"
    write_sim_log(path, "lift_front_driving", 20.0, seed=5)
    return path


@pytest.fixture(scope="module")
def compared(lift: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("cmp")
    rrd, rep, md = out / "cmp.rrd", out / "cmp.json", out / "cmp.md"
    code, stdout, stderr = run(
        "compare", str(lift), "-V", A, "-V", B, "--save", str(rrd), "--report", str(rep),
        "--markdown", str(md), "--fail-if-worse",
    )  # fmt: skip
    return {
        "code": code,
        "stdout": stdout,
        "stderr": stderr,
        "rrd": rrd,
        "report": json.loads(rep.read_text()),
        "markdown": md.read_text(),
        "out": out,
    }


def test_b_misses_the_lift_that_a_finds_and_that_is_the_only_difference(
    compared: dict[str, Any],
) -> None:
    rep = compared["report"]
    assert rep["schema"] == "mowerwatch.compare/1" and rep["baseline"] == "A"
    summary = {v["name"]: v["summary"] for v in rep["variants"]}
    assert summary["A"]["events"] == summary["B"]["events"] == 1
    assert summary["A"]["detected"] == 1 and summary["B"]["detected"] == 0
    a_alarms = rep["variants"][0]["logs"]["lift.bag"]["alarms"]
    assert a_alarms and not rep["variants"][1]["logs"]["lift.bag"]["alarms"]
    diffs = rep["differences"]
    # every alarm episode of A (merged as in scoring) is missing in B, nothing else differs
    assert diffs and all(d["variant"] == "B" and d["present"] == "only in baseline" for d in diffs)
    assert all(d["truth"].startswith("lift_front/driving at 7.00 s") for d in diffs)
    assert {round(d["start_s"], 3) for d in diffs} <= {round(a["start_s"], 3) for a in a_alarms}
    assert rep["variants"][1]["settings"][DET]["threshold_scale"] == 5.0
    assert rep["variants"][0]["settings"][DET]["threshold_scale"] == 1.0
    for text in (compared["stdout"], compared["markdown"]):
        assert text.count("only in baseline") == len(diffs)
        assert "only in B" not in text


def test_fail_if_worse_exits_1_for_b_against_a_and_0_for_a_against_itself(
    compared: dict[str, Any], lift: Path
) -> None:
    assert compared["code"] == 1, compared["stderr"]
    assert "worse: B detects 0 of 1 events" in compared["stdout"]
    code, stdout, stderr = run("compare", str(lift), "-V", A, "-V", "A2" + A[1:], "--fail-if-worse")
    assert code == 0, stderr
    assert "no alarm differs" in stdout


@pytest.fixture(scope="module")
def singles(lift: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A and B replayed on their own: A.rrd, A.json, B.rrd, B.json (B from a mower.toml)."""
    out = tmp_path_factory.mktemp("single")
    (out / "b.toml").write_text(f"[{DET}]\nthreshold_scale = 5.0\n")
    for name, extra in (("A", []), ("B", ["--config", str(out / "b.toml")])):
        code, _, stderr = run(
            "replay", str(lift), "-d", DET, "--save", str(out / f"{name}.rrd"),
            "--report", str(out / f"{name}.json"), *extra,
        )  # fmt: skip
        assert code == 0, stderr
    return {f"{n}.{e}": out / f"{n}.{e}" for n in "AB" for e in ("rrd", "json")}


def test_the_recording_holds_each_variant_with_the_rows_of_its_own_replay(
    compared: dict[str, Any], singles: dict[str, Path]
) -> None:
    rows = rrdutil.entity_row_counts(compared["rrd"])
    for name in "AB":
        own = rrdutil.entity_row_counts(singles[f"{name}.rrd"])
        mine = {
            k.replace(f"/variants/{name}", "", 1): n
            for k, n in rows.items()
            if k.startswith(f"/variants/{name}/") and not k.endswith(("/events", "/difference"))
        }
        theirs = {k: n for k, n in own.items() if k.startswith(("/detectors/", "/alarms"))}
        assert mine and mine == theirs
        for path in ("/signals/imu/accel", "/signals/wheels/speed", "/truth"):
            assert rows[path] == own[path]
    assert rrdutil.state_changes(compared["rrd"], "/variants/B/difference")
    names = rrdutil.blueprint_view_names(compared["rrd"])
    assert "A: alarms" in names and "B: alarms vs baseline" in names
    props = rrdutil.properties(compared["rrd"])
    assert any("variant.B" in k and "threshold_scale" in k for k in props), props


def test_two_reports_of_the_log_compare_like_the_replay(
    compared: dict[str, Any], singles: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "r.json"
    code, _, stderr = run(
        "compare", str(singles["A.json"]), str(singles["B.json"]), "--report", str(out),
        "--fail-if-worse",
    )  # fmt: skip
    assert code == 1, stderr
    rep = json.loads(out.read_text())
    assert [v["name"] for v in rep["variants"]] == ["A", "B"]
    replayed = compared["report"]
    key = ("present", "start_s", "end_s", "label", "baseline_label", "truth")
    assert [[d[k] for k in key] for d in rep["differences"]] == [
        [d[k] for k in key] for d in replayed["differences"]
    ]
    for mine, theirs in zip(rep["variants"], replayed["variants"], strict=True):
        assert mine["summary"] == theirs["summary"]
        assert mine["settings"] == theirs["settings"]


def test_reports_of_different_logs_are_refused(singles: dict[str, Path], tmp_path: Path) -> None:
    other = json.loads(singles["B.json"].read_text())
    other["input"]["sha256"] = "0" * 64
    (tmp_path / "other.json").write_text(json.dumps(other))
    code, _, stderr = run("compare", str(singles["A.json"]), str(tmp_path / "other.json"))
    assert code == 2 and stderr.startswith("ERROR: ") and "another log" in stderr
    assert len(stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("variants", "needle"),
    [
        (["A=default,nosuch=1"], "unknown variant key"),
        (["A=default", "A=default"], "two variants are named 'A'"),
        ([f"A=default,{DET}.no_such_setting=1"], "no setting 'no_such_setting'"),
        (["A=default,nosuch.threshold_scale=2"], "unknown detector 'nosuch'"),
        (["A=bad.toml"], "not valid TOML"),
        ([f"A=default,{DET}.threshold_scale=-1"], "threshold_scale"),
    ],
)
def test_a_bad_variant_is_one_error_line_exit_2_and_nothing_written(
    variants: list[str], needle: str, lift: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("[odometry_kf\nthreshold_scale = 2\n")
    args = ["compare", str(lift)]
    for v in variants:
        args += ["-V", v]
    code, stdout, stderr = run(*args, "--save", "c.rrd", "--report", "c.json", "--markdown", "c.md")
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("ERROR: ") and needle in lines[0], stderr
    assert "Traceback" not in stdout + stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_recorded_rows_do_not_depend_on_how_the_sink_cut_them_into_blocks(
    lift: Path, tmp_path: Path
) -> None:
    """So a variant's lanes equal its own replay's however many variants share the sink."""
    from mowerwatch.engine.replay import replay
    from mowerwatch.engine.setup import make_detectors
    from mowerwatch.sinks.rerun_sink import RerunSink
    from mowerwatch.sources.rosbag_source import open_log

    paths = []
    for flush_rows in (97, 10**9):
        source = open_log(lift)
        dets, skipped = make_detectors(source.available, None, None)
        path = tmp_path / f"f{flush_rows}.rrd"
        sink = RerunSink(recording_name="x", save=path, flush_rows=flush_rows, recording_id="r")
        replay(source, dets, sink, skipped=skipped, batch_rows=256)
        paths.append(path)
    small, whole = (rrdutil.entity_row_counts(p) for p in paths)
    assert small == whole
    code, stdout, stderr = run("diff", str(paths[0]), str(paths[1]))
    assert code == 0, stdout + stderr


def test_two_recordings_are_put_side_by_side_like_the_one_pass_comparison(
    compared: dict[str, Any], singles: dict[str, Path], tmp_path: Path
) -> None:
    both, rep = tmp_path / "both.rrd", tmp_path / "both.json"
    code, stdout, stderr = run(
        "compare", str(singles["A.rrd"]), str(singles["B.rrd"]), "--save", str(both),
        "--report", str(rep),
    )  # fmt: skip
    assert code == 0, stderr
    assert f"saved to {both}" in stdout
    # the same entities with the same rows as the recording of `compare LOG`
    assert rrdutil.entity_row_counts(both) == rrdutil.entity_row_counts(compared["rrd"])
    assert rrdutil.verify(both).returncode == 0
    props = rrdutil.properties(both)
    assert any(k.startswith("variant.B.detector.") and "threshold_scale" in k for k in props)
    key = ("present", "start_s", "end_s", "label", "baseline_label")
    replayed = compared["report"]["differences"]
    assert [[d[k] for k in key] for d in json.loads(rep.read_text())["differences"]] == [
        [d[k] for k in key] for d in replayed
    ]


def test_several_logs_get_one_recording_each_and_an_all_row(lift: Path, tmp_path: Path) -> None:
    other = tmp_path / "again.bag"
    other.write_bytes(lift.read_bytes())
    (tmp_path / "again.bag.truth.json").write_bytes(
        lift.with_name("lift.bag.truth.json").read_bytes()
    )
    save, rep = tmp_path / "cmp.rrd", tmp_path / "cmp.json"
    code, stdout, stderr = run(
        "compare", str(lift), str(other), "-V", A, "-V", B, "--save", str(save),
        "--report", str(rep),
    )  # fmt: skip
    assert code == 0, stderr
    for stem in ("lift", "again"):
        assert (tmp_path / f"cmp.{stem}.rrd").exists()
        assert f"saved to {tmp_path / f'cmp.{stem}.rrd'}" in stdout
    assert not save.exists()
    doc = json.loads(rep.read_text())
    b = doc["variants"][1]
    assert set(b["logs"]) == {"lift.bag", "again.bag"}
    assert b["summary"]["events"] == 2 and b["summary"]["detected"] == 0
    assert "│ all " in stdout


@pytest.mark.slow
def test_sigterm_mid_compare_leaves_valid_outputs_marked_interrupted(
    tmp_path: Path, start_process: Callable[..., subprocess.Popen[str]]
) -> None:
    log = tmp_path / "long.bag"
    write_sim_log(log, "fault_free_mixed", 600.0, seed=1)
    rrd, rep = tmp_path / "cmp.rrd", tmp_path / "cmp.json"
    partial = tmp_path / ".cmp.rrd.partial"
    proc = start_process(  # ended with its process group when the test ends
        [str(Path(sys.executable).with_name("mowerwatch")), "compare", str(log),
         "-V", "A=default", "-V", "B=default,standstill.threshold_scale=2",
         "--save", str(rrd), "--report", str(rep)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not (partial.exists() and partial.stat().st_size > 1_000_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stdout + stderr
    doc = json.loads(rep.read_text())
    assert doc["interrupted"] == "SIGTERM"
    assert 0 < doc["variants"][0]["summary"]["duration_s"] < 599
    assert rrdutil.verify(rrd).returncode == 0
    assert not partial.exists()


def test_intervals_from_a_recordings_lane_follow_its_isolation_decisions() -> None:
    """A lane that switches to the isolation's class at the decision time is one alarm with
    the class as its fault (as in report.json); an alarm that cleared before its decision
    gets the class too; a kept onset label stays."""
    from mowerwatch.apps.compare import intervals_from_lane

    s = 1_000_000_000
    lane = [
        (10 * s, "lift_back"),
        (10 * s + s // 5, "lift_front"),
        (11 * s, "none"),
        (20 * s, "collision"),
        (20 * s + s // 10, "none"),
        (30 * s, "wheel_slip"),
        (31 * s, "none"),
    ]
    head = "isolation 0.20 s after onset:"
    lines = [
        (10 * s + s // 5, f"{head} lift_front by set down (onset lift_back); a 1"),
        (20 * s + s // 5, f"{head} lift_side by roll (onset collision); a 1"),
        (30 * s + s // 5, f"{head} wheel_slip (kept) by no IMU (onset wheel_slip); a 1"),
    ]
    got = [
        (a.start_ns, a.end_ns, a.fault, a.onset_fault)
        for a in intervals_from_lane(lane, 40 * s, lines)
    ]
    assert got == [
        (10 * s, 11 * s, "lift_front", "lift_back"),
        (20 * s, 20 * s + s // 10, "lift_side", "collision"),
        (30 * s, 31 * s, "wheel_slip", None),
    ]  # fmt: skip
    plain = intervals_from_lane(lane, 40 * s)  # without the decisions: the lane as it is
    assert [a.fault for a in plain] == ["lift_back", "lift_front", "collision", "wheel_slip"]
