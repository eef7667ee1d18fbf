"""`qseg-pipeline labels` (depth -> 4-class maps -> quadtrees -> HDF5 shards) and `qseg-pipeline index`."""

from __future__ import annotations

import json
from pathlib import Path

import click

from labels.config import LabelConfig
from labels.errors import FrameError
from labels.errors import LabelConfigError
from pipeline.commands.params import with_flag_names
from pipeline.devices import DeviceError, resolve_device
from pipeline.labelling import LabellingError, LabelRunConfig, check_writable, merge_index, run_labelling
from pipeline.run_interrupt import interrupt_guard
from pipeline.shards import ShardError

# A disparity error of this many pixels is tolerated on the road when --disparity-tolerance is not
# given: exact (ground-truth) depth needs almost none, stereo matchers are good to about a pixel.
DISPARITY_TOLERANCE = {"gt": 0.1, "sgbm": 1.0, "stereonet": 1.0, "fused": 1.0}


def _report_depth(index: dict, as_json: bool) -> None:
    """The run's depth scores (frames with GT) as one line (not with --json: they are in the JSON),
    and a loud block on stderr for a failed quality gate (always)."""
    from pipeline.quality_gates import GateResult, warning_block

    scores = index.get("depth_scores")
    if scores and not as_json:
        names = {"backend": scores["backend_name"], "sgbm": "sgbm"}
        parts = [f"{names[who]} D1-all {100 * scores[who]['d1_all']:.1f} %, EPE {scores[who]['epe']:.2f} px"
                 for who in ("backend", "sgbm") if who in scores]
        click.echo(f"depth on {scores['frames']} scored frames with GT: " + "; ".join(parts))
    block = warning_block([GateResult(**g) for g in index.get("quality_gates", [])])
    if block:
        text = "\n".join(line.removeprefix("> ").removeprefix(">") for line in block)
        click.echo(text.replace("**", "").rstrip(), err=True)


def _size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise click.BadParameter(f"{text!r}: expected WIDTHxHEIGHT, e.g. 1216x352", param_hint="--resize")
    return int(parts[0]), int(parts[1])


@click.command("labels")
@click.argument("source", type=click.Path(exists=True))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output directory of the shards.")
@click.option("--depth", "depth", type=click.Choice(sorted(DISPARITY_TOLERANCE)), default="stereonet", show_default=True,
              help="Depth backend.")
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False), help="stereonet checkpoint (--depth stereonet or fused).")
@click.option("--device", default=None, help="torch device of the stereonet backend (default: cuda if available).")
@click.option("--frames-per-shard", default=256, show_default=True, help="Frames per shard file (K).")
@click.option("--workers", default=1, show_default=True, help="Parallel worker processes.")
@click.option("--num-shards", default=1, show_default=True, help="Split the run over this many machines.")
@click.option("--shard-index", default=0, show_default=True, help="This machine's share, 0..num-shards-1.")
@click.option("--store-depth", is_flag=True, help="Also store depth (float16 m) per frame.")
@click.option("--image-gzip", type=click.IntRange(1, 9), default=None,
              help="Deflate /image at this gzip level (smaller files, ~35 ms more per real frame) "
                   "[default: stored without deflate].")
@click.option("--overwrite", is_flag=True, help="Replace output written with a different config.")
@click.option("--allow-failures", default=0, show_default=True, help="Exit 0 despite up to N failed frames.")
@click.option("--resize", default=None, help="Resize frames to WxH instead of cropping.")
@click.option("--num-levels", default=6, show_default=True, help="Quadtree levels L (cells of 2^(L-1) px on top).")
@click.option("--close-max", default=10.0, show_default=True, help="close <= this many metres.")
@click.option("--middle-max", default=20.0, show_default=True, help="middle <= this many metres < far.")
@click.option("--distance", type=click.Choice(["z", "range"]), default="z", show_default=True,
              help="Obstacle distance: depth along the optical axis, or Euclidean range.")
@click.option("--ground-tolerance", default=0.05, show_default=True, help="Metres from the road plane that count as ground.")
@click.option("--disparity-tolerance", type=float, default=None,
              help="Disparity error (px) tolerated on the road [default: 0.1 for gt, 1.0 otherwise].")
@click.option("--camera-height", default=1.65, show_default=True, help="Rig prior: camera height above the road (m).")
@click.option("--score-frames", default=LabelRunConfig.score_per_shard, show_default=True,
              help="Score the depth on the first N frames with GT of each shard (0: none).")
