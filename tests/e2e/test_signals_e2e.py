"""End to end: SIGTERM / SIGINT during a replay leave a valid recording and a report marked
interrupted, exit 143 / 130 (the real entry point in a subprocess)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from mowerwatch.sim.writer import write_log as write_sim_log
from tests import rrdutil

MOWERWATCH = str(Path(sys.executable).with_name("mowerwatch"))


@pytest.fixture(scope="module")
def long_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "long.bag"
    write_sim_log(path, "fault_free_mixed", 600.0, seed=1)
    return path


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_mid_replay_leaves_a_valid_recording_and_an_interrupted_report(
    long_bag: Path,
    tmp_path: Path,
    sig: signal.Signals,
    code: int,
    start_process: Callable[..., subprocess.Popen[str]],
) -> None:
    rrd, report = tmp_path / "out.rrd", tmp_path / "report.json"
    partial = tmp_path / ".out.rrd.partial"
    proc = start_process(  # ended with its process group when the test ends, pass or fail
        [MOWERWATCH, "replay", str(long_bag), "--save", str(rrd), "--report", str(report)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (partial.exists() and partial.stat().st_size > 2_000_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stdout + stderr
    rep = json.loads(report.read_text())
    assert rep["interrupted"] == sig.name
    imu = next(s for s in rep["streams"] if s["group"] == "imu")
    assert 0 < imu["accepted"] < 600 * 180  # stopped part-way
    assert rrdutil.entity_row_counts(rrd)["/signals/imu/accel"] == imu["accepted"]
    assert rrdutil.verify(rrd).returncode == 0
    assert rrdutil.properties(rrd)["interrupted"] == sig.name
    assert not partial.exists()
