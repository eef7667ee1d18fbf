"""`qseg-pipeline ground-score`: a labelling run's ground class against KITTI's human road labels."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.options import json_option

if TYPE_CHECKING:  # the library is imported when the command runs
    from pipeline.shard_tools.ground_score import RunGroundScore

__all__ = ["ground_score"]

_COLUMNS = ("| frame | reference | ground IoU vs road | road recall | ground precision | sidewalk as ground | "
            "terrain as ground | left out (ignore) |", "|---|---|---|---|---|---|---|---|")


def _num(value: float, flagged: bool = False) -> str:
    return "-" if value != value else f"{value:.3f}" + ("*" if flagged else "")


def _pct(value: float) -> str:
    return "-" if value != value else f"{100 * value:.1f} %"


def _row(name: str, kind: str, s: dict[str, float], flagged: bool = False) -> str:
    return (f"| {name} | {kind} | {_num(s['iou'], flagged)} | {_num(s['recall'])} | {_num(s['precision'], flagged)} | "
            f"{_pct(s['sidewalk_as_ground'])} | {_pct(s['terrain_as_ground'])} | {_pct(s['ignored_share'])} |")


def _table(result: RunGroundScore, view: str) -> list[str]:
    lines = list(_COLUMNS)
    for f in result.frames:
        counts = getattr(f, view)
        lines.append(_row(f.frame_id, f.human.kind, counts.scores(), counts.road_only))
    lines.append(_row("**mean**", "", result.mean(view)))
    return lines


@click.command("ground-score")
@click.argument("runs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--semantic", "semantic", required=True, type=click.Path(path_type=Path),
              help="KITTI data_semantics root: training/semantic/<id>_10.png (Cityscapes ids) or "
                   "training/road_mask/<id>_10.png (1 road, 0 other, 255 not labelled).")
@click.option("--split", default=None, help="Only frames of this split (train, val or test).")
@json_option("every number (per frame, both views, with the pixel counts)")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also draw, per frame, the image, the human road and our ground on the leaves into this PNG.")
def ground_score(runs: tuple[Path, ...], semantic: Path, split: str | None, as_json: bool, plot_path: Path | None) -> None:
    """Score the ground class (0) of labelling runs RUNS against KITTI's human road labels.

    Each RUN is a `labels` output folder (shards + index.json); the frames of several runs are
    scored together (one frame id in two runs is refused).  A frame labelled from a KITTI stereo
    2015 root (`stereo2015_training_000005`) is matched to `<id>_10.png` under --semantic; the map
    is cropped (or resized) onto the frame as the labels stage cropped the image.  Road = road +
    parking (ids 7, 9) in a semantic map, class 1 in a road mask.  Per frame: ground IoU against
    the road, road recall (share of the road labelled ground), ground precision (share of our
    ground that is road), and the share of the sidewalk (8) and terrain (22) labelled ground, on
    the painted quadtree leaves (what the network trains on) and on the /label pixels.  Scored
    are the pixels the human labelled (not 0 / 255) that our map gives a class: our ignore pixels
    are left out of both sides (their share is the last column).  A road mask knows no parking, so
    its IoU and precision are flagged (*) and left out of the mean; score road recall there.
    The mean weighs every frame the same.

    \b
    Example:
      qseg-pipeline ground-score data/shards-gt --semantic /data/kitti/data_semantics --plot ground.png
      qseg-pipeline ground-score runs/fused-000000 runs/fused-000001 --semantic data_semantics --json
    """
    from pipeline.shard_tools.ground_score import PLOT_MAX_FRAMES, render_plot, score_runs

    with user_errors():
        result = score_runs(list(runs), semantic, split=split)
    if not result.frames:
        where = f" of split {split!r}" if split else ""
        shown = " ".join(map(str, runs))
        raise click.ClickException(
            f"no frame{where} of {shown} has a human map in {semantic} ({len(result.unmatched)} frames looked for "
            f"training/semantic/<id>_10.png or training/road_mask/<id>_10.png; only KITTI stereo 2015 frame ids "
            f"such as stereo2015_training_000000 match)")
    if plot_path:
        from pipeline.base.draw import save_png

        with user_errors():
            image = render_plot(result)
        with writing(plot_path):
            save_png(plot_path, image)
        if len(result.frames) > PLOT_MAX_FRAMES:
            click.echo(f"{plot_path}: draws the first {PLOT_MAX_FRAMES} of the {len(result.frames)} frames scored",
                       err=True)
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=1))
        return
    click.echo(f"{len(result.frames)} frames scored against {semantic}, {len(result.unmatched)} without a human map")
    click.echo("\npainted quadtree leaves:")
    click.echo("\n".join(_table(result, "leaves")))
    click.echo("\n/label pixels:")
    click.echo("\n".join(_table(result, "pixels")))
    click.echo("\nroad = road + parking; * against a road mask (parking counts against it): not in the mean, "
               "score road recall there.  Left out: human-labelled pixels our map leaves ignore.")
