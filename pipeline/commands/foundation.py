"""`qseg-pipeline manifest` and `qseg-pipeline synth`: the foundation stage's CLI (a thin shell)."""

from __future__ import annotations

import json
import time

import click

from labels.errors import FrameError
from pipeline.io_utils import write_error
from pipeline.kitti import LayoutError
from pipeline.manifest import (ManifestConfig, ManifestError, build_manifest, sidecar_path, split_name_for,
                               write_manifest)
from pipeline.sizes import SizeError, parse_size
from pipeline.splits import SplitFileError
from pipeline.synth import SYNTH_LAYOUTS, SynthConfig, SynthError, write_synth

__all__ = ["manifest", "synth"]

_USER_ERRORS = (FrameError, LayoutError, ManifestError, SplitFileError, SynthError, SizeError)


@click.command("manifest")
@click.argument("kitti_root", type=click.Path(file_okay=False, path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Manifest CSV to write (and its <name>.json sidecar).")
@click.option("--val-ratio", default=0.1, show_default=True, help="Fraction of frames (whole drives) for val.")
@click.option("--test-ratio", default=0.1, show_default=True, help="Fraction of frames (whole drives) for test.")
@click.option("--seed", default=0, show_default=True, help="Seed of the drive shuffle.")
@click.option("--split-file", "split_files", multiple=True, metavar="[SPLIT=]PATH",
              help="monodepth2 split file (repeatable); replaces the ratio split. The split comes from "
                   "SPLIT= or the file name (train_files.txt).")
@click.option("--strict", is_flag=True, help="Fail if any frame is skipped.")
@click.option("--decode", is_flag=True, help="Decode every image while scanning (slow; catches corrupt PNG data).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary (and every skip) as JSON.")
def manifest(kitti_root, output, val_ratio, test_ratio, seed, split_files, strict, decode, as_json) -> None:
    """List the stereo frames of KITTI_ROOT (raw, stereo 2015, stereo 2012, object or odometry layout,
    detected automatically) as a CSV manifest, split train/val/test by drive (odometry: by sequence).

    \b
    Example:
      qseg-pipeline manifest /data/kitti_raw -o data_manifests/raw.csv --val-ratio 0.1 --test-ratio 0.1
      qseg-pipeline manifest /data/kitti_raw -o eigen.csv --split-file train=train_files.txt \\
          --split-file val=val_files.txt

    Every skipped frame is listed with its reason; --strict makes any skip fatal.
    """
    try:
        config = ManifestConfig(val_ratio=val_ratio, test_ratio=test_ratio, seed=seed, strict=strict, decode=decode,
                                split_files=tuple(split_name_for(a) for a in split_files))
        result = build_manifest(kitti_root, config)
        write_manifest(result, output)
    except _USER_ERRORS as exc:
        raise click.ClickException(str(exc)) from None
    except OSError as exc:
        raise click.ClickException(write_error(exc, output)) from None
    meta = result.meta
    if as_json:
        click.echo(json.dumps(dict(output=output, sidecar=str(sidecar_path(output)), root=meta["root"],
                                   layout=meta["layout"], frames=meta["num_frames"], splits=meta["split_counts"],
                                   content_hash=result.content_hash, skipped=meta["skipped"]), indent=1))
        return
    for path, reason in result.skipped:
        click.echo(f"skipped {path}: {reason}", err=True)
    counts = ", ".join(f"{s} {n}" for s, n in meta["split_counts"].items())
    click.echo(f"wrote {output} (+ {sidecar_path(output).name}): {meta['num_frames']} frames ({counts}), "
               f"layout {meta['layout']}, {len(result.skipped)} skipped, content hash {result.content_hash[:12]}")


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--frames", default=8, show_default=True, help="Number of stereo frames.")
@click.option("--layout", type=click.Choice(SYNTH_LAYOUTS), default="raw", show_default=True,
              help="KITTI layout to write.")
@click.option("--size", default="1242x375", show_default=True, help="WIDTHxHEIGHT; intrinsics scale with it.")
@click.option("--seed", default=0, show_default=True, help="Same seed, same bytes.")
@click.option("--drives", default=0, show_default=True,
              help="raw: number of drives the frames are spread over (0 = max(3, frames/10)).")
@click.option("--overwrite", is_flag=True, help="Replace OUT if it exists and is not empty.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def synth(out, frames, layout, size, seed, drives, overwrite, as_json) -> None:
    """Render synthetic road scenes from a KITTI-like stereo rig into OUT, a KITTI root (raw or
    stereo 2015 layout) with exact GT disparity, plus gt/depth/<id>.npy and gt/semantic/<id>.png.

    \b
    Example:
      qseg-pipeline synth /tmp/k --frames 8 --layout raw --size 1242x375 --seed 0
      qseg-pipeline manifest /tmp/k -o /tmp/m.csv
    """
    try:
        width, height = parse_size(size, "--size")
        config = SynthConfig(frames=frames, layout=layout, width=width, height=height, seed=seed, drives=drives)
        start = time.perf_counter()
        summary = write_synth(out, config, overwrite=overwrite, progress=not as_json)
    except _USER_ERRORS as exc:
        raise click.ClickException(str(exc)) from None
    except OSError as exc:
        raise click.ClickException(write_error(exc, out)) from None
    summary = dict(out=out, seconds=time.perf_counter() - start, **summary)
    if as_json:
        click.echo(json.dumps(summary, indent=1))
        return
    click.echo(f"wrote {summary['frames']} {layout} frames to {out} "
               f"({summary['render_seconds_per_frame']:.3f} s/frame rendering, {summary['seconds']:.1f} s total)")
