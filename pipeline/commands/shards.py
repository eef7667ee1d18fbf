"""`qseg-pipeline stats | inspect | verify`: look at shards without training on them.

Thin shells over `pipeline.shard_tools.stats`, `pipeline.shard_tools.inspect_shard` and `pipeline.shard_tools.verify` (imported when a
command runs); library errors become one-line `click.ClickException`s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.options import json_option, progress_option

__all__ = ["stats", "inspect", "verify"]


@click.command("stats")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--by", type=click.Choice(["split", "drive", "shard"]), default=None,
              help="Also break the numbers down by split, drive or shard file.")
@json_option("the numbers")
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write one CSV row per group (and 'all') to this file.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also draw bar charts of both distributions into this PNG.")
def stats(inputs: tuple[Path, ...], by: str | None, as_json: bool, csv_path: Path | None,
          plot_path: Path | None) -> None:
    """Class and quadtree-level distributions of shards (files or directories of them).

    Reads only the small per-frame count datasets, never images or maps, so a whole KITTI-sized
    output takes seconds. Classes are fractions of valid pixels; ignore is a fraction of all
    pixels; a level's area is the fraction of pixels whose leaf sits at that level (Q5..Q0 sum to
    1); nodes and leaves are means per frame. Inputs that are not usable shards are skipped and
    named on stderr (and under "skipped" in --json).

    \b
    Example:
      qseg-pipeline stats data/shards --by split --plot stats.png
    """
    from pipeline.shard_tools import stats as lib
    from pipeline.base.draw import save_png
    from pipeline.base.io_utils import atomic_write_text

    loaded = lib.load_frames(inputs)
    for path, reason in loaded.skipped:
        click.echo(f"skipped {path}: {reason}", err=True)
    if not loaded.used:
        raise click.ClickException(f"no usable shard among the {len(inputs)} input(s)")
    with user_errors():
        overall = lib.summarize(loaded.table)
        grouped = lib.summarize(loaded.table, by=by) if by else None
        if csv_path:
            with writing(csv_path):
                atomic_write_text(csv_path, lib.summary_to_csv(overall, grouped))
        if plot_path:
            image = lib.plot_summary(overall, grouped)
            with writing(plot_path):
                save_png(plot_path, image)
    if as_json:
        doc = lib.summary_to_json(overall, grouped)
        doc["shards"] = [str(p) for p in loaded.used]
        doc["skipped"] = [{"path": p, "reason": r} for p, r in loaded.skipped]
        click.echo(json.dumps(doc, indent=1))
    else:
        click.echo(f"{len(loaded.table)} frames in {len(loaded.used)} shard(s)")
        click.echo(lib.format_summary(overall, grouped))


@click.command("inspect")
@click.argument("shard", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--frame", "frame", default=None, help="Frame id (or index in the shard) to draw.")
@click.option("--png", "png", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the frame's picture here (needs --frame).")
@click.option("--scale", type=click.IntRange(1, 16), default=1, show_default=True,
              help="Enlarge every panel of the picture by this integer factor (for small frames).")
@json_option("the structure")
def inspect(shard: Path, frame: str | None, png: Path | None, scale: int, as_json: bool) -> None:
    """Structure of a shard: groups, datasets (shape, dtype, chunks, filters), root attributes
    with the decoded config, and the frame list. With --frame alone, that frame's metadata and
    quadtree level counts. With --frame and --png, draw the frame like the
    paper's figures 1-2: input image, reference map with quadtree cell borders, one panel per
    level Q5..Q0 (ground gray, close red, middle yellow, far green, mixed white, ignore black).
    The picture has 2 panels per row, each (H*scale) x (W*scale) under a 22 px title, 8 px apart:
    for a 1216x352 frame, 2456x1536 pixels.

    \b
    Examples:
      qseg-pipeline inspect data/shards/shard-00000.h5
      qseg-pipeline inspect data/shards/shard-00000.h5 --frame stereo2015_training_000005 --png f.png
    """
    from pipeline.shard_tools import inspect_shard as lib
    from pipeline.base.draw import save_png

    if png is not None and frame is None:
        raise click.UsageError("--png needs --frame ID")
    with user_errors():
        if png is not None:
            image = lib.render_frame(shard, frame, scale)
            with writing(png):  # a folder that cannot be made or written
                save_png(png, image)
            click.echo(f"wrote {png} ({image.shape[1]}x{image.shape[0]} pixels)")
            return
        if frame is not None:
            info = lib.describe_frame(shard, frame)
            click.echo(json.dumps(info, indent=1) if as_json else lib.format_frame(info))
            return
        info = lib.describe(shard)
    click.echo(json.dumps(info, indent=1) if as_json else lib.format_description(info))


@click.command("verify")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@json_option("the report")
@progress_option("No progress bar (--json has none either).")
def verify(inputs: tuple[Path, ...], as_json: bool, no_progress: bool) -> None:
    """Integrity of shards and of each directory's index.json; exits 1 when anything is wrong.

    Checks that every shard opens, is of a known schema and complete, that every dataset reads
    in full (fletcher32 catches flipped bytes), that offsets, node coordinates and values are in
    range, that each frame's leaves tile its image exactly once and decode to its stored map on
    valid pixels, that the per-frame counts match, and that index.json lists every shard with the
    right frame counts and sha256 (a split run not merged yet by `qseg-pipeline index`: its
    index-I-of-M.json parts). Each problem is printed with its shard, frame and dataset.

    \b
    Example:
      qseg-pipeline verify data/shards
    """
    from tqdm import tqdm

    from pipeline.shard_tools.stats import shard_files
    from pipeline.shard_tools.verify import verify_paths

    total = sum(len(shard_files(p)) for p in inputs)
    bar = tqdm(total=total, desc="verify", unit="shard", disable=as_json or no_progress, leave=False)
    report = verify_paths(inputs, progress=lambda _path: bar.update(1))
    bar.close()
    if as_json:
        click.echo(json.dumps({"ok": report.ok, "shards": report.shards, "frames": report.frames,
                               "problems": [dataclasses.asdict(p) for p in report.problems], "notes": report.notes},
                              indent=1))
    else:
        for note in report.notes:
            click.echo(note)
        for problem in report.problems:
            click.echo(str(problem))
        verdict = "OK" if report.ok else f"{len(report.problems)} problem(s)"
        click.echo(f"{report.shards} shard(s), {report.frames} frame(s): {verdict}")
    if not report.ok:
        raise SystemExit(1)
