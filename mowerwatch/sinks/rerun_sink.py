"""The Rerun recording: every input signal, residual, statistic, threshold and alarm of a
replay on one timeline, plus the default blueprint that lays them out.

This is the only module of the package that imports ``rerun`` (pinned to the 0.41 series,
whose API moves every minor release: a move costs this one file).

Timeline: one timestamp timeline, :data:`TIMELINE` (``log_time``), in the log's own clock
(integer ns, normally since the Unix epoch). Rerun's automatic wall-clock ``log_time`` is
switched off, so the name only ever carries the log's clock.

Entity tree (see ``docs/recording.md``)::

    /signals/imu/accel            Scalars x,y,z   specific force, m/s^2
    /signals/imu/gyro             Scalars x,y,z   angular rate, rad/s
    /signals/imu/quat             Scalars w,x,y,z orientation quaternion
    /signals/wheels/speed         Scalars left,right  wheel angular speed, rad/s
    /signals/wheels/current       Scalars left,right  motor current, A
    /signals/cmd/linear           Scalar  commanded linear speed, m/s
    /signals/cmd/angular          Scalar  commanded turn rate, rad/s
    /detectors/<d>/residual/<r>   Scalar  residual r, unit named by its suffix
    /detectors/<d>/statistic/<s>  Scalar  test statistic s
    /detectors/<d>/threshold/<s>  Scalar  threshold of s (alarm when statistic > threshold)
    /detectors/<d>/alarm          StateChange  fault label of detector d, on transitions
    /detectors/combined/isolation TextLog  one line per isolation decision: class, rule of
                                           the signature table, evidence (docs/detectors.md)
    /alarms                       StateChange  combined decision, on transitions
    /truth                        StateChange  ground-truth fault label, on transitions
    /truth/events                 TextLog  one line per ground-truth event
    /events                       TextLog  alarm on/off, skipped detectors, damage (with level)
    /streams/<group>/issues       TextLog  one line per out_of_order/duplicate/late/gap/
                                           superseded sample and clock_jump

A comparison (``mowerwatch compare``, :class:`VariantView`) logs the inputs and truth once
and each variant ``v`` under ``/variants/<v>/detectors/<d>/...``, ``/variants/<v>/alarms``,
``/variants/<v>/events`` and (all but the baseline) ``/variants/<v>/difference``.

Logging is columnar only (``send_columns``): rows are buffered and sent in batches of about
``flush_rows`` rows, never one ``log`` call per sample.
"""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import pyarrow as pa

# Rerun's Rust logger writes coloured lines to the terminal; mowerwatch reports failures
# itself (one ERROR line). RUST_LOG set by the user still wins.
os.environ.setdefault("RUST_LOG", "off")

import rerun as rr
import rerun.blueprint as rrb
import rerun.blueprint.components as rrbc
import rerun.encodings as rre

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.errors import MowerwatchError, OutputError
from mowerwatch.outputs import AtomicOutput
from mowerwatch.signals import (
    FAULT_CODES,
    GROUP_FIELDS,
    BoolArray,
    F64Array,
    Fault,
    Group,
    GroupChunk,
    I8Array,
    I64Array,
)
from mowerwatch.sinks.base import DetectorInfo, StreamIssues
from mowerwatch.truth import TruthEvent

TIMELINE = "log_time"
"""Name of the one timeline (timestamps in the log's own clock)."""

APPLICATION_ID = "mowerwatch"
DEFAULT_FLUSH_ROWS = 100_000
"""Buffered rows (over all entities) at which a sink that only writes a file sends what it
holds. Each send makes one chunk per entity, and the file sink keeps every chunk's entry of
the .rrd footer in memory until the end, so fewer, larger chunks keep memory flat (measured:
peak RSS of a 1-hour replay / 10-minute replay 1.09 at 100k rows, 1.32 at 20k rows)."""

STREAM_FLUSH_ROWS = 20_000
"""The same when a viewer is fed (``spawn``/``connect``): smaller sends, fresher view."""

DRAIN_EVERY_FLUSHES = 5
"""Every this many buffer flushes (~100k rows) the sink waits for the SDK to write out what
it was sent (back-pressure: flat memory however long the log)."""

DEFAULT_SPAWN_PORT = 9876
GENERAL_PROPERTY = "general"
"""Recording property that holds the keys without a dot (see :func:`property_groups`)."""

SIGNALS_ROOT = "/signals"
DETECTORS_ROOT = "/detectors"
ALARMS_PATH = "/alarms"
TRUTH_PATH = "/truth"
TRUTH_LOG_PATH = "/truth/events"
EVENTS_PATH = "/events"
ISOLATION_PATH = f"{DETECTORS_ROOT}/combined/isolation"
"""Text log of the isolation step's decisions (why the combined alarm got its label)."""
STREAMS_ROOT = "/streams"

NO_FAULT = FAULT_CODES[0]
"""State label while no alarm holds (``none``)."""

Rgb = tuple[int, int, int]

_RED: Rgb = (228, 26, 28)
_GREEN: Rgb = (77, 175, 74)
_BLUE: Rgb = (55, 126, 184)
_PURPLE: Rgb = (152, 78, 163)
_ORANGE: Rgb = (255, 127, 0)
_GREY: Rgb = (150, 150, 150)
_LEFT: Rgb = (31, 120, 180)
_RIGHT: Rgb = (255, 127, 0)

_FAULT_COLORS: dict[str, Rgb] = {
    NO_FAULT: (120, 170, 120),
    Fault.LIFT_FRONT.value: (215, 48, 39),
    Fault.LIFT_BACK.value: (244, 109, 67),
    Fault.LIFT_WHOLE.value: (165, 0, 38),
    Fault.LIFT_SIDE.value: (253, 174, 97),
    Fault.COLLISION.value: (116, 55, 148),
    Fault.WHEEL_SLIP.value: (69, 117, 180),
    Fault.EXTERNAL_FORCE.value: (230, 85, 13),
}
_FAULT_TEXT: dict[str, str] = {NO_FAULT: "no alarm"}
_TRUTH_TEXT: dict[str, str] = {NO_FAULT: "no external force"}


@dataclass(frozen=True)
class SignalEntity:
    """One input entity: several fields of one group shown as one multi-series plot."""

    group: Group
    path: str
    fields: tuple[str, ...]
    series: tuple[str, ...]
    colors: tuple[Rgb, ...]
    title: str


