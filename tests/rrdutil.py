"""Read a mowerwatch ``.rrd`` back with Rerun's own reader (``rerun.chunk.RrdReader``).

Shared by the sink tests and the end-to-end tests. Every function takes the path of an
``.rrd`` (or a :class:`Recording` already loaded, to read the file once).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from rerun.chunk import RrdReader

from mowerwatch.sinks.rerun_sink import GENERAL_PROPERTY, TIMELINE
from tests.processes import run_group

PROPERTIES_PREFIX = "/__properties"


@dataclass(frozen=True)
class Recording:
    """The chunks of the first recording store of an ``.rrd`` and its blueprint chunks."""

    path: Path
    chunks: list[tuple[str, bool, pa.RecordBatch]]
    """(entity path, is_static, record batch) per chunk, in file order."""
    blueprint_chunks: list[tuple[str, pa.RecordBatch]]


def load(path: Path | Recording) -> Recording:
    """Read every chunk of ``path`` (a no-op for an already loaded recording)."""
    if isinstance(path, Recording):
        return path
    reader = RrdReader(path)
    chunks = [(c.entity_path, c.is_static, c.to_record_batch()) for c in reader.stream()]
    bp: list[tuple[str, pa.RecordBatch]] = []
    for store in reader.blueprints():
        bp.extend((c.entity_path, c.to_record_batch()) for c in reader.stream(store=store))
    return Recording(Path(path), chunks, bp)


def entity_row_counts(path: Path | Recording) -> dict[str, int]:
    """Temporal rows per entity path (static styling and properties not counted)."""
    counts: dict[str, int] = defaultdict(int)
    for entity, static, batch in load(path).chunks:
        if not static:
            counts[entity] += batch.num_rows
    return dict(counts)


def _temporal(path: Path | Recording, entity: str, column: str) -> list[pa.RecordBatch]:
    return [
        b
        for e, static, b in load(path).chunks
        if e == entity and not static and column in b.schema.names
    ]


def _times_ns(batches: list[pa.RecordBatch]) -> npt.NDArray[np.int64]:
    if not batches:
        return np.empty(0, dtype=np.int64)
    return np.concatenate(
        [b.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) for b in batches]
    ).astype(np.int64)


def scalar_column(
    path: Path | Recording, entity: str
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """(t_ns, values) of a Scalars entity, sorted by time; values shape (n, n_series)."""
    batches = _temporal(path, entity, "Scalars:scalars")
    t = _times_ns(batches)
    if not batches:
        return t, np.empty((0, 0))
    rows = [
        np.asarray(v, dtype=np.float64)
        for b in batches
        for v in b.column("Scalars:scalars").to_pylist()
    ]
    values = np.vstack([np.atleast_1d(r) for r in rows])
    order = np.argsort(t, kind="stable")
    return t[order], values[order]


def _strings(path: Path | Recording, entity: str, column: str) -> list[tuple[int, str]]:
    batches = _temporal(path, entity, column)
    t = _times_ns(batches)
    vals = [(v[0] if v else "") for b in batches for v in b.column(column).to_pylist()]
    return sorted(zip(t.tolist(), vals, strict=True), key=lambda p: p[0])


def state_changes(path: Path | Recording, entity: str) -> list[tuple[int, str]]:
    """(t_ns, state) of every StateChange row of an entity, in time order."""
    return _strings(path, entity, "StateChange:state")


def text_log(path: Path | Recording, entity: str) -> list[tuple[int, str, str]]:
    """(t_ns, level, text) of every TextLog row of an entity, in time order."""
    texts = _strings(path, entity, "TextLog:text")
    levels = _strings(path, entity, "TextLog:level")
    return [(t, lv, tx) for (t, tx), (_, lv) in zip(texts, levels, strict=True)]


def properties(path: Path | Recording) -> dict[str, str]:
    """Recording properties flattened back to the dict handed to ``RerunSink.begin``.

    Also holds the recording name under ``RecordingInfo:name``.
    """
    out: dict[str, str] = {}
    for entity, _, batch in load(path).chunks:
        if not entity.startswith(PROPERTIES_PREFIX):
            continue
        prop = entity[len(PROPERTIES_PREFIX) :].lstrip("/")
        for name in batch.schema.names:
            if name.startswith("rerun.controls"):
                continue
            value = batch.column(name).to_pylist()[-1]
            value = value[0] if isinstance(value, list) and value else value
            if not prop or prop == GENERAL_PROPERTY:
                out[name] = str(value)
            else:
                out[f"{prop}.{name}"] = str(value)
    return out


def blueprint_view_names(path: Path | Recording) -> list[str]:
    """Display names of the views in the blueprint embedded in the recording."""
    names: list[str] = []
    for _, batch in load(path).blueprint_chunks:
        if "ViewBlueprint:display_name" in batch.schema.names:
            names.extend(v[0] for v in batch.column("ViewBlueprint:display_name").to_pylist() if v)
    return names


def rerun_cli() -> str:
    """Path of the ``rerun`` command next to the running Python (the venv's), else on PATH."""
    local = Path(sys.executable).with_name("rerun")
    if local.exists():
        return str(local)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun command is not installed")
    return found


def verify(path: Path) -> subprocess.CompletedProcess[str]:
    """Run ``rerun rrd verify <path>``; the result's returncode is 0 when the file is valid."""
    return run_group([rerun_cli(), "rrd", "verify", str(path)], timeout_s=60)