@click.option("--no-sgbm-score", is_flag=True,
              help="On frames with GT, score only the backend (not SGBM beside it; no depth gate).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def labels(source, out, depth, checkpoint, device, frames_per_shard, workers, num_shards, shard_index, store_depth,
           image_gzip, overwrite, allow_failures, resize, num_levels, close_max, middle_max, distance, ground_tolerance,
           disparity_tolerance, camera_height, score_frames, no_sgbm_score, as_json, no_progress) -> None:
    """Label SOURCE (a manifest CSV or a KITTI root) into per-level HDF5 shards in --out.

    Every frame gets depth from the backend, a crop to multiples of 2^(L-1) (1242x375 -> 1216x352;
    the run's crop is the size most frames give, a frame too small for it fails),
    a road-plane fit, a 0 ground / 1 close / 2 middle / 3 far / 255 ignore map and its quadtree.
    Rerunning resumes; frames that fail are listed in failures.csv (exit status 1 unless
    --allow-failures).  Layout: docs/SHARDS.md.  Up to --score-frames frames with GT disparity per
    shard are scored (the backend's D1-all and EPE, and SGBM's beside it) into index.json; a backend
    clearly worse than SGBM there prints a warning block (thresholds: pipeline/quality_gates.py).

    \b
    Example:
      qseg-pipeline labels data/synth --out data/shards --depth gt --workers 2
      qseg-pipeline labels manifest.csv --out shards --depth sgbm --num-shards 4 --shard-index 0
    """
    # Imported here: torch and the scanners are not needed for --help.
    from pipeline.kitti import LayoutError
    from pipeline.manifest import ManifestError, manifest_or_root
    from pipeline.depth_backends import make_backend
    from stereonet.errors import BackendError

    try:
        resolve_device(device)  # a bad --device fails now, also with a backend that does not use it
        try:
            config = LabelConfig(
                num_levels=num_levels, close_max=close_max, middle_max=middle_max, distance=distance,
                ground_tolerance=ground_tolerance, camera_height=camera_height, resize=_size(resize),
                disparity_tolerance=DISPARITY_TOLERANCE[depth] if disparity_tolerance is None else disparity_tolerance,
            )
            run = LabelRunConfig(frames_per_shard=frames_per_shard, workers=workers, num_shards=num_shards,
                            shard_index=shard_index, store_depth=store_depth, image_gzip=image_gzip,
                            overwrite=overwrite, progress=not no_progress, score_per_shard=score_frames,
                            score_sgbm=not no_sgbm_score)
        except (LabelConfigError, LabellingError) as err:  # an option's own value: say it as the flag
            raise click.ClickException(with_flag_names(str(err))) from None
        check_writable(Path(out))  # before scanning a large root, not after
        with interrupt_guard():  # from here on a SIGINT always ends the command (exit 130)
            manifest = manifest_or_root(source)
            backend = make_backend(depth, checkpoint=checkpoint, device=device)
            summary = run_labelling(manifest, out, backend, config, run, frame_errors=(FrameError, BackendError))
    except (LabelConfigError, LabellingError, BackendError, ShardError, FrameError, ManifestError, LayoutError,
            DeviceError) as err:
        raise click.ClickException(str(err)) from None
    except KeyboardInterrupt:
        # Never exit 0 after Ctrl-C; 130 is the shell's code for a SIGINT ending.
        click.echo(f"labels: interrupted; the complete shards in {out} are kept, rerun to resume", err=True)
        raise SystemExit(130) from None
    for note in summary.notes:
        click.echo(f"labels: {note}", err=True)
    from pipeline.shards import INDEX_NAME, read_index

    result = summary.as_dict()
    index = read_index(out) if summary.index_path is not None and summary.index_path.name == INDEX_NAME else {}
    result.update(depth_scores=index.get("depth_scores"), quality_gates=index.get("quality_gates", []))
    if as_json:
        click.echo(json.dumps(result, indent=1))
    else:
        steps = ", ".join(f"{k} {v / max(1, summary.frames) * 1000:.1f}" for k, v in summary.seconds.items())
        click.echo(f"labels: {summary.frames} frames in {len(summary.written)} new shards "
                   f"({len(summary.kept)} kept) in {summary.wall_seconds:.1f} s "
                   f"({result['frames_per_second'] or 0:.2f} frames/s); ms/frame: {steps}")
        click.echo(f"index: {summary.index_path}")
    if index:
        _report_depth(index, as_json)
    if summary.failures:
        click.echo(f"{len(summary.failures)} frames failed (see {out}/failures.csv or the index parts); "
                   f"first: {summary.failures[0][0]}: {summary.failures[0][1]}", err=True)
        if len(summary.failures) > allow_failures:
            raise SystemExit(1)


@click.command("index")
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the merged index as JSON.")
def index(directory, as_json) -> None:
    """Merge the index-I-of-M.json parts of a split labelling run in DIRECTORY into index.json.

    Each machine of `qseg-pipeline labels ... --num-shards M --shard-index I` writes its part;
    run this once all M are done (it refuses missing parts or differing configs).

    \b
    Example:
      qseg-pipeline index data/shards
    """
    from pipeline.shards import read_index

    try:
        path = merge_index(directory)
        merged = read_index(directory)
    except (LabellingError, ShardError) as err:
        raise click.ClickException(str(err)) from None
    if as_json:
        click.echo(json.dumps(merged, indent=1))
    else:
        click.echo(f"{path}: {merged['num_frames']} frames in {len(merged['shards'])} shards, "
                   f"{merged['num_failures']} failures")
    _report_depth(merged, as_json)
