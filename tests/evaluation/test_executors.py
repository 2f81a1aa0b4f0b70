"""Runs and the exact tuning through any concurrent.futures Executor give the same results."""

from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from mowerwatch.errors import LogReadError
from mowerwatch.evaluation.runs import (
    LogRun,
    RunSpec,
    executor_scope,
    run_logs,
    thesis_settings,
)
from mowerwatch.evaluation.tuning import ExactChoice, tune_scales_exact
from mowerwatch.sim.writer import write_log

DETECTORS = ("pitch_current_static", "frequency")
"""Two quick detectors that raise false alarms on short logs at alpha = 5 %."""


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("executors")
    out = []
    for scenario, seed in (("fault_free_mixed", 1), ("fault_free_slopes", 2)):
        path = folder / f"{scenario}_s{seed}.bag"
        write_log(path, scenario, 25.0, seed)
        out.append(path)
    return out


def _spec(keep_series: bool = True) -> RunSpec:
    return RunSpec(names=DETECTORS, settings=thesis_settings(0.05), keep_series=keep_series)


def _same_runs(a: list[LogRun], b: list[LogRun]) -> None:
    assert [r.log for r in a] == [r.log for r in b]
    for ra, rb in zip(a, b, strict=True):
        assert (ra.t_start_ns, ra.t_end_ns, ra.truth, ra.driving) == (
            rb.t_start_ns,
            rb.t_end_ns,
            rb.truth,
            rb.driving,
        )
        assert ra.detector_alarms == rb.detector_alarms and ra.combined == rb.combined
        assert ra.series.keys() == rb.series.keys()
        for name, sa in ra.series.items():
            np.testing.assert_array_equal(sa.t_ns, rb.series[name].t_ns)
            np.testing.assert_array_equal(sa.ratio, rb.series[name].ratio)


def test_runs_are_the_same_in_this_process_in_threads_and_in_processes(
    logs: list[Path],
) -> None:
    inline = [run_logs([p], _spec())[0] for p in logs]  # one log: runs in this process
    assert any(r.detector_alarms[d] for r in inline for d in DETECTORS)  # not a silent test
    with ThreadPoolExecutor(2) as threads:
        _same_runs(inline, run_logs(logs, _spec(), executor=threads))
    with ProcessPoolExecutor(2) as processes:
        _same_runs(inline, run_logs(logs, _spec(), executor=processes))


def test_progress_callbacks_come_in_input_order(logs: list[Path]) -> None:
    submitted: list[tuple[int, int, str]] = []
    done: list[tuple[int, int, str]] = []
    with ThreadPoolExecutor(2) as threads:
        run_logs(
            logs,
            _spec(keep_series=False),
            executor=threads,
            on_submit=lambda i, n, p: submitted.append((i, n, p.name)),
            on_done=lambda i, n, r: done.append((i, n, r.log)),
        )
    expected = [(i, 2, p.name) for i, p in enumerate(logs, 1)]
    assert submitted == expected and done == expected


def _tune(executor: Executor, logs: list[Path]) -> dict[str, ExactChoice]:
    return tune_scales_exact(logs, 0.1, spec=_spec(), executor=executor)


def test_exact_tuning_gives_the_same_scales_through_threads_and_processes(
    logs: list[Path],
) -> None:
    with ThreadPoolExecutor(2) as threads:
        by_threads = _tune(threads, logs)
    with ProcessPoolExecutor(2) as processes:
        by_processes = _tune(processes, logs)
    assert set(by_threads) == set(DETECTORS)
    assert by_threads == by_processes
    # the search did re-run: some detector needed a raised threshold, found in several rounds
    assert any(c.scale > 1.0 and c.runs > 2 for c in by_threads.values())
    assert all(c.false_alarms == 0 for c in by_threads.values())  # 0.1/h over 50 s allows none


def test_an_error_in_a_worker_process_reaches_the_caller_with_its_type_and_message(
    tmp_path: Path, logs: list[Path]
) -> None:
    missing = tmp_path / "missing.bag"
    with ProcessPoolExecutor(2) as processes, pytest.raises(LogReadError, match=r"missing\.bag"):
        run_logs([logs[0], missing], _spec(keep_series=False), executor=processes)


def test_default_executor_is_a_process_pool_only_when_there_is_work_for_two(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    with executor_scope(None, 1) as one:
        assert one is None
    with executor_scope(None, 3) as many:
        assert isinstance(many, ProcessPoolExecutor) and many._max_workers == 3
    with ThreadPoolExecutor(1) as mine, executor_scope(mine, 5) as given:
        assert given is mine
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    with executor_scope(None, 3) as single_core:
        assert single_core is None


def test_the_default_pool_stops_at_the_first_error(
    tmp_path: Path, logs: list[Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    missing = tmp_path / "gone.bag"
    with pytest.raises(LogReadError, match=r"gone\.bag"):
        run_logs([missing, *logs], _spec(keep_series=False))
