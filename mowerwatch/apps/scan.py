"""Scan many logs into a Parquet index of every alarm (the library behind ``mowerwatch scan``).

The work is one picklable function per log, :func:`scan_log`, handed to any
:class:`concurrent.futures.Executor`: a local process pool, a Dask cluster
(``Client(address).get_executor()``) or Ray (:class:`RayExecutor`); :func:`scan` is the
same for all of them.

The index is a folder of Parquet files (see the README, "Scanning a fleet's logs")::

    INDEX_DIR/logs/part-<utc>-<run>-<n>.parquet     one row per log
    INDEX_DIR/alarms/part-<utc>-<run>-<n>.parquet   one row per combined alarm

A batch of finished logs is one part in each folder, each written to a hidden temporary file
and moved into place with :func:`os.replace`; the alarms part first, the logs part last, so
a log is in the index once its logs part exists (an alarms part without its logs part, left
by a crash, is removed on the next scan and ignored by :func:`read_index`). Rows are only
appended: a log scanned again with another config or tool version gets a new row, and
:func:`read_index` keeps the newest row per path.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import resource
import signal
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mowerwatch import __version__
from mowerwatch.errors import ConfigError, LogReadError, MowerwatchError

if TYPE_CHECKING:
    import pyarrow as pa

    from mowerwatch.alarms import AlarmInterval
    from mowerwatch.apps.replay_file import FileReplay
    from mowerwatch.detectors.base import DetectorOutput
    from mowerwatch.signals import Group, GroupChunk, I8Array, I64Array
    from mowerwatch.sinks.base import DetectorInfo, StreamIssues
    from mowerwatch.truth import TruthEvent

INDEX_SCHEMA = "mowerwatch.index/1"
"""Stored in every part's Parquet metadata (key ``mowerwatch.index``); columns are only
ever added, never renamed."""

LOG_SUFFIXES = (".bag", ".mcap")
_UTC_FROM_NS = 946_684_800_000_000_000
"""Log clocks before 2000-01-01 are not wall time (simulation time): no UTC column then."""


# ---------------------------------------------------------------------------------------------
# what to scan


def _is_ros2_folder(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _logs_under(path: Path) -> Iterator[Path]:
    if path.is_file():
        yield path
        return
    if _is_ros2_folder(path):
        yield path
        return
    for root, dirs, files in os.walk(path):
        here = Path(root)
        bags = sorted(d for d in dirs if _is_ros2_folder(here / d))
        for d in bags:
            yield here / d
        dirs[:] = sorted(d for d in dirs if d not in bags and not d.startswith("."))
        for f in sorted(files):
            if f.endswith(LOG_SUFFIXES) and not f.startswith("."):
                yield here / f


def discover_logs(paths: Sequence[str | Path]) -> list[Path]:
    """Every log named by ``paths``: a file as it is, a folder searched for ``.bag`` and
    ``.mcap`` files and ROS 2 bag folders (a folder with ``metadata.yaml``), or a glob
    (``**`` for any depth). Absolute paths, sorted, each once. Raises LogReadError for a
    path that does not exist and a glob that matches nothing."""
    found: dict[Path, None] = {}
    for raw in paths:
        p = Path(raw).expanduser()
        if p.exists():
            targets = [p]
        elif glob.has_magic(str(raw)):
            targets = [Path(m) for m in sorted(glob.glob(str(p), recursive=True))]
            if not targets:
                raise LogReadError(f"{raw}: the pattern matches no file")
        else:
            raise LogReadError(f"{raw}: no such file or folder")
        for t in targets:
            for log in _logs_under(t):
                found.setdefault(log.resolve(), None)
    return sorted(found)


def file_stat(path: Path) -> tuple[int, int]:
    """(size in bytes, newest mtime in ns) of a log file or a ROS 2 bag folder's files."""
    if path.is_dir():
        files = [f.stat() for f in path.rglob("*") if f.is_file()]
        return sum(s.st_size for s in files), max((s.st_mtime_ns for s in files), default=0)
    st = path.stat()
    return st.st_size, st.st_mtime_ns


# ---------------------------------------------------------------------------------------------
# one log (runs in a worker)


