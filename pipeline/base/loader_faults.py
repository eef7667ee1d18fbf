"""A DataLoader worker that died, told apart from an error raised inside a worker, and a loader
stopped so that it cannot raise again while the run reports it.

A worker killed (kill -9, SIGTERM, the out-of-memory killer) makes torch raise a RuntimeError
"DataLoader worker (pid X) is killed by signal: Killed." or "... exited unexpectedly", from its
SIGCHLD handler, so anywhere in the training loop; killed while it handed over a batch, the
training process may first see an EOFError or ConnectionError from the hand-over instead.  An
exception raised inside a worker is re-raised with "Caught X in DataLoader worker process N" and
the worker's traceback, and is not a death.  Until the loader is shut down, torch's SIGCHLD
handler raises again at the next signal, e.g. in the middle of the `finally` that reports the
first: `stop_loader` shuts it down at once, with that handler held off.  A worker whose parent
stopped in the middle of a hand-over prints the traceback of its hand-over thread (multiprocessing's
resource sharer: "Connection reset by peer") as it dies: `quiet_hand_over_thread` keeps it quiet.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any

__all__ = ["worker_death", "stop_loader", "quiet_hand_over_thread", "HAND_OVER_ERRORS"]

HAND_OVER_ERRORS = (EOFError, ConnectionError)  # a batch cut off by its worker's death


def worker_death(exc: BaseException, workers: bool = False) -> str | None:
    """What says that a data worker died: torch's first line ("DataLoader worker (pid 123) is killed
    by signal: Killed"), or, when the batches came from worker processes (`workers`), a line of ours
    for a hand-over error; None when `exc` is anything else."""
    text = str(exc)
    if isinstance(exc, RuntimeError) and "DataLoader worker" in text and "Original Traceback" not in text:
        return text.strip().splitlines()[0].rstrip(". ")
    if workers and isinstance(exc, HAND_OVER_ERRORS):
        return f"a DataLoader worker exited while handing over a batch ({type(exc).__name__})"
    return None


def stop_loader(iterator: Any) -> bool:
    """Shut down the worker processes of DataLoader iterator `iterator` now; False if it has none
    (a plain iterator: batches made in this process).  torch's SIGCHLD handler is replaced by the
    default for the time (main thread only), so it cannot raise meanwhile; once the workers are
    unregistered it has nothing to raise about."""
    shutdown = getattr(iterator, "_shutdown_workers", None)
    if shutdown is None:
        return False
    if threading.current_thread() is not threading.main_thread():
        shutdown()
        return True
    previous = signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    try:
        shutdown()
    finally:
        signal.signal(signal.SIGCHLD, previous)
    return True


def quiet_hand_over_thread() -> None:
    """In a DataLoader worker: an error of multiprocessing's resource-sharer thread (it hands batches'
    shared memory to the training process) when that process went away mid hand-over is dropped, not
    printed as a traceback (the thread reports through sys.excepthook); everything else is printed."""
    previous = sys.excepthook

    def hook(exc_type, exc, tb) -> None:
        if issubclass(exc_type, (*HAND_OVER_ERRORS, OSError)) and "_serve" in threading.current_thread().name:
            return
        previous(exc_type, exc, tb)

    sys.excepthook = hook
