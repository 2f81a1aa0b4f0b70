"""Side-by-side comparison of detector variants on the same logs (``mowerwatch compare``).

A *variant* is a name and a spec: ``default`` or a ``mower.toml``, optionally followed by
``,<detector>.<key>=<value>`` overrides and ``,detectors=a+b`` (a subset). The first variant
is the baseline.

**One pass per log**: the log is read, decoded and merged once (one
:class:`~mowerwatch.engine.merge.Merger`); every released batch is fed to one
:class:`~mowerwatch.engine.step.Stepper` per variant, each with its own detectors and its own
view of the one recording (:class:`~mowerwatch.sinks.rerun_sink.VariantView`). K variants
cost one decode plus K times the detector work.

Scoring uses :mod:`mowerwatch.evaluation.matching` (the rules of ``mowerwatch evaluate``) on the
combined decision. Times in the output are seconds from the log's first sample.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch import __version__
from mowerwatch.alarms import AlarmInterval
from mowerwatch.config import load_config
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import Detector
from mowerwatch.engine.merge import Merger
from mowerwatch.engine.setup import make_detectors, recording_properties, source_rates
from mowerwatch.engine.step import Stepper, restart_warnings
from mowerwatch.errors import ConfigError
from mowerwatch.evaluation.matching import (
    NS_PER_H,
    NS_PER_S,
    MatchRules,
    event_window,
    merge_alarms,
    score_log,
)
from mowerwatch.results import ReplayResult
from mowerwatch.sinks.base import Sink
from mowerwatch.sources.base import Source
from mowerwatch.truth import TruthEvent

COMPARE_SCHEMA = "mowerwatch.compare/1"
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Variant:
    """One parsed ``NAME=SPEC``: the config dict (overrides applied) and detector subset."""

    name: str
    spec: str
    config: dict[str, dict[str, Any]]
    detectors: tuple[str, ...] | None
    config_path: Path | None = None


def _parse_value(text: str) -> Any:
    """A TOML value (number, bool, quoted string); a bare word is taken as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _settable(detector: str, config: Mapping[str, Any]) -> set[str]:
    """Keys an override may set for ``detector``: every field of its settings dataclass,
    and the calibration parameters the config already holds for it."""
    cls = REGISTRY[detector]
    keys = set(cls.settings_type.names())
    table = config.get(detector)
    if isinstance(table, Mapping):
        keys |= {k for k in table if cls.is_calibration_key(k)}
    return keys


def parse_variant(text: str) -> Variant:
    """Parse ``NAME=SPEC``; raises ConfigError naming what is wrong."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or not spec.strip():
        raise ConfigError(f"--variant {text!r}: expected NAME=SPEC, e.g. A=default")
    if not _NAME.match(name):
        raise ConfigError(f"--variant {text!r}: the name may hold only letters, digits, _ and -")
    head, *parts = [p.strip() for p in spec.split(",")]
    config: dict[str, dict[str, Any]] = {}
    config_path: Path | None = None
    if head != "default":
        config_path = Path(head)
        config = {k: dict(v) for k, v in load_config(config_path).items()}
    detectors: tuple[str, ...] | None = None
    overrides: list[tuple[str, str, Any]] = []
    for part in parts:
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq:
            raise ConfigError(f"variant {name}: {part!r} is not KEY=VALUE")
        if key == "detectors":
            detectors = tuple(d.strip() for d in value.split("+") if d.strip())
            bad = [d for d in detectors if d not in REGISTRY]
            if bad or not detectors:
                raise ConfigError(
                    f"variant {name}: unknown detector {', '.join(bad) or '(none given)'}; "
                    f"known: {', '.join(REGISTRY)}"
                )
            continue
        det, dot, setting = key.partition(".")
        if not dot or not setting:
            raise ConfigError(
                f"variant {name}: unknown variant key {key!r} "
                "(expected detectors=a+b or <detector>.<setting>=VALUE)"
            )
        if det not in REGISTRY:
            raise ConfigError(
                f"variant {name}: unknown detector {det!r} in {key!r}; known: {', '.join(REGISTRY)}"
            )
        allowed = _settable(det, config)
        if setting not in allowed:
            raise ConfigError(
                f"variant {name}: detector {det} has no setting {setting!r}; settable: "
                f"{', '.join(sorted(allowed))}"
            )
        overrides.append((det, setting, _parse_value(value.strip())))
    for det, setting, value in overrides:
        config.setdefault(det, {})[setting] = value
    return Variant(name, spec, config, detectors, config_path)


def parse_variants(texts: Sequence[str]) -> list[Variant]:
    """Parse every ``--variant``; at least one, names unique."""
    if not texts:
        raise ConfigError("give at least one --variant NAME=SPEC (the first is the baseline)")
    variants = [parse_variant(t) for t in texts]
    seen: set[str] = set()
    for v in variants:
        if v.name in seen:
            raise ConfigError(f"two variants are named {v.name!r}")
        seen.add(v.name)
    return variants


# --------------------------------------------------------------------------- one pass


@dataclass
class VariantRun:
    """One variant's detectors on one log."""

    variant: Variant
    detectors: list[Detector]
    skipped: dict[str, str]
    result: ReplayResult | None = None