@dataclass(frozen=True)
class ScanSettings:
    """What every log of a scan is replayed with; :attr:`config_hash` keys the resume."""

    config: dict[str, Any] | None = None
    config_path: str | None = None
    profile: str | None = None
    recordings_dir: str | None = None
    salvage: bool = False

    @property
    def config_hash(self) -> str:
        """16 hex digits of sha256 over the calibration tables, the profile (a profile file
        by its content) and ``salvage``: same hash, same result for the same log."""
        profile: str | None = self.profile
        if profile is not None and Path(profile).is_file():
            profile = "sha256:" + hashlib.sha256(Path(profile).read_bytes()).hexdigest()
        doc = {"config": self.config or {}, "profile": profile, "salvage": self.salvage}
        text = json.dumps(doc, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class LogTask:
    """One log to scan. ``known_sha256``: contents already in the index with these settings
    and this tool version (the worker skips a log whose hash is among them)."""

    path: str
    size_bytes: int
    mtime_ns: int
    settings: ScanSettings
    config_hash: str
    known_sha256: frozenset[str] = frozenset()


@dataclass
class LogOutcome:
    """What :func:`scan_log` returns: ``status`` is ``ok``, ``error`` or ``skipped`` (the
    content was in the index already); rows are plain Python values (the columns of
    :func:`index_schemas`)."""

    path: str
    status: str
    size_bytes: int
    duration_s: float = 0.0
    log_row: dict[str, Any] | None = None
    alarm_rows: list[dict[str, Any]] = field(default_factory=list)
    error: str | None = None


def _utc(t_ns: int | None) -> int | None:
    """A log-clock time as UTC microseconds (the index's timestamp unit), None if the clock
    is not wall time."""
    return t_ns // 1000 if t_ns is not None and t_ns >= _UTC_FROM_NS else None


def _max_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1 << 20) if sys.platform == "darwin" else rss / 1024.0


class AlarmProbe:
    """A Sink that keeps, per detector, its fault-code change points and its largest
    ``statistic / threshold`` ratio at every alarming instant (nothing else, so memory
    grows with alarm time, not log length)."""

    def __init__(self) -> None:
        self.changes: dict[str, tuple[list[int], list[int]]] = {}
        self.peaks: dict[str, list[tuple[I64Array, Any]]] = {}
        self._last: dict[str, int] = {}

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """Start empty for these detectors."""
        self.changes = {d.name: ([], []) for d in detectors}
        self.peaks = {d.name: [] for d in detectors}
        self._last = dict.fromkeys(self.changes, 0)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        """Keep the change points of the fault code and the ratio where it alarms."""
        if not len(out):
            return
        import numpy as np

        from mowerwatch.scoring import ratio_of

        codes = out.fault_code
        prev = np.concatenate([[self._last.get(name, 0)], codes[:-1]])
        ts, cs = self.changes.setdefault(name, ([], []))
        for i in np.flatnonzero(codes != prev):
            ts.append(int(out.t_ns[i]))
            cs.append(int(codes[i]))
        self._last[name] = int(codes[-1])
        on = codes > 0
        if on.any():
            self.peaks.setdefault(name, []).append((out.t_ns[on], ratio_of(out)[on]))

    def code_at(self, name: str, t_ns: int) -> int:
        """A detector's fault code in force at ``t_ns`` (0 before its first change)."""
        import bisect

        ts, cs = self.changes.get(name, ([], []))
        i = bisect.bisect_right(ts, t_ns)
        return cs[i - 1] if i else 0

    def peak(self, name: str, start_ns: int, end_ns: int) -> float | None:
        """Largest finite ratio of a detector's alarming instants in [start, end), or None."""
        import numpy as np

        best: float | None = None
        for t, r in self.peaks.get(name, []):
            m = (t >= start_ns) & (t < end_ns) & np.isfinite(r)
            if m.any():
                v = float(r[m].max())
                best = v if best is None else max(best, v)
        return best

    def log_inputs(self, chunk: GroupChunk) -> None:
        """Not needed."""

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        """Not needed (the result has the combined intervals)."""

    def log_issues(self, issues: StreamIssues) -> None:
        """Not needed (the result counts them)."""

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        """Not needed."""

    def log_truth(self, events: list[TruthEvent]) -> None:
        """Not needed (the result has them)."""

    def log_properties(self, properties: dict[str, str]) -> None:
        """Not needed."""

    def close(self) -> None:
        """Nothing to flush."""


