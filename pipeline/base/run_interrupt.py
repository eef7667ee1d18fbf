"""Ctrl-C and SIGTERM for long runs: an interrupted run never ends as if it had succeeded.

Python turns SIGINT into KeyboardInterrupt only if SIGINT was not ignored when it started (a job
started with `&` from a script inherits it ignored), and a KeyboardInterrupt raised while a
finaliser runs is printed and dropped.  `interrupt_guard` covers both: inside it SIGINT always
raises KeyboardInterrupt, and the guard raises it again at its end if a SIGINT came at all.

SIGTERM (what `kill`, Slurm's `scancel` and its time limits send first) would end Python at once,
with no message and no `finally`: temp files and the run lock stay.  Inside the guard it raises
`Terminated`, a KeyboardInterrupt, so it unwinds exactly like Ctrl-C (temp files removed, lock
released) and the command names it in one line.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["Terminated", "interrupt_guard", "TERMINATED_EXIT"]

TERMINATED_EXIT = 128 + signal.SIGTERM  # the shell's code for a SIGTERM ending


class Terminated(KeyboardInterrupt):
    """The process got SIGTERM; it unwinds like Ctrl-C."""


@contextlib.contextmanager
def interrupt_guard() -> Iterator[None]:
    """Within the block SIGINT raises KeyboardInterrupt and SIGTERM Terminated; one that was
    swallowed (by a finaliser) is raised at the end.

    Outside the main thread (where signal handlers cannot be set) the block runs unguarded.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signum)
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_signal)
    previous_term = signal.signal(signal.SIGTERM, on_signal)
    try:
        yield
        if received:
            raise Terminated if signal.SIGTERM in received else KeyboardInterrupt
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, previous_term)
