"""Scanning a KITTI root says what it does (issue 31): on the raw release the header checks take
about 50 s, which `make labels` spent twice in silence (the adaptation's manifest, then labels).
On a terminal, `manifest` and `labels` show a progress line "scanning ROOT: n/N frames"; nothing is
printed when stderr is not a terminal (logs, pipes) or with `labels --no-progress`."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios

import pytest

from pipeline.inputs.kitti import scan_root

from _foundation_helpers import make_root


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("scan") / "raw", "raw", frames=3, seed=0)


def _on_a_terminal(*args: str) -> tuple[int, str]:
    """Run qseg-pipeline ARGS with stderr on a pseudo-terminal; (exit status, what stderr showed)."""
    main, child = pty.openpty()
    # a fresh pseudo-terminal is 0 columns wide, and tqdm draws nothing in 0 columns
    fcntl.ioctl(child, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 160, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=child, env={**os.environ, "OMP_NUM_THREADS": "1"})
    os.close(child)
    shown = b""
    while True:
        ready, _, _ = select.select([main], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(main, 4096)
        except OSError:  # the child closed its end
            break
        if not chunk:
            break
        shown += chunk
    os.close(main)
    proc.stdout.read()
    return proc.wait(timeout=60), shown.decode(errors="replace")


def test_manifest_on_a_terminal_shows_the_scan(raw_root, tmp_path):
    status, shown = _on_a_terminal("manifest", str(raw_root), "-o", str(tmp_path / "m.csv"))
    assert status == 0, shown
    assert f"scanning {raw_root}:" in shown and "/3 [" in shown, shown  # "scanning ROOT: 0/3 [...]"


def test_labels_no_progress_keeps_the_terminal_quiet(raw_root, tmp_path):
    status, shown = _on_a_terminal("labels", str(raw_root), "--out", str(tmp_path / "s"), "--depth", "gt",
                                   "--num-levels", "4", "--no-progress")
    assert status == 0, shown
    assert "scanning" not in shown, shown
    status, shown = _on_a_terminal("labels", str(raw_root), "--out", str(tmp_path / "s2"), "--depth", "gt",
                                   "--num-levels", "4")
    assert status == 0 and f"scanning {raw_root}" in shown, shown


def test_the_scan_is_silent_off_a_terminal(raw_root, tmp_path):
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "manifest", str(raw_root), "-o",
                           str(tmp_path / "m.csv")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "scanning" not in done.stderr, done.stderr
    assert len(scan_root(raw_root, progress=True).records) == 3  # under pytest: no terminal, no line