def alarm_rows(fr: FileReplay, probe: AlarmProbe, log_row_id: str) -> list[dict[str, Any]]:
    """One row per combined alarm of a replay, with its lead detector, the detectors' own
    alarms that overlap it, and the peak ratio statistic / threshold inside it.

    The lead is found with the combiner's rule: the first detector in priority order whose
    own fault code at the alarm's start is the alarm's label; across a label change with no
    gap the previous lead keeps the lead if it carries the new label.
    """
    res = fr.result
    combined = [n for n, d in res.detectors.items() if d.in_combined]
    rows: list[dict[str, Any]] = []
    prev: AlarmInterval | None = None
    prev_lead: str | None = None
    from mowerwatch.signals import FAULT_CODES

    for k, a in enumerate(res.alarms):
        # the label the combined decision took at the start (before the isolation's class)
        code = FAULT_CODES.index(a.onset_fault or a.fault)
        cands = [n for n in combined if probe.code_at(n, a.start_ns) == code]
        lead: str | None
        if prev is not None and prev.end_ns == a.start_ns and prev_lead in cands:
            lead = prev_lead
        else:
            lead = cands[0] if cands else None
        own = [
            {"detector": n, "start_ns": d.start_ns, "end_ns": d.end_ns, "fault": d.fault}
            for n, ds in res.detector_alarms.items()
            for d in ds
            if (d.start_ns < a.end_ns and d.end_ns > a.start_ns) or d.start_ns == a.start_ns
        ]
        peaks = {n: probe.peak(n, a.start_ns, max(a.end_ns, a.start_ns + 1)) for n in combined}
        finite = {n: v for n, v in peaks.items() if v is not None}
        peak_det = max(finite, key=lambda n: finite[n]) if finite else None
        rows.append(
            {
                "log_row_id": log_row_id,
                "log_path": str(fr.report["input"]["path"]),
                "log_sha256": fr.sha256,
                "alarm_index": k,
                "start_ns": a.start_ns,
                "end_ns": a.end_ns,
                "start_utc": _utc(a.start_ns),
                "end_utc": _utc(a.end_ns),
                "duration_s": (a.end_ns - a.start_ns) * 1e-9,
                "fault": a.fault,
                "lead_detector": lead,
                "detectors": sorted({o["detector"] for o in own}),
                "detector_alarms": own,
                "peak_ratio": finite.get(peak_det) if peak_det else None,
                "peak_detector": peak_det,
            }
        )
        prev, prev_lead = a, lead
    return rows


def _log_row(
    task: LogTask,
    row_id: str,
    sha: str | None,
    wall_s: float,
    cpu_s: float,
    fr: FileReplay | None,
) -> dict[str, Any]:
    p = Path(task.path)
    row: dict[str, Any] = {
        "row_id": row_id,
        "path": task.path,
        "name": p.name,
        "sha256": sha,
        "size_bytes": task.size_bytes,
        "mtime_ns": task.mtime_ns,
        "status": "ok",
        "error": None,
        "error_kind": None,
        "profile": None,
        "calibration": task.settings.config_path,
        "config_hash": task.config_hash,
        "tool_version": __version__,
        "start_ns": None,
        "end_ns": None,
        "start_utc": None,
        "end_utc": None,
        "duration_s": 0.0,
        "messages": 0,
        "messages_by_topic": [],
        "rejected": 0,
        "rejected_by_reason": [],
        "gaps": 0,
        "restarts": 0,
        "warnings": [],
        "detectors": [],
        "skipped_detectors": [],
        "alarms": 0,
        "alarm_s": 0.0,
        "alarms_by_detector": [],
        "truth_events": 0,
        "recording": None,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "worker_max_rss_mib": _max_rss_mib(),
        "scanned_at": time.time_ns() // 1000,
    }
    if fr is None:
        return row
    res, rep = fr.result, fr.report
    rejected: dict[str, int] = {}
    for s in rep["streams"]:
        for reason, n in s["rejected"].items():
            rejected[reason] = rejected.get(reason, 0) + int(n)
    for t in rep["topics"]:
        for reason, n in t["rejected"].items():
            rejected[reason] = rejected.get(reason, 0) + int(n)
    row.update(
        profile=res.profile_name,
        start_ns=res.t_start_ns,
        end_ns=res.t_end_ns,
        start_utc=_utc(res.t_start_ns),
        end_utc=_utc(res.t_end_ns),
        duration_s=float(rep["input"]["duration_s"]),
        messages=sum(fr.message_counts.values()),
        messages_by_topic=sorted(fr.message_counts.items()),
        rejected=sum(rejected.values()),
        rejected_by_reason=sorted(rejected.items()),
        gaps=sum(int(s["gaps"]) for s in rep["streams"]),
        restarts=len({r.t_ns for r in res.restarts}),
        warnings=list(res.warnings),
        detectors=list(res.detectors),
        skipped_detectors=sorted(res.skipped.items()),
        alarms=len(res.alarms),
        alarm_s=sum(a.end_ns - a.start_ns for a in res.alarms) * 1e-9,
        alarms_by_detector=[(n, len(v)) for n, v in res.detector_alarms.items()],
        truth_events=len(res.truth),
        recording=rep["recording"],
    )
    return row


