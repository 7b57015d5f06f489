"""SIGINT (Ctrl-C) and SIGTERM (``kill``, a cluster scheduler's pre-emption) as a request to stop.

Inside :func:`stop_on_signals` a signal only records itself; the training loops, the fast path
(between the chunks of its compiled program), evaluation and the sweep driver call :func:`check`
at their next safe point, which raises :class:`Interrupted`. That point is at most one training
phase, one compiled chunk or one episode away, so a run stops within about a second, and it stops
where its state is whole: a loop that checkpoints writes one first on SIGTERM
(``Interrupted.checkpoint`` says where), so a pre-empted job resumes. Outside the context manager
nothing changes (Python's own ``KeyboardInterrupt`` on Ctrl-C). A second signal while the first is
pending raises ``KeyboardInterrupt`` at once, for a run that must not wait for its safe point.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal number, as shells report it
HANDLED = tuple(EXIT_CODES)

_pending: int | None = None


class Interrupted(BaseException):
    """A handled signal, raised at a safe point. A BaseException (like ``KeyboardInterrupt``) so
    that ``except Exception`` handlers that record failures do not record it as one."""

    def __init__(self, signum: int, checkpoint: Path | None = None) -> None:
        self.signum = int(signum)
        self.checkpoint = checkpoint
        super().__init__(signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 128 + self.signum)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def requested() -> int | None:
    """The pending signal's number, or None."""
    return _pending


def check(checkpoint: Callable[[], Path | None] | None = None) -> None:
    """Raise :class:`Interrupted` if a signal is pending. On SIGTERM, ``checkpoint`` (if given) is
    called first to write the loop's checkpoint; the path it returns goes into the exception."""
    signum = _pending
    if signum is None:
        return
    written = checkpoint() if checkpoint is not None and signum == signal.SIGTERM else None
    raise Interrupted(signum, written)


_active = 0  # nesting depth of stop_on_signals


def _record(signum: int, frame: object) -> None:
    global _pending
    if _pending is not None:
        raise KeyboardInterrupt
    _pending = signum


def _record_once(signum: int, frame: object) -> None:
    global _pending
    if _pending is None:
        _pending = signum


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Record SIGINT and SIGTERM for :func:`check` while the block runs (main thread only; elsewhere
    a no-op, as Python allows handlers only there). The previous handlers come back after; nested
    blocks share the outermost one's."""
    global _pending, _active
    if threading.current_thread() is not threading.main_thread() or _active:
        yield
        return
    previous = {s: signal.signal(s, _record) for s in HANDLED}
    _pending, _active = None, 1
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _pending, _active = None, 0


def install() -> None:
    """Record the signals for the rest of the process: a sweep's worker processes, which stop at
    their safe point whatever comes next (the driver, not a second signal, decides to kill them)."""
    global _active
    for signum in HANDLED:
        signal.signal(signum, _record_once)
    _active = 1


__all__ = ["EXIT_CODES", "Interrupted", "check", "install", "requested", "stop_on_signals"]
