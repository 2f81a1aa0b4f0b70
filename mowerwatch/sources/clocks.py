"""Header clocks that are not the recording clock: offsets and jumps, per topic.

A message's sample time is its header stamp (see :mod:`mowerwatch.sources.profiles`), but the
engine merges groups and releases rows against the *recording* (log) time, so a topic whose
header clock runs on another time base, or jumps, would lose samples as ``late`` or
``out_of_order``. :class:`TopicClock` re-anchors the stamps of one topic, causally and
independently of how the log is cut into chunks (all state is carried from one call to the
next):

* **Offset.** At the topic's first accepted message the offset ``stamp - log_time`` is
  measured. When it exceeds :data:`OFFSET_LIMIT_NS` (1 s) in size, every stamp of the topic is
  shifted by minus that offset, so the topic runs on the recording clock while keeping the
  header's sample-to-sample timing. Topics within 1 s of the recording clock are not touched,
  so groups whose header clocks differ by more than a second end up aligned within about a
  second (one message's transport delay).
* **Jump.** Between two consecutive messages, the step of the header stamp is compared with
  the step of the log time. When they differ by more than :data:`JUMP_LIMIT_NS` (1 s, far beyond
  the period of any topic the detectors use) the header clock has jumped (back or forward)
  while the recording went on normally: the correction is changed by minus the difference,
  so the corrected step equals the log-time step and no sample is lost. Each jump is counted
  and its (corrected) time returned, for ``/streams/<group>/issues`` and the report.

Slow drift of a header clock against the recording clock is never a jump (each step differs
by far less than a second), and a pause of the recording moves both clocks alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mowerwatch.signals import I64Array

OFFSET_LIMIT_NS = 1_000_000_000
"""A topic whose first stamp is further than this from its log time is shifted, ns."""
JUMP_LIMIT_NS = 1_000_000_000
"""A stamp step that differs from the log-time step by more than this is a jump, ns."""


@dataclass
class ClockReport:
    """What the clock rule did to one topic: the offset applied at the start (ns, 0 when the
    header clock was within :data:`OFFSET_LIMIT_NS`), and each jump's size (ns, stamp step
    minus log step) and corrected time (ns)."""

    offset_ns: int = 0
    jump_sizes_ns: list[int] = field(default_factory=list)
    jump_times_ns: list[int] = field(default_factory=list)

    @property
    def jumps(self) -> int:
        """Number of clock jumps found."""
        return len(self.jump_sizes_ns)


class TopicClock:
    """The clock rule of the module docstring for one topic; feed accepted rows in log order
    with :meth:`apply` (the state is carried across calls)."""

    def __init__(
        self, offset_limit_ns: int = OFFSET_LIMIT_NS, jump_limit_ns: int = JUMP_LIMIT_NS
    ) -> None:
        self.offset_limit_ns = offset_limit_ns
        self.jump_limit_ns = jump_limit_ns
        self.report = ClockReport()
        self._corr_ns: int | None = None
        self._prev_stamp: int = 0
        self._prev_log: int = 0

    def apply(self, stamp_ns: I64Array, log_ns: I64Array) -> tuple[I64Array, I64Array]:
        """Corrected sample times (ns) of one block, and the corrected times of the jumps in
        it (ns). ``stamp_ns``/``log_ns``: the rows' header-rule times and log times."""
        n = int(stamp_ns.shape[0])
        if n == 0:
            return stamp_ns, np.empty(0, dtype=np.int64)
        stamp = stamp_ns.astype(np.int64, copy=False)
        log = log_ns.astype(np.int64, copy=False)
        if self._corr_ns is None:
            first = int(stamp[0]) - int(log[0])
            self._corr_ns = -first if abs(first) > self.offset_limit_ns else 0
            self.report.offset_ns = -self._corr_ns
            prev_stamp, prev_log = int(stamp[0]), int(log[0])
        else:
            prev_stamp, prev_log = self._prev_stamp, self._prev_log
        d_stamp = np.diff(stamp, prepend=np.int64(prev_stamp))
        d_log = np.diff(log, prepend=np.int64(prev_log))
        mismatch = d_stamp - d_log
        jump = np.abs(mismatch) > self.jump_limit_ns
        corr = self._corr_ns - np.cumsum(np.where(jump, mismatch, 0))
        out: I64Array = stamp + corr
        self._corr_ns = int(corr[-1])
        self._prev_stamp, self._prev_log = int(stamp[-1]), int(log[-1])
        times: I64Array = out[jump]
        if times.shape[0]:
            self.report.jump_sizes_ns.extend(int(x) for x in mismatch[jump])
            self.report.jump_times_ns.extend(int(x) for x in times)
        return out, times