SIGNAL_ENTITIES: tuple[SignalEntity, ...] = (
    SignalEntity(
        Group.IMU,
        f"{SIGNALS_ROOT}/imu/accel",
        ("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2"),
        ("x m/s²", "y m/s²", "z m/s²"),
        (_RED, _GREEN, _BLUE),
        "IMU specific force",
    ),
    SignalEntity(
        Group.IMU,
        f"{SIGNALS_ROOT}/imu/gyro",
        ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s"),
        ("x rad/s", "y rad/s", "z rad/s"),
        (_RED, _GREEN, _BLUE),
        "IMU angular rate",
    ),
    SignalEntity(
        Group.IMU,
        f"{SIGNALS_ROOT}/imu/quat",
        ("quat_w", "quat_x", "quat_y", "quat_z"),
        ("w", "x", "y", "z"),
        (_GREY, _RED, _GREEN, _BLUE),
        "IMU orientation quaternion",
    ),
    SignalEntity(
        Group.WHEELS,
        f"{SIGNALS_ROOT}/wheels/speed",
        ("speed_left_rad_s", "speed_right_rad_s"),
        ("left rad/s", "right rad/s"),
        (_LEFT, _RIGHT),
        "Wheel angular speed",
    ),
    SignalEntity(
        Group.WHEELS,
        f"{SIGNALS_ROOT}/wheels/current",
        ("current_left_a", "current_right_a"),
        ("left A", "right A"),
        (_LEFT, _RIGHT),
        "Motor current",
    ),
    SignalEntity(
        Group.CMD,
        f"{SIGNALS_ROOT}/cmd/linear",
        ("linear_m_s",),
        ("linear m/s",),
        (_PURPLE,),
        "Commanded linear speed",
    ),
    SignalEntity(
        Group.CMD,
        f"{SIGNALS_ROOT}/cmd/angular",
        ("angular_rad_s",),
        ("angular rad/s",),
        (_ORANGE,),
        "Commanded turn rate",
    ),
)
"""Every input entity, in display order. Every field of :data:`GROUP_FIELDS` is in one."""


def detector_path(name: str) -> str:
    """Root entity of one detector."""
    return f"{DETECTORS_ROOT}/{name}"


def residual_path(name: str, residual: str) -> str:
    """Entity of one residual of a detector."""
    return f"{detector_path(name)}/residual/{residual}"


def statistic_path(name: str, statistic: str) -> str:
    """Entity of one test statistic of a detector."""
    return f"{detector_path(name)}/statistic/{statistic}"


def threshold_path(name: str, statistic: str) -> str:
    """Entity of the threshold that a statistic is tested against."""
    return f"{detector_path(name)}/threshold/{statistic}"


def alarm_path(name: str) -> str:
    """State lane of one detector's fault label."""
    return f"{detector_path(name)}/alarm"


def issues_path(group: Group | str) -> str:
    """Text log of a group's rejected or flagged samples."""
    return f"{STREAMS_ROOT}/{Group(group).value}/issues"


def available_entities(
    groups: Mapping[Group, Sequence[str]],
) -> list[tuple[SignalEntity, tuple[str, ...]]]:
    """The input entities that have at least one available field, with those fields.

    ``groups``: group -> its available fields (as handed to :meth:`RerunSink.begin`).
    """
    out: list[tuple[SignalEntity, tuple[str, ...]]] = []
    avail = {Group(g): set(f) for g, f in groups.items()}
    for ent in SIGNAL_ENTITIES:
        present = tuple(f for f in ent.fields if f in avail.get(ent.group, set()))
        if present:
            out.append((ent, present))
    return out


def property_groups(properties: Mapping[str, str]) -> dict[str, dict[str, str]]:
    """Split flat recording properties into Rerun properties.

    A key ``a.b.c`` goes to property ``a.b`` as field ``c`` (so every detector's settings,
    e.g. ``detector.standstill.k_sigma``, form one property); a key without a dot goes to
    property :data:`GENERAL_PROPERTY`.
    """
    out: dict[str, dict[str, str]] = {}
    for key, value in properties.items():
        prop, _, name = key.rpartition(".")
        out.setdefault(prop or GENERAL_PROPERTY, {})[name] = str(value)
    return out


# --------------------------------------------------------------------------- blueprint


def _time_axis() -> rrb.TimeAxis:
    return rrb.TimeAxis(link="LinkToGlobal")


def input_views(groups: Mapping[Group, Sequence[str]]) -> list[tuple[str, list[str]]]:
    """(view title, entity paths) of the input plots for the available entities: one plot
    per entity, except that the two drive commands share one plot."""
    views: list[tuple[str, list[str]]] = []
    cmd: list[str] = []
    for ent, _ in available_entities(groups):
        if ent.group is Group.CMD:
            cmd.append(ent.path)
        else:
            views.append((ent.title, [ent.path]))
    if cmd:
        views.append(("Drive command", cmd))
    return views


MAX_STACKED_DETECTORS = 3
"""Up to this many detectors get one row each; more go into one row of tabs."""


def _input_grid(groups: Mapping[Group, Sequence[str]]) -> rrb.Grid | None:
    """The grid of input plots (one per input entity group), None when there are none."""
    inputs: list[rrb.View] = [
        rrb.TimeSeriesView(name=title, origin="/", contents=paths, axis_x=_time_axis())
        for title, paths in input_views(groups)
    ]
    if not inputs:
        return None
    return rrb.Grid(*inputs, grid_columns=min(3, len(inputs)), name="Inputs")


def _layout(rows: list[Any], shares: list[float]) -> rrb.Blueprint:
    """The blueprint around stacked ``rows``: time panel and selection panel collapsed."""
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=shares),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_layout=False,
        auto_views=False,
    )


def build_blueprint(
    groups: Mapping[Group, Sequence[str]], detectors: Sequence[DetectorInfo]
) -> rrb.Blueprint:
    """The default layout, from the same entity paths the sink logs to.

    Top row: the combined alarms over the ground truth, each detector's alarm lane below,
    and the text logs (events, stream issues) on the right. Then per detector its statistics
    against their thresholds next to its residuals (one row each, or one tab each when
    there are more than :data:`MAX_STACKED_DETECTORS`). Bottom: the available inputs.
    """
    n_det = len(detectors)
    lanes: list[rrb.View] = [
        rrb.StateTimelineView(
            name="Alarms and ground truth",
            origin="/",
            contents=[ALARMS_PATH, TRUTH_PATH],
            time_view=_time_axis(),
        )
    ]
    lane_shares = [3.0]
    if detectors:
        lanes.append(
            rrb.StateTimelineView(
                name="Detector alarms",
                origin=DETECTORS_ROOT,
                contents=[alarm_path(d.name) for d in detectors],
                time_view=_time_axis(),
            )
        )
        lane_shares.append(1.0 + 1.2 * n_det)
    top = rrb.Horizontal(
        rrb.Vertical(*lanes, row_shares=lane_shares),
        rrb.Tabs(
            rrb.TextLogView(
                name="Events", origin="/", contents=[EVENTS_PATH, TRUTH_LOG_PATH, ISOLATION_PATH]
            ),
            rrb.TextLogView(name="Stream issues", origin=STREAMS_ROOT),
        ),
        column_shares=[3, 2],
        name="Decisions",
    )
    per_detector = [
        rrb.Horizontal(
            rrb.TimeSeriesView(
                name=f"{d.title}: statistic vs threshold",
                origin=detector_path(d.name),
                contents=["$origin/statistic/**", "$origin/threshold/**"],
                axis_x=_time_axis(),
            ),
            rrb.TimeSeriesView(
                name=f"{d.title}: residuals",
                origin=detector_path(d.name),
                contents=["$origin/residual/**"],
                axis_x=_time_axis(),
            ),
            name=d.name,
        )
        for d in detectors
    ]
    rows: list[rrb.Container] = [top]
    shares = [min(5.0, 2.5 + 0.4 * n_det)]
    if n_det > MAX_STACKED_DETECTORS:
        rows.append(rrb.Tabs(*per_detector, name="Detectors"))
        shares.append(3.0)
    else:
        rows.extend(per_detector)
        shares.extend([2.0] * n_det)
    grid = _input_grid(groups)
    if grid is not None:
        rows.append(grid)
        shares.append(3.0)
    return _layout(rows, shares)


