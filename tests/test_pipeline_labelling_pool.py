"""The labelling pool's workers: each computes on one torch and one OpenCV thread."""

from __future__ import annotations

import os

import cv2
import torch

from pipeline.labelling.pool import outcomes


class _ThreadReport:
    """A stand-in FrameWork: each frame reports the process and thread counts it ran with."""

    def __init__(self, frames: int) -> None:
        self.rows = [{"frame_id": f"f{i}"} for i in range(frames)]

    def __call__(self, index: int) -> tuple[int, int, int, int]:
        return index, os.getpid(), torch.get_num_threads(), cv2.getNumThreads()


def test_each_worker_runs_one_torch_and_one_opencv_thread():
    before = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(2)  # what a worker would inherit through fork
    cv2.setNumThreads(2)
    try:
        with outcomes(_ThreadReport(6), list(range(6)), workers=2, depth_in_main=False) as results:
            got = list(results)
        assert torch.get_num_threads() == 2 and cv2.getNumThreads() == 2  # the main process keeps its own
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])
    assert [r[0] for r in got] == list(range(6)) and all(r[1] != os.getpid() for r in got)
    assert {(r[2], r[3]) for r in got} == {(1, 1)}, got
