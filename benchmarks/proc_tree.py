"""Run one command and measure it as a user's machine sees it: wall time, the peak memory of its
whole process tree (main process + workers), the time to its first output.

Used by bench_scale.py.  Linux only (reads /proc).  Memory is sampled every `interval` s:
`peak_rss_mb` sums each process's RSS (pages a forked worker shares with its parent count twice;
at least the main process's own peak from wait4, so a run shorter than one sample is covered),
`peak_pss_mb` sums the proportional set sizes (shared pages split between their users), the
better answer to "how much memory does this run take".  The first output is the first line on
stdout/stderr or the first new file under `watch` (a stage's product, e.g. a shard), whichever
comes first.  `probe` (a callable) marks a moment of the stage's own (e.g. its first training
step): `probe_s` is when it first returned True.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["Measured", "measure", "tree_pids"]

_PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class Measured:
    """One command's run: rc, wall_s, peak_rss_mb, peak_pss_mb, first_output_s (None: none seen),
    first_file_s, killed (why it was stopped early, '' when it ran to its end), output (tail)."""

    rc: int
    wall_s: float
    peak_rss_mb: float
    peak_pss_mb: float
    first_output_s: float | None
    first_file_s: float | None
    probe_s: float | None = None
    killed: str = ""
    output: str = ""
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["output"] = self.output[-2000:]
        return out


def tree_pids(root: int) -> list[int]:
    """`root` and every live descendant of it."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def _memory(pids: list[int]) -> tuple[float, float]:
    """(sum of RSS, sum of PSS) in MB over `pids` (processes that vanished count 0)."""
    rss = pss = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/statm") as f:
                rss += int(f.read().split()[1]) * _PAGE
            with open(f"/proc/{pid}/smaps_rollup") as f:
                for line in f:
                    if line.startswith("Pss:"):
                        pss += int(line.split()[1]) * 1024
                        break
        except (OSError, ValueError, IndexError):
            continue
    return rss / 2**20, pss / 2**20


def measure(cmd: list[str], env: dict | None = None, timeout: float = 600.0,
            watch: tuple[Path, str] | None = None, rss_cap_mb: float = 0.0, interval: float = 0.25,
            probe=None) -> Measured:
    """Run `cmd` to its end (or until `timeout` s or `rss_cap_mb` of tree RSS) and measure it;
    `watch` (folder, glob) names the files that count as its first output; output is kept (stdout
    and stderr merged)."""
    start = time.perf_counter()
    before = set(_files(watch))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
                            start_new_session=True)
    lines: list[str] = []
    first_line: list[float] = []

    def read() -> None:
        for line in proc.stdout:
            if not first_line:
                first_line.append(time.perf_counter() - start)
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    peak_rss = peak_pss = 0.0
    first_file = probe_s = None
    killed = ""
    status = usage = None
    while True:
        done, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if done:
            break
        rss, pss = _memory(tree_pids(proc.pid))
        peak_rss, peak_pss = max(peak_rss, rss), max(peak_pss, pss)
        now = time.perf_counter() - start
        if first_file is None and watch is not None and set(_files(watch)) - before:
            first_file = now
        if probe_s is None and probe is not None and probe():
            probe_s = now
        if now > timeout:
            killed = f"timeout after {timeout:.0f} s"
        elif rss_cap_mb and rss > rss_cap_mb:
            killed = f"process tree RSS {rss:.0f} MB over the cap {rss_cap_mb:.0f} MB"
        if killed:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: the workers go too
            _, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(interval)
    rc = proc.returncode = os.waitstatus_to_exitcode(status)
    # the main process's own peak, exact even for a run shorter than one sampling interval
    peak_rss = max(peak_rss, usage.ru_maxrss / 1024)
    reader.join(timeout=5)
    wall = time.perf_counter() - start
    if first_file is None and watch is not None and set(_files(watch)) - before:
        first_file = wall
    if probe_s is None and probe is not None and probe():
        probe_s = wall
    return Measured(rc, wall, peak_rss, peak_pss, first_line[0] if first_line else None, first_file,
                    probe_s, killed, "".join(lines))


def _files(watch: tuple[Path, str] | None) -> list[str]:
    if watch is None or not watch[0].is_dir():
        return []
    return [str(p) for p in watch[0].glob(watch[1]) if p.is_file()]
