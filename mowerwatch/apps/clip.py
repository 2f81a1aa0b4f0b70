"""``mowerwatch clip``: one moment of a long log as a small bundle to attach to a bug report.

The bundle (a folder, or one ``.zip``) holds:

* ``clip.mcap``: the profile's mapped input topics (plus the ground-truth topic and any
  ``include_topics``) from ``warm-up + before`` ahead of the moment to ``after`` past it,
  the messages' original bytes and the log's own message definitions (ROS1 logs stay ROS1:
  schema encoding ``ros1msg``, message encoding ``ros1``; ROS2 logs ``ros2msg``/``ros2idl``
  and ``cdr``), zstd-compressed chunks, and an MCAP metadata record ``mowerwatch.clip``
  (tool version, source name and sha256, the source's and the clip's time ranges, profile,
  warm-up, command line). Everything else (GPS, cameras, logs) is left out and counted.
* ``clip.rrd``: the replay of ``clip.mcap`` (with the embedded blueprint opening on the
  window, the alarm selected in the time panel) and recording properties naming the tool,
  Python, rerun-sdk, rosbags, platform, the command line, the source and every setting.
* ``config.toml`` (the calibration in force, byte for byte, or a ``[meta]`` table saying
  that the defaults ran), ``report.json`` of the clip's replay (with a ``clip`` field), a
  ``README.md`` saying what happened and how to re-run it, and ``alarm.png`` (matplotlib,
  headless; optional extra ``mowerwatch[clip]``).

**Warm-up.** Each detector declares the seconds of input it needs before its statistics
are valid (``warmup_s``); the clip starts the largest declared warm-up plus
:data:`WARMUP_MARGIN_S` before the window. The clip is replayed at once and compared with
the original replay: the moment's alarm must come back with the same label and an onset
within one evaluation sample. If it does not, the warm-up is doubled (up to the log's
start, where a causal replay is identical by construction) unless ``extend_warmup`` is
off. The bundle is built in a temporary folder beside the output and renamed at the end,
so a failure leaves no half-written bundle.

Times are integer ns in the log's clock (header stamps where set) until they are printed.
"""

from __future__ import annotations

import json
import math
import platform
import re
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any, cast

import numpy as np

from mowerwatch import __version__
from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors.base import Detector
from mowerwatch.engine.replay import ReplayResult
from mowerwatch.engine.setup import LogReplay, prepare_log_replay, recording_id
from mowerwatch.errors import MowerwatchError
from mowerwatch.signals import I64Array
from mowerwatch.sinks.base import Sink
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent, save_truth, sidecar_path

DEFAULT_BEFORE_S = 20.0
DEFAULT_AFTER_S = 10.0
DEFAULT_WARMUP_S = 10.0
"""Warm-up assumed for a detector that declares none (``warmup_s``), s: above every value
the built-in detectors' code needs (their longest learning window is odometry_kf's 5 s)."""

WARMUP_MARGIN_S = 1.0
"""Added to the largest declared warm-up, s."""

MAX_WARMUP_TRIES = 6
"""Doublings of the warm-up tried before giving up on reproducing the alarm."""

CLIP_MCAP = "clip.mcap"
CLIP_RRD = "clip.rrd"
CONFIG_TOML = "config.toml"
REPORT_JSON = "report.json"
README_MD = "README.md"
ALARM_PNG = "alarm.png"
METADATA_NAME = "mowerwatch.clip"
"""Name of the MCAP metadata record that describes the clip."""

_NS = 1_000_000_000


class ClipError(MowerwatchError):
    """A clip cannot be made (bad time, alarm number, output folder...)."""


@dataclass(frozen=True)
class ClipRequest:
    """What to clip and where (the options of ``mowerwatch clip``).

    ``alarm``: ``"N"`` (N-th combined alarm, from 1) or ``"DETECTOR:N"``; ``at``: seconds
    from the log's first sample, an ISO time, or ns in the log's clock (``"...ns"`` or an
    integer of 16+ digits). Exactly one of them. ``report``: a report.json of a replay
    already done (its alarms are used instead of replaying ``log`` again; ``log``
    defaults to the report's input path).
    """

    out: Path
    log: Path | None = None
    alarm: str | None = None
    at: str | None = None
    before_s: float = DEFAULT_BEFORE_S
    after_s: float = DEFAULT_AFTER_S
    config: Path | None = None
    profile: str | None = None
    report: Path | None = None
    include_topics: tuple[str, ...] = ()
    zip: bool = False
    force: bool = False
    picture: bool = True
    extend_warmup: bool = True
    command_line: str = ""


@dataclass(frozen=True)
class Moment:
    """What the clip is about: an alarm (combined when ``detector`` is None) or a time."""

    t_ns: int
    title: str
    detector: str | None = None
    alarm: AlarmInterval | None = None


