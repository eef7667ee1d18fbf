"""The worker processes of a labelling run: per-frame outcomes in manifest order, and no hang.

`concurrent.futures.ProcessPoolExecutor` rather than `multiprocessing.Pool`: when a worker dies
(kill -9, the OOM killer) a Pool waits forever for its result, the executor fails every pending
future with BrokenProcessPool, which `outcomes` turns into `WorkerLost` naming the frames that
were in flight.  At most `window` frames are submitted ahead, so memory stays bounded whatever the
manifest's length, and results are taken in submission order (deterministic shards).

Each worker computes on one thread (torch and OpenCV): the processes are the parallelism.
Workers ignore SIGINT: on Ctrl-C (or SIGTERM) the main process alone gets KeyboardInterrupt, stops
the pool and reports the run as interrupted (see `pipeline.base.run_interrupt`).  Workers die with the
main process however it ends: on Linux they ask the kernel for SIGKILL when their parent goes
(prctl PR_SET_PDEATHSIG), and a worker whose parent is already gone when it starts exits at once.
Otherwise a `kill -9` of the main process would leave them blocked on a pipe, holding memory and
the inherited run lock.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator

from pipeline.base.errors import PipelineError
from pipeline.base.fork_threads import one_opencv_thread
from pipeline.labelling.work import FrameOutcome, FrameWork

__all__ = ["WorkerLost", "outcomes"]

# The FrameWork of the running pool.  Set before the workers are forked so that they inherit the
# manifest, backend and config instead of unpickling them with every task.
_WORK: FrameWork | None = None


class WorkerLost(PipelineError, RuntimeError):
    """A worker process died (killed, out of memory) before it returned its frame's outcome."""

    def __init__(self, frame_ids: list[str]) -> None:
        shown = ", ".join(frame_ids[:8]) + (f" and {len(frame_ids) - 8} more" if len(frame_ids) > 8 else "")
        super().__init__(f"a worker process died (killed or out of memory) while labelling {shown}")
        self.frame_ids = frame_ids


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int) -> None:
    """Ask for SIGKILL when the parent process ends (Linux; elsewhere a no-op), and exit at once if
    `parent` is already gone (it died between the fork and this call)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)  # the process's own symbols, libc's prctl among them
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:
        os._exit(1)


def _init_worker(parent: int) -> None:
    """Worker start: die with the parent, ignore SIGINT, and the default SIGTERM (the parent's
    handler, inherited through fork, would turn it into an exception sent back as a result); then
    one torch thread (OpenCV's: `_start_workers`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # first: a signal during the start must not raise here
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(parent)
    import torch

    torch.set_num_threads(1)  # OpenCV's one thread comes from the parent (`_start_workers`)


def _start_workers(pool: ProcessPoolExecutor) -> None:
    """Fork the pool's workers (with fork the executor starts them all at the first submit) while
    this process's OpenCV runs one thread, so that each worker inherits one, then restore ours.

    Each worker computes on one torch and one OpenCV thread: the run's parallelism is its worker
    processes, and N workers that each spread SGBM and torch over every core would oversubscribe
    the machine N times.  OpenCV's count is set before the fork, not in the worker
    (`pipeline.base.fork_threads`)."""
    with one_opencv_thread():
        pool.submit(int, 0).result()


def _call(step: str, arg: Any) -> FrameOutcome:
    """Run `_WORK.<step>(arg)` in a worker (a module-level function: it pickles by name)."""
    return getattr(_WORK, step)(arg)


@contextlib.contextmanager
def outcomes(work: FrameWork, indices: list[int], workers: int,
             depth_in_main: bool) -> Iterator[Iterator[FrameOutcome]]:
    """Per-frame outcomes of `indices` in manifest order.

    The workers are forked here, before any shard is opened: a child that inherited an open HDF5
    file would hold its lock until it exits.  Raises WorkerLost when a worker dies.
    """
    global _WORK
    if workers == 1 or len(indices) <= 1:
        yield map(work, indices)
        return
    _WORK = work
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_init_worker,
                               initargs=(os.getpid(),))
    try:
        # Start the workers now, before the caller opens a shard.
        _start_workers(pool)
        window = 2 * workers
        if depth_in_main:
            yield _split_steps(pool, work, indices, window)
        else:
            yield _ordered(pool, work, indices, window)
        pool.shutdown(wait=True)
    finally:
        _stop(pool)
        _WORK = None


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop the workers now (after an error or Ctrl-C a frame in progress is not waited for)."""
    # The executor has no public terminate; its process table is the one way to end busy workers
    # (None once a clean shutdown has joined them).
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
        process.join(timeout=5)


def _result(future: Future, in_flight: list[tuple[str, Future]]) -> FrameOutcome:
    try:
        return future.result()
    except BrokenProcessPool:
        raise WorkerLost([fid for fid, f in in_flight]) from None


def _submitter(pool: ProcessPoolExecutor, work: FrameWork, indices: list[int], step: str,
               queue: collections.deque) -> Callable[[], None]:
    """A function that submits `step` of the next of `indices` (if any) and queues (frame_id, future)."""
    pending = iter(indices)

    def submit() -> None:
        index = next(pending, None)
        if index is not None:
            queue.append((work.rows[index]["frame_id"], pool.submit(_call, step, index)))

    return submit


def _ordered(pool: ProcessPoolExecutor, work: FrameWork, indices: list[int], window: int) -> Iterator[FrameOutcome]:
    """Each worker runs all three steps of a frame (CPU backends)."""
    queue: collections.deque[tuple[str, Future]] = collections.deque()
    submit = _submitter(pool, work, indices, "__call__", queue)
    for _ in range(window):
        submit()
    while queue:
        outcome = _result(queue[0][1], list(queue))
        queue.popleft()
        submit()
        yield outcome


def _split_steps(pool: ProcessPoolExecutor, work: FrameWork, indices: list[int], window: int) -> Iterator[FrameOutcome]:
    """Workers read and finish frames, this process runs the depth backend (on its GPU) in between.

    At most `window` frames wait at each stage, so memory stays bounded whatever the speeds.
    """
    reads: collections.deque[tuple[str, Future]] = collections.deque()
    finals: collections.deque[tuple[str, Future]] = collections.deque()
    submit_read = _submitter(pool, work, indices, "read", reads)
    for _ in range(window):
        submit_read()
    while reads or finals:
        if reads:
            part = _result(reads[0][1], [*finals, *reads])
            fid, _ = reads.popleft()
            submit_read()
            finals.append((fid, pool.submit(_call, "finish", work.depth(part))))
        while finals and (len(finals) >= window or not reads):
            outcome = _result(finals[0][1], [*finals, *reads])
            finals.popleft()
            yield outcome
