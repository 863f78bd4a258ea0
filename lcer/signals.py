"""SIGTERM handled as Ctrl-C: what ``kill``, a scheduler or a session's end sends must stop a
run (or a suite and its workers) the way an interrupt does, never leave a worker orphaned."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside the block SIGTERM raises ``KeyboardInterrupt`` (in the main thread only, where
    Python delivers signals); the previous handler comes back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class StopRequest:
    """Set by the first SIGTERM or SIGINT inside :func:`stop_at_a_safe_point`."""

    def __init__(self) -> None:
        self.signal: int | None = None

    @property
    def requested(self) -> bool:
        return self.signal is not None


@contextmanager
def stop_at_a_safe_point(request: StopRequest) -> Iterator[StopRequest]:
    """Inside the block the first SIGTERM or SIGINT only sets ``request``, so that the
    training loop can checkpoint the step it is at and then stop (nothing lost); a second one
    raises ``KeyboardInterrupt`` at once. A signal the process ignores stays ignored (a
    suite's worker ignores Ctrl-C). Outside the main thread it is never set."""
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum: int, frame: Any) -> None:
        if request.requested:
            raise KeyboardInterrupt(f"signal {signum}")
        request.signal = signum

    handled = [s for s in (signal.SIGTERM, signal.SIGINT) if signal.getsignal(s) != signal.SIG_IGN]
    previous = {sig: signal.signal(sig, handler) for sig in handled}
    try:
        yield request
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