def save_blueprint(
    path: Path,
    groups: Mapping[Group, Sequence[str]],
    detectors: Sequence[DetectorInfo],
    *,
    application_id: str = APPLICATION_ID,
) -> None:
    """Write :func:`build_blueprint` as a ``.rbl`` file (open it in the viewer next to an
    ``.rrd`` of the same application id)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    build_blueprint(groups, detectors).save(application_id, str(path))


# --------------------------------------------------------------------------- buffers


def _time_column(t_ns: I64Array) -> rr.TimeColumn:
    """Timestamp column; ``datetime64[ns]`` so Rerun takes the values as ns, not seconds."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64).view("datetime64[ns]")
    return rr.TimeColumn(TIMELINE, timestamp=t)


@dataclass
class _StateLane:
    """Transitions of one discrete state (fault codes or labels), collected for sending."""

    path: str
    last: str | None = None
    t_ns: list[I64Array] = field(default_factory=list)
    states: list[str] = field(default_factory=list)

    first_ns: int | None = None
    """Time of the earliest transition held or sent."""
    first_state: str | None = None

    def feed(self, t_ns: I64Array, labels: Sequence[str] | np.ndarray) -> int:
        """Keep the rows where the state changes (and the very first row); return how many."""
        lab = np.asarray(labels, dtype=object)
        if lab.shape[0] == 0:
            return 0
        prev = np.empty_like(lab)
        prev[0] = self.last
        prev[1:] = lab[:-1]
        idx = np.flatnonzero(lab != prev)
        self.last = str(lab[-1])
        if idx.shape[0]:
            self.add(np.asarray(t_ns, dtype=np.int64)[idx], [str(v) for v in lab[idx]])
        return int(idx.shape[0])

    def add(self, t_ns: I64Array, states: list[str]) -> None:
        """Hold transitions as they are."""
        if not states:
            return
        self.t_ns.append(t_ns)
        self.states.extend(states)
        k = int(np.argmin(t_ns))
        if self.first_ns is None or int(t_ns[k]) < self.first_ns:
            self.first_ns, self.first_state = int(t_ns[k]), states[k]

    def start_at(self, t_ns: int) -> None:
        """Show ``none`` from ``t_ns`` when the lane's first state is an alarm that begins
        later (e.g. the combined decision or the truth, known only from their changes)."""
        if self.first_ns is not None and t_ns < self.first_ns and self.first_state != NO_FAULT:
            self.add(np.asarray([t_ns], dtype=np.int64), [NO_FAULT])

    def take(self) -> tuple[I64Array, list[str]]:
        t = np.concatenate(self.t_ns) if self.t_ns else np.empty(0, dtype=np.int64)
        states = self.states
        self.t_ns, self.states = [], []
        return t, states


@dataclass
class _TextBuffer:
    """Text-log rows of one entity."""

    t_ns: list[int] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    levels: list[str] = field(default_factory=list)

    def add(self, t_ns: Iterable[int], texts: Iterable[str], levels: Iterable[str]) -> None:
        self.t_ns.extend(int(t) for t in t_ns)
        self.texts.extend(texts)
        self.levels.extend(levels)

    def __len__(self) -> int:
        return len(self.t_ns)


_FAULT_LABELS = np.asarray(FAULT_CODES, dtype=object)
_ISSUE_TEXT = {
    "out_of_order": "out-of-order sample rejected",
    "duplicate": "duplicate sample rejected",
    "late": "late sample rejected (older than the merge watermark)",
    "gap": "gap before this sample",
    "clock_jump": "header clock jumped here; stamps re-anchored, no sample lost",
    "superseded": "command superseded by a newer one at the same instant",
    "out_of_range": "sample beyond the sensor's physical range rejected",
}


def _labels(codes: I8Array) -> np.ndarray:
    return _FAULT_LABELS[np.asarray(codes, dtype=np.intp)]


def truth_transitions(events: Sequence[TruthEvent]) -> tuple[list[int], list[str]]:
    """Ground truth as a level: at each start/end instant, the active kinds joined by ``+``
    (or ``none``); consecutive equal states are merged. Events are end-exclusive."""
    edges = sorted({e.start_ns for e in events} | {e.end_ns for e in events})
    t_out: list[int] = []
    s_out: list[str] = []
    for t in edges:
        active = sorted({e.kind for e in events if e.start_ns <= t < e.end_ns})
        state = "+".join(active) if active else NO_FAULT
        if not s_out or s_out[-1] != state:
            t_out.append(t)
            s_out.append(state)
    return t_out, s_out


# --------------------------------------------------------------------------- the sink


def nan_run_heads(values: F64Array) -> BoolArray:
    """Rows worth sending of a series: all but the 2nd.. rows of each run of NaN.

    A detector's residual is NaN while it is not defined (e.g. not driving straight); one NaN
    row already breaks the plotted line, the rest of the run only costs space.
    """
    nan = np.isnan(values)
    keep = np.ones(values.shape[0], dtype=bool)
    keep[1:] = ~(nan[1:] & nan[:-1])
    return keep


def step_points(values: F64Array) -> BoolArray:
    """Rows needed to draw a step series (StepAfter) exactly: the first and last row, every
    row whose value differs from the one before, and the row before each change."""
    n = values.shape[0]
    keep = np.zeros(n, dtype=bool)
    if n == 0:
        return keep
    same = (values[1:] == values[:-1]) | (np.isnan(values[1:]) & np.isnan(values[:-1]))
    keep[1:] = ~same
    keep[:-1] |= keep[1:]
    keep[0] = keep[-1] = True
    return keep


RRD_FOOTER_MAGIC = b"RRF2FOOT"
"""The last record of a finished ``.rrd`` (Rerun 0.41's file format): the magic and a u32
version. A file without it was cut short (killed writer, full disk)."""


def rrd_is_complete(path: Path) -> bool:
    """Whether ``path`` ends with a finished ``.rrd`` footer (cheap: reads 12 bytes)."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            if size < 24:
                return False
            fh.seek(size - 12)
            tail = fh.read(12)
    except OSError:
        return False
    return tail[:8] == RRD_FOOTER_MAGIC


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer installed next to the running Python (a venv that is not
    activated has it off ``PATH``), else None to let Rerun search ``PATH``."""
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else None