def _recording_path(settings: ScanSettings, path: Path, sha: str) -> Path | None:
    if settings.recordings_dir is None:
        return None
    folder = Path(settings.recordings_dir)
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"{path.stem}-{sha[:12]}.rrd"


def scan_log(task: LogTask) -> LogOutcome:
    """Replay one log and return its index rows; never raises for a bad log (its error is
    the row). A log whose sha256 is in ``task.known_sha256`` is skipped."""
    from mowerwatch.apps.replay_file import replay_file
    from mowerwatch.engine.replay import file_sha256

    t0, c0 = time.perf_counter(), time.process_time()
    path = Path(task.path)
    row_id = uuid.uuid4().hex
    sha: str | None = None
    try:
        sha = file_sha256(path)
        if sha in task.known_sha256:
            return LogOutcome(task.path, "skipped", task.size_bytes)
        probe = AlarmProbe()
        save = _recording_path(task.settings, path, sha)
        fr = replay_file(
            path,
            config=task.settings.config,
            config_path=Path(task.settings.config_path) if task.settings.config_path else None,
            profile=task.settings.profile,
            sha256=sha,
            save=save,
            sink=probe,
            salvage=task.settings.salvage,
        )
        if save is not None:
            from mowerwatch.outputs import atomic_write_text

            atomic_write_text(save.with_suffix(".json"), json.dumps(fr.report, indent=2) + "\n")
    except Exception as err:  # fault isolation: every failure is this log's row, not the scan's
        kind = type(err).__name__ if isinstance(err, MowerwatchError) else "internal"
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        if not isinstance(err, MowerwatchError | OSError):
            text = f"{type(err).__name__}: {text}"
        if isinstance(err, OSError):
            kind = "OSError"
        row = _log_row(task, row_id, sha, time.perf_counter() - t0, time.process_time() - c0, None)
        row.update(status="error", error=text, error_kind=kind)
        return LogOutcome(task.path, "error", task.size_bytes, log_row=row, error=text)
    row = _log_row(task, row_id, sha, time.perf_counter() - t0, time.process_time() - c0, fr)
    alarms = alarm_rows(fr, probe, row_id)
    for a in alarms:
        a["config_hash"] = task.config_hash
        a["tool_version"] = __version__
    return LogOutcome(task.path, "ok", task.size_bytes, row["duration_s"], row, alarms)


# ---------------------------------------------------------------------------------------------
# the index


def index_schemas() -> tuple[pa.Schema, pa.Schema]:
    """The Parquet schemas of the ``logs`` and ``alarms`` tables (see the README)."""
    import pyarrow as pa

    ts = pa.timestamp("us", tz="UTC")
    counts = pa.map_(pa.string(), pa.int64())
    meta: dict[bytes | str, bytes | str] = {"mowerwatch.index": INDEX_SCHEMA}
    log_cols: list[tuple[str, pa.DataType]] = [
        ("row_id", pa.string()),
        ("path", pa.string()),
        ("name", pa.string()),
        ("sha256", pa.string()),
        ("size_bytes", pa.int64()),
        ("mtime_ns", pa.int64()),
        ("status", pa.string()),
        ("error", pa.string()),
        ("error_kind", pa.string()),
        ("profile", pa.string()),
        ("calibration", pa.string()),
        ("config_hash", pa.string()),
        ("tool_version", pa.string()),
        ("start_ns", pa.int64()),
        ("end_ns", pa.int64()),
        ("start_utc", ts),
        ("end_utc", ts),
        ("duration_s", pa.float64()),
        ("messages", pa.int64()),
        ("messages_by_topic", counts),
        ("rejected", pa.int64()),
        ("rejected_by_reason", counts),
        ("gaps", pa.int64()),
        ("restarts", pa.int64()),
        ("warnings", pa.list_(pa.string())),
        ("detectors", pa.list_(pa.string())),
        ("skipped_detectors", pa.map_(pa.string(), pa.string())),
        ("alarms", pa.int64()),
        ("alarm_s", pa.float64()),
        ("alarms_by_detector", counts),
        ("truth_events", pa.int64()),
        ("recording", pa.string()),
        ("wall_s", pa.float64()),
        ("cpu_s", pa.float64()),
        ("worker", pa.string()),
        ("worker_max_rss_mib", pa.float64()),
        ("scanned_at", ts),
    ]
    logs = pa.schema(log_cols, metadata=meta)
    own = pa.struct(
        [
            ("detector", pa.string()),
            ("start_ns", pa.int64()),
            ("end_ns", pa.int64()),
            ("fault", pa.string()),
        ]
    )
    alarm_cols: list[tuple[str, pa.DataType]] = [
        ("log_row_id", pa.string()),
        ("log_path", pa.string()),
        ("log_sha256", pa.string()),
        ("config_hash", pa.string()),
        ("tool_version", pa.string()),
        ("alarm_index", pa.int64()),
        ("start_ns", pa.int64()),
        ("end_ns", pa.int64()),
        ("start_utc", ts),
        ("end_utc", ts),
        ("duration_s", pa.float64()),
        ("fault", pa.string()),
        ("lead_detector", pa.string()),
        ("detectors", pa.list_(pa.string())),
        ("detector_alarms", pa.list_(own)),
        ("peak_ratio", pa.float64()),
        ("peak_detector", pa.string()),
    ]
    alarms = pa.schema(alarm_cols, metadata=meta)
    return logs, alarms


