"""`qseg-pipeline`: the command-line shell over the pipeline library.

Each stage's commands live in their own module (`pipeline/commands/*.py`); this file only assembles
the click group, so that `qseg-pipeline --help` lists every stage.
"""

from __future__ import annotations

import click

from pipeline import __version__
from pipeline.commands.compare import compare
from pipeline.commands.foundation import manifest, synth
from pipeline.commands.labels import index, labels
from pipeline.commands.shards import inspect, stats, verify
from pipeline.commands.stereonet import stereonet


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="qseg-pipeline")
def main() -> None:
    """qseg: depth-derived obstacle-avoidance labels as quadtrees, from KITTI stereo pairs.

    \b
    The stages, in order:
      manifest   list the stereo frames of a KITTI root (any official layout) as a CSV
      synth      render synthetic KITTI-format road scenes (the embedded test data)
      stereonet  train / evaluate / run the self-supervised stereo depth network
      labels     depth -> ground + close/middle/far map -> quadtree -> HDF5 shards
      index      merge the index files of a labelling run split over machines
      stats      class and quadtree-level distributions of shards
      inspect    structure of a shard, and a picture of one frame
      verify     integrity of shards and their index
      compare    agreement of two labellings of the same frames (label noise)
    """


for command in (manifest, synth, stereonet, labels, index, stats, inspect, verify, compare):
    main.add_command(command)


if __name__ == "__main__":
    main()
