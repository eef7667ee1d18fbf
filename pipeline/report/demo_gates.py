"""The quality gates of a `make demo` run, read from its artifacts (thresholds: pipeline.report.quality_gates).

    python -m pipeline.report.demo_gates DEMO_OUT [--on-failure fail|warn]

Reads `stereonet-eval.json` and `sgbm-eval.json` (the held-out test frames), `label-noise.json`
(stereonet labels against exact-depth labels) and the `"budget"` entry of
`stereonet/stereonet.pt`.  REPORT.md shows the same verdicts as a warning block at its top
(`demo_report` calls `demo_gate_results`).  This step writes DEMO_OUT/quality-gates.json and exits
0 when every failing-severity gate passed (or with --on-failure warn); otherwise it prints one line
per failed gate and exits 1 without writing the file, so the next `make demo` checks again.  A
gate whose input is missing, unreadable or without a finite number (`{"miou": "NaN"}`, `{}`, an
empty eval summary) fails naming the file and key (it is not skipped), and a DEMO_OUT that is not a
folder is an error (exit 1, nothing written).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from pipeline.base.io_utils import atomic_write_text
from pipeline.report.quality_gates import (
    GateResult, budget_gate, depth_gate, failed, frames_problem, label_noise_gate, number_problem,
)

__all__ = ["demo_gate_results", "checkpoint_budget", "main", "GATES_FILE"]

GATES_FILE = "quality-gates.json"


def _read_json(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(the JSON object in `path`, None), or (None, why it cannot be read)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None, "missing"
    except OSError as exc:
        return None, f"unreadable ({exc.strerror or exc})"
    except ValueError as exc:
        return None, f"not valid JSON ({exc})"
    if not isinstance(data, dict):
        return None, "not a JSON object"
    return data, None


def _unjudged(gate: GateResult, problems: list[str]) -> GateResult:
    """`gate` failed because its input is missing or unreadable: a gate that cannot look never passes."""
    return dataclasses.replace(gate, status="fail", message="; ".join(problems) + ": the gate has nothing to judge")


def checkpoint_budget(path: Path) -> dict[str, Any] | None:
    """The checkpoint's `"budget"` entry, or None (no file, unreadable, or written before the entry)."""
    budget, _problem = _checkpoint_budget(path)
    return budget


def _checkpoint_budget(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    from pipeline.depth.checkpoint import read_checkpoint  # torch: only when there is a checkpoint to read
    from pipeline.base.errors import CheckpointError

    if not path.is_file():
        return None, f"{path}: missing"
    try:
        budget = read_checkpoint(path).get("budget")
    except CheckpointError as exc:
        return None, f"{path}: unreadable ({exc})"
    return (budget if isinstance(budget, dict) else None), None


def demo_gate_results(out: Path) -> list[GateResult]:
    """Verdicts of the depth, label-noise and budget gates for the demo run in `out`.

    A gate whose input file is missing or unreadable, holds no summary, or holds no finite number
    to judge (`"miou"`, `"d1_all"` missing, null, NaN, a string, outside [0, 1]; no `"frames"`
    scored) fails, naming the file and the key: it is never 'skipped' into a pass.  Only the budget
    gate (a note) skips, for a checkpoint older than its budget entry.
    """
    out = Path(out)
    summaries, problems = [], []
    for name in ("stereonet-eval.json", "sgbm-eval.json"):
        data, problem = _read_json(out / name)
        summary = data.get("summary") if data is not None else None
        if data is not None and not isinstance(summary, dict):
            problem = 'no "summary" object'
        elif isinstance(summary, dict) and (why := number_problem(summary, "d1_all") or frames_problem(summary)):
            problem = f'in "summary", {why}'
        if problem:
            problems.append(f"{out / name}: {problem}")
        summaries.append(summary if isinstance(summary, dict) else None)
    depth = depth_gate(*summaries)
    noise, problem = _read_json(out / "label-noise.json")
    problem = problem or (number_problem(noise, "miou") if noise is not None else None)
    label = label_noise_gate(noise.get("miou") if noise is not None else None)
    budget, budget_problem = _checkpoint_budget(out / "stereonet" / "stereonet.pt")
    return [
        _unjudged(depth, problems) if problems else depth,
        _unjudged(label, [f"{out / 'label-noise.json'}: {problem}"]) if problem else label,
        _unjudged(budget_gate(None), [budget_problem]) if budget_problem else budget_gate(budget),
    ]


def main(argv: list[str]) -> int:
    args = list(argv)
    mode = "fail"
    if "--on-failure" in args:
        i = args.index("--on-failure")
        mode = args[i + 1] if i + 1 < len(args) else ""
        del args[i:i + 2]
    if len(args) != 1 or mode not in ("fail", "warn"):
        print("usage: python -m pipeline.report.demo_gates DEMO_OUT [--on-failure fail|warn]", file=sys.stderr)
        return 2
    out = Path(args[0])
    if not out.is_dir():  # nothing to judge; and no folder is made for the verdict
        print(f"{out}: no such demo folder; quality gates not checked", file=sys.stderr)
        return 1
    results = demo_gate_results(out)
    for r in results:
        if not r.passed:
            print(f"{'FAILED' if r.severity == 'fail' else 'NOTE'} quality gate {r.name}: {r.message}", file=sys.stderr)
    bad = failed(results)
    if bad and mode == "fail":
        print(f"make demo: {len(bad)} quality gate(s) failed; {out / 'REPORT.md'} was written and opens with the "
              "warning; thresholds in pipeline/report/quality_gates.py; DEMO_GATES=warn accepts the run", file=sys.stderr)
        return 1
    atomic_write_text(out / GATES_FILE, json.dumps({"passed": not bad, "on_failure": mode,
                                                    "gates": [r.to_dict() for r in results]}, indent=1) + "\n")
    print(out / GATES_FILE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