def build_runs(source: Source, variants: Sequence[Variant]) -> list[VariantRun]:
    """Instantiate each variant's detectors for a source (ConfigError on bad settings)."""
    runs = []
    for v in variants:
        try:
            dets, skipped = make_detectors(
                source.available, v.config, v.detectors, rates=source_rates(source)
            )
        except ConfigError as err:
            raise ConfigError(f"variant {v.name}: {err}") from None
        runs.append(VariantRun(v, dets, skipped))
    return runs


def replay_variants(
    source: Source,
    runs: Sequence[VariantRun],
    sinks: Sequence[Sink | None],
    properties: Sequence[Mapping[str, str]],
    *,
    max_lag_ns: int = 1_000_000_000,
    batch_ns: int = 10_000_000_000,
    batch_rows: int = 16_384,
    stop: Callable[[], str | None] | None = None,
) -> str | None:
    """Read ``source`` once and step every variant's detectors over the same batches;
    fills each run's :attr:`VariantRun.result`.

    ``stop`` is asked after every chunk read (as in :func:`~mowerwatch.engine.replay.replay`):
    when it gives a reason, the pass ends there as if the log ended, and that reason is
    returned (results marked ``interrupted``); else None."""
    merger = Merger(
        getattr(source, "group_topics", {}),
        source.available,
        max_lag_ns=max_lag_ns,
        batch_ns=batch_ns,
        batch_rows=batch_rows,
    )
    steppers = [Stepper(r.detectors, s) for r, s in zip(runs, sinks, strict=True)]
    for st, run, props in zip(steppers, runs, properties, strict=True):
        st.begin(props, source.available, run.skipped)
    interrupted: str | None = None
    for chunk in source.chunks():
        issues, batch = merger.push(chunk)
        for st in steppers:
            st.log_issues(issues)
            if batch is not None:
                st.step(batch)
        if stop is not None and (interrupted := stop()) is not None:
            break
    last = merger.finish()
    if last is not None:
        for st in steppers:
            st.step(last)
    t_start, t_end = merger.t_start_ns, merger.t_end_ns
    warnings = list(source.warnings())
    if interrupted is not None:
        warnings.append(
            f"interrupted by {interrupted}: the log was compared only up to its sample at "
            f"{t_end} ns"
        )
    truth = list(source.truth)
    final = {"interrupted": interrupted or ""}
    for st, run in zip(steppers, runs, strict=True):
        mine = warnings + restart_warnings(st.restarts, st.restart_gap_ns)
        det_alarms, alarms = st.finish(t_start, t_end, mine, truth, final)
        run.result = ReplayResult(
            source_name=source.name,
            profile_name=source.profile_name,
            t_start_ns=t_start,
            t_end_ns=t_end,
            streams=merger.counts(),
            topic_stats=source.topic_stats(),
            detectors={d.name: d for d in run.detectors},
            detector_alarms=det_alarms,
            alarms=alarms,
            skipped=run.skipped,
            warnings=mine,
            truth=truth,
            n_batches=merger.n_batches,
            interrupted=interrupted,
            restarts=list(st.restarts),
        )
    return interrupted


