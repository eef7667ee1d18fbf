"""Quality gates: a broken depth reference must be loud.  Every threshold of the project is here.

The labels are only as good as the depth they come from, and a stereo network that did not train
(too few steps, a wall-clock cap on a loaded machine) still produces a full set of shards.  These
pure functions turn measured numbers into pass / fail verdicts; `make demo` and `qseg-pipeline
labels` call them and print or write the verdicts (see `warning_block`).

Thresholds (`THRESHOLDS`):

- `d1_margin` = 0.05.  The stereo backend's mean D1-all on frames with GT may exceed SGBM's mean
  D1-all on the *same* frames by at most 5 percentage points.  Why 5: the network is meant to beat
  SGBM (README demo run: D1-all 8.1 % against SGBM's 14.1 %; a 14-minute rerun 9.7 %, so runs of the
  same recipe differ by about 2 points).  5 points worse than SGBM is over 10 points off a working
  run, while the broken run of issue 14 was 84 points worse (97.9 % against 14.1 %).  The gate
  needs at least `min_depth_frames` scored frames (1): D1-all on one frame is already a count over
  tens of thousands of pixels.
- `min_label_miou` = 0.55.  Label noise, the mIoU of the stereo labels against the labels made from
  exact depth (`qseg-pipeline compare`, /label pixels), must be at least 55 %.  Why: the README's
  demo run reports 75.1 %; 20 points below that is "far below", while the broken run gave 8.7 %.
- A gate without a finite number to judge fails: a missing, null, NaN, infinite or non-numeric
  `d1_all` or `miou` (or one outside [0, 1]: a percentage where a fraction belongs), and a summary
  with no frame, fail with a message naming the key (`number_problem`); `demo_gates` adds the file.
  A gate that cannot look never passes.
- The training budget is a warning, not a failure: a checkpoint whose `"budget"` entry says a
  wall-clock cap stopped it early (`stopped_early`) is flagged in the report; whether it is broken
  is what the two gates above measure.

`make demo` writes the verdicts first into REPORT.md (a warning block at its top) and then fails
(exit 1) when a failing gate did not pass, unless DEMO_GATES=warn.  A `labels` run prints the block
on stderr and stores the verdicts in its index.json (`quality_gates`); it still exits 0, since the
shards it wrote are intact (the gate is about their quality, not their validity).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

__all__ = ["QualityThresholds", "THRESHOLDS", "GateResult", "depth_gate", "label_noise_gate", "budget_gate",
           "failed", "warning_block", "number_problem", "frames_problem"]


@dataclass(frozen=True)
class QualityThresholds:
    """Limits of the gates (fractions in [0, 1]); the module docstring says why each value."""

    d1_margin: float = 0.05
    min_label_miou: float = 0.55
    min_depth_frames: int = 1

    def __post_init__(self) -> None:
        for name in ("d1_margin", "min_label_miou"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be within [0, 1], got {getattr(self, name)}")


THRESHOLDS = QualityThresholds()


@dataclass(frozen=True)
class GateResult:
    """One verdict.  severity 'fail' gates fail `make demo`; 'warn' ones are reported only.

    status: 'pass', 'fail' or 'skipped' (nothing to judge; only a 'warn' gate skips: a 'fail' gate
    without a finite number to judge fails); message: one line for people.
    """

    name: str
    severity: str
    status: str
    message: str

    @property
    def passed(self) -> bool:
        return self.status != "fail"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


_MISSING = object()


def _shown(value: Any) -> str:
    """A value as the JSON file has it: "NaN" (a string), NaN, null, true."""
    return json.dumps(value) if isinstance(value, (str, int, float, type(None))) else type(value).__name__


def number_problem(summary: Mapping[str, Any] | None, key: str) -> str | None:
    """Why `summary[key]` is not a fraction the gates can judge (None when it is one).

    The value must be a finite number (not a bool, not a string) within [0, 1]: the gates' inputs are
    fractions (D1-all, mIoU), so 75.1 is a percentage written where a fraction belongs."""
    value = summary.get(key, _MISSING) if isinstance(summary, Mapping) else _MISSING
    if value is _MISSING:
        return f'"{key}" is missing'
    if not _finite(value):
        return f'"{key}" is {_shown(value)}, not a finite number'
    if not 0 <= value <= 1:
        return f'"{key}" is {_shown(value)}, not a fraction in [0, 1]'
    return None


def frames_problem(summary: Mapping[str, Any] | None, th: QualityThresholds = THRESHOLDS) -> str | None:
    """Why `summary["frames"]` (frames with GT scored) is too few to judge (None when it is enough)."""
    frames = summary.get("frames", _MISSING) if isinstance(summary, Mapping) else _MISSING
    if frames is _MISSING:
        return '"frames" is missing'
    if not _finite(frames) or frames != int(frames):
        return f'"frames" is {_shown(frames)}, not a count'
    if frames < th.min_depth_frames:
        return f'"frames" is {int(frames)}: no frame with GT scored, the gate needs {th.min_depth_frames}'
    return None


def _cannot_judge(gate: str, problems: list[str]) -> GateResult:
    return GateResult(gate, "fail", "fail", "; ".join(problems) + ": the gate has nothing to judge")


def depth_gate(backend: Mapping[str, Any] | None, sgbm: Mapping[str, Any] | None, name: str = "stereonet",
               th: QualityThresholds = THRESHOLDS) -> GateResult:
    """Fail when `backend`'s mean D1-all exceeds `sgbm`'s by more than th.d1_margin.

    backend, sgbm: summaries with `d1_all` (fraction) and `frames`, scored on the same frames
    (e.g. `stereonet eval --json`'s "summary").  No summary, a `d1_all` that is not a finite
    fraction, or too few frames (`backend["frames"]`) also fail: a gate that cannot judge never passes.
    """
    gate = "depth: D1-all against SGBM"
    problems = []
    for who, summary in ((name, backend), ("SGBM", sgbm)):
        if not isinstance(summary, Mapping):
            problems.append(f"no {who} summary")
            continue
        problem = number_problem(summary, "d1_all")
        if problem:
            problems.append(f"{who} {problem}")
    problem = frames_problem(backend, th) if isinstance(backend, Mapping) else None
    if problem:
        problems.append(f"{name} {problem}")
    if problems:
        return _cannot_judge(gate, problems)
    frames = int(backend["frames"])
    d1, ref = float(backend["d1_all"]), float(sgbm["d1_all"])
    text = (f"{name} D1-all {100 * d1:.1f} % vs SGBM {100 * ref:.1f} % on {frames} frames with GT "
            f"(limit: SGBM + {100 * th.d1_margin:.0f} points)")
    return GateResult(gate, "fail", "fail" if d1 > ref + th.d1_margin else "pass", text)


def label_noise_gate(miou: Any, th: QualityThresholds = THRESHOLDS) -> GateResult:
    """Fail when the labels' mIoU against exact-depth labels is below th.min_label_miou, or when
    `miou` is not a finite fraction (None included: no comparison, nothing to judge)."""
    gate = "labels: mIoU against exact-depth labels"
    problem = number_problem({} if miou is None else {"miou": miou}, "miou")
    if problem:
        return _cannot_judge(gate, [problem])
    text = f"label mIoU {100 * miou:.1f} % against exact-depth labels (limit: at least {100 * th.min_label_miou:.0f} %)"
    return GateResult(gate, "fail", "fail" if miou < th.min_label_miou else "pass", text)


def budget_gate(budget: Mapping[str, Any] | None) -> GateResult:
    """Warn when a stereonet checkpoint's `"budget"` entry says a wall-clock cap stopped it early.

    budget: {"steps", "steps_done", "minutes_cap", "stopped_early", "reason"} or None (checkpoints
    written before the entry existed: nothing to judge).  Read defensively: any key may be missing.
    """
    gate = "stereonet training budget"
    if not isinstance(budget, Mapping):
        return GateResult(gate, "warn", "skipped", "the checkpoint records no training budget (older checkpoint)")
    done, planned, cap = budget.get("steps_done", "?"), budget.get("steps", "?"), budget.get("minutes_cap")
    if budget.get("stopped_early"):
        cap_text = f"the {cap:g}-minute cap" if _finite(cap) else "a wall-clock cap"
        return GateResult(gate, "warn", "fail", f"{cap_text} stopped training after {done} of {planned} steps "
                          f"(reason: {budget.get('reason', '?')}); the network is under-trained")
    return GateResult(gate, "warn", "pass", f"trained the full budget: {done} of {planned} steps")


def failed(results: list[GateResult], severity: str = "fail") -> list[GateResult]:
    """The results of `severity` that did not pass."""
    return [r for r in results if r.severity == severity and not r.passed]


def warning_block(results: list[GateResult]) -> list[str]:
    """Markdown lines of a loud block listing every gate that did not pass ([] when all did)."""
    bad = [r for r in results if not r.passed]
    if not bad:
        return []
    broken = any(r.severity == "fail" for r in bad)
    title = ("**WARNING: the depth reference looks broken; the labels made from it, and every number "
             "measured on them, are suspect.**" if broken else "**WARNING: read this before trusting the numbers.**")
    lines = [f"> {title}", ">"]
    lines += [f"> - {'FAILED' if r.severity == 'fail' else 'NOTE'} {r.name}: {r.message}" for r in bad]
    return lines + [">", "> Thresholds and why: `pipeline/report/quality_gates.py`.", ""]
