"""Evaluation as a library: score detectors against ground truth, tune their thresholds.

The modules follow the data, each importing only those above it:

- :mod:`~mowerwatch.evaluation.spans`: interval algebra on ``(start_ns, end_ns)`` spans.
- :mod:`~mowerwatch.evaluation.matching`: one detector's alarms on one log against its
  truth events (the matching rule of ``docs/evaluation.md``) -> :class:`LogScore`.
- :mod:`~mowerwatch.evaluation.breakdown`: event matches by first label (confusion matrix)
  and by event size (detected within 0.5 s / 1 s).
- :mod:`~mowerwatch.evaluation.blind`: the spans in which a detector cannot decide (blind
  time), from its outputs.
- :mod:`~mowerwatch.evaluation.aggregate`: log scores pooled per detector and case ->
  :class:`Evaluation` (the ``mowerwatch.evaluation`` JSON).
- :mod:`~mowerwatch.evaluation.ratios`: recorded statistic/threshold ratios and the alarms
  they give at a raised threshold.
- :mod:`~mowerwatch.evaluation.runs`: replay logs (through any
  :class:`concurrent.futures.Executor`) and keep what scoring needs (alarms, truth, motion,
  blind spans) -> :class:`LogRun`;
  :func:`score_runs`.
- :mod:`~mowerwatch.evaluation.tuning`: threshold scales for a false-alarm target, by ratio
  estimate and by the exact re-run search (also through an Executor).
- :mod:`~mowerwatch.evaluation.job`: the whole ``mowerwatch evaluate`` job.
- :mod:`~mowerwatch.evaluation.render`: the summary table as markdown and for the terminal;
  rows of the first-label, confusion, event-size and blind-time tables.

Import from the modules (``from mowerwatch.evaluation.matching import score_log``): this
package file imports nothing, so that importing one light module stays light.
"""