class RerunSink:
    """Writes a replay into a Rerun recording (``.rrd`` file, spawned viewer, or both).

    ``save``: path of the ``.rrd`` to write. ``spawn``: start a viewer (port
    :data:`DEFAULT_SPAWN_PORT`) and stream to it. ``connect``: stream to a running viewer at
    a gRPC URL such as ``rerun+http://127.0.0.1:9876/proxy``. Any combination works (one
    recording tee'd to every sink); at least one is required. ``flush_rows``: buffered rows
    at which data is sent (default :data:`DEFAULT_FLUSH_ROWS` for a file only, else
    :data:`STREAM_FLUSH_ROWS`).
    """

    def __init__(
        self,
        *,
        application_id: str = APPLICATION_ID,
        recording_name: str,
        save: Path | None = None,
        spawn: bool = False,
        connect: str | None = None,
        flush_rows: int | None = None,
        spawn_port: int = DEFAULT_SPAWN_PORT,
        recording_id: str | None = None,
    ) -> None:
        if save is None and not spawn and connect is None:
            raise ValueError("RerunSink needs at least one of save=, spawn=True, connect=")
        if flush_rows is None:
            streamed = spawn or connect is not None
            flush_rows = STREAM_FLUSH_ROWS if streamed else DEFAULT_FLUSH_ROWS
        if flush_rows < 1:
            raise ValueError(f"flush_rows must be >= 1, got {flush_rows}")
        self.application_id = application_id
        self.recording_name = recording_name
        self.save_path = save
        self.flush_rows = flush_rows
        self._sends_since_drain = 0
        # send_properties=False: no wall-clock start time; close() sends the log's own
        self._rec = rr.RecordingStream(
            application_id,
            recording_id=recording_id or str(uuid.uuid4()),
            send_properties=False,
        )
        self._rec.set_log_time_enabled(False)
        self._rec.set_log_tick_enabled(False)
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        self._output: AtomicOutput | None = None
        if save is not None:
            self._output = AtomicOutput(save)
            sinks.append(rr.FileSink(str(self._output.open())))
        urls: list[str] = []
        if spawn:
            try:
                rr.spawn(
                    port=spawn_port,
                    connect=False,
                    executable_path=_viewer_executable(),
                    recording=self._rec,
                )
            except Exception as err:  # rerun raises plain exceptions
                raise MowerwatchError(f"cannot start the Rerun viewer: {err}") from err
            urls.append(f"rerun+http://127.0.0.1:{spawn_port}/proxy")
        if connect is not None and connect not in urls:
            urls.append(connect)
        for url in urls:
            try:
                sinks.append(rr.GrpcSink(url))
            except (RuntimeError, ValueError) as err:
                raise MowerwatchError(f"bad Rerun viewer URL {url!r}: {err}") from err
        self._streaming = bool(urls)
        self._rec.set_sinks(*sinks)
        self._begun = False
        self._closed = False
        self._entities: dict[Group, list[tuple[SignalEntity, list[int]]]] = {}
        self._inputs: dict[Group, list[GroupChunk]] = {g: [] for g in GROUP_FIELDS}
        self._outputs: dict[str, list[DetectorOutput]] = {}
        self._lanes: dict[str, _StateLane] = {}
        self._texts: dict[str, _TextBuffer] = {}
        self._buffered_rows = 0
        self._event_paths = {EVENTS_PATH}
        self._last_nan: dict[str, bool] = {}
        self._held_steps: dict[str, tuple[int, float, bool]] = {}
        self._variant_infos: dict[str, list[DetectorInfo]] = {}
        self._first_t_ns: int | None = None
        self.rows_sent: dict[str, int] = {}
        """Rows sent per entity path so far (for tests and the report)."""

    # -- Sink protocol -------------------------------------------------------------

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """Send the recording name and properties, static styling and the blueprint."""
        self._begin_common(properties, groups)
        self._register_detectors(DETECTORS_ROOT, detectors)
        self._rec.send_blueprint(
            build_blueprint(groups, detectors), make_active=True, make_default=True
        )

    def _begin_common(
        self, properties: Mapping[str, str], groups: Mapping[Group, Sequence[str]]
    ) -> None:
        """Recording name, properties, input styling, combined-alarm and truth lanes."""
        if self._begun:
            raise RuntimeError("RerunSink.begin() called twice")
        self._begun = True
        rec = self._rec
        rec.send_recording_name(self.recording_name)
        for prop, values in property_groups(properties).items():
            bundle = rr.AnyValues()
            for key, value in values.items():
                # a one-element list: pyarrow cannot type a bare empty string
                bundle = bundle.with_component_from_data(key, [value], drop_untyped_nones=False)
            rec.send_property(prop, bundle)
        for ent, present in available_entities(groups):
            idx = [GROUP_FIELDS[ent.group].index(f) for f in present]
            self._entities.setdefault(ent.group, []).append((ent, idx))
            keep = [ent.fields.index(f) for f in present]
            rec.log(
                ent.path,
                rr.SeriesLines(
                    names=[ent.series[i] for i in keep], colors=[ent.colors[i] for i in keep]
                ),
                static=True,
            )
        fault_config = self._fault_config()
        rec.log(ALARMS_PATH, fault_config, static=True)
        rec.log(
            TRUTH_PATH,
            rr.StateConfiguration(
                values=list(FAULT_CODES),
                labels=[_TRUTH_TEXT.get(c, c) for c in FAULT_CODES],
                colors=[_FAULT_COLORS[c] for c in FAULT_CODES],
            ),
            static=True,
        )
        for path in (ALARMS_PATH, TRUTH_PATH):
            self._lanes[path] = _StateLane(path)

    def _fault_config(self) -> rr.StateConfiguration:
        return rr.StateConfiguration(
            values=list(FAULT_CODES),
            labels=[_FAULT_TEXT.get(c, c) for c in FAULT_CODES],
            colors=[_FAULT_COLORS[c] for c in FAULT_CODES],
        )

    def _register_detectors(self, root: str, detectors: Sequence[DetectorInfo]) -> None:
        """Static styling and buffers of detectors logged under ``root/<name>``."""
        rec = self._rec
        fault_config = self._fault_config()
        for d in detectors:
            base = f"{root}/{d.name}"
            self._outputs[base] = []
            self._lanes[f"{base}/alarm"] = _StateLane(f"{base}/alarm")
            rec.log(f"{base}/alarm", fault_config, static=True)
            for i, r in enumerate(d.residuals):
                color = (_BLUE, _GREEN, _PURPLE, _ORANGE)[i % 4]
                rec.log(
                    f"{base}/residual/{r}", rr.SeriesLines(names=[r], colors=[color]), static=True
                )
            for s in d.statistics:
                rec.log(
                    f"{base}/statistic/{s}",
                    rr.SeriesLines(names=[s], colors=[_BLUE]),
                    static=True,
                )
                rec.log(
                    f"{base}/threshold/{s}",
                    rr.SeriesLines(
                        names=[f"threshold of {s}"], colors=[_RED], interpolation_mode="StepAfter"
                    ),
                    static=True,
                )

    def log_inputs(self, chunk: GroupChunk) -> None:
        """Buffer accepted input rows of one group (only available fields are sent)."""
        self._require_begun()
        n = len(chunk)
        if n == 0:
            return
        t_first = int(chunk.t_ns[0])
        if self._first_t_ns is None:
            self._rec.send_recording_start_time_nanos(t_first)
        self._first_t_ns = t_first if self._first_t_ns is None else min(self._first_t_ns, t_first)
        self._inputs[chunk.group].append(chunk)
        self._add_rows(n)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        """Buffer one detector's output; the alarm lane keeps only its transitions."""
        self._log_detector_at(detector_path(name), out)

    def _log_detector_at(self, base: str, out: DetectorOutput) -> None:
        """Buffer a detector's output logged under the entity ``base``."""
        self._require_begun()
        if len(out) == 0:
            return
        self._outputs.setdefault(base, []).append(out)
        lane = self._lanes.setdefault(f"{base}/alarm", _StateLane(f"{base}/alarm"))
        lane.feed(out.t_ns, _labels(out.fault_code))
        self._add_rows(len(out))

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        """The combined decision as a state lane (transitions only)."""
        self._require_begun()
        self._add_rows(self._lanes[ALARMS_PATH].feed(t_ns, _labels(fault_code)))

    def log_issues(self, issues: StreamIssues) -> None:
        """One text-log line per rejected or flagged sample of a group."""
        self._require_begun()
        n = int(issues.t_ns.shape[0])
        if n == 0:
            return
        text = f"{Group(issues.group).value}: {_ISSUE_TEXT.get(issues.kind, issues.kind)}"
        self._text(issues_path(issues.group)).add(issues.t_ns.tolist(), [text] * n, ["WARN"] * n)
        self._add_rows(n)

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        """Human-readable events on ``/events`` (level ``INFO``, ``WARN`` or ``ERROR``).

        An event stamped before the first input sample (e.g. ``0`` for "detector skipped")
        is shown at that first sample.
        """
        self._require_begun()
        if not (len(t_ns) == len(texts) == len(levels)):
            raise ValueError("log_events: t_ns, texts and levels must have the same length")
        self._text(EVENTS_PATH).add(t_ns, texts, levels)
        self._add_rows(len(t_ns))

    def log_isolation(self, t_ns: int, text: str) -> None:
        """One isolation decision (class, rule, evidence) on :data:`ISOLATION_PATH`."""
        self._require_begun()
        self._text(ISOLATION_PATH).add([t_ns], [text], ["INFO"])
        self._add_rows(1)

    def log_truth(self, events: list[TruthEvent]) -> None:
        """Ground truth: a state lane on ``/truth`` and one text line per event."""
        self._require_begun()
        if not events:
            return
        t, states = truth_transitions(events)
        lane = self._lanes[TRUTH_PATH]
        lane.add(np.asarray(t, dtype=np.int64), states)
        lane.last = states[-1]
        lines = [
            f"truth: {e.kind} ({e.mode}{', ' + e.side if e.side else ''}"
            f"{f', size {e.size:g} {e.size_unit}' if e.size_unit else ''})"
            f" for {(e.end_ns - e.start_ns) / 1e9:.3f} s"
            for e in events
        ]
        self._text(TRUTH_LOG_PATH).add([e.start_ns for e in events], lines, ["INFO"] * len(events))
        self._add_rows(len(t) + len(events))

    def close(self) -> None:
        """Send everything buffered, then finish the file and close viewer connections.

        Raises MowerwatchError (after the file is finished) when a viewer could not be
        reached.
        """
        if self._closed:
            return
        self._closed = True
        if self._first_t_ns is not None:  # state lanes start with the log
            for lane in self._lanes.values():
                lane.start_at(self._first_t_ns)
            self._rec.send_recording_start_time_nanos(self._first_t_ns)
        self.flush()
        self._release_held_steps()
        failure: RuntimeError | None = None
        try:
            self._rec.flush(timeout_sec=60.0 if self._streaming else 1e38)
        except RuntimeError as err:  # a viewer that never answered, or the file writer died
            failure = err
        finally:
            self._rec.disconnect()  # finishes the .rrd (footer) either way
        if self._output is not None:
            if not rrd_is_complete(self._output.partial):
                self._output.abort()  # the old file at the target stays as it was
                why = f" ({failure})" if failure is not None else ""
                raise OutputError(
                    f"cannot write {self.save_path}: the recording could not be written "
                    f"completely (disk full?){why}; the previous file, if any, is kept"
                )
            self._output.commit()  # OutputError (e.g. disk full): the old file is kept
        if failure is not None:
            saved = f"; {self.save_path} is complete" if self.save_path is not None else ""
            raise MowerwatchError(f"could not stream to the Rerun viewer: {failure}{saved}")

    def log_properties(self, properties: dict[str, str]) -> None:
        """Add ``properties`` (known only at the end of the run) to the general ones."""
        bundle = rr.AnyValues()
        for key, value in properties.items():
            bundle = bundle.with_component_from_data(key, [value], drop_untyped_nones=False)
        self._rec.send_property(GENERAL_PROPERTY, bundle)

    def abort(self) -> None:
        """Stop without keeping the recording: the ``.rrd`` at ``save`` (if any) keeps what
        it held before this run. Streams to a viewer are disconnected."""
        if self._closed:
            return
        self._closed = True
        try:
            self._rec.disconnect()
        finally:
            if self._output is not None:
                self._output.abort()

    # -- extras --------------------------------------------------------------------

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def flush(self) -> None:
        """Send every buffered row now (one ``send_columns`` call per entity)."""
        for group, chunks in self._inputs.items():
            if chunks:
                self._send_inputs(group, chunks)
                self._inputs[group] = []
        for name, outs in self._outputs.items():
            if outs:
                self._send_detector(name, DetectorOutput.concat(outs))
                self._outputs[name] = []
        for lane in self._lanes.values():
            t, states = lane.take()
            if states:
                order = np.argsort(t, kind="stable")
                self._send(
                    lane.path, t[order], rr.StateChange.columns(state=[states[i] for i in order])
                )
        for path, buf in self._texts.items():
            if len(buf):
                t = np.asarray(buf.t_ns, dtype=np.int64)
                if path in self._event_paths and self._first_t_ns is not None:
                    # events stamped before the log (e.g. t=0 for "detector skipped") are
                    # shown at its first sample, not decades earlier on the time axis
                    t = np.maximum(t, self._first_t_ns)
                order = np.argsort(t, kind="stable")
                self._send(
                    path,
                    t[order],
                    rr.TextLog.columns(
                        text=[buf.texts[i] for i in order], level=[buf.levels[i] for i in order]
                    ),
                )
                self._texts[path] = _TextBuffer()
        self._buffered_rows = 0
        self._sends_since_drain += 1
        if self._sends_since_drain >= DRAIN_EVERY_FLUSHES:
            # back-pressure: wait until the SDK has written what we sent, so its queue
            # (and the process's memory) does not grow with the length of the log
            self._rec.flush(timeout_sec=60.0)
            self._sends_since_drain = 0

    # -- comparison of variants (``mowerwatch compare``) -----------------------------

    def begin_compare(
        self, properties: Mapping[str, str], groups: Mapping[Group, Sequence[str]]
    ) -> None:
        """Start a comparison recording: properties, inputs, truth (once). Each variant
        then logs through its own :meth:`variant_view`; finish with
        :meth:`send_compare_blueprint`, :meth:`log_difference` and :meth:`close`."""
        self._begin_common(properties, groups)

    def variant_view(self, name: str, *, baseline: bool) -> VariantView:
        """A Sink that logs one variant's detectors under :func:`variant_path`; the
        ``baseline`` view also logs the inputs, stream issues and truth (once)."""
        return VariantView(self, name, baseline)

    def _begin_variant(self, name: str, detectors: Sequence[DetectorInfo]) -> None:
        if name in self._variant_infos:
            raise ValueError(f"variant {name!r} registered twice")
        self._variant_infos[name] = list(detectors)
        root = variant_path(name)
        self._register_detectors(f"{root}/detectors", detectors)
        self._rec.log(f"{root}/alarms", self._fault_config(), static=True)
        self._lanes[f"{root}/alarms"] = _StateLane(f"{root}/alarms")
        self._event_paths.add(f"{root}/events")

    def log_difference(self, name: str, t_ns: Sequence[int], states: Sequence[str]) -> None:
        """The difference lane of variant ``name`` against the baseline: transitions
        between ``none``, ``only in <name>``, ``only in baseline`` and ``both``."""
        self._require_begun()
        path = f"{variant_path(name)}/difference"
        values = [NO_FAULT, f"only in {name}", "only in baseline", "both"]
        self._rec.log(
            path,
            rr.StateConfiguration(
                values=values,
                labels=["no alarm in either", *values[1:]],
                colors=[(120, 170, 120), _ORANGE, _BLUE, _GREY],
            ),
            static=True,
        )
        lane = self._lanes.setdefault(path, _StateLane(path))
        lane.add(np.asarray(list(t_ns), dtype=np.int64), list(states))
        self._add_rows(len(states))

    def send_compare_blueprint(self, groups: Mapping[Group, Sequence[str]]) -> None:
        """The comparison layout (:func:`build_compare_blueprint`) of the variants begun."""
        self._rec.send_blueprint(
            build_compare_blueprint(groups, self._variant_infos),
            make_active=True,
            make_default=True,
        )

    # -- internals -----------------------------------------------------------------

    def _require_begun(self) -> None:
        if not self._begun:
            raise RuntimeError("RerunSink.begin() must be called before logging")
        if self._closed:
            raise RuntimeError("RerunSink is closed")

    def _add_rows(self, n: int) -> None:
        self._buffered_rows += n
        if self._buffered_rows >= self.flush_rows:
            self.flush()

    def _text(self, path: str) -> _TextBuffer:
        return self._texts.setdefault(path, _TextBuffer())

    def _send(self, path: str, t_ns: I64Array, columns: Iterable[rr.ComponentColumn]) -> None:
        self._rec.send_columns(path, indexes=[_time_column(t_ns)], columns=columns)
        self.rows_sent[path] = self.rows_sent.get(path, 0) + int(t_ns.shape[0])

    def _send_scalars(self, path: str, t_ns: I64Array, values: F64Array) -> None:
        self._send(path, t_ns, rr.Scalars.columns(scalars=np.ascontiguousarray(values)))

    def _send_inputs(self, group: Group, chunks: list[GroupChunk]) -> None:
        t = np.concatenate([c.t_ns for c in chunks])
        values = np.concatenate([c.values for c in chunks])
        for ent, idx in self._entities.get(group, []):
            self._send_scalars(ent.path, t, values[:, idx])

    def _send_detector(self, base: str, out: DetectorOutput) -> None:
        """Send a detector's series. What is kept does not depend on how the rows were cut
        into blocks: a NaN run continues across blocks, and the last row of a threshold is
        held back until the next block (or :meth:`close`) tells whether it is needed."""
        t = out.t_ns
        for r, v in out.residuals.items():
            self._send_nan_heads(f"{base}/residual/{r}", t, v)
        for s, v in out.statistics.items():
            self._send_nan_heads(f"{base}/statistic/{s}", t, v)
        for s, v in out.thresholds.items():
            self._send_steps(f"{base}/threshold/{s}", t, v)

    def _send_nan_heads(self, path: str, t: I64Array, v: F64Array) -> None:
        keep = nan_run_heads(v)
        if v.shape[0] and self._last_nan.get(path, False) and np.isnan(v[0]):
            keep[0] = False
        if v.shape[0]:
            self._last_nan[path] = bool(np.isnan(v[-1]))
        self._send_scalars(path, t[keep], v[keep])

    def _send_steps(self, path: str, t: I64Array, v: F64Array) -> None:
        held = self._held_steps.pop(path, None)
        if held is not None:
            t = np.concatenate([[held[0]], t])
            v = np.concatenate([[held[1]], v])
        n = v.shape[0]
        if n == 0:
            return
        changed = np.ones(n, dtype=bool)
        same = (v[1:] == v[:-1]) | (np.isnan(v[1:]) & np.isnan(v[:-1]))
        changed[1:] = ~same
        if held is not None:
            changed[0] = held[2]
        keep = changed.copy()
        keep[:-1] |= changed[1:]
        self._held_steps[path] = (int(t[-1]), float(v[-1]), bool(changed[-1]))
        keep[-1] = False
        self._send_scalars(path, t[keep], v[keep])

    def _release_held_steps(self) -> None:
        """Send the held last row of every threshold series (the end of the data)."""
        for path, (t, v, _) in self._held_steps.items():
            self._send_scalars(
                path, np.asarray([t], dtype=np.int64), np.asarray([v], dtype=np.float64)
            )
        self._held_steps = {}