@dataclass(frozen=True)
class Reproduction:
    """One original alarm with its onset in the window, and what the clip's replay gave."""

    detector: str | None
    original: AlarmInterval
    clip: AlarmInterval | None
    onset_samples: int | None
    """Evaluation samples between the original and the clip's onset (None: not found)."""

    @property
    def ok(self) -> bool:
        """Same label, onset within one sample."""
        return self.clip is not None and self.onset_samples is not None and self.onset_samples <= 1


@dataclass
class ClipResult:
    """What :func:`make_clip` wrote."""

    out: Path
    moment: Moment
    window_ns: tuple[int, int]
    clip_ns: tuple[int, int]
    warmup_s: float
    declared_warmup_s: float
    reproductions: list[Reproduction]
    messages: dict[str, int]
    left_out: dict[str, int]
    files: dict[str, int] = field(default_factory=dict)
    """File name -> bytes, in the bundle."""
    bundle_bytes: int = 0
    """Size of what was written: the folder's files, or the .zip."""
    warnings: list[str] = field(default_factory=list)

    @property
    def reproduced(self) -> bool | None:
        """Whether the moment's alarm came back (None for a time without an alarm)."""
        if self.moment.alarm is None:
            return None
        return any(r.ok for r in self.reproductions if _same_target(r, self.moment))


# --------------------------------------------------------------------------- parsing


def parse_time(text: str, t0_ns: int) -> int:
    """``--at TIME`` -> ns in the log's clock: seconds from ``t0_ns`` (``"83.5"``, or
    ``"[H:]MM:SS"`` such as ``"83:20"``), ns
    (``"1700000083500000000"`` or ``"...ns"``), or an ISO 8601 time (UTC if no zone)."""
    s = text.strip()
    clock = re.fullmatch(r"(?:(\d+):)?(\d+):(\d+(?:\.\d*)?)", s)
    if clock:  # [H:]MM:SS(.s) from the start, as a field report says "minute 83"
        h, m, sec_text = clock.groups()
        return t0_ns + round((int(h or 0) * 3600 + int(m) * 60 + float(sec_text)) * _NS)
    if s.endswith("ns") and s[:-2].strip().lstrip("-").isdigit():
        return int(s[:-2])
    if s.lstrip("-").isdigit() and len(s.lstrip("-")) >= 16:
        return int(s)
    try:
        sec = float(s.removesuffix("s"))
    except ValueError:
        pass
    else:
        if not math.isfinite(sec):
            raise ClipError(f"--at {text!r} is not a time")
        return t0_ns + round(sec * _NS)
    try:
        when = datetime.fromisoformat(s)
    except ValueError:
        raise ClipError(
            f"--at {text!r} is not a time: give seconds from the log's start (83.5), "
            "an ISO time (2023-11-14T22:13:20Z) or ns in the log's clock (1700000000000000000ns)"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    delta = when - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86_400 + delta.seconds) * _NS + delta.microseconds * 1000


def pick_alarm(
    spec: str,
    combined: Sequence[AlarmInterval],
    per_detector: dict[str, list[AlarmInterval]],
    where: str,
) -> Moment:
    """``--alarm N`` or ``DETECTOR:N`` (N from 1) -> the alarm it names, or ClipError."""
    name, _, num = spec.rpartition(":")
    try:
        n = int(num)
    except ValueError:
        raise ClipError(f"--alarm {spec!r}: expected N or DETECTOR:N with N a number") from None
    if n < 1:
        raise ClipError(f"--alarm {spec!r}: alarms are numbered from 1")
    if name:
        if name not in per_detector:
            raise ClipError(
                f"--alarm {spec!r}: no detector {name!r} ran on {where}; "
                f"ran: {', '.join(per_detector) or 'none'}"
            )
        alarms: Sequence[AlarmInterval] = per_detector[name]
        what = f"{name} alarm"
    else:
        alarms = combined
        what = "combined alarm"
    if n > len(alarms):
        raise ClipError(
            f"--alarm {spec!r}: {where} has {len(alarms)} {what}s"
            + (f" (numbers 1..{len(alarms)})" if alarms else "")
        )
    a = alarms[n - 1]
    return Moment(a.start_ns, f"{what} {n} ({a.fault})", name or None, a)


# --------------------------------------------------------------------------- helpers


