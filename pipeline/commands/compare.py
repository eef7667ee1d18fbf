"""`qseg-pipeline compare`: how far one labelling is from another (label noise), per class."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import click

from pipeline.commands.cli_errors import user_errors
from pipeline.commands.options import json_option

if TYPE_CHECKING:  # the library is imported when the command runs
    from pipeline.shard_tools.compare import Agreement


def _cell(value: float) -> str:
    return "-" if value != value else f"{100 * value:.1f}"  # NaN: the class is in neither run


def _table(result: Agreement) -> list[str]:
    """Markdown: per class IoU and coverage (%) on /label pixels and on painted quadtree leaves."""
    p, lv = result.pixels, result.leaves
    lines = ["| class | IoU pixels | IoU leaves | coverage pixels | coverage leaves |", "|---|---|---|---|---|"]
    for name in p.iou:
        lines.append(f"| {name} | {_cell(p.iou[name])} | {_cell(lv.iou[name])} | "
                     f"{_cell(p.coverage_per_class[name])} | {_cell(lv.coverage_per_class[name])} |")
    lines.append(f"| **all** | {_cell(p.miou)} (mIoU) | {_cell(lv.miou)} (mIoU) | {_cell(p.coverage)} | "
                 f"{_cell(lv.coverage)} |")
    return lines


def _mismatch(result: Agreement, scored: str, reference: str) -> str | None:
    """One warning line when the two runs were not labelled from the same frames, else None."""
    problems = []
    if not result.same_manifest:
        a, b = (str(h)[:12] for h in result.manifest_hashes)
        problems.append(f"different manifests ({a} vs {b})")
    if result.only_in_a or result.only_in_b:
        problems.append(f"{result.only_in_a} frames only in {scored}, {result.only_in_b} only in {reference}")
    if not problems:
        return None
    return f"warning: {scored} and {reference} were labelled from {'; '.join(problems)}: " \
           f"only the {result.frames} frames with the same id (and the same image) are compared"


@click.command("compare")
@click.argument("scored", type=click.Path(exists=True, file_okay=False))
@click.argument("reference", type=click.Path(exists=True, file_okay=False))
@click.option("--split", default=None, help="Only frames of this split (train, val or test).")
@json_option("the result")
def compare(scored: str, reference: str, split: str | None, as_json: bool) -> None:
    """Score the labels of shard dir SCORED against those of shard dir REFERENCE, per class.

    Frames are paired by id (a pair whose stored images differ is refused).  Reports IoU per class
    and mIoU on the /label pixels and on the painted quadtree leaves (what the network is trained
    on), and coverage: per reference class, the share of its pixels SCORED gives any class.  When
    the runs come from different manifests or frame sets, one warning line says so (stderr).
    Typical use: labels from SGBM or the stereo network against labels from GT disparity.

    \b
    Example:
      qseg-pipeline compare data/shards-sgbm data/shards-gt --split val
    """
    from pipeline.shard_tools.compare import compare_label_dirs

    with user_errors():
        result = compare_label_dirs(scored, reference, split=split)
    if result.frames == 0:
        raise click.ClickException(f"no frame id is shared by {scored} and {reference}"
                                   + (f" in split {split!r}" if split else ""))
    warning = _mismatch(result, scored, reference)
    if warning:
        click.echo(warning, err=True)
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=1))
        return
    click.echo(f"frames compared: {result.frames} (only in scored: {result.only_in_a}, "
               f"only in reference: {result.only_in_b})")
    click.echo("\n".join(_table(result)))
    click.echo("IoU and coverage in %; coverage = share of the reference's pixels of that class "
               "that SCORED labels with any class.")