class VariantView:
    """The Sink of one variant of a comparison: writes into a shared :class:`RerunSink`.

    Detectors go to ``/variants/<name>/detectors/<d>/...``, the combined decision to
    ``/variants/<name>/alarms``, events to ``/variants/<name>/events``. Only the baseline
    view logs inputs, stream issues, truth and final properties (they are the same for every
    variant). :meth:`close` does nothing: the shared sink is closed by its owner.
    """

    def __init__(self, parent: RerunSink, name: str, baseline: bool) -> None:
        self.parent = parent
        self.name = name
        self.baseline = baseline
        self.root = variant_path(name)

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        self.parent._begin_variant(self.name, detectors)

    def log_inputs(self, chunk: GroupChunk) -> None:
        if self.baseline:
            self.parent.log_inputs(chunk)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        self.parent._log_detector_at(f"{self.root}/detectors/{name}", out)

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        parent = self.parent
        parent._require_begun()
        parent._add_rows(parent._lanes[f"{self.root}/alarms"].feed(t_ns, _labels(fault_code)))

    def log_issues(self, issues: StreamIssues) -> None:
        if self.baseline:
            self.parent.log_issues(issues)

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        self.parent._require_begun()
        self.parent._text(f"{self.root}/events").add(t_ns, texts, levels)
        self.parent._add_rows(len(t_ns))

    def log_isolation(self, t_ns: int, text: str) -> None:
        self.parent._require_begun()
        self.parent._text(self.root + ISOLATION_PATH).add([t_ns], [text], ["INFO"])
        self.parent._add_rows(1)

    def log_truth(self, events: list[TruthEvent]) -> None:
        if self.baseline:
            self.parent.log_truth(events)

    def log_properties(self, properties: dict[str, str]) -> None:
        if self.baseline:
            self.parent.log_properties(properties)

    def close(self) -> None:
        """Nothing: the shared recording is closed by its owner."""


