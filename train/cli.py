"""`qseg-train`: placeholder until the trainer lands."""

import click


@click.group()
def main() -> None:
    """Train, evaluate and run the quadtree segmentation network."""