def variant_properties(
    runs: Sequence[VariantRun], *, input_name: str, sha256: str | None, profile: str
) -> dict[str, str]:
    """Recording properties of a comparison: the input once, every variant's settings
    under ``variant.<name>.…``."""
    props = {
        "tool": "mowerwatch",
        "tool_version": __version__,
        "input_file": input_name,
        "input_sha256": sha256 or "",
        "profile": profile,
        "variants": ",".join(r.variant.name for r in runs),
    }
    for r in runs:
        one = recording_properties(
            input_name=input_name,
            sha256=sha256,
            profile=profile,
            detectors=r.detectors,
            skipped=r.skipped,
            config_path=r.variant.config_path,
        )
        props[f"variant.{r.variant.name}.spec"] = r.variant.spec
        for key in ("config", "detectors"):
            props[f"variant.{r.variant.name}.{key}"] = one[key]
        for key, value in one.items():
            if key.startswith("detector."):
                props[f"variant.{r.variant.name}.{key}"] = value
    return props


# --------------------------------------------------------------------------- scoring


@dataclass
class LogSummary:
    """Figures of one variant's combined decision on one log (or on all logs)."""

    alarms: int = 0
    duration_ns: int = 0
    events: int = 0
    detected: int = 0
    class_right: int = 0
    false_alarms: int = 0
    fault_free_ns: int = 0
    delays_ns: list[int] = field(default_factory=list)

    def add(self, other: LogSummary) -> None:
        """Accumulate another log's figures."""
        self.alarms += other.alarms
        self.duration_ns += other.duration_ns
        self.events += other.events
        self.detected += other.detected
        self.class_right += other.class_right
        self.false_alarms += other.false_alarms
        self.fault_free_ns += other.fault_free_ns
        self.delays_ns.extend(other.delays_ns)

    @property
    def has_truth(self) -> bool:
        return self.events > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON form (rates per hour, delays in s; None where undefined)."""
        d = np.asarray(self.delays_ns, dtype=np.float64) / NS_PER_S
        return {
            "alarms": self.alarms,
            "duration_s": round(self.duration_ns / NS_PER_S, 6),
            "alarms_per_h": _per_h(self.alarms, self.duration_ns),
            "events": self.events,
            "detected": self.detected,
            "class_right": self.class_right,
            "delay_median_s": round(float(np.median(d)), 6) if d.size else None,
            "delay_p95_s": round(float(np.percentile(d, 95)), 6) if d.size else None,
            "false_alarms": self.false_alarms,
            "false_alarms_per_h": _per_h(self.false_alarms, self.fault_free_ns),
        }


def _per_h(n: int, span_ns: int) -> float | None:
    return round(n * NS_PER_H / span_ns, 6) if span_ns > 0 else None


def summarize(result: ReplayResult, rules: MatchRules) -> LogSummary:
    """Score a variant's combined alarms against the log's truth."""
    t0, t1 = result.t_start_ns or 0, result.t_end_ns or 0
    out = LogSummary(alarms=len(result.alarms), duration_ns=t1 - t0)
    if not result.truth:
        return out
    score = score_log(result.alarms, result.truth, t0, t1, rules=rules, log=result.source_name)
    out.events = len(score.matches)
    out.detected = sum(m.detected for m in score.matches)
    out.class_right = sum(m.alarm_fault == m.event.kind for m in score.matches)
    out.delays_ns = [m.delay_ns for m in score.matches if m.delay_ns is not None]
    out.false_alarms = len(score.false_alarms)
    out.fault_free_ns = score.fault_free_ns
    return out


@dataclass(frozen=True)
class Difference:
    """An alarm episode of one side with no overlapping episode on the other (or with a
    different first label). ``present``: ``only in <name>``, ``only in baseline`` or
    ``label differs``."""

    log: str
    variant: str
    present: str
    start_s: float
    end_s: float
    label: str
    baseline_label: str
    truth: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "log": self.log,
            "variant": self.variant,
            "present": self.present,
            "start_s": self.start_s,
            "end_s": self.end_s,
            "label": self.label,
            "baseline_label": self.baseline_label,
            "truth": self.truth,
        }


def _truth_of(t_ns: int, truth: Sequence[TruthEvent], rules: MatchRules, t0: int) -> str:
    for e in truth:
        lo, hi = event_window(e, rules)
        if lo <= t_ns <= hi:
            return f"{e.kind}/{e.mode} at {(e.start_ns - t0) / NS_PER_S:.2f} s"
    return "" if not truth else "false alarm"


def differences(
    log: str,
    name: str,
    base: Sequence[AlarmInterval],
    other: Sequence[AlarmInterval],
    truth: Sequence[TruthEvent],
    t0_ns: int,
    rules: MatchRules,
) -> list[Difference]:
    """Alarm by alarm: episodes (merged as in scoring) of ``other`` that overlap none of
    ``base`` and vice versa, and overlapping ones whose first labels differ."""
    eb = merge_alarms(base, rules.merge_gap_ns)
    eo = merge_alarms(other, rules.merge_gap_ns)

    def overlaps(a: Any, b: Any) -> bool:
        return bool(a.start_ns < b.end_ns and b.start_ns < a.end_ns)

    out: list[Difference] = []

    def add(ep: Any, present: str, label: str, base_label: str) -> None:
        out.append(
            Difference(
                log,
                name,
                present,
                round((ep.start_ns - t0_ns) / NS_PER_S, 6),
                round((ep.end_ns - t0_ns) / NS_PER_S, 6),
                label,
                base_label,
                _truth_of(ep.start_ns, truth, rules, t0_ns),
            )
        )

    for ep in eo:
        hit = [b for b in eb if overlaps(ep, b)]
        if not hit:
            add(ep, f"only in {name}", ep.faults[0], "")
        elif hit[0].faults[0] != ep.faults[0]:
            add(ep, "label differs", ep.faults[0], hit[0].faults[0])
    for ep in eb:
        if not any(overlaps(ep, o) for o in eo):
            add(ep, "only in baseline", "", ep.faults[0])
    out.sort(key=lambda d: d.start_s)
    return out


def difference_lane(
    name: str, base: Sequence[AlarmInterval], other: Sequence[AlarmInterval], t0_ns: int
) -> tuple[list[int], list[str]]:
    """Transitions of the difference state (``none``/``only in <name>``/``only in
    baseline``/``both``) from the two combined decisions, starting at ``t0_ns``."""
    edges = sorted(
        {t0_ns} | {a.start_ns for a in (*base, *other)} | {a.end_ns for a in (*base, *other)}
    )
    t_out: list[int] = []
    s_out: list[str] = []
    for t in edges:
        in_b = any(a.start_ns <= t < a.end_ns for a in base)
        in_o = any(a.start_ns <= t < a.end_ns for a in other)
        state = (
            "both"
            if in_b and in_o
            else f"only in {name}"
            if in_o
            else "only in baseline"
            if in_b
            else "none"
        )
        if not s_out or s_out[-1] != state:
            t_out.append(t)
            s_out.append(state)
    return t_out, s_out


# --------------------------------------------------------------------------- outcome


@dataclass
class Comparison:
    """Everything a comparison produced: per variant per log the result and summary,
    the totals, and the differences against the baseline."""

    variants: list[Variant]
    logs: list[str] = field(default_factory=list)
    settings: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    per_log: dict[str, dict[str, LogSummary]] = field(default_factory=dict)
    alarms: dict[str, dict[str, list[dict[str, Any]]]] = field(default_factory=dict)
    totals: dict[str, LogSummary] = field(default_factory=dict)
    diffs: list[Difference] = field(default_factory=list)
    recordings: dict[str, str] = field(default_factory=dict)
    interrupted: str | None = None
    """The signal that ended the comparison early (its last log only partly compared)."""

    def add_log(self, log: str, runs: Sequence[VariantRun], rules: MatchRules) -> None:
        """Score one log's runs and note their differences against the first."""
        entries = []
        for run in runs:
            assert run.result is not None
            settings = {d.name: d.settings() for d in run.detectors}
            entries.append((run.variant.name, run.result, settings))
        self.add_results(log, entries, rules)

    def add_results(
        self,
        log: str,
        entries: Sequence[tuple[str, ReplayResult, dict[str, dict[str, Any]]]],
        rules: MatchRules,
    ) -> None:
        """Score one log's (variant name, result, settings per detector), the first being
        the baseline, and note the differences against it."""
        self.logs.append(log)
        base = entries[0][1]
        t0 = base.t_start_ns or 0
        for i, (name, res, settings) in enumerate(entries):
            self.settings.setdefault(name, settings)
            s = summarize(res, rules)
            self.per_log.setdefault(name, {})[log] = s
            self.totals.setdefault(name, LogSummary()).add(s)
            self.alarms.setdefault(name, {})[log] = [
                {
                    "start_s": round((a.start_ns - t0) / NS_PER_S, 6),
                    "end_s": round((a.end_ns - t0) / NS_PER_S, 6),
                    **a.to_dict(),
                }
                for a in res.alarms
            ]
            if i:
                self.diffs.extend(
                    differences(log, name, base.alarms, res.alarms, res.truth, t0, rules)
                )

    def worse(self) -> list[str]:
        """Why a variant is worse than the baseline over all logs (empty: same or better):
        fewer truth events detected, more false alarms per hour, more classes wrong."""
        base_name = self.variants[0].name
        b = self.totals[base_name]
        reasons = []
        for v in self.variants[1:]:
            o = self.totals[v.name]
            if o.detected < b.detected:
                reasons.append(
                    f"{v.name} detects {o.detected} of {o.events} events, baseline {b.detected}"
                )
            fa_o = o.false_alarms * NS_PER_H / o.fault_free_ns if o.fault_free_ns else 0.0
            fa_b = b.false_alarms * NS_PER_H / b.fault_free_ns if b.fault_free_ns else 0.0
            if fa_o > fa_b:
                reasons.append(f"{v.name} has {fa_o:.2f} false alarms/h, baseline {fa_b:.2f}")
            if o.events - o.class_right > b.events - b.class_right:
                reasons.append(
                    f"{v.name} gets {o.events - o.class_right} classes wrong, "
                    f"baseline {b.events - b.class_right}"
                )
        return reasons

    def to_dict(self, rules: MatchRules) -> dict[str, Any]:
        """compare.json (schema :data:`COMPARE_SCHEMA`)."""
        return {
            "schema": COMPARE_SCHEMA,
            "tool": {"name": "mowerwatch", "version": __version__},
            "baseline": self.variants[0].name,
            "rules": rules.to_dict(),
            "logs": list(self.logs),
            "variants": [
                {
                    "name": v.name,
                    "spec": v.spec,
                    "settings": self.settings.get(v.name, {}),
                    "logs": {
                        log: {
                            "alarms": self.alarms[v.name][log],
                            "summary": self.per_log[v.name][log].to_dict(),
                            "recording": self.recordings.get(log),
                        }
                        for log in self.logs
                    },
                    "summary": self.totals[v.name].to_dict(),
                }
                for v in self.variants
            ],
            "differences": [d.to_dict() for d in self.diffs],
            "interrupted": self.interrupted,
        }