VARIANTS_ROOT = "/variants"


def variant_path(name: str) -> str:
    """Root entity of one variant of a comparison."""
    return f"{VARIANTS_ROOT}/{name}"


def build_compare_blueprint(
    groups: Mapping[Group, Sequence[str]], variants: Mapping[str, Sequence[DetectorInfo]]
) -> rrb.Blueprint:
    """The comparison layout: one column per variant (the first is the baseline), one row
    per detector (the same detector in the same row; a variant without it shows an empty
    plot), all on one linked time axis.

    Top row: per variant its combined alarms, its difference lane against the baseline and
    the ground truth; then per variant its detectors' alarm lanes. Then per detector its
    statistics against their thresholds, per variant. Bottom: the inputs (logged once).
    """
    names = list(variants)
    order: list[tuple[str, str]] = []
    for infos in variants.values():
        for d in infos:
            if d.name not in (n for n, _ in order):
                order.append((d.name, d.title))
    decisions = rrb.Horizontal(
        *[
            rrb.StateTimelineView(
                name=f"{v}: alarms" + ("" if i == 0 else " vs baseline"),
                origin="/",
                contents=[
                    f"{variant_path(v)}/alarms",
                    *([f"{variant_path(v)}/difference"] if i else []),
                    TRUTH_PATH,
                ],
                time_view=_time_axis(),
            )
            for i, v in enumerate(names)
        ],
        name="Decisions",
    )
    lanes = rrb.Horizontal(
        *[
            rrb.StateTimelineView(
                name=f"{v}: detector alarms",
                origin=f"{variant_path(v)}/detectors",
                contents=[f"$origin/{d.name}/alarm" for d in variants[v]],
                time_view=_time_axis(),
            )
            for v in names
        ],
        name="Detector alarms",
    )
    rows: list[rrb.Container] = [decisions, lanes]
    shares = [2.0, 1.0 + 0.5 * len(order)]
    for det, title in order:
        rows.append(
            rrb.Horizontal(
                *[
                    rrb.TimeSeriesView(
                        name=f"{v}: {title}",
                        origin=f"{variant_path(v)}/detectors/{det}",
                        contents=["$origin/statistic/**", "$origin/threshold/**"],
                        axis_x=_time_axis(),
                    )
                    for v in names
                ],
                name=det,
            )
        )
        shares.append(2.0)
    grid = _input_grid(groups)
    if grid is not None:
        rows.append(grid)
        shares.append(2.0)
    return _layout(rows, shares)


