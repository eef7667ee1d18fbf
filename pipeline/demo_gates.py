"""The quality gates of a `make demo` run, read from its artifacts (thresholds: pipeline.quality_gates).

    python -m pipeline.demo_gates DEMO_OUT [--on-failure fail|warn]

Reads `stereonet-eval.json` and `sgbm-eval.json` (the held-out test frames), `label-noise.json`
(stereonet labels against exact-depth labels) and the `"budget"` entry of
`stereonet/stereonet.pt`.  REPORT.md shows the same verdicts as a warning block at its top
(`demo_report` calls `demo_gate_results`).  This step writes DEMO_OUT/quality-gates.json and exits
0 when every failing-severity gate passed (or with --on-failure warn); otherwise it prints one line
per failed gate and exits 1 without writing the file, so the next `make demo` checks again.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pipeline.io_utils import atomic_write_text
from pipeline.quality_gates import GateResult, budget_gate, depth_gate, failed, label_noise_gate

__all__ = ["demo_gate_results", "checkpoint_budget", "main", "GATES_FILE"]

GATES_FILE = "quality-gates.json"


def _summary(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text()).get("summary")
    except (OSError, ValueError, AttributeError):
        return None


def checkpoint_budget(path: Path) -> dict[str, Any] | None:
    """The checkpoint's `"budget"` entry, or None (no file, unreadable, or written before the entry)."""
    from pipeline.stereo_checkpoint import read_checkpoint  # torch: only when there is a checkpoint to read
    from pipeline.errors import CheckpointError

    if not path.is_file():
        return None
    try:
        budget = read_checkpoint(path).get("budget")
    except CheckpointError:
        return None
    return budget if isinstance(budget, dict) else None


def demo_gate_results(out: Path) -> list[GateResult]:
    """Verdicts of the depth, label-noise and budget gates for the demo run in `out`."""
    out = Path(out)
    try:
        miou = json.loads((out / "label-noise.json").read_text()).get("miou")
    except (OSError, ValueError, AttributeError):
        miou = None
    return [
        depth_gate(_summary(out / "stereonet-eval.json"), _summary(out / "sgbm-eval.json")),
        label_noise_gate(miou),
        budget_gate(checkpoint_budget(out / "stereonet" / "stereonet.pt")),
    ]


def main(argv: list[str]) -> int:
    args = list(argv)
    mode = "fail"
    if "--on-failure" in args:
        i = args.index("--on-failure")
        mode = args[i + 1] if i + 1 < len(args) else ""
        del args[i:i + 2]
    if len(args) != 1 or mode not in ("fail", "warn"):
        print("usage: python -m pipeline.demo_gates DEMO_OUT [--on-failure fail|warn]", file=sys.stderr)
        return 2
    out = Path(args[0])
    results = demo_gate_results(out)
    for r in results:
        if not r.passed:
            print(f"{'FAILED' if r.severity == 'fail' else 'NOTE'} quality gate {r.name}: {r.message}", file=sys.stderr)
    bad = failed(results)
    if bad and mode == "fail":
        print(f"make demo: {len(bad)} quality gate(s) failed; {out / 'REPORT.md'} was written and opens with the "
              "warning; thresholds in pipeline/quality_gates.py; DEMO_GATES=warn accepts the run", file=sys.stderr)
        return 1
    atomic_write_text(out / GATES_FILE, json.dumps({"passed": not bad, "on_failure": mode,
                                                    "gates": [r.to_dict() for r in results]}, indent=1) + "\n")
    print(out / GATES_FILE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