def _fmt(x: Any, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec) if isinstance(x, float) else str(x)


def table_rows(cmp: Comparison) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the summary table: per variant, per log and in all."""
    truth = any(s.has_truth for s in cmp.totals.values())
    head = ["variant", "log", "alarms", "alarms/h"]
    if truth:
        head += ["detected", "median delay s", "p95 delay s", "FA/h", "class right"]
    rows = []
    for v in cmp.variants:
        items = [(log, cmp.per_log[v.name][log]) for log in cmp.logs]
        if len(cmp.logs) > 1:
            items.append(("all", cmp.totals[v.name]))
        for log, s in items:
            d = s.to_dict()
            row = [v.name, log, str(s.alarms), _fmt(d["alarms_per_h"], ".1f")]
            if truth:
                row += [
                    f"{s.detected}/{s.events}",
                    _fmt(d["delay_median_s"], ".3f"),
                    _fmt(d["delay_p95_s"], ".3f"),
                    _fmt(d["false_alarms_per_h"], ".1f"),
                    f"{s.class_right}/{s.events}",
                ]
            rows.append(row)
    return head, rows


DIFF_HEAD = ["log", "variant", "time s", "which", "label", "baseline label", "truth"]


def diff_rows(cmp: Comparison) -> list[list[str]]:
    """One row per difference, alarm by alarm."""
    return [
        [
            d.log,
            d.variant,
            f"{d.start_s:.2f}..{d.end_s:.2f}",
            d.present,
            d.label or "-",
            d.baseline_label or "-",
            d.truth or "-",
        ]
        for d in cmp.diffs
    ]


def markdown(cmp: Comparison) -> str:
    """The table and the differences as Markdown (for a pull request)."""

    def table(head: list[str], rows: list[list[str]]) -> list[str]:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return lines

    head, rows = table_rows(cmp)
    out = [f"## Comparison (baseline: {cmp.variants[0].name})", ""]
    out += [f"- `{v.name}` = `{v.spec}`" for v in cmp.variants] + [""]
    out += [*table(head, rows), "", "### Differences against the baseline", ""]
    drows = diff_rows(cmp)
    out += table(DIFF_HEAD, drows) if drows else ["No alarm differs."]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- stored runs


REPORT_SCHEMA = "mowerwatch.report/1"


def _load_report(path: Path) -> dict[str, Any]:
    import json

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"report {path} not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path} is not a readable report.json: {err}") from None
    if not isinstance(doc, dict) or doc.get("schema") != REPORT_SCHEMA:
        raise ConfigError(f"{path} is not a report.json (schema {REPORT_SCHEMA})")
    return doc


def result_from_report(doc: Mapping[str, Any], path: Path) -> ReplayResult:
    """The parts of a ReplayResult that scoring needs, from a report.json document."""
    try:
        inp = doc["input"]
        alarms = [
            AlarmInterval(int(a["start_ns"]), int(a["end_ns"]), str(a["fault"]))
            for a in doc["alarms"]
        ]
        truth = [TruthEvent.from_dict(e) for e in doc.get("truth", [])]
        return ReplayResult(
            source_name=str(inp["name"]),
            profile_name=str(inp.get("profile", "")),
            t_start_ns=None if inp["start_ns"] is None else int(inp["start_ns"]),
            t_end_ns=None if inp["end_ns"] is None else int(inp["end_ns"]),
            streams={},
            topic_stats=[],
            detectors={},
            detector_alarms={},
            alarms=alarms,
            skipped=dict(doc.get("skipped_detectors", {})),
            warnings=list(doc.get("warnings", [])),
            truth=truth,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"{path}: report.json without the field {err}") from None


def stored_names(paths: Sequence[Path]) -> list[str]:
    """Variant names of stored runs: the file stems, made unique (``a``, ``a-2``)."""
    names: list[str] = []
    for p in paths:
        name = re.sub(r"[^A-Za-z0-9_-]", "_", p.stem) or "run"
        base, k = name, 2
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.append(name)
    return names


def compare_reports(paths: Sequence[Path], rules: MatchRules) -> Comparison:
    """Compare report.json files of one log (the first is the baseline), no replay.

    Raises ConfigError when a file is not a report or the reports are of different logs
    (sha256, else name and time span, differ)."""
    if len(paths) < 2:
        raise ConfigError("compare needs at least two report.json files")
    docs = [_load_report(p) for p in paths]
    names = stored_names(paths)

    def identity(doc: Mapping[str, Any]) -> tuple[Any, ...]:
        inp = doc.get("input", {})
        if inp.get("sha256"):
            return ("sha256", inp["sha256"])
        return ("name", inp.get("name"), inp.get("start_ns"), inp.get("end_ns"))

    first = identity(docs[0])
    for p, d in zip(paths[1:], docs[1:], strict=True):
        if identity(d) != first:
            raise ConfigError(
                f"{p} is a report of another log than {paths[0]} ({identity(d)[-1]} vs {first[-1]})"
            )
    variants = [Variant(n, str(p), {}, None) for n, p in zip(names, paths, strict=True)]
    cmp = Comparison(variants)
    entries = []
    for n, p, d in zip(names, paths, docs, strict=True):
        settings = {k: dict(v.get("settings", {})) for k, v in d.get("detectors", {}).items()}
        entries.append((n, result_from_report(d, p), settings))
    cmp.add_results(str(docs[0]["input"].get("name", paths[0].name)), entries, rules)
    return cmp


def intervals_from_lane(
    lane: Sequence[tuple[int, str]],
    t_end_ns: int,
    isolations: Sequence[tuple[int, str]] = (),
) -> list[AlarmInterval]:
    """Alarm intervals from a state lane's transitions (``none`` = no alarm); an alarm
    still on at the last transition ends at ``t_end_ns``. With the recording's isolation
    decisions ``(t_ns, line)`` the intervals are those of the report: a lane change at a
    decision's time from its onset label to its class is the isolation renaming the alarm
    (one interval, ``fault`` the class, ``onset_fault`` the onset label), and an alarm that
    cleared before its decision gets the decision's class."""
    out: list[AlarmInterval] = []
    for k, (t, state) in enumerate(lane):
        if state == "none":
            continue
        end = lane[k + 1][0] if k + 1 < len(lane) else max(t_end_ns, t)
        out.append(AlarmInterval(t, end, state))
    from mowerwatch.engine.isolation import parse_text

    for t_r, line in isolations:
        parsed = parse_text(line)
        if parsed is None:
            continue
        dt_s, fault, onset = parsed
        if fault is None:  # the onset label was kept
            continue
        onset_ns = t_r - round(dt_s * 1e9)
        # the interval of that onset: its start within the text's 10 ms rounding
        near = [i for i, a in enumerate(out) if abs(a.start_ns - onset_ns) <= 6_000_000]
        if not near:
            continue
        i = min(near, key=lambda j: abs(out[j].start_ns - onset_ns))
        a = out[i]
        if a.fault != onset or a.onset_fault is not None:
            continue
        end = a.end_ns
        nxt = out[i + 1] if i + 1 < len(out) else None
        if nxt is not None and nxt.start_ns == t_r == end and nxt.fault == fault:
            end = nxt.end_ns  # the lane switched to the class at the decision: one alarm
            del out[i + 1]
        out[i] = AlarmInterval(a.start_ns, end, fault, onset, t_r)
    return out