LOGS_DIR = "logs"
ALARMS_DIR = "alarms"


class ScanIndex:
    """An index folder: committed parts, crash recovery, atomic batch writes."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._seq = 0
        self._stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        self._token = uuid.uuid4().hex[:8]  # two scans in one second never share a name

    @contextmanager
    def locked(self) -> Iterator[None]:
        """Hold the index's lock (``INDEX_DIR/.lock``) for a scan: a second scan into the
        same index is refused at once with a MowerwatchError."""
        import fcntl

        try:
            for kind in (LOGS_DIR, ALARMS_DIR):  # an empty index is a valid index
                (self.root / kind).mkdir(parents=True, exist_ok=True)
            fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise MowerwatchError(f"cannot write the index {self.root}: {err}") from err
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise MowerwatchError(
                    f"another scan is writing the index {self.root}; wait for it to finish"
                ) from None
            yield
        finally:
            os.close(fd)

    def parts(self, kind: str) -> list[Path]:
        """Committed part files of ``logs`` or ``alarms`` (hidden temporaries excluded)."""
        folder = self.root / kind
        return sorted(folder.glob("part-*.parquet")) if folder.is_dir() else []

    def recover(self) -> int:
        """Remove partial files and alarms parts without their logs part (a crash between
        the two writes); return how many files were removed."""
        removed = 0
        logs = {p.name for p in self.parts(LOGS_DIR)}
        for kind in (LOGS_DIR, ALARMS_DIR):
            folder = self.root / kind
            if folder.is_dir():
                for tmp in folder.glob(".part-*.partial"):
                    tmp.unlink(missing_ok=True)
                    removed += 1
        for p in self.parts(ALARMS_DIR):
            if p.name not in logs:
                p.unlink(missing_ok=True)
                removed += 1
        return removed

    def write_batch(self, log_rows: list[dict[str, Any]], alarm_rows: list[dict[str, Any]]) -> Path:
        """Write one batch of logs as one part in each folder, atomically; return the logs
        part. Raises MowerwatchError when the index folder cannot be written."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        logs_schema, alarms_schema = index_schemas()
        self._seq += 1
        name = f"part-{self._stamp}-{self._token}-{self._seq:05d}.parquet"
        from mowerwatch.outputs import AtomicOutput

        for kind, rows, schema in (
            (ALARMS_DIR, alarm_rows, alarms_schema),
            (LOGS_DIR, log_rows, logs_schema),
        ):
            table = pa.Table.from_pylist(rows, schema=schema)
            with AtomicOutput(self.root / kind / name) as partial:
                try:
                    pq.write_table(table, partial, compression="zstd")
                except OSError as err:
                    raise MowerwatchError(f"cannot write the index {self.root}: {err}") from err
        return self.root / LOGS_DIR / name

    def read(self, kind: str) -> pa.Table:
        """All committed rows of ``logs`` or ``alarms`` (alarms only of committed logs parts)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        logs_schema, alarms_schema = index_schemas()
        schema = logs_schema if kind == LOGS_DIR else alarms_schema
        parts = self.parts(kind)
        if kind == ALARMS_DIR:
            committed = {p.name for p in self.parts(LOGS_DIR)}
            parts = [p for p in parts if p.name in committed]
        if not parts:
            return schema.empty_table()
        try:
            tables = [pq.read_table(p) for p in parts]
            return pa.concat_tables(tables, promote_options="permissive")
        except (OSError, pa.ArrowException) as err:
            raise MowerwatchError(f"cannot read the index {self.root}: {err}") from err


def read_index(root: Path, *, latest: bool = True) -> tuple[pa.Table, pa.Table]:
    """(logs, alarms) of an index; with ``latest``, only the newest row per log path and the
    alarms of those rows. Raises MowerwatchError if ``root`` holds no index."""
    root = Path(root)
    if not (root / LOGS_DIR).is_dir():
        raise MowerwatchError(f"{root} is not a scan index (no {LOGS_DIR}/ folder)")
    import pyarrow as pa
    import pyarrow.compute as pc

    index = ScanIndex(root)
    logs, alarms = index.read(LOGS_DIR), index.read(ALARMS_DIR)
    if latest and logs.num_rows:
        newest: dict[str, tuple[int, int]] = {}
        for i, (p, t) in enumerate(
            zip(
                logs["path"].to_pylist(),
                logs["scanned_at"].cast(pa.int64()).to_pylist(),
                strict=True,
            )
        ):
            key, when = str(p), int(t or 0)
            if key not in newest or when >= newest[key][0]:
                newest[key] = (when, i)
        keep = sorted(i for _, i in newest.values())
        logs = logs.take(pa.array(keep, type=pa.int64()))
        alarms = alarms.filter(pc.is_in(alarms["log_row_id"], value_set=logs["row_id"]))
    return logs, alarms


# ---------------------------------------------------------------------------------------------
# executors


class RayExecutor(Executor):
    """A :class:`concurrent.futures.Executor` over Ray tasks (Ray 2.x has a multiprocessing
    Pool but no concurrent.futures executor): ``submit`` runs ``fn`` as a Ray task and
    returns the task's ``ObjectRef.future()``."""

    def __init__(self, address: str | None = None, *, num_cpus_per_task: float = 1.0) -> None:
        import ray

        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        self._ray = ray
        self._num_cpus = num_cpus_per_task
        self._remote: dict[Callable[..., Any], Any] = {}

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        """Run ``fn(*args, **kwargs)`` as a Ray task."""
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._ray.remote(num_cpus=self._num_cpus)(fn)
            self._remote[fn] = remote
        fut: Future[Any] = remote.remote(*args, **kwargs).future()
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Disconnect from Ray (a cluster keeps running)."""
        self._ray.shutdown()


class LocalPool(Executor):
    """A local pool of ``workers`` processes (forkserver; the workers leave SIGINT and
    SIGTERM to the parent), started at the first ``submit``: a scan with nothing to do
    starts no process."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: Executor | None = None

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        """Run ``fn(*args, **kwargs)`` in a worker process."""
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("forkserver"),
                initializer=_ignore_stop_signals,
            )
        return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop the pool (waiting for running work when ``wait``)."""
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)

    def terminate(self) -> None:
        """Cancel what has not started and end the worker processes now."""
        if self._pool is None:
            return
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
            proc.terminate()


def _ignore_stop_signals() -> None:
    """Pool worker initializer: Ctrl-C and SIGTERM go to the parent, which stops the scan
    cleanly (the workers finish their log; the parent terminates them if it must)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


