"""How many pixels `qseg-train predict` may hand the network at once, from the memory it can use.

Predicting allocates about `BYTES_PER_PIXEL` per pixel of the (cropped) image, measured per
architecture at the default widths with every quadtree node active (the sparse decoder's worst
case; benchmarks/bench_predict_memory.py --all-mixed, one CPU thread): 1216x352 takes ~0.7 GB, and an
8000x8000 image would take ~90 GB.  An image over the budget is refused by its header's size, before
it is decoded, with one line naming it; the next image of the folder is predicted as usual.

The budget is MEMORY_FRACTION of the memory this process can still get: the least of the machine's
available memory (/proc/meminfo MemAvailable), the cgroup's limit less its use (v2 memory.max, v1
memory.limit_in_bytes), and the address-space and data limits (`ulimit -v`, `ulimit -d`) less what
the process already maps; `--max-megapixels` replaces it.  A model wider than the defaults scales
the bytes per pixel up with its decoder and stem channels.
"""

from __future__ import annotations

import resource
from dataclasses import dataclass
from pathlib import Path

from train.config import ModelConfig

__all__ = ["BYTES_PER_PIXEL", "MEMORY_FRACTION", "PixelBudget", "pixel_budget", "available_memory",
           "bytes_per_pixel"]

# (arch, encoder) -> peak bytes per image pixel while predicting; bench_predict_memory.py --all-mixed.
BYTES_PER_PIXEL: dict[tuple[str, str], float] = {
    ("sparse", "resnet18"): 1486.0,
    ("dense", "resnet18"): 1496.0,
    ("dense-lite", "resnet18"): 222.0,
    ("sparse", "resnet50"): 1606.0,
    ("dense", "resnet50"): 1416.0,
    ("dense-lite", "resnet50"): 348.0,
}
MEMORY_FRACTION = 0.7  # of the memory left: the allocator's slack and the pictures drawn after
_NO_LIMIT = 1 << 60  # a cgroup v1 "limit" this large means none


@dataclass(frozen=True)
class PixelBudget:
    """max_pixels: the largest crop predicted; why: how it was set, for the refusal's message."""

    max_pixels: int
    why: str

    def problem(self, width: int, height: int) -> str | None:
        """None if a width x height crop fits, else why not (one clause)."""
        if width * height <= self.max_pixels:
            return None
        return (f"its {width}x{height} crop is {width * height / 1e6:.1f} Mpx, more than the "
                f"{self.max_pixels / 1e6:.1f} Mpx this model can predict ({self.why}); not predicted, "
                "--max-megapixels sets the limit")


def bytes_per_pixel(model: ModelConfig) -> float:
    """The measured bytes per pixel of the model's architecture, scaled up for wider layers."""
    measured = BYTES_PER_PIXEL[(model.arch, model.encoder)]
    if model.arch == "dense-lite":
        return measured
    default = ModelConfig(arch=model.arch, encoder=model.encoder)
    widths = sum(model.decoder_channels) + model.stem_channels
    return measured * max(1.0, widths / (sum(default.decoder_channels) + default.stem_channels))


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _status_kb(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def available_memory() -> tuple[int, str] | None:
    """(bytes this process can still allocate, which limit says so), or None where nothing tells."""
    found: list[tuple[int, str]] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append((int(line.split()[1]) * 1024, "available memory"))
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        top, used = _read_int(limit), _read_int(usage)
        if top is not None and used is not None and top < _NO_LIMIT:
            found.append((top - used, "the cgroup's memory limit"))
    for which, key, name in ((resource.RLIMIT_AS, "VmSize", "ulimit -v"), (resource.RLIMIT_DATA, "VmData", "ulimit -d")):
        soft = resource.getrlimit(which)[0]
        mapped = _status_kb(key)
        if soft != resource.RLIM_INFINITY and mapped is not None:
            found.append((soft - mapped, f"the {name} limit"))
    return min(found) if found else None


def pixel_budget(model: ModelConfig, max_megapixels: float | None = None) -> PixelBudget:
    """The budget for `model`: `max_megapixels` when given (0: no limit), else from available_memory()."""
    if max_megapixels is not None:
        if max_megapixels == 0:
            return PixelBudget(1 << 62, "no limit")
        return PixelBudget(int(max_megapixels * 1e6), "--max-megapixels")
    per_pixel = bytes_per_pixel(model)
    memory = available_memory()
    if memory is None:
        return PixelBudget(1 << 62, "no memory limit known")
    left, what = memory
    usable = max(0, int(left * MEMORY_FRACTION))
    return PixelBudget(int(usable / per_pixel), f"~{per_pixel:.0f} bytes/px of {model.arch} {model.encoder} "
                                                f"within {usable / 2**30:.1f} GiB of {what}")