def compare_recordings(paths: Sequence[Path], save: Path, rules: MatchRules) -> Comparison:
    """Put recordings of one log side by side in ``save`` (the first is the baseline) and
    compare their combined alarms (truth figures need report.json: a recording keeps the
    truth as a lane, not as events). Raises MowerwatchError for unreadable recordings or
    recordings of different logs."""
    from mowerwatch.sinks.rerun_sink import merge_recordings

    if len(paths) < 2:
        raise ConfigError("compare needs at least two recordings")
    names = stored_names(paths)
    merged = merge_recordings(
        list(zip(names, paths, strict=True)), save, recording_name=f"compare {paths[0].name}"
    )
    sink = merged.sink
    log = merged.input_name or paths[0].name
    try:
        entries: list[tuple[str, ReplayResult, dict[str, dict[str, Any]]]] = []
        for name in names:
            alarms = intervals_from_lane(
                merged.alarms[name], merged.t_end_ns, merged.isolations.get(name, ())
            )
            result = ReplayResult(
                source_name=log,
                profile_name="",
                t_start_ns=merged.t_start_ns,
                t_end_ns=merged.t_end_ns,
                streams={},
                topic_stats=[],
                detectors={},
                detector_alarms={},
                alarms=alarms,
                skipped={},
                warnings=[],
                truth=[],
            )
            entries.append((name, result, {}))
        cmp = Comparison([Variant(n, str(p), {}, None) for n, p in zip(names, paths, strict=True)])
        cmp.add_results(log, entries, rules)
        base = entries[0][1].alarms
        for name, res, _ in entries[1:]:
            t, states = difference_lane(name, base, res.alarms, merged.t_start_ns)
            sink.log_difference(name, t, states)
        sink.send_compare_blueprint(merged.groups)
    except BaseException:
        sink.abort()
        raise
    sink.close()
    cmp.recordings[log] = str(save)
    return cmp
