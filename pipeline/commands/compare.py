"""`qseg-pipeline compare`: how far one labelling is from another (label noise)."""

from __future__ import annotations

import json

import click

from pipeline.compare import compare_label_dirs
from pipeline.shards import ShardError


@click.command("compare")
@click.argument("scored", type=click.Path(exists=True, file_okay=False))
@click.argument("reference", type=click.Path(exists=True, file_okay=False))
@click.option("--split", default=None, help="Only frames of this split (train, val or test).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def compare(scored: str, reference: str, split: str | None, as_json: bool) -> None:
    """Score the label maps of shard dir SCORED against those of shard dir REFERENCE.

    Frames are matched by id.  Reports per-class IoU, mIoU, and coverage (the fraction of the
    reference's valid pixels that SCORED labels too).  Typical use: how noisy are the labels made
    from the stereo network, against labels made from exact disparity?

    \b
    Example:
      qseg-pipeline compare data/shards-stereonet data/shards-gt --split val
    """
    try:
        result = compare_label_dirs(scored, reference, split=split)
    except (ShardError, ValueError) as err:
        raise click.ClickException(str(err)) from None
    if result.frames == 0:
        raise click.ClickException(f"no frame id is shared by {scored} and {reference}"
                                   + (f" in split {split!r}" if split else ""))
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=1))
        return
    click.echo(f"frames compared: {result.frames} (only in scored: {result.only_in_a}, "
               f"only in reference: {result.only_in_b})")
    click.echo("| class | IoU |\n|---|---|")
    for name, value in result.iou.items():
        click.echo(f"| {name} | {value:.3f} |")
    click.echo(f"| **mIoU** | {result.miou:.3f} |")
    click.echo(f"coverage of the reference's valid pixels: {100 * result.coverage:.1f} %")
