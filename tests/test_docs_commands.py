"""Every command the README and docs/USAGE.md show exists as written: each `qseg-pipeline` and
`qseg-train` line (also under `torchrun -m`) names real (sub)commands and only options those commands have, and each `make`
line names a real target and variables the Makefile reads.  The paths in them are the user's
(`/data/kitti_raw`), so the commands are parsed, not run; `make demo` and the test suite run the rest.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docs" / "USAGE.md"]
PROGRAMS = ("qseg-pipeline", "qseg-train", "make", "torchrun")
MODULES = {"pipeline.cli": "qseg-pipeline", "train.cli": "qseg-train"}  # torchrun ... -m MODULE


def command_lines(text: str) -> list[str]:
    """The shell lines of a Markdown text's code (indented blocks and ``` fences) that start with one
    of PROGRAMS, continuation lines joined and trailing comments dropped."""
    lines, fenced, pending = [], False, ""
    for raw in text.splitlines():
        if raw.strip().startswith("```"):
            fenced = not fenced
            continue
        if not (fenced or raw.startswith("    ")) and not pending:
            continue
        line = pending + " " + raw.strip() if pending else raw.strip()
        if line.endswith("\\"):
            pending = line[:-1].rstrip()
            continue
        pending = ""
        line = re.sub(r"\s+#\s.*$", "", line)
        if line.split(" ", 1)[0] in PROGRAMS:
            lines.append(line)
    return lines


def _options(command: click.Command) -> set[str]:
    names = {"--help", "-h"}
    for param in command.params:
        if isinstance(param, click.Option):
            names.update(param.opts + param.secondary_opts)
    return names


def unknown_words(group: click.Group, words: list[str]) -> list[str]:
    """The subcommands and options in `words` that `group` and its subcommands do not have."""
    command, bad, ctx = group, [], click.Context(group)
    for word in words:
        if word.startswith("-"):
            if word.split("=", 1)[0] not in _options(command):
                bad.append(f"{command.name}: no option {word.split('=', 1)[0]}")
        elif isinstance(command, click.Group):
            sub = command.get_command(ctx, word)
            if sub is None:
                bad.append(f"{command.name}: no command {word}")
                break
            command = sub
    return bad


def _makefile() -> tuple[set[str], str]:
    text = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([A-Za-z][\w-]*):", text, re.M))
    return targets, text


def test_the_docs_show_commands():
    """The scan finds the commands (an empty list would pass everything below)."""
    found = [line for doc in DOCS for line in command_lines(doc.read_text())]
    assert {line.split()[0] for line in found} == set(PROGRAMS)
    assert len(found) >= 15


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_command_in_the_docs_exists(doc):
    from pipeline.cli import main as pipeline_main
    from train.cli import main as train_main

    targets, makefile = _makefile()
    bad = []
    for line in command_lines(doc.read_text()):
        program, *words = shlex.split(line)
        if program == "torchrun":
            module = words[words.index("-m") + 1]
            program, words = MODULES[module], words[words.index("-m") + 2:]
        if program == "make":
            for word in words:
                if "=" in word:
                    var = word.split("=", 1)[0]
                    if not re.search(rf"\$\({var}\)|^{var} \?=", makefile, re.M):
                        bad.append(f"{line}: the Makefile reads no {var}")
                elif not word.startswith("-") and word not in targets:
                    bad.append(f"{line}: no make target {word}")
        else:
            group = pipeline_main if program == "qseg-pipeline" else train_main
            bad += [f"{line}: {problem}" for problem in unknown_words(group, words)]
    assert bad == []


def test_the_check_sees_a_wrong_option_and_command():
    from pipeline.cli import main as pipeline_main

    assert unknown_words(pipeline_main, ["labels", "ROOT", "--out", "X", "--depht", "sgbm"]) == \
        ["labels: no option --depht"]
    assert unknown_words(pipeline_main, ["label", "ROOT"]) == ["main: no command label"]
    assert command_lines("text\n\n    qseg-pipeline stats DIR \\\n        --json   # a comment\n") == \
        ["qseg-pipeline stats DIR --json"]