# -- recordings of one log side by side (``compare a.rrd b.rrd --save both.rrd``) -----


@dataclass
class MergedRecordings:
    """Recordings put side by side in one (still open) comparison recording.

    ``sink``: the output, begun, with every input's chunks sent; add difference lanes with
    :meth:`RerunSink.log_difference`, then :meth:`RerunSink.send_compare_blueprint` and
    :meth:`RerunSink.close`. ``alarms``: per variant the combined decision's transitions
    ``(t_ns, state)``. ``t_start_ns``/``t_end_ns``: the baseline's first and last row time.
    ``groups``: the input fields the baseline recording shows.
    """

    sink: RerunSink
    alarms: dict[str, list[tuple[int, str]]]
    t_start_ns: int
    t_end_ns: int
    groups: dict[Group, tuple[str, ...]]
    input_name: str = ""
    """The log's file name (property ``input_file`` of the baseline), if recorded."""
    isolations: dict[str, list[tuple[int, str]]] = field(default_factory=dict)
    """Per variant the isolation step's decisions ``(t_ns, text)`` (log clock, the line of
    :data:`ISOLATION_PATH`): what renamed a combined alarm after its onset."""


def _variant_entity(path: str, name: str, baseline: bool) -> str | None:
    """Where an entity of a single replay goes in the comparison (None: left out, as the
    inputs, truth and recording info are taken from the baseline only)."""
    props = "/__properties"
    if path.startswith(f"{DETECTORS_ROOT}/") or path in (ALARMS_PATH, EVENTS_PATH):
        return f"{variant_path(name)}{path}"
    if path.startswith(f"{props}/detector."):
        return f"{props}/variant.{name}.{path[len(props) + 1 :]}"
    if path == f"{props}/{GENERAL_PROPERTY}" and not baseline:
        return f"{props}/variant.{name}"
    return path if baseline else None


def _general_value(batch: pa.RecordBatch, key: str) -> str | None:
    if key not in batch.schema.names:
        return None
    values = batch.column(key).to_pylist()
    last = values[-1] if values else None
    if isinstance(last, list):
        last = last[-1] if last else None
    return None if last is None else str(last)


def merge_recordings(
    inputs: Sequence[tuple[str, Path]], save: Path, *, recording_name: str
) -> MergedRecordings:
    """Put single-replay recordings of one log side by side under
    ``/variants/<name>/...`` (the first is the baseline; its inputs and truth are kept
    once), with Rerun's own chunk tools (``RrdReader``, ``Chunk.with_entity_path``,
    ``RecordingStream.send_chunks``). Raises MowerwatchError when a file is not a
    readable recording or the recordings are of different logs (``input_sha256``)."""
    from rerun.chunk import RrdReader

    loaded: list[tuple[str, Path, list[Any]]] = []
    input_name = ""
    sha: dict[str, str | None] = {}
    for name, path in inputs:
        try:
            chunks = list(RrdReader(path).stream())
        except Exception as err:  # rerun raises plain exceptions on bad files
            raise MowerwatchError(f"{path}: not a readable Rerun recording ({err})") from None
        loaded.append((name, path, chunks))
        general = [c for c in chunks if c.entity_path == f"/__properties/{GENERAL_PROPERTY}"]
        values = [_general_value(c.to_record_batch(), "input_sha256") for c in general]
        sha[name] = next((v for v in reversed(values) if v is not None), None)
        if not loaded[1:]:
            files = [_general_value(c.to_record_batch(), "input_file") for c in general]
            input_name = next((v for v in reversed(files) if v is not None), "")
    first_name, first_path, _ = loaded[0]
    for name, path, _ in loaded[1:]:
        if sha[name] != sha[first_name]:
            raise MowerwatchError(
                f"{path} is a recording of another log than {first_path} "
                f"(input_sha256 {sha[name]} vs {sha[first_name]})"
            )
    sink = RerunSink(recording_name=recording_name, save=save)
    sink._begun = True
    alarms: dict[str, list[tuple[int, str]]] = {}
    isolations: dict[str, list[tuple[int, str]]] = {}
    t_lo: int | None = None
    t_hi: int | None = None
    signal_paths: set[str] = set()
    try:
        for i, (name, _, chunks) in enumerate(loaded):
            detectors: dict[str, None] = {}
            lane: list[tuple[int, str]] = []
            decisions: list[tuple[int, str]] = []
            for chunk in chunks:
                entity = chunk.entity_path
                target = _variant_entity(entity, name, i == 0)
                if target is None:
                    continue
                sink._rec.send_chunks(chunk if target == entity else chunk.with_entity_path(target))
                if entity.startswith(f"{DETECTORS_ROOT}/"):
                    detectors[entity.split("/")[2]] = None
                if i == 0 and entity.startswith(f"{SIGNALS_ROOT}/"):
                    signal_paths.add(entity)
                if chunk.is_static:
                    continue
                batch = chunk.to_record_batch()
                if TIMELINE not in batch.schema.names:
                    continue
                times = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
                if i == 0 and times.shape[0]:
                    lo, hi = int(times.min()), int(times.max())
                    t_lo = lo if t_lo is None else min(t_lo, lo)
                    t_hi = hi if t_hi is None else max(t_hi, hi)
                if entity == ISOLATION_PATH:
                    text_col = next((c for c in batch.schema.names if c.endswith(":text")), None)
                    if text_col is not None:
                        for t, txt in zip(
                            times.tolist(), batch.column(text_col).to_pylist(), strict=True
                        ):
                            txt = txt[-1] if isinstance(txt, list) else txt
                            decisions.append((int(t), str(txt)))
                if entity == ALARMS_PATH and "StateChange:state" in batch.schema.names:
                    for t, st in zip(
                        times.tolist(), batch.column("StateChange:state").to_pylist(), strict=True
                    ):
                        lane.append((int(t), str(st[-1] if isinstance(st, list) else st)))
            sink._variant_infos[name] = [DetectorInfo(d, d, (), ()) for d in detectors]
            sink._event_paths.add(f"{variant_path(name)}/events")
            alarms[name] = sorted(lane)
            isolations[name] = sorted(decisions)
    except BaseException:
        sink.abort()
        raise
    groups: dict[Group, tuple[str, ...]] = {}
    for ent in SIGNAL_ENTITIES:
        if ent.path in signal_paths:
            groups[ent.group] = groups.get(ent.group, ()) + ent.fields
    sink._first_t_ns = t_lo
    return MergedRecordings(sink, alarms, t_lo or 0, t_hi or 0, groups, input_name, isolations)


