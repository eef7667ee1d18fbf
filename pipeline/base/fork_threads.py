"""Forking worker processes while OpenCV runs one thread.

OpenCV's thread pool (pthreads here) lives in threads that a fork does not copy: in a child forked
after the parent's pool has run, `cv2.setNumThreads` waits forever on threads that are not there.
So a worker must not set its own count.  Instead the parent drops to one thread around the fork:
the child inherits a pool of one (each worker computes on one core; the run's parallelism is its
processes), and the parent gets its own count back.

    with one_opencv_thread():
        start_the_workers()
"""

from __future__ import annotations

import contextlib
from typing import Iterator

__all__ = ["one_opencv_thread"]


@contextlib.contextmanager
def one_opencv_thread() -> Iterator[None]:
    """OpenCV at one thread inside the block, the caller's count restored after it (even on error)."""
    import cv2

    ours = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(ours)