@contextmanager
def open_executor(spec: str, jobs: int | None = None) -> Iterator[Executor]:
    """An executor for ``spec``: ``process`` (a local pool of ``jobs`` worker processes,
    default the core count), ``dask://HOST:PORT`` (a running Dask scheduler; needs the
    ``scan-dask`` extra), ``ray`` or ``ray://HOST:PORT`` (a local or running Ray cluster;
    needs ``scan-ray``). Raises ConfigError for an unknown spec or a missing extra."""
    if spec == "process":
        pool = LocalPool(jobs or os.cpu_count() or 1)
        try:
            yield pool
        except BaseException:
            pool.terminate()  # Ctrl-C again: do not wait for running logs (not in the index)
            raise
        else:
            pool.shutdown(wait=True)
    elif spec.startswith("dask://"):
        try:
            from dask.distributed import Client
        except ImportError as err:
            raise ConfigError(
                "--executor dask:// needs Dask: pip install 'mowerwatch[scan-dask]'"
            ) from err
        address = "tcp://" + spec[len("dask://") :]
        try:
            client = Client(address, timeout=30)  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as err:
            raise ConfigError(f"cannot reach the Dask scheduler at {address}: {err}") from err
        try:
            yield client.get_executor()  # type: ignore[no-untyped-call]
        finally:
            client.close()  # type: ignore[no-untyped-call]
    elif spec == "ray" or spec.startswith("ray://"):
        try:
            import ray  # noqa: F401
        except ImportError as err:
            raise ConfigError(
                "--executor ray needs Ray: pip install 'mowerwatch[scan-ray]'"
            ) from err
        ex = RayExecutor(None if spec == "ray" else spec)
        try:
            yield ex
        finally:
            ex.shutdown()
    else:
        raise ConfigError(
            f"unknown executor {spec!r}: use process, dask://HOST:PORT, ray or ray://HOST:PORT"
        )