# -- reading recordings back ---------------------------------------------------------


@dataclass(frozen=True)
class RecordedColumn:
    """One component column of one entity, as stored in an ``.rrd``.

    ``t_ns``: the ``log_time`` of each row (ns, log clock), sorted (stable); None for static
    data (then one row: the last value written, as the viewer shows it). ``lengths``: the
    number of values of each row. ``values``: every row's values, flattened, as float64 when
    the component is numeric, else as Python objects (strings, structs).
    """

    t_ns: I64Array | None
    lengths: npt.NDArray[np.int64]
    values: npt.NDArray[Any]


def read_recording(path: Path) -> dict[tuple[str, str], RecordedColumn]:
    """Every (entity path, component) column of the first recording of ``path``.

    Row ids (random per run) are left out; nothing else is. Raises MowerwatchError when the
    file is not a readable recording.
    """
    from rerun.chunk import RrdReader

    try:
        reader = RrdReader(path)
        chunks = [(c.entity_path, c.is_static, c.to_record_batch()) for c in reader.stream()]
    except Exception as err:  # rerun raises plain exceptions on bad files
        raise MowerwatchError(f"{path}: not a readable Rerun recording ({err})") from None
    temporal: dict[tuple[str, str], list[tuple[Any, Any]]] = {}
    static: dict[tuple[str, str], Any] = {}
    for entity, is_static, batch in chunks:
        names = batch.schema.names
        times = None
        if not is_static:
            if TIMELINE not in names:
                continue
            times = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        for name in names:
            if name == TIMELINE or name.startswith("rerun.controls"):
                continue
            col = batch.column(name)
            if is_static:
                static[(entity, name)] = col.slice(col.__len__() - 1)
            else:
                temporal.setdefault((entity, name), []).append((times, col))
    out: dict[tuple[str, str], RecordedColumn] = {}
    for key, arr in static.items():
        out[key] = _column(None, [arr])
    for key, parts in temporal.items():
        t = np.concatenate([np.asarray(p[0], dtype=np.int64) for p in parts])
        out[key] = _column(t, [p[1] for p in parts])
    return out


def _column(t_ns: I64Array | None, arrays: list[Any]) -> RecordedColumn:
    """Flatten list-typed Arrow columns into (lengths, values), rows sorted by time."""
    rows: list[Any] = []
    for arr in arrays:
        rows.extend(arr.to_pylist())
    lengths = np.asarray(
        [len(r) if isinstance(r, list) else (0 if r is None else 1) for r in rows],
        dtype=np.int64,
    )
    flat: list[Any] = []
    for r in rows:
        if isinstance(r, list):
            flat.extend(r)
        elif r is not None:
            flat.append(r)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in flat)
    values: npt.NDArray[Any]
    if numeric:
        values = np.asarray(flat, dtype=np.float64)
    else:  # one object per value, whatever it is (np.asarray would nest lists)
        values = np.empty(len(flat), dtype=object)
        values[:] = flat
    if t_ns is not None and t_ns.shape[0] > 1:
        order = np.argsort(t_ns, kind="stable")
        if not np.array_equal(order, np.arange(order.shape[0])):
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            index = np.concatenate(
                [np.arange(starts[i], starts[i] + lengths[i]) for i in order] or [np.empty(0, int)]
            ).astype(np.int64)
            values, lengths, t_ns = values[index], lengths[order], t_ns[order]
    return RecordedColumn(t_ns, lengths, values)


# --------------------------------------------------------------------------- focus (clips)


@dataclass(frozen=True)
class TimeFocus:
    """What a recording should open on: the plots' visible span and the time panel's
    selection, both ``(start_ns, end_ns)`` in the log's clock."""

    view_ns: tuple[int, int]
    selection_ns: tuple[int, int]


def focus_blueprint(blueprint: rrb.Blueprint, focus: TimeFocus) -> rrb.Blueprint:
    """``blueprint`` with every plot's time axis set to ``focus.view_ns`` and the time
    panel expanded with ``focus.selection_ns`` selected (Rerun 0.41 has no blueprint field
    for the time cursor; a time selection and visible ranges are what it allows)."""
    view_range = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(nanos=int(focus.view_ns[0])),
        end=rrb.TimeRangeBoundary.absolute(nanos=int(focus.view_ns[1])),
    )
    axis = rrb.TimeAxis(link="LinkToGlobal", view_range=view_range)

    def visit(part: rrb.Container | rrb.View) -> None:
        if isinstance(part, rrb.View):
            if "TimeAxis" in part.properties or part.class_identifier == "StateTimeline":
                part.properties["TimeAxis"] = axis  # time-series and state-timeline views
            return
        for child in part.contents:
            if isinstance(child, (rrb.Container, rrb.View)):
                visit(child)

    root = getattr(blueprint, "root_container", None)
    if root is not None:
        visit(root)
    blueprint.time_panel = rrb.TimePanel(
        timeline=TIMELINE,
        state="expanded",
        play_state="paused",
        time_selection=rrbc.AbsoluteTimeRange(
            min=rre.TimeInt(nanos=int(focus.selection_ns[0])),
            max=rre.TimeInt(nanos=int(focus.selection_ns[1])),
        ),
    )
    return blueprint


class _FocusedStream:
    """A RecordingStream whose ``send_blueprint`` sends the blueprint focused (used only
    while :meth:`RerunSink.begin` runs, so that the recording holds one blueprint)."""

    def __init__(self, rec: rr.RecordingStream, focus: TimeFocus) -> None:
        self._rec = rec
        self._focus = focus

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)

    def send_blueprint(self, blueprint: rrb.Blueprint, **kwargs: Any) -> None:
        self._rec.send_blueprint(focus_blueprint(blueprint, self._focus), **kwargs)


class FocusedRerunSink(RerunSink):
    """A :class:`RerunSink` whose recording opens on one span of time (``focus``): its one
    blueprint is the default layout with :func:`focus_blueprint` applied."""

    def __init__(self, *, focus: TimeFocus, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.focus = focus

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """As :meth:`RerunSink.begin`, with the blueprint focused."""
        real = self._rec
        self._rec = cast(rr.RecordingStream, _FocusedStream(real, self.focus))
        try:
            super().begin(properties, groups, detectors)
        finally:
            self._rec = real
