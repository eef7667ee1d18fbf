"""Run logs: CSV files (append-only, so a resumed run continues them), console, optional TensorBoard.

Logs are append-only streams rather than artifacts, so they are appended to in place; what a
reader can trust as complete is the checkpoint and `summary.json`, which are written atomically.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

__all__ = ["CsvLog", "RunLogger"]


class CsvLog:
    """A CSV with a fixed header; rows are dicts; new keys after the first row are an error."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fields: list[str] | None = None
        if path.is_file() and path.stat().st_size > 0:
            with path.open(newline="") as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict[str, Any]) -> None:
        if self.fields is None:
            self.fields = list(row)
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.fields)
        extra = set(row) - set(self.fields)
        assert not extra, f"{self.path}: columns {sorted(extra)} not in header {self.fields}"
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.fields).writerow({k: _fmt(row.get(k, "")) for k in self.fields})


def _fmt(v: Any) -> Any:
    return f"{v:.6g}" if isinstance(v, float) else v


class RunLogger:
    """`train.csv` (every `log_every` steps), `val.csv` (every epoch), TensorBoard when importable.

    Only rank 0 constructs one with `enabled=True`; on other ranks every call does nothing.
    """

    def __init__(self, out: Path, enabled: bool) -> None:
        self.enabled = enabled
        self.tb = None
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.train = CsvLog(out / "train.csv")
        self.val = CsvLog(out / "val.csv")
        try:  # optional: TensorBoard is not a dependency
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))
        except ImportError:
            self.tb = None

    def log(self, kind: str, row: dict[str, Any]) -> None:
        if not self.enabled:
            return
        (self.train if kind == "train" else self.val).write(row)
        if self.tb is not None:
            for k, v in row.items():
                if isinstance(v, float) and k not in ("step", "epoch"):
                    self.tb.add_scalar(f"{kind}/{k}", v, int(row["step"]))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
