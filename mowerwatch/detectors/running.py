"""Causal sliding-window sums carried across batches, bit-identical for any cut.

:class:`WindowSums` keeps the running (cumulative) sum of each column of a stream and the
last ``depth`` cumulative values, so that the sum over the last ``n <= depth`` samples
ending at every new sample is one subtraction. The cumulative sum is always extended one
sample at a time from the carried total (``np.cumsum`` of ``[total, x...]``), which is the
same sequence of additions whatever the batch boundaries, so the windows do not depend on
how the stream is cut. NaN samples add nothing and are counted; a window holding one is NaN.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from mowerwatch.signals import F64Array, I64Array


class WindowSums:
    """Sums over the last ``n`` samples (``1 <= n <= depth``) of a ``width``-column stream.

    Before ``n`` samples have been seen a window is NaN (not defined yet).
    """

    def __init__(self, depth: int, width: int = 1) -> None:
        if depth < 1 or width < 1:
            raise ValueError("depth and width must be >= 1")
        self.depth = depth
        self.width = width
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        # cumulative value "before the first sample" is 0; older ones do not exist (NaN)
        self._c = np.full((self.depth, self.width), np.nan)
        self._c[-1] = 0.0
        self._k = np.full(self.depth, -1, dtype=np.int64)  # cumulative NaN count, -1: none
        self._k[-1] = 0
        self._total = np.zeros(self.width)
        self._nan_total = 0

    def extend(self, x: F64Array) -> tuple[F64Array, I64Array]:
        """Append (m, width) samples; returns the cumulative sums and NaN counts with the
        ``depth`` carried values in front: shapes (depth + m, width) and (depth + m,)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.width)
        bad = ~np.all(np.isfinite(x), axis=1)
        c = np.cumsum(np.vstack((self._total, np.where(bad[:, None], 0.0, x))), axis=0)[1:]
        k = np.cumsum(np.concatenate(([self._nan_total], bad.astype(np.int64))))[1:]
        c_all = np.vstack((self._c, c))
        k_all = np.concatenate((self._k, k))
        if x.shape[0]:
            self._total = c[-1].copy()
            self._nan_total = int(k[-1])
            self._c = c_all[-self.depth :].copy()
            self._k = k_all[-self.depth :].copy()
        return c_all, k_all

    def windows(self, c_all: F64Array, k_all: I64Array, n: int) -> F64Array:
        """(m, width) sums over the last ``n`` samples ending at each new sample, from what
        :meth:`extend` returned; NaN where the window is incomplete or holds a NaN sample."""
        if not 1 <= n <= self.depth:
            raise ValueError(f"window {n} outside 1..{self.depth}")
        d = self.depth
        new = c_all[d:]
        old = c_all[d - n : c_all.shape[0] - n]
        k_old = k_all[d - n : k_all.shape[0] - n]
        ok = (k_old >= 0) & (k_all[d:] == k_old)
        return np.where(ok[:, None], new - old, np.nan)


class WindowMin:
    """Minimum over the last ``n`` samples of a ``width``-column stream, carried across
    batches (NaN until ``n`` samples have been seen, and while the window holds a NaN)."""

    def __init__(self, n: int, width: int = 1) -> None:
        if n < 1 or width < 1:
            raise ValueError("n and width must be >= 1")
        self.n = n
        self.width = width
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._hist = np.full((self.n - 1, self.width), np.nan)

    def update(self, x: F64Array) -> F64Array:
        """(m, width) minima over the last ``n`` samples ending at each new sample."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.width)
        if self.n == 1 or x.shape[0] == 0:
            return x.copy()
        allx = np.vstack((self._hist, x))
        out = np.lib.stride_tricks.sliding_window_view(allx, self.n, axis=0).min(axis=2)
        self._hist = allx[-(self.n - 1) :].copy()
        return np.asarray(out, dtype=np.float64)


class WindowRange:
    """Range (max - min) of a scalar stream over a time window, one sample at a time:
    two monotonic queues of ``(t_ns, value)``, so each sample costs O(1) amortised and the
    result does not depend on how the stream is cut (the state is the queues)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._low: deque[tuple[int, float]] = deque()  # increasing: its min first
        self._high: deque[tuple[int, float]] = deque()  # decreasing: its max first

    def push(self, t_ns: int, value: float, window_ns: int) -> float:
        """Add ``value`` at ``t_ns``; return the range of the values in ``(t_ns -
        window_ns, t_ns]`` (in the value's unit)."""
        low, high = self._low, self._high
        while low and low[0][0] <= t_ns - window_ns:
            low.popleft()
        while high and high[0][0] <= t_ns - window_ns:
            high.popleft()
        while low and low[-1][1] >= value:
            low.pop()
        low.append((t_ns, value))
        while high and high[-1][1] <= value:
            high.pop()
        high.append((t_ns, value))
        return high[0][1] - low[0][1]
