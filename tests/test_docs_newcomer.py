"""What a newcomer read in the README and tripped over (issue 31), kept true against the code:
the Slurm example labels what `make labels` does, every manifest the docs use is made there, the
numbers that say how to choose M are the code's, and the set-up names what a fresh machine lacks."""

from __future__ import annotations

import math
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from pipeline.labelling.run import KITTI_MIN_CONFIDENCE, LabelRunConfig

from test_docs_commands import DOCS, command_lines

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _options(words: list[str]) -> dict[str, str]:
    """--flag value pairs of a command's words (flags without a value map to '')."""
    out, i = {}, 0
    while i < len(words):
        if words[i].startswith("--"):
            value = words[i + 1] if i + 1 < len(words) and not words[i + 1].startswith("--") else ""
            out[words[i]] = value
            i += 2 if value else 1
        else:
            i += 1
    return out


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_the_slurm_example_labels_what_make_labels_does():
    (share,) = [line for line in command_lines(README) if "--num-shards" in line and " labels " in line]
    share_opts = _options(shlex.split(share))
    out = share_opts["--out"]
    (adapt,) = [line for line in command_lines(README) if line.startswith("make adapt ")]
    make_vars = dict(w.split("=", 1) for w in shlex.split(adapt)[2:] if "=" in w)
    assert make_vars["OUT"] == out  # the array labels into the folder whose adaptation it uses
    dry = subprocess.run(["make", "-n", "--no-print-directory", "labels", *(f"{k}={v}" for k, v in make_vars.items())],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    made = [line for line in dry.replace("\\\n", " ").splitlines()
            if line.startswith("qseg-pipeline labels ") and "--check-only" not in line]
    (made,) = made
    make_opts = _options(shlex.split(made))
    for flag in ("--depth", "--min-confidence", "--checkpoint"):
        assert share_opts.get(flag) == make_opts[flag], (flag, share, made)
    assert float(share_opts["--min-confidence"]) == KITTI_MIN_CONFIDENCE


def test_every_manifest_the_docs_use_is_made_there():
    for doc in DOCS:
        lines = command_lines(doc.read_text())
        made = {shlex.split(line)[shlex.split(line).index("-o") + 1] for line in lines
                if line.startswith("qseg-pipeline manifest ") and " -o " in line}
        used = {w for line in lines for w in shlex.split(line)
                if w.startswith("data_manifests/") and w.endswith(".csv")}
        assert used - made == set(), f"{doc.name}: used but never made: {sorted(used - made)}"


def test_no_paragraph_after_a_code_block_starts_lower_case():
    """A paragraph that goes on after a code block is read as a new sentence: it starts with a capital."""
    for doc in DOCS:
        bad, after_code, fenced = [], False, False
        for line in doc.read_text().splitlines():
            if line.strip().startswith("```"):
                fenced, after_code = not fenced, True
                continue
            if fenced or line.startswith("    "):
                after_code = True
                continue
            if not line.strip():
                continue
            if after_code and line[0].islower():
                bad.append(line[:60])
            after_code = False
        assert bad == [], f"{doc.name}: {bad}"


def test_choosing_m_quotes_the_codes_group_size():
    k = LabelRunConfig().frames_per_shard
    found = re.search(r"`--frames-per-shard` \((\d+)\).*?the raw release's ([\d,]+) frames\s+make (\d+) groups",
                      README, re.S)
    assert found, "README: how to choose M for --num-shards"
    size, frames, groups = int(found.group(1)), int(found.group(2).replace(",", "")), int(found.group(3))
    assert size == k and groups == math.ceil(frames / k)


def test_the_set_up_names_what_a_fresh_machine_lacks():
    setup = README.split("## Set up", 1)[1].split("\n## ", 1)[0]
    assert "pip install torch --index-url https://download.pytorch.org/whl/cpu" in setup
    assert "venv" in setup and "hdf5-tools" in setup and "h5dump" in setup
    assert "with a frame limit" not in README  # an option `make labels` never had
