"""Table IV: what one inference costs: parameters, FLOPs, peak memory, latency.

FLOPs come from `torch.utils.flop_counter.FlopCounterMode` (matmuls and convolutions, which is
where the sparse decoder's gathers feed too; a multiply-add counts 2).  Peak memory:
- CUDA: `torch.cuda.max_memory_allocated` over the forward (weights + activations).
- CPU: torch keeps no allocator statistics, so the process's resident set is watched instead:
  free heap is returned to the OS (`malloc_trim`), the kernel's high-water mark is reset
  (`/proc/self/clear_refs`), and the forward's growth above it (activations and workspace) is added
  to the size of the weights.  Where /proc or glibc is missing, the process's lifetime peak RSS
  is reported and `peak_memory_kind` says so.
"""

from __future__ import annotations

import ctypes
import resource
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = ["inference_cost"]

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _status_kib(field: str) -> int:
    for line in _STATUS.read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _cpu_growth_mib(run: Callable[[], object]) -> float | None:
    """MiB the resident set grows above its level before `run()`, or None where not measurable."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        _CLEAR_REFS.write_text("5")  # resets VmHWM to the current RSS (Linux >= 4.0)
        before = _status_kib("VmRSS")
        run()
        return max(0, _status_kib("VmHWM") - before) / 1024
    except (OSError, KeyError, AttributeError):
        return None


def inference_cost(predict: Callable[[torch.Tensor], object], model: torch.nn.Module,
                   images: list[torch.Tensor], device: torch.device) -> dict:
    """Table IV over single frames `images` ((1, 3, H, W) each, on `device`) run by `predict`."""
    weights_mib = sum(p.numel() * p.element_size() for p in model.parameters()) / 2**20
    flops, times, growth = [], [], []
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
    for image in images:
        counter = FlopCounterMode(display=False)
        with counter:
            predict(image)
        flops.append(counter.get_total_flops())
        t = time.perf_counter()
        predict(image)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t)
        if device.type != "cuda":
            growth.append(_cpu_growth_mib(lambda: predict(image)))
    if device.type == "cuda":
        peak, kind = torch.cuda.max_memory_allocated(device) / 2**20, "cuda_max_allocated"
    elif growth and None not in growth:
        peak, kind = weights_mib + max(growth), "cpu_weights_plus_forward_rss_growth"
    else:
        peak, kind = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "cpu_process_peak_rss"
    params = sum(p.numel() for p in model.parameters())
    return {"params": int(params), "params_m": params / 1e6,
            "gflops_per_frame": float(np.mean(flops)) / 1e9 if flops else float("nan"),
            "ms_per_frame": 1000 * float(np.median(times)) if times else float("nan"),
            "peak_memory_mb": float(peak), "peak_memory_kind": kind, "weights_mb": weights_mib,
            "frames_measured": len(flops), "device": str(device)}
