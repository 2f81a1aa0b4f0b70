"""Former home of the scoring functions, now :mod:`mowerwatch.evaluation`.

Kept only so that code written against it (other branches' tests and apps) keeps importing;
new code imports from the ``mowerwatch.evaluation`` modules. Remove once nothing imports it.
"""

from __future__ import annotations

from mowerwatch.evaluation.aggregate import (
    COMBINED,
    EVALUATION_SCHEMA_VERSION,
    CaseStats,
    DetectorSummary,
    Evaluation,
    aggregate,
    delay_stats_s,
)
from mowerwatch.evaluation.matching import (
    MODES,
    NS_PER_H,
    NS_PER_S,
    AlarmEpisode,
    EventMatch,
    FalseAlarm,
    LogScore,
    MatchRules,
    case_name,
    event_window,
    match_event,
    merge_alarms,
    score_log,
)
from mowerwatch.evaluation.ratios import RatioSeries, ratio_of, scaled_alarms, scaled_codes
from mowerwatch.evaluation.render import (
    RICH_HEADER,
    TABLE_HEADER,
    evaluation_markdown,
    evaluation_table,
    table_rows,
)
from mowerwatch.evaluation.spans import (
    Span,
    complement_spans,
    intersect_length,
    intersect_spans,
    spans_length,
    union_spans,
)
from mowerwatch.evaluation.spans import level_spans as driving_spans
from mowerwatch.evaluation.tuning import (
    ScaleChoice,
    false_alarms_at_scale,
    tune_threshold_scale,
)

__all__ = [
    "COMBINED",
    "EVALUATION_SCHEMA_VERSION",
    "MODES",
    "NS_PER_H",
    "NS_PER_S",
    "RICH_HEADER",
    "TABLE_HEADER",
    "AlarmEpisode",
    "CaseStats",
    "DetectorSummary",
    "Evaluation",
    "EventMatch",
    "FalseAlarm",
    "LogScore",
    "MatchRules",
    "RatioSeries",
    "ScaleChoice",
    "Span",
    "aggregate",
    "case_name",
    "complement_spans",
    "delay_stats_s",
    "driving_spans",
    "evaluation_markdown",
    "evaluation_table",
    "event_window",
    "false_alarms_at_scale",
    "intersect_length",
    "intersect_spans",
    "match_event",
    "merge_alarms",
    "ratio_of",
    "scaled_alarms",
    "scaled_codes",
    "score_log",
    "spans_length",
    "table_rows",
    "tune_threshold_scale",
    "union_spans",
]
