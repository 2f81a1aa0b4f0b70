"""Stopping a long run cleanly on SIGINT (Ctrl-C) or SIGTERM (systemd, Docker, CI).

The first signal is a *request*: the engine reads it at its next chunk boundary, finishes
what it has (open alarms closed at the last sample), and the command writes a valid
recording and report marked ``interrupted``, then exits 130 (SIGINT) or 143 (SIGTERM), the
shell's 128 + signal number. A second signal stops at once (KeyboardInterrupt): outputs are
then abandoned and the files they would have replaced keep their old content.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any

__all__ = ["Interrupted", "StopRequest", "current_stop"]


class Interrupted(KeyboardInterrupt):
    """A signal that stops the command at once; ``exit_code`` is 128 + its number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.exit_code = 128 + signum


_SIGNALS = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}


class StopRequest:
    """A context manager that catches SIGINT/SIGTERM for the command inside it.

    Until a command calls :meth:`defer`, a signal stops it at once (:class:`Interrupted`).
    After :meth:`defer`, the first signal is only recorded and the command reads it by
    calling the instance (the signal's name, or None) at its next safe point; a second
    signal stops at once. Outside the main thread (where Python cannot install handlers)
    it only ever answers None.
    """

    def __init__(self) -> None:
        self.reason: str | None = None
        self.signum: int | None = None
        self._deferred = False
        self._previous: dict[int, Any] = {}

    def defer(self) -> StopRequest:
        """From now on, the first signal is a request read at safe points; returns self."""
        self._deferred = True
        return self

    def __call__(self) -> str | None:
        return self.reason

    @property
    def exit_code(self) -> int:
        """128 + the signal number (130 for SIGINT, 143 for SIGTERM); 0 if none came."""
        return 128 + self.signum if self.signum is not None else 0

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if not self._deferred or self.reason is not None:  # not honoured, or the second
            raise Interrupted(signum)
        self.signum = signum
        self.reason = _SIGNALS.get(signal.Signals(signum), f"signal {signum}")

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in _SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        _ACTIVE.append(self)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        if self in _ACTIVE:
            _ACTIVE.remove(self)


_ACTIVE: list[StopRequest] = []


def current_stop() -> StopRequest:
    """The innermost active stop request (every CLI command runs inside one, see
    :func:`mowerwatch.cli.guarded`); a fresh inactive one outside any (never set)."""
    return _ACTIVE[-1] if _ACTIVE else StopRequest()
