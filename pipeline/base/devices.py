"""One place that turns a user's device name (`--device`, `run.device`) into a torch.device.

    resolve_device(None) / resolve_device("auto")   cuda:0 if torch sees a GPU, else cpu
    resolve_device("cpu"), resolve_device("cuda"), resolve_device("cuda:1")

Anything else, or a CUDA device this torch cannot use (a CPU-only build, no GPU visible, an index
past the last GPU), raises DeviceError with one line naming the value and the cause, instead of
the RuntimeError torch gives at the first `.to(device)`.
"""

from __future__ import annotations

import re

from pipeline.base.errors import PipelineError

__all__ = ["DeviceError", "DEVICE_HELP", "is_device_name", "resolve_device"]

DEVICE_HELP = "auto, cpu, cuda or cuda:N"
_PATTERN = re.compile(r"(auto|cpu|cuda)(:\d+)?")


class DeviceError(PipelineError, ValueError):
    """A device name that is not valid or not usable here; the message names it and says why."""


def _parse(name: str):
    """The pattern's match of a device name, or None when it is not one (cpu:1 and auto:0 are not)."""
    match = _PATTERN.fullmatch(str(name).strip().lower())
    return match if match is not None and (match.group(1) == "cuda" or not match.group(2)) else None


def is_device_name(name: str) -> bool:
    """Whether `name` is spelled as a device (auto, cpu, cuda, cuda:N; any case, outer spaces
    allowed), without asking torch whether this machine has it: for checking a config early."""
    return _parse(name) is not None


def resolve_device(name: str | None, what: str = "--device"):
    """`name` (None = auto) as a usable torch.device; `what` names the setting in the error."""
    import torch  # here, so that importing this module (e.g. for --help) stays cheap

    match = _parse("auto" if name is None else name)
    if match is None:
        raise DeviceError(f"{what} {name!r}: not a device (expected {DEVICE_HELP})")
    if match.group(1) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if match.group(1) == "cpu":
        return torch.device("cpu")
    if torch.version.cuda is None:
        raise DeviceError(f"{what} {name!r}: this torch ({torch.__version__}) is built without CUDA; "
                          "use cpu, or install a CUDA build of torch")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    index = int(match.group(2)[1:]) if match.group(2) else 0
    if index >= count:
        seen = f"{count} CUDA device(s)" if count else "no CUDA device"
        raise DeviceError(f"{what} {name!r}: torch sees {seen} (check the driver and CUDA_VISIBLE_DEVICES)")
    return torch.device("cuda", index)
