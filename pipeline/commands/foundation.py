"""`qseg-pipeline manifest` and `qseg-pipeline synth`: the foundation stage's CLI (a thin shell)."""

from __future__ import annotations

import json
import time

import click
from click.core import ParameterSource

from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.config_flags import ConfigValues, config_options
from pipeline.commands.options import json_option
from pipeline.inputs.manifest import ManifestConfig, build_manifest, sidecar_path, split_name_for, write_manifest
from pipeline.base.sizes import parse_size
from pipeline.synth import ROAD_MODELS, SYNTH_LAYOUTS, SynthConfig, write_synth

__all__ = ["manifest", "synth"]


@click.command("manifest")
@click.argument("kitti_root", type=click.Path(file_okay=False, path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Manifest CSV to write (and its <name>.qseg.json sidecar).")
@click.option("--split-file", "split_files", multiple=True, metavar="[SPLIT=]PATH",
              help="monodepth2 split file (repeatable); replaces the ratio split. The split comes from "
                   "SPLIT= or the file name (train_files.txt).")
@json_option("the summary (and every skip)")
@config_options({"manifest": ManifestConfig}, {"manifest": ("val_ratio", "test_ratio", "seed", "strict", "decode")},
                example="manifest.seed=3")
def manifest(kitti_root, output, split_files, as_json, config: ConfigValues) -> None:
    """List the stereo frames of KITTI_ROOT (raw, stereo 2015, stereo 2012, object or odometry layout,
    detected automatically) as a CSV manifest, split train/val/test by drive (odometry: by sequence).

    \b
    Example:
      qseg-pipeline manifest /data/kitti_raw -o data_manifests/raw.csv --val-ratio 0.1 --test-ratio 0.1
      qseg-pipeline manifest /data/kitti_raw -o eigen.csv --split-file train=train_files.txt \\
          --split-file val=val_files.txt

    Frames may be PNG or JPEG (KITTI raw converted as monodepth2 does; PNG first where a frame has
    both). Every skipped frame is listed with its reason, and image files not read are counted per
    reason on one line each; --strict makes any skipped frame fatal.
    """
    with user_errors():
        named = tuple(split_name_for(a) for a in split_files)
        settings: ManifestConfig = config.build("manifest", {"split_files": ("--split-file", named)} if named else {})
        result = build_manifest(kitti_root, settings, progress=True)  # a 'scanning ROOT' line on a terminal only
        with writing(output):
            write_manifest(result, output)
    meta = result.meta
    if as_json:
        click.echo(json.dumps(dict(output=output, sidecar=str(sidecar_path(output)), root=meta["root"],
                                   layout=meta["layout"], frames=meta["num_frames"], splits=meta["split_counts"],
                                   content_hash=result.content_hash, skipped=meta["skipped"],
                                   ignored_files=meta.get("ignored_files", [])), indent=1))
        return
    for path, reason in result.skipped:
        click.echo(f"skipped {path}: {reason}", err=True)
    for line in result.ignored_files:
        click.echo(line, err=True)
    counts = ", ".join(f"{s} {n}" for s, n in meta["split_counts"].items())
    click.echo(f"wrote {output} (+ {sidecar_path(output).name}): {meta['num_frames']} frames ({counts}), "
               f"layout {meta['layout']}, {len(result.skipped)} skipped, content hash {result.content_hash[:12]}")


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--size", default=f"{SynthConfig.width}x{SynthConfig.height}", show_default=True,
              help="WIDTHxHEIGHT; intrinsics scale with it.")
@click.option("--overwrite", is_flag=True, help="Replace OUT if it exists and is not empty.")
@json_option()
@config_options({"synth": SynthConfig}, {"synth": ("frames", "layout", "seed", "drives", "road")},
                example="synth.pitch_std_deg=0", types={"synth.layout": click.Choice(SYNTH_LAYOUTS),
                                                        "synth.road": click.Choice(ROAD_MODELS)})
def synth(out, size, overwrite, as_json, config: ConfigValues) -> None:
    """Render synthetic road scenes from a KITTI-like stereo rig into OUT, a KITTI root (raw or
    stereo 2015 layout) with exact GT disparity, plus gt/depth/<id>.npy and gt/semantic/<id>.png.

    \b
    Example:
      qseg-pipeline synth /tmp/k --frames 8 --layout raw --size 1242x375 --seed 0
      qseg-pipeline manifest /tmp/k -o /tmp/m.csv
      qseg-pipeline synth /tmp/c --road curved --frames 12 --seed 3

    --road curved draws per scene a cambered road with a grade change and kerbs up to sidewalks
    (ground truth: the road only; sidewalks and kerb faces are obstacles), recorded per frame in
    gt/synth.json, with gt/surface/<id>.png naming each terrain pixel's part.
    """
    with user_errors():
        width, height = parse_size(size, "--size")
        if click.get_current_context().get_parameter_source("size") == ParameterSource.COMMANDLINE:
            settings: SynthConfig = config.build("synth", {"width": ("--size", width), "height": ("--size", height)})
        else:
            settings = config.build("synth", width=width, height=height)
        start = time.perf_counter()
        with writing(out):
            summary = write_synth(out, settings, overwrite=overwrite, progress=not as_json)
    summary = dict(out=out, seconds=time.perf_counter() - start, **summary)
    if as_json:
        click.echo(json.dumps(summary, indent=1))
        return
    click.echo(f"wrote {summary['frames']} {settings.layout} frames to {out} "
               f"({summary['render_seconds_per_frame']:.3f} s/frame rendering, {summary['seconds']:.1f} s total)")
