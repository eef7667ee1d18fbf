"""Ctrl-C for long runs: an interrupted run never ends as if it had succeeded.

Python turns SIGINT into KeyboardInterrupt only if SIGINT was not ignored when it started (a job
started with `&` from a script inherits it ignored), and a KeyboardInterrupt raised while a
finaliser runs is printed and dropped.  `interrupt_guard` covers both: inside it SIGINT always
raises KeyboardInterrupt, and the guard raises it again at its end if a SIGINT came at all.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["interrupt_guard"]


@contextlib.contextmanager
def interrupt_guard() -> Iterator[None]:
    """Within the block SIGINT raises KeyboardInterrupt; one that was swallowed is raised at the end.

    Outside the main thread (where signal handlers cannot be set) the block runs unguarded.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def on_sigint(signum: int, _frame: object) -> None:
        received.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
        if received:
            raise KeyboardInterrupt
    finally:
        signal.signal(signal.SIGINT, previous)