# ---------------------------------------------------------------------------------------------
# the scan


@dataclass
class ScanStats:
    """How a scan went. ``log_s``: seconds of log time replayed; ``lost``: logs whose
    worker failed (not in the index; a later scan retries them)."""

    found: int = 0
    to_scan: int = 0
    bytes_to_scan: int = 0
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    lost: list[tuple[str, str]] = field(default_factory=list)
    log_s: float = 0.0
    bytes_done: int = 0
    alarms: int = 0
    wall_s: float = 0.0
    parts_written: int = 0
    interrupted: bool = False
    stop_reason: str | None = None
    """Set when a stop request (e.g. ``SIGINT``) came: nothing new starts, running logs
    finish and are written."""
    exit_code: int = 0
    """128 + the signal number when a second signal stopped the scan at once."""

    @property
    def done(self) -> int:
        """Logs finished so far (scanned, failed or found already in the index)."""
        return self.ok + self.failed + self.skipped


def plan_scan(
    logs: Iterable[Path], index: ScanIndex, settings: ScanSettings, *, retry_errors: bool = False
) -> tuple[list[LogTask], int]:
    """The tasks for the logs not yet in the index with these settings and this tool
    version, and how many were skipped by path, size and mtime without reading them."""
    logs_t = index.read(LOGS_DIR)
    key = settings.config_hash
    known: set[str] = set()
    seen: set[tuple[str, int, int]] = set()
    cols = ["path", "size_bytes", "mtime_ns", "sha256", "config_hash", "tool_version", "status"]
    for r in logs_t.select(cols).to_pylist():
        if r["config_hash"] != key or r["tool_version"] != __version__:
            continue
        if r["status"] == "error" and retry_errors:
            continue
        if r["sha256"]:
            known.add(r["sha256"])
        seen.add((r["path"], r["size_bytes"], r["mtime_ns"]))
    frozen = frozenset(known)
    tasks: list[LogTask] = []
    skipped = 0
    for p in logs:
        size, mtime = file_stat(p)
        if (str(p), size, mtime) in seen:
            skipped += 1
            continue
        tasks.append(LogTask(str(p), size, mtime, settings, key, frozen))
    return tasks, skipped


def scan(
    paths: Sequence[str | Path],
    out: Path,
    executor: Executor,
    settings: ScanSettings | None = None,
    *,
    retry_errors: bool = False,
    batch_logs: int = 16,
    batch_s: float = 30.0,
    progress: Callable[[ScanStats], None] | None = None,
    stop: Callable[[], str | None] | None = None,
) -> ScanStats:
    """Scan every log under ``paths`` into the index at ``out`` with ``executor``.

    Logs already in the index with the same content, settings and tool version are skipped
    (``retry_errors`` scans failed ones again). Finished logs are written every
    ``batch_logs`` logs or ``batch_s`` seconds, atomically. ``stop`` is asked twice a
    second; once it gives a reason (see :mod:`mowerwatch.stopping`) the logs not started
    are cancelled, the running ones finish and are written, and the scan returns with
    ``interrupted`` set. A KeyboardInterrupt (a second signal) writes what is finished and
    returns at once. ``progress`` is called with the stats after each log.
    """
    settings = settings or ScanSettings()
    t0 = time.perf_counter()
    logs = discover_logs(paths)
    index = ScanIndex(out)
    with index.locked():
        return _scan_locked(
            logs, index, executor, settings, retry_errors, batch_logs, batch_s, progress, stop, t0
        )