def iso(t_ns: int) -> str:
    """UTC ISO time of ns since the epoch, ms resolution."""
    when = datetime.fromtimestamp(t_ns // _NS, UTC).replace(microsecond=(t_ns % _NS) // 1000)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def declared_warmup_s(det: Detector) -> float:
    """The warm-up a detector declares (``warmup_s``, instance setting or class value), s,
    else :data:`DEFAULT_WARMUP_S`."""
    value = getattr(det, "warmup_s", getattr(type(det), "warmup_s", DEFAULT_WARMUP_S))
    try:
        return max(0.0, float(value))
    except (TypeError, ValueError):
        return DEFAULT_WARMUP_S


def _versions() -> dict[str, str]:
    def ver(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return ""

    return {
        "python_version": platform.python_version(),
        "rerun_sdk_version": ver("rerun-sdk"),
        "rosbags_version": ver("rosbags"),
        "numpy_version": ver("numpy"),
        "mcap_version": ver("mcap"),
        "platform": platform.platform(),
    }


def _same_target(r: Reproduction, m: Moment) -> bool:
    return m.alarm is not None and r.detector == m.detector and r.original == m.alarm


class _Tee:
    """Forwards every call of the Sink protocol to several sinks, in order (whatever the
    protocol's methods are: it grows as the engine learns to say more)."""

    def __init__(self, *sinks: Any) -> None:
        self._sinks = sinks

    def __getattr__(self, name: str) -> Any:
        methods = [getattr(s, name) for s in self._sinks]

        def fan_out(*args: Any, **kwargs: Any) -> None:
            for method in methods:
                method(*args, **kwargs)

        return fan_out


# --------------------------------------------------------------------------- original


@dataclass
class _Original:
    """The original replay's facts the clip needs (from a replay or a report.json)."""

    t_start_ns: int
    t_end_ns: int
    combined: list[AlarmInterval]
    per_detector: dict[str, list[AlarmInterval]]
    truth: list[TruthEvent]
    profile: str


def _from_result(r: ReplayResult) -> _Original:
    if r.t_start_ns is None or r.t_end_ns is None:
        raise ClipError(f"{r.source_name} has no samples of the profile's topics")
    return _Original(r.t_start_ns, r.t_end_ns, r.alarms, r.detector_alarms, r.truth, r.profile_name)


def _intervals(items: Any, where: str) -> list[AlarmInterval]:
    try:
        return [AlarmInterval(int(a["start_ns"]), int(a["end_ns"]), str(a["fault"])) for a in items]
    except (KeyError, TypeError, ValueError) as err:
        raise ClipError(f"{where}: malformed alarm list ({err})") from err


def _load_report(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ClipError(f"report {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ClipError(f"report {path} is not a readable report.json: {err}") from err
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith("mowerwatch.report/"):
        raise ClipError(f"{path} is not a mowerwatch report.json (no 'schema' mowerwatch.report/1)")
    return doc


def _from_report(doc: dict[str, Any], where: str) -> _Original:
    inp = doc.get("input") or {}
    if inp.get("start_ns") is None or inp.get("end_ns") is None:
        raise ClipError(f"{where}: the replay it reports had no samples")
    per = {
        name: _intervals(d.get("alarms", []), where)
        for name, d in (doc.get("detectors") or {}).items()
    }
    truth = [TruthEvent.from_dict(e) for e in doc.get("truth", [])]
    return _Original(
        int(inp["start_ns"]),
        int(inp["end_ns"]),
        _intervals(doc.get("alarms", []), where),
        per,
        truth,
        str(inp.get("profile", "")),
    )


def _check_report_settings(doc: dict[str, Any], prep: LogReplay, where: str) -> None:
    """The detectors built from --config must be the ones the report's replay ran."""
    mine = {d.name: d.settings() for d in prep.detectors}
    theirs = {n: d.get("settings", {}) for n, d in (doc.get("detectors") or {}).items()}
    for name, settings in theirs.items():
        have = json.loads(json.dumps(mine.get(name, {})))
        for key, value in settings.items():
            if have.get(key) != value:
                raise ClipError(
                    f"{where} was made with other settings ({name}.{key} = {value!r} there, "
                    f"{have.get(key)!r} here): pass the --config that replay used"
                )


# --------------------------------------------------------------------------- clip.mcap


def _schema_of(fmt: str, text: str, msgtype: str, ros1: bool) -> tuple[str, str, str]:
    """(schema name, schema encoding, message encoding) for one connection."""
    if ros1:
        name = msgtype.replace("/msg/", "/", 1) if msgtype.count("/") == 2 else msgtype
        return name, "ros1msg", "ros1"
    return msgtype, "ros2idl" if fmt == "idl" else "ros2msg", "cdr"


def write_clip_mcap(
    log: Path,
    out: Path,
    topics: set[str],
    start_ns: int,
    end_ns: int,
    meta: dict[str, str],
) -> tuple[dict[str, int], dict[str, int]]:
    """Copy the messages of ``topics`` with log time in ``[start_ns, end_ns]`` from ``log``
    to the MCAP file ``out`` (original bytes and definitions, zstd chunks, metadata record
    :data:`METADATA_NAME` = ``meta``). Returns (messages written per topic, messages left
    out per topic: other topics over the whole log, as counted in its index)."""
    from mcap.writer import CompressionType, Writer

    from mowerwatch.sources.rawlog import READ_ERRORS, open_raw

    raw = open_raw(log)
    written: dict[str, int] = {}
    left_out: dict[str, int] = {}
    try:
        ros1 = not raw.cdr
        conns = {c.id: c for c in raw.connections if c.topic in topics}
        for c in raw.connections:
            if c.topic not in topics:
                left_out[c.topic] = left_out.get(c.topic, 0) + c.count
        with out.open("wb") as fh:
            writer = Writer(fh, compression=CompressionType.ZSTD)
            writer.start(profile="ros1" if ros1 else "ros2", library=f"mowerwatch {__version__}")
            schema_ids: dict[str, int] = {}
            channel_ids: dict[int, int] = {}
            for cid, c in sorted(conns.items(), key=lambda kv: (kv[1].topic, kv[0])):
                fmt, text, _msgtype = raw.definitions.get(cid, ("", "", c.msgtype))
                if not text:  # a log without stored definitions: the typestore's own
                    try:
                        text = raw.typestore.generate_msgdef(c.msgtype, 1 if ros1 else 2)[0]
                        fmt = "msg"
                    except Exception:  # rosbags raises its own errors for unknown types
                        text = ""
                name, enc, msg_enc = _schema_of(fmt, text, c.msgtype, ros1)
                if name not in schema_ids:
                    schema_ids[name] = writer.register_schema(name, enc, text.encode())
                channel_ids[cid] = writer.register_channel(
                    c.topic, msg_enc, schema_ids[name], {} if ros1 else {"offered_qos_profiles": ""}
                )
                written.setdefault(c.topic, 0)
            seq: dict[int, int] = dict.fromkeys(channel_ids, 0)
            try:
                for conn, log_ns, data in raw.messages(set(conns)):
                    if log_ns > end_ns + _NS:  # logs are in log-time order: nothing more
                        break
                    if log_ns < start_ns or log_ns > end_ns:
                        continue
                    cid = conn.id
                    writer.add_message(channel_ids[cid], log_ns, bytes(data), log_ns, seq[cid])
                    seq[cid] += 1
                    written[conns[cid].topic] += 1
            except READ_ERRORS as err:
                raise ClipError(f"cannot read {log}: {err}") from err
            writer.add_metadata(METADATA_NAME, dict(meta))
            writer.finish()  # type: ignore[no-untyped-call]
    finally:
        raw.close()
    return written, left_out


# --------------------------------------------------------------------------- comparison


def _onset_index(t_ns: I64Array, onset: int) -> int:
    return int(np.searchsorted(t_ns, onset, side="left"))


def compare_alarms(
    combined: Sequence[AlarmInterval],
    per_detector: Mapping[str, Sequence[AlarmInterval]],
    clip_result: ReplayResult,
    mem: MemorySink,
    window_ns: tuple[int, int],
) -> list[Reproduction]:
    """For every original alarm (combined and per detector) with onset in ``window_ns``:
    the clip's alarm of the same label whose onset is nearest, in evaluation samples."""
    outs = {n: mem.output(n) for n in clip_result.detectors}
    combined_names = [n for n, d in clip_result.detectors.items() if d.in_combined]
    t_comb = (
        np.unique(np.concatenate([outs[n].t_ns for n in combined_names]))
        if combined_names
        else np.empty(0, dtype=np.int64)
    )
    out: list[Reproduction] = []
    lists: list[tuple[str | None, Sequence[AlarmInterval], list[AlarmInterval], I64Array]] = [
        (None, combined, clip_result.alarms, t_comb)
    ]
    for name, alarms in per_detector.items():
        if name in outs:
            lists.append((name, alarms, clip_result.detector_alarms.get(name, []), outs[name].t_ns))
    for det, orig_alarms, clip_alarms, t_eval in lists:
        for a in orig_alarms:
            if not window_ns[0] <= a.start_ns <= window_ns[1]:
                continue
            best: tuple[int, AlarmInterval] | None = None
            i0 = _onset_index(t_eval, a.start_ns)
            for c in clip_alarms:
                if c.fault != a.fault:
                    continue
                d = abs(_onset_index(t_eval, c.start_ns) - i0)
                if best is None or d < best[0]:
                    best = (d, c)
            out.append(
                Reproduction(
                    det, a, best[1] if best else None, best[0] if best is not None else None
                )
            )
    return out


# --------------------------------------------------------------------------- the bundle


def _out_path(req: ClipRequest) -> Path:
    out = Path(req.out)
    if req.zip:
        return out if out.suffix == ".zip" else out.with_name(out.name + ".zip")
    return out


def _check_out(final: Path, force: bool) -> None:
    if final.is_dir():
        if any(final.iterdir()) and not force:
            raise ClipError(f"output {final} exists and is not empty (use --force to replace it)")
    elif final.exists() and not force:
        raise ClipError(f"output {final} exists (use --force to replace it)")
    if not final.parent.is_dir():
        raise ClipError(f"output folder {final.parent} does not exist")


def _check_not_input(final: Path, inputs: Sequence[Path | None]) -> None:
    """Refuse an output that is, or (a folder) holds, one of the inputs: ``--force`` would
    delete it."""
    target = final.resolve()
    for src in inputs:
        if src is None or not Path(src).exists():
            continue
        path = Path(src).resolve()
        if path == target or target in path.parents:
            raise ClipError(f"output {final} holds the input {src}; refusing to replace it")


def _replay_clip(
    path: Path,
    profile: str,
    cfg: dict[str, Any] | None,
    names: Sequence[str] | None,
    rrd: Path | None,
    props: dict[str, str],
    focus: Any,
) -> tuple[LogReplay, ReplayResult, MemorySink]:
    prep = prepare_log_replay(
        path, profile=profile, config=cfg, config_path=Path(CONFIG_TOML), names=names
    )
    prep.properties.update(props)
    mem = MemorySink()
    sinks: list[Any] = [mem]
    if rrd is not None:
        from mowerwatch.sinks.rerun_sink import FocusedRerunSink

        try:
            sinks.append(
                FocusedRerunSink(
                    recording_name=CLIP_RRD,
                    save=rrd,
                    focus=focus,
                    recording_id=recording_id(prep.properties),
                )
            )
        except (OSError, ValueError, RuntimeError) as err:
            raise ClipError(f"cannot write {rrd}: {err}") from err
    result = prep.run(cast("Sink", _Tee(*sinks)))
    return prep, result, mem


def make_clip(req: ClipRequest) -> ClipResult:
    """Build the bundle of :class:`ClipRequest` (see the module docstring). Raises
    :class:`~mowerwatch.errors.MowerwatchError` subclasses with one-line messages."""
    from mowerwatch.config import load_config

    if (req.alarm is None) == (req.at is None):
        raise ClipError("give exactly one of --alarm N and --at TIME")
    for name, v in (("--before", req.before_s), ("--after", req.after_s)):
        if not (math.isfinite(v) and v >= 0):
            raise ClipError(f"{name} {v} must be a number of seconds >= 0")
    final = _out_path(req)
    _check_out(final, req.force)
    cfg = load_config(req.config) if req.config is not None else None

    doc: dict[str, Any] | None = None
    log = req.log
    if req.report is not None:
        doc = _load_report(req.report)
        if log is None:
            log = Path(str((doc.get("input") or {}).get("path", "")))
    if log is None:
        raise ClipError("give the LOG to clip (or --report report.json)")
    profile_path = Path(req.profile) if req.profile and req.profile.endswith(".toml") else None
    _check_not_input(final, [log, req.config, req.report, profile_path])
    profile = req.profile
    if profile is None and doc is not None:
        profile = str((doc.get("input") or {}).get("profile") or "") or None
    names = list(doc.get("detectors") or {}) if doc is not None else None
    prep = prepare_log_replay(
        log, profile=profile, config=cfg, config_path=req.config, names=names or None
    )
    all_topics = {c.topic for c in prep.source.raw.connections}
    unknown = [t for t in req.include_topics if t not in all_topics]
    if unknown:
        prep.source.raw.close()
        raise ClipError(
            f"--include-topic {', '.join(unknown)}: not in {log}; its topics: "
            + ", ".join(sorted(all_topics))
        )
    if doc is not None:
        assert req.report is not None
        where = str(req.report)
        sha = (doc.get("input") or {}).get("sha256")
        if sha and sha != prep.sha256:
            raise ClipError(f"{log} is not the log {where} was made from (sha256 differs)")
        _check_report_settings(doc, prep, where)
        prep.source.raw.close()
        original = _from_report(doc, where)
    else:
        original = _from_result(prep.run())
        where = str(log)

    if req.alarm is not None:
        moment = pick_alarm(req.alarm, original.combined, original.per_detector, where)
    else:
        assert req.at is not None
        t = parse_time(req.at, original.t_start_ns)
        if not original.t_start_ns <= t <= original.t_end_ns:
            span = (original.t_end_ns - original.t_start_ns) / _NS
            raise ClipError(
                f"--at {req.at} is outside the log ({(t - original.t_start_ns) / _NS:.3f} s from "
                f"its start; the log spans 0 .. {span:.3f} s, {iso(original.t_start_ns)} .. "
                f"{iso(original.t_end_ns)})"
            )
        moment = Moment(t, f"time {(t - original.t_start_ns) / _NS:.3f} s ({iso(t)})")

    w0 = max(original.t_start_ns, moment.t_ns - round(req.before_s * _NS))
    w1 = min(original.t_end_ns, moment.t_ns + round(req.after_s * _NS))
    declared = max((declared_warmup_s(d) for d in prep.detectors), default=0.0)
    warmup = declared + WARMUP_MARGIN_S

    topics = {t for ts in prep.source.group_topics.values() for t in ts}
    truth_topics = {
        c.topic for c in prep.source.raw.connections if c.topic.rstrip("/") == TRUTH_TOPIC
    }
    topics |= truth_topics | set(req.include_topics)
    profile_name = original.profile or prep.source.profile_name
    profile_arg = req.profile if req.profile is not None else profile_name
    profile_file = Path(profile_arg) if profile_arg.endswith(".toml") else None

    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    except OSError as err:
        raise ClipError(f"cannot write in {final.parent}: {err.strerror or err}") from err
    _chmod_default(tmp)
    try:
        result = _build(
            req,
            tmp,
            final,
            log,
            prep,
            original,
            moment,
            (w0, w1),
            warmup,
            declared,
            topics,
            cfg,
            profile_file.name if profile_file else profile_arg,
            profile_file,
            names,
        )
        _install(tmp, final, req.zip)
    except OSError as err:  # a full disk, a folder we may not replace
        shutil.rmtree(tmp, ignore_errors=True)
        raise ClipError(f"cannot write the bundle {final}: {err.strerror or err}") from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    result.out = final
    result.bundle_bytes = final.stat().st_size if req.zip else sum(result.files.values())
    return result


def _chmod_default(path: Path) -> None:
    """Give a folder from mkdtemp (mode 0700) the mode a plain mkdir would have."""
    import os

    mask = os.umask(0)
    os.umask(mask)
    path.chmod(0o777 & ~mask)


def _build(
    req: ClipRequest,
    tmp: Path,
    final: Path,
    log: Path,
    prep: LogReplay,
    original: _Original,
    moment: Moment,
    window: tuple[int, int],
    warmup: float,
    declared: float,
    topics: set[str],
    cfg: dict[str, Any] | None,
    profile_arg: str,
    profile_file: Path | None,
    names: Sequence[str] | None,
) -> ClipResult:
    from mowerwatch.sinks.report import build_report, write_report
    from mowerwatch.sinks.rerun_sink import TimeFocus

    if req.config is not None:
        shutil.copyfile(req.config, tmp / CONFIG_TOML)
    else:
        from mowerwatch.config import write_config

        write_config(
            tmp / CONFIG_TOML,
            {
                "meta": {
                    "tool": "mowerwatch",
                    "tool_version": __version__,
                    "note": "no calibration file: every detector ran with its defaults",
                }
            },
        )
    if profile_file is not None:
        shutil.copyfile(profile_file, tmp / profile_file.name)
    sel_end = moment.alarm.end_ns if moment.alarm is not None else moment.t_ns
    focus = TimeFocus(
        view_ns=window,
        selection_ns=(moment.t_ns, max(min(sel_end, window[1]), moment.t_ns + 1)),
    )
    base_props = {
        **_versions(),
        "command_line": req.command_line,
        "clip.source_file": log.name,
        "clip.source_sha256": prep.sha256,
        "clip.source_start_ns": str(original.t_start_ns),
        "clip.source_end_ns": str(original.t_end_ns),
        "clip.window_start_ns": str(window[0]),
        "clip.window_end_ns": str(window[1]),
        "clip.moment": moment.title,
        "clip.moment_ns": str(moment.t_ns),
    }
    mcap_path = tmp / CLIP_MCAP
    tries = 0
    while True:
        start = max(original.t_start_ns, window[0] - round(warmup * _NS))
        meta = {
            "tool": "mowerwatch",
            "tool_version": __version__,
            "source_file": log.name,
            "source_sha256": prep.sha256,
            "source_start_ns": str(original.t_start_ns),
            "source_end_ns": str(original.t_end_ns),
            "clip_start_ns": str(start),
            "clip_end_ns": str(window[1]),
            "window_start_ns": str(window[0]),
            "window_end_ns": str(window[1]),
            "warmup_s": f"{warmup:g}",
            "profile": profile_arg,
            "moment": moment.title,
            "moment_ns": str(moment.t_ns),
            "command_line": req.command_line,
        }
        written, left_out = write_clip_mcap(log, mcap_path, topics, start, window[1], meta)
        if original.truth and not any(t.rstrip("/") == TRUTH_TOPIC for t in written):
            # ground truth from the source's sidecar file: the clip gets its own
            save_truth(
                sidecar_path(mcap_path),
                [e for e in original.truth if e.end_ns >= start and e.start_ns <= window[1]],
                {"source_file": log.name, "source_sha256": prep.sha256},
            )
        props = {**base_props, "clip.warmup_s": f"{warmup:g}", "clip.start_ns": str(start)}
        clip_prep, clip_res, mem = _replay_clip(
            mcap_path,
            profile_arg if profile_file is None else str(tmp / profile_arg),
            cfg,
            names,
            tmp / CLIP_RRD,
            props,
            focus,
        )
        reps = compare_alarms(original.combined, original.per_detector, clip_res, mem, window)
        target_ok = moment.alarm is None or any(r.ok for r in reps if _same_target(r, moment))
        at_start = start <= original.t_start_ns
        if target_ok or at_start or not req.extend_warmup or tries >= MAX_WARMUP_TRIES:
            break
        tries += 1
        warmup *= 2
    warnings: list[str] = []
    if not target_ok:
        warnings.append(
            f"the clip's replay does not reproduce {moment.title} (warm-up {warmup:g} s)"
        )
    if warmup > declared + WARMUP_MARGIN_S:
        warnings.append(
            f"warm-up extended from {declared + WARMUP_MARGIN_S:g} s to {warmup:g} s "
            "to reproduce the alarm"
        )
    res = ClipResult(
        final,
        moment,
        window,
        (start, window[1]),
        warmup,
        declared,
        reps,
        written,
        left_out,
        warnings=warnings,
    )
    report = build_report(
        clip_res,
        input_path=Path(CLIP_MCAP),
        sha256=clip_prep.sha256,
        message_counts=clip_prep.source.message_counts,
        recording=Path(CLIP_RRD),
    )
    report["clip"] = {
        "source": {
            "name": log.name,
            "sha256": prep.sha256,
            "start_ns": original.t_start_ns,
            "end_ns": original.t_end_ns,
        },
        "moment": {"title": moment.title, "t_ns": moment.t_ns, "detector": moment.detector},
        "window_start_ns": window[0],
        "window_end_ns": window[1],
        "clip_start_ns": start,
        "warmup_s": warmup,
        "declared_warmup_s": declared,
        "left_out_topics": dict(sorted(left_out.items())),
        "reproduced": [
            {
                "detector": r.detector,
                "original": r.original.to_dict(),
                "clip": r.clip.to_dict() if r.clip else None,
                "onset_samples": r.onset_samples,
                "ok": r.ok,
            }
            for r in reps
        ],
        "command_line": req.command_line,
    }
    write_report(tmp / REPORT_JSON, report)
    if req.picture:
        try:
            from mowerwatch.apps.clip_picture import draw_alarm_png

            draw_alarm_png(tmp / ALARM_PNG, mem, clip_res, moment, window, original.truth, log.name)
        except ImportError:
            warnings.append(
                "alarm.png not drawn: matplotlib is missing (pip install 'mowerwatch[clip]')"
            )
    sizes = {p.name: p.stat().st_size for p in tmp.iterdir() if p.is_file()}
    (tmp / README_MD).write_text(_readme(req, res, log, prep, original, mem, profile_arg, sizes))
    res.files = {p.name: p.stat().st_size for p in sorted(tmp.iterdir()) if p.is_file()}
    return res


def _install(tmp: Path, final: Path, as_zip: bool) -> None:
    """Move the finished bundle in place (replacing an old one only now)."""
    if as_zip:
        part = tmp.with_name(tmp.name + ".zip")
        inner = final.name.removesuffix(".zip")
        with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for p in sorted(tmp.iterdir()):
                zf.write(p, f"{inner}/{p.name}")
        if final.is_dir():
            shutil.rmtree(final)
        part.replace(final)
        shutil.rmtree(tmp, ignore_errors=True)
        return
    if final.is_dir():
        shutil.rmtree(final)
    elif final.exists():
        final.unlink()
    tmp.replace(final)


# --------------------------------------------------------------------------- README.md


def _rel(t_ns: int, t0: int) -> str:
    return f"{(t_ns - t0) / _NS:.3f} s"


def onset_statistics(mem: MemorySink, name: str, onset_ns: int) -> list[tuple[str, float, float]]:
    """(statistic, value, threshold) of one detector at its first evaluation at or after
    ``onset_ns`` (empty if it has none)."""
    out = mem.output(name)
    i = _onset_index(out.t_ns, onset_ns)
    if i >= len(out):
        return []
    return [
        (s, float(v[i]), float(out.thresholds.get(s, np.full(len(out), np.nan))[i]))
        for s, v in out.statistics.items()
    ]


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.4g}"


def _readme(
    req: ClipRequest,
    res: ClipResult,
    log: Path,
    prep: LogReplay,
    original: _Original,
    mem: MemorySink,
    profile_arg: str,
    sizes: dict[str, int],
) -> str:
    t0 = original.t_start_ns
    m = res.moment
    lines = [f"# mowerwatch clip: {log.name}, {m.title}", ""]
    lines += ["## What happened", ""]
    if m.alarm is not None:
        a = m.alarm
        lines.append(
            f"- **{m.title}**: `{a.fault}` from {_rel(a.start_ns, t0)} to {_rel(a.end_ns, t0)} "
            f"of the log ({iso(a.start_ns)} .. {iso(a.end_ns)}; log clock "
            f"{a.start_ns} .. {a.end_ns} ns), "
            + (f"raised by detector `{m.detector}`." if m.detector else "combined decision.")
        )
    else:
        lines.append(f"- **{m.title}** (log clock {m.t_ns} ns).")
    alarming = [
        (n, a)
        for n, alarms in original.per_detector.items()
        for a in alarms
        if a.start_ns <= m.t_ns < max(a.end_ns, a.start_ns + 1)
    ]
    if alarming:
        lines.append("- Detectors alarming at that moment (original replay):")
        for n, a in alarming:
            lines.append(
                f"  - `{n}`: `{a.fault}` from {_rel(a.start_ns, t0)} to {_rel(a.end_ns, t0)}"
            )
    else:
        lines.append("- No detector alarms at that moment in the original replay.")
    shown = [m.detector] if m.detector else [n for n, _ in alarming]
    for n in dict.fromkeys(shown):
        if n is None:
            continue
        det_alarm = next((a for dn, a in alarming if dn == n), m.alarm if m.detector == n else None)
        onset = det_alarm.start_ns if det_alarm is not None else m.t_ns
        stats = onset_statistics(mem, n, onset)
        if stats:
            lines += [
                "",
                f"`{n}` at its onset ({_rel(onset, t0)}), statistic against threshold "
                "(alarm when statistic > threshold):",
                "",
                "| statistic | value | threshold |",
                "|---|---|---|",
            ]
            lines += [f"| {s} | {_fmt(v)} | {_fmt(th)} |" for s, v, th in stats]
    truth = [
        e for e in original.truth if e.end_ns >= res.window_ns[0] and e.start_ns <= res.window_ns[1]
    ]
    if truth:
        lines += ["", "Ground truth in the window:"]
        lines += [
            f"- `{e.kind}` ({e.mode}) from {_rel(e.start_ns, t0)} to {_rel(e.end_ns, t0)}"
            for e in truth
        ]
    lines += ["", "## Does the clip reproduce it?", ""]
    if res.reproductions:
        lines += [
            "| alarm | original onset | clip onset | samples apart | same |",
            "|---|---|---|---|---|",
        ]
        for r in res.reproductions:
            who = f"`{r.detector}`" if r.detector else "combined"
            clip_onset = _rel(r.clip.start_ns, t0) if r.clip else "-"
            lines.append(
                f"| {who} `{r.original.fault}` | {_rel(r.original.start_ns, t0)} | {clip_onset} | "
                f"{r.onset_samples if r.onset_samples is not None else '-'} | "
                f"{'yes' if r.ok else 'NO'} |"
            )
    else:
        lines.append("No alarm of the original replay starts inside the window.")
    lines += [
        "",
        f"clip.mcap starts {(res.window_ns[0] - res.clip_ns[0]) / _NS:.3f} s before the "
        f"window (warm-up {res.warmup_s:g} s"
        f"{', cut at the log start' if res.clip_ns[0] <= original.t_start_ns else ''}; "
        "the largest warm-up a "
        f"detector declares is {res.declared_warmup_s:g} s, plus {WARMUP_MARGIN_S:g} s).",
    ]
    lines += [f"- warning: {w}" for w in res.warnings]
    cfg_note = f"`{req.config.name}`" if req.config else "none (defaults)"
    lines += [
        "",
        "## The clip",
        "",
        f"- source: `{log.name}`, sha256 `{prep.sha256}`",
        f"- source span: {iso(original.t_start_ns)} .. {iso(original.t_end_ns)} "
        f"({(original.t_end_ns - original.t_start_ns) / _NS:.3f} s)",
        f"- window: {_rel(res.window_ns[0], t0)} .. {_rel(res.window_ns[1], t0)} of the log; "
        f"clip.mcap from {_rel(res.clip_ns[0], t0)} (warm-up)",
        f"- profile: `{profile_arg}`; calibration: {cfg_note} (copied as `config.toml`)",
        "- messages in clip.mcap: "
        + ", ".join(f"`{t}` {n}" for t, n in sorted(res.messages.items())),
        "- left out (not mapped by the profile; `--include-topic` adds one): "
        + (", ".join(f"`{t}` ({n} in the log)" for t, n in sorted(res.left_out.items())) or "none"),
        f"- made by: `{req.command_line}`" if req.command_line else "- made by: mowerwatch clip",
        f"- mowerwatch {__version__}, Python {platform.python_version()}, {platform.platform()}",
        "",
        "## Reproduce",
        "",
        "```sh",
        f"mowerwatch replay {CLIP_MCAP} --config {CONFIG_TOML} --profile {profile_arg} "
        "--save replay.rrd --report replay.json",
        f"rerun {CLIP_RRD}      # the recording of this clip, opening on the window",
        "```",
        "",
        f"`{CLIP_RRD}` opens on the window with the alarm selected in the time panel "
        "(Rerun 0.41's blueprint has no time-cursor field).",
        "",
        "## Files",
        "",
        "| file | bytes |",
        "|---|---|",
    ]
    lines += [f"| `{name}` | {size:,} |" for name, size in sorted(sizes.items())]
    lines.append(f"| `{README_MD}` | this file |")
    if ALARM_PNG in sizes:
        lines += ["", f"![signals and statistics around the moment]({ALARM_PNG})"]
    return "\n".join(lines) + "\n"


__all__ = [
    "ClipError",
    "ClipRequest",
    "ClipResult",
    "make_clip",
    "parse_time",
    "pick_alarm",
    "write_clip_mcap",
]
