"""`qseg-pipeline`: the command-line shell over the pipeline library.

Each stage's commands live in their own module (`pipeline/commands/*.py`).  This file only names
them: a command's module is imported when that command runs (or shows its own --help), so that
`qseg-pipeline --help` and the light stages (`manifest`, `synth`) never load torch.
"""

from __future__ import annotations

import importlib

import click

from pipeline import __version__

# name -> (module:attribute, one line for `qseg-pipeline --help`), in the pipeline's order.
COMMANDS: dict[str, tuple[str, str]] = {
    "manifest": ("pipeline.commands.foundation:manifest", "list the stereo frames of a KITTI root as a CSV"),
    "synth": ("pipeline.commands.foundation:synth", "render synthetic KITTI-format road scenes (test data)"),
    "stereonet": ("pipeline.commands.stereonet:stereonet", "train / evaluate / run the self-supervised stereo network"),
    "labels": ("pipeline.commands.labels:labels", "depth -> ground + close/middle/far map -> quadtree -> HDF5 shards"),
    "index": ("pipeline.commands.labels:index", "merge the index files of a labelling run split over machines"),
    "stats": ("pipeline.commands.shards:stats", "class and quadtree-level distributions of shards"),
    "inspect": ("pipeline.commands.shards:inspect", "structure of a shard, and a picture of one frame"),
    "verify": ("pipeline.commands.shards:verify", "integrity of shards and their index"),
    "compare": ("pipeline.commands.compare:compare", "agreement of two labellings of the same frames (label noise)"),
    "ground-score": ("pipeline.commands.ground_score:ground_score",
                     "a run's ground class against KITTI's human road labels (semantic maps)"),
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use, listed from `COMMANDS`."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, _, attribute = COMMANDS[name][0].partition(":")
        return getattr(importlib.import_module(module), attribute)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # From the table, not from the commands: listing them must not import them.
        with formatter.section("Commands, in the pipeline's order"):
            formatter.write_dl([(name, summary) for name, (_, summary) in COMMANDS.items()])


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="qseg-pipeline")
def main() -> None:
    """qseg: depth-derived obstacle-avoidance labels as quadtrees, from KITTI stereo pairs.

    `qseg-pipeline COMMAND --help` explains each command, with an example.
    """


if __name__ == "__main__":
    main()