def _scan_locked(
    logs: list[Path],
    index: ScanIndex,
    executor: Executor,
    settings: ScanSettings,
    retry_errors: bool,
    batch_logs: int,
    batch_s: float,
    progress: Callable[[ScanStats], None] | None,
    stop: Callable[[], str | None] | None,
    t0: float,
) -> ScanStats:
    index.recover()
    tasks, skipped = plan_scan(logs, index, settings, retry_errors=retry_errors)
    stats = ScanStats(found=len(logs), to_scan=len(tasks), skipped=skipped)
    stats.bytes_to_scan = sum(t.size_bytes for t in tasks)
    if progress is not None:
        progress(stats)
    pending_logs: list[dict[str, Any]] = []
    pending_alarms: list[dict[str, Any]] = []
    last_flush = time.monotonic()

    def flush() -> None:
        nonlocal last_flush
        if pending_logs:
            index.write_batch(pending_logs, pending_alarms)
            stats.parts_written += 1
            pending_logs.clear()
            pending_alarms.clear()
        last_flush = time.monotonic()

    def take(fut: Future[LogOutcome], task: LogTask) -> None:
        try:
            outcome = fut.result()
        except Exception as err:  # the worker itself failed (died, lost, not picklable)
            stats.lost.append((task.path, f"{type(err).__name__}: {err}".splitlines()[0]))
            stats.bytes_done += task.size_bytes
            return
        stats.bytes_done += outcome.size_bytes
        if outcome.status == "skipped":
            stats.skipped += 1
            return
        assert outcome.log_row is not None
        pending_logs.append(outcome.log_row)
        pending_alarms.extend(outcome.alarm_rows)
        if outcome.status == "ok":
            stats.ok += 1
            stats.log_s += outcome.duration_s
            stats.alarms += len(outcome.alarm_rows)
        else:
            stats.failed += 1

    futures: dict[Future[LogOutcome], LogTask] = {}
    try:
        for task in tasks:
            futures[executor.submit(scan_log, task)] = task
        remaining = set(futures)
        while remaining:
            done, remaining = wait(remaining, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                if fut.cancelled():
                    continue
                take(fut, futures[fut])
                if len(pending_logs) >= batch_logs or time.monotonic() - last_flush >= batch_s:
                    flush()
                stats.wall_s = time.perf_counter() - t0
                if progress is not None:
                    progress(stats)
            reason = stop() if stop is not None and stats.stop_reason is None else None
            if reason is not None:
                stats.stop_reason = reason
                stats.interrupted = True
                for f in remaining:
                    f.cancel()  # those not started; running ones finish and are written
                remaining = {f for f in remaining if not f.cancelled()}
                if progress is not None:
                    progress(stats)
    except KeyboardInterrupt as err:
        stats.interrupted = True
        stats.exit_code = int(getattr(err, "exit_code", 130))
        for f in futures:
            f.cancel()
    finally:
        flush()
        stats.wall_s = time.perf_counter() - t0
    return stats


# ---------------------------------------------------------------------------------------------
# summary


@dataclass
class IndexSummary:
    """What ``scan --summary`` prints (newest row per log)."""

    logs_ok: int
    logs_failed: int
    log_h: float
    alarms: int
    by_fault: list[tuple[str, int, float]]
    """(fault, alarms, alarms per hour of log)"""
    by_log: list[tuple[str, float, int, float]]
    """(path, hours, alarms, alarms per hour), worst first"""
    failed: list[tuple[str, str]]
    """(path, error)"""
    tool_versions: list[str]
    config_hashes: list[str]


def summarize_index(root: Path) -> IndexSummary:
    """Alarms per hour by fault and by log, worst logs first, and the failed logs."""
    logs, alarms = read_index(root)
    rows = logs.select(["path", "status", "error", "duration_s", "alarms"]).to_pylist()
    ok = [r for r in rows if r["status"] == "ok"]
    hours = sum(r["duration_s"] for r in ok) / 3600.0
    faults: dict[str, int] = {}
    for f in alarms["fault"].to_pylist():
        faults[str(f)] = faults.get(str(f), 0) + 1

    def per_h(n: int) -> float:
        return n / hours if hours > 0 else 0.0

    by_fault = sorted(((f, n, per_h(n)) for f, n in faults.items()), key=lambda x: -x[1])
    by_log = []
    for r in ok:
        h = r["duration_s"] / 3600.0
        by_log.append((r["path"], h, r["alarms"], r["alarms"] / h if h > 0 else 0.0))
    by_log.sort(key=lambda x: (-x[3], -x[2], x[0]))
    failed = sorted((r["path"], r["error"] or "") for r in rows if r["status"] != "ok")
    return IndexSummary(
        logs_ok=len(ok),
        logs_failed=len(failed),
        log_h=hours,
        alarms=alarms.num_rows,
        by_fault=by_fault,
        by_log=by_log,
        failed=failed,
        tool_versions=sorted({str(v) for v in logs["tool_version"].to_pylist()}),
        config_hashes=sorted({str(v) for v in logs["config_hash"].to_pylist()}),
    )
