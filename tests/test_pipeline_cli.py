"""The `qseg-pipeline` shell: lazy imports (no torch for --help or manifest), stage options built
from the config dataclasses (labels, stereonet train), --set / --config, the backends' registry, and
which errors become one line."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from labels.config import LabelConfig
from labels.errors import LabelConfigError
from pipeline.depth.registry import BACKEND_SPECS
from pipeline.cli import COMMANDS, main
from pipeline.commands.cli_errors import OutputError, user_errors, writing
from pipeline.commands.labels import LABEL_FLAGS, RUN_FLAGS
from pipeline.commands.stereonet import TRAIN_FLAGS
from pipeline.labelling.run import LabelRunConfig
from pipeline.inputs.manifest import ManifestConfig
from pipeline.shards.store import read_index
from pipeline.depth.training import TrainConfig
from pipeline.synth import SynthConfig
from stereonet.config import StereoNetConfig

from _foundation_helpers import make_root

HEAVY = ("torch", "pipeline.depth.backends", "train")


def _imports_after(args: list[str], cwd) -> list[str]:
    """The heavy modules loaded by running `qseg-pipeline ARGS` in a fresh interpreter."""
    code = ("import sys\nfrom pipeline.cli import main\n"
            f"try:\n    main({args!r})\nexcept SystemExit as e:\n    assert e.code in (0, None), e.code\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m in {HEAVY!r}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=120)
    assert done.returncode == 0, done.stderr
    return eval(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("args", [["--help"], ["manifest", "--help"], ["labels", "--help"], ["synth", "--help"]],
                         ids=["help", "manifest-help", "labels-help", "synth-help"])
def test_help_never_imports_torch(args, tmp_path):
    assert _imports_after(args, tmp_path) == []


def test_a_manifest_run_never_imports_torch(tmp_path):
    root = make_root(tmp_path / "raw", "raw", frames=3, width=64, height=32)
    assert _imports_after(["manifest", str(root), "-o", str(tmp_path / "m.csv")], tmp_path) == []
    assert (tmp_path / "m.csv").exists()


def test_help_lists_every_command_in_order():
    result = CliRunner().invoke(main, ["--help"])
    listed = [line.split()[0] for line in result.output.split("pipeline's order:\n")[1].splitlines()
              if line.startswith("  ") and not line.startswith("   ")]
    assert result.exit_code == 0 and listed == list(COMMANDS)
    assert all(isinstance(main.get_command(None, name), click.Command) for name in COMMANDS)


def test_backend_registry_names_every_backend():
    from pipeline.depth.backends import BACKENDS

    assert set(BACKEND_SPECS) == set(BACKENDS)
    labels_cmd = main.get_command(None, "labels")
    depth = next(p for p in labels_cmd.params if p.name == "depth")
    assert sorted(depth.type.choices) == sorted(BACKEND_SPECS)


# -- options from the config dataclasses ----------------------------------------------------------

def _field(cls, name):
    return next(f for f in dataclasses.fields(cls) if f.name == name)


def _stereonet_train():
    return main.get_command(None, "stereonet").get_command(None, "train")


MANIFEST_FLAGS = ("val_ratio", "test_ratio", "seed", "strict", "decode")
FLAGGED = ([("manifest", "manifest", ManifestConfig, n) for n in MANIFEST_FLAGS]
           + [("synth", "synth", SynthConfig, n) for n in ("frames", "layout", "seed", "drives", "road")]
           + [("labels", "labels", LabelConfig, n) for n in LABEL_FLAGS]
           + [("labels", "run", LabelRunConfig, n) for n in RUN_FLAGS]
           + [("stereonet train", "train", TrainConfig, n) for n in TRAIN_FLAGS]
           + [("stereonet train", "model", StereoNetConfig, "max_disparity")])


@pytest.mark.parametrize("command, section, cls, name", FLAGGED, ids=[f"{c}-{n}" for c, _, _, n in FLAGGED])
def test_flags_take_default_and_help_from_the_dataclass(command, section, cls, name):
    cmd = _stereonet_train() if command == "stereonet train" else main.get_command(None, command)
    option = next(p for p in cmd.params if p.name == f"{section}__{name}")
    field = _field(cls, name)
    assert field.metadata["help"] in option.help
    if option.is_flag:  # --store-depth / --no-sgbm-score: the flag says what differs from the default
        assert option.default is False and max(option.opts, key=len).startswith("--no-") == field.default
    else:  # a size is shown and parsed as WIDTHxHEIGHT text
        default = option.type.convert(option.default, option, None) if option.default is not None else None
        assert default == field.default


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("labels") / "raw", "raw", frames=2, width=96, height=64)


def _labels(root, out, *args):
    return CliRunner().invoke(main, ["labels", str(root), "--out", str(out), "--depth", "gt", "--no-progress",
                                     "--score-frames", "0", *map(str, args)])


def _labels_config(out) -> dict:
    return read_index(out)["config"]["labels"]


def test_set_reaches_a_field_without_a_flag_and_the_backend_default_applies(tiny_root, tmp_path):
    result = _labels(tiny_root, tmp_path / "a", "--set", "labels.fit_iterations=7", "--close-max", "8")
    assert result.exit_code == 0, result.output
    config = _labels_config(tmp_path / "a")
    assert config["fit_iterations"] == 7 and config["close_max"] == 8.0
    assert config["disparity_tolerance"] == BACKEND_SPECS["gt"].disparity_tolerance  # the registry's default


def test_config_file_then_flags_win(tiny_root, tmp_path):
    toml = tmp_path / "labels.toml"
    toml.write_text("[labels]\nclose_max = 7.5\nmiddle_max = 30\n[run]\nframes_per_shard = 1\n")
    result = _labels(tiny_root, tmp_path / "b", "--config", toml, "--middle-max", "25")
    assert result.exit_code == 0, result.output
    config = _labels_config(tmp_path / "b")
    assert (config["close_max"], config["middle_max"]) == (7.5, 25.0)
    assert len(read_index(tmp_path / "b")["shards"]) == 2  # [run] frames_per_shard = 1


def test_default_run_equals_the_dataclass_defaults(tiny_root, tmp_path):
    assert _labels(tiny_root, tmp_path / "c").exit_code == 0
    want = dataclasses.replace(LabelConfig(), disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    assert _labels_config(tmp_path / "c") == want.to_dict()


@pytest.mark.parametrize("args, message", [
    (["--close-max", "8", "--set", "labels.close_max=9"], "--close-max and --set labels.close_max both given"),
    (["--set", "labelz.close_max=9"], "unknown config section(s) ['labelz']"),
    (["--set", "labels.close_mx=9"], "unknown key(s) ['labels.close_mx']"),
    (["--set", "labels.fit_iterations=many"], "labels.fit_iterations='many': expected a number"),
    (["--config", "missing.toml"], "missing.toml: config file not found"),
    (["--image-gzip", "0"], "--image-gzip 0: "),
    (["--set", "labels.close_max=30"], "need 0 < --close-max < --middle-max"),
    (["--set", "labels.close_max=5", "--set", "labels.close_max=6"], "--set labels.close_max given twice"),
    (["--no-progress", "--set", "run.progress=true"], "--no-progress and --set run.progress both given")],
    ids=["flag-and-set", "unknown-section", "unknown-key", "bad-type", "missing-file", "flag-named", "range",
         "set-twice", "own-flag-and-set"])
def test_labels_config_errors_are_one_line(tiny_root, tmp_path, args, message):
    result = _labels(tiny_root, tmp_path / "d", *args)
    assert result.exit_code == 1 and message in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "d").exists()


def test_labels_help_names_sections_and_the_backend_defaults():
    text = CliRunner().invoke(main, ["labels", "--help"]).output
    assert "--set SECTION.KEY=VALUE" in text and "[labels] [run]" in text
    assert "gt 0.1" in text  # --disparity-tolerance's default per backend, from the registry


# -- which errors become one line -----------------------------------------------------------------

@click.command()
@click.argument("kind")
def _raiser(kind):
    with user_errors():
        if kind == "package":
            raise LabelConfigError("close_max must be positive")
        if kind == "output":
            with writing("out/x.png"):
                raise FileNotFoundError(2, "No such file or directory")
        raise ValueError("a bug")


def test_package_errors_are_one_line_and_bugs_keep_their_traceback():
    package = CliRunner().invoke(_raiser, ["package"])
    assert package.exit_code == 1 and package.output == "Error: close_max must be positive\n"
    output = CliRunner().invoke(_raiser, ["output"])
    assert output.exit_code == 1 and output.output == "Error: out/x.png: cannot write (No such file or directory)\n"
    bug = CliRunner().invoke(_raiser, ["bug"])
    assert isinstance(bug.exception, ValueError) and not isinstance(bug.exception, OutputError)


def test_stereonet_train_set_and_config_reach_the_checkpoint(tiny_root, tmp_path):
    from pipeline.depth.checkpoint import read_checkpoint

    toml = tmp_path / "s.toml"
    toml.write_text("[train]\nlr_drop_at = 0.5\nsteps = 5\n")
    result = CliRunner().invoke(main, ["stereonet", "train", str(tiny_root), "--out", str(tmp_path / "run"),
                                       "--split", "all", "--crop", "64x32", "--batch-size", "1", "--no-progress",
                                       "--config", str(toml), "--steps", "1", "--set", "train.checkpoint_every=1"])
    assert result.exit_code == 0, result.output
    train_config = read_checkpoint(tmp_path / "run" / "stereonet.pt")["train_config"]
    assert (train_config["steps"], train_config["lr_drop_at"], train_config["checkpoint_every"]) == (1, 0.5, 1)
    assert train_config["crop"] == [32, 64]  # WIDTHxHEIGHT on the command line, (height, width) in the config


def test_json_summary_is_json(tiny_root, tmp_path):
    result = _labels(tiny_root, tmp_path / "e", "--json")
    assert result.exit_code == 0 and json.loads(result.output)["frames"] == 2


def _caught_names(path) -> list[tuple[int, str]]:
    """(line, name) of every exception class an `except` clause in the file names."""
    import ast

    caught = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ExceptHandler) and node.type is not None:
            types = node.type.elts if isinstance(node.type, ast.Tuple) else [node.type]
            caught += [(node.lineno, ast.unparse(t)) for t in types]
    return caught


def test_the_clis_catch_no_builtin_error():
    """Only package errors become one line; a bare ValueError / OSError / Exception is a bug with a
    traceback.  The one OSError catch is `writing`, which wraps it into OutputError with the path."""
    from pathlib import Path

    import pipeline

    root = Path(pipeline.__file__).parent.parent
    files = [root / "pipeline" / "cli.py", root / "train" / "cli.py",
             *sorted((root / "pipeline" / "commands").glob("*.py"))]
    builtin = {"Exception", "BaseException", "ValueError", "OSError", "RuntimeError", "TypeError", "IOError",
               "FileNotFoundError", "KeyError"}
    found = [(f.name, line, name) for f in files for line, name in _caught_names(f) if name in builtin]
    # writing() wraps the OSError of the user's output; FiniteFloat's float(text) is a parameter's parse.
    allowed = [("cli_errors.py", "OSError"), ("options.py", "TypeError"), ("options.py", "ValueError")]
    assert [(f, n) for f, _, n in found] == allowed, found


# --- issue 21 item 21: a flag of the command's own and --set for one field are refused ------------

@pytest.mark.parametrize("args, message", [
    (["--size", "64x32", "--set", "synth.width=100"], "--size and --set synth.width both given"),
    (["--set", "synth.seed=1", "--set", "synth.seed=2"], "--set synth.seed given twice"),
], ids=["size-and-set", "set-twice"])
def test_synth_refuses_one_field_given_twice(tmp_path, args, message):
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "k"), "--frames", "1", *args])
    assert result.exit_code == 1 and message in result.output, result.output  # main: 100x32 images
    assert not (tmp_path / "k").exists()


def test_synth_size_wins_over_the_config_file(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text("[synth]\nwidth = 100\nheight = 40\n")
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "k"), "--frames", "1", "--layout", "stereo2015",
                                       "--config", str(toml), "--size", "64x32", "--json"])
    assert result.exit_code == 0, result.output
    from pipeline.base.pngio import png_size
    sizes = {png_size(p) for p in (tmp_path / "k").rglob("image_2/*.png")}
    assert sizes == {(64, 32)}  # main: 100x40, the file over the flag


def test_synth_size_error_names_size_not_another_flag(tmp_path):
    # Issue 21 item 22: main said "Error: --frames 1: size 7x5 ...".
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "k"), "--size", "7x5", "--frames", "1"])
    assert result.exit_code == 1 and "Error: --size 7x5: each side must be within 16..8192 px" in result.output, \
        result.output
    assert "--frames" not in result.output
