"""`qseg-pipeline labels` (depth -> 4-class maps -> quadtrees -> HDF5 shards) and `qseg-pipeline index`."""

from __future__ import annotations

import json
from pathlib import Path

import click

from labels.config import LabelConfig
from pipeline.depth.registry import BACKEND_SPECS, backend_names, disparity_tolerance_help
from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.config_flags import ConfigValues, config_options
from pipeline.commands.options import device_option, json_option, progress_option
from pipeline.labelling.run import LabelRunConfig
from stereonet.confidence import ConfidenceConfig
from stereonet.fusion import FusionConfig
from stereonet.uncertainty import UncertaintyConfig

# The fields with a flag of their own (every field is reachable with --set / --config).
LABEL_FLAGS = ("num_levels", "close_max", "middle_max", "distance", "ground_tolerance", "disparity_tolerance",
               "camera_height", "resize")
RUN_FLAGS = ("frames_per_shard", "workers", "num_shards", "shard_index", "store_depth", "image_gzip", "overwrite",
             "retry_failed", "score_per_shard", "score_sgbm", "min_confidence")


def _report_depth(index: dict, as_json: bool) -> None:
    """The run's depth scores (frames with GT) as one line (not with --json: they are in the JSON),
    and a loud block on stderr for a failed quality gate (always)."""
    from pipeline.report.quality_gates import GateResult, warning_block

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


@click.command("labels")
@click.argument("source", type=click.Path(exists=True))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output directory of the shards.")
@click.option("--depth", "depth", type=click.Choice(backend_names()), default="fused", show_default=True,
              help="Depth backend.")
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False), help="stereonet checkpoint (--depth "
              + " or ".join(name for name, spec in BACKEND_SPECS.items() if spec.needs_checkpoint)
              + ")  [default: the shipped network, pipeline/weights/stereonet-kitti.pt]")
@device_option("torch device of the stereonet backend")
@click.option("--allow-failures", default=0, show_default=True, help="Exit 0 despite up to N failed frames.")
@click.option("--check-only", is_flag=True, help="Check the options and that --out is writable, then exit "
              "without scanning SOURCE or labelling (`make labels` does this before it adapts the network).")
@json_option()
@progress_option()
@config_options({"labels": LabelConfig, "run": LabelRunConfig, "uncertainty": UncertaintyConfig,
                 "fusion": FusionConfig, "confidence": ConfidenceConfig},
                {"run": RUN_FLAGS, "labels": LABEL_FLAGS, "uncertainty": (), "fusion": (), "confidence": ()},
                example="labels.fit_iterations=200",
                rename={"run.score_per_shard": "--score-frames", "run.score_sgbm": "--no-sgbm-score"},
                shown={"labels.disparity_tolerance": f"per --depth: {disparity_tolerance_help()}"})
def labels(source, out, depth, checkpoint, device, allow_failures, check_only, as_json, no_progress,
           config: ConfigValues) -> None:
    """Label SOURCE (a manifest CSV or a KITTI root) into per-level HDF5 shards in --out.

    Every frame gets depth from the backend, a crop to multiples of 2^(L-1) (1242x375 -> 1216x352;
    the run's crop is the size most frames give, a frame too small for it fails),
    a road-plane fit, a 0 ground / 1 close / 2 middle / 3 far / 255 ignore map and its quadtree.
    Rerunning resumes; frames that fail are listed in failures.csv (exit status 1 unless
    --allow-failures).  Layout: docs/SHARDS.md.  Up to --score-frames frames with GT disparity per
    shard are scored (the backend's D1-all and EPE, and SGBM's beside it) into index.json; a backend
    clearly worse than SGBM there prints a warning block (thresholds: pipeline/report/quality_gates.py).
    Every field of LabelConfig ([labels]) and LabelRunConfig ([run]) can be set with --set or
    --config, also those without a flag (e.g. --set labels.fit_iterations=200); so can the fused
    backend's disparity uncertainty ([uncertainty], stereonet.uncertainty.UncertaintyConfig: e.g.
    --set uncertainty.edge_radius=0, or uncertainty.enabled=false for labels without it), how it
    fills SGBM's holes ([fusion], stereonet.fusion.FusionConfig), and every backend's frame
    confidence ([confidence], stereonet.confidence.ConfidenceConfig).  Frames whose depth
    confidence is below --min-confidence are left out and listed in failures.csv (they do not make
    the exit status 1).

    \b
    Example:
      qseg-pipeline labels data/synth --out data/shards --depth gt --workers 2
      qseg-pipeline labels manifest.csv --out shards --depth sgbm --num-shards 4 --shard-index 0
    """
    # Imported here: the scanners, the labelling run and torch (the backends) are not needed for --help.
    from labels.errors import FrameError
    from pipeline.depth.backends import make_backend
    from pipeline.labelling.run import check_writable, run_labelling
    from pipeline.inputs.manifest import manifest_or_root
    from pipeline.base.run_interrupt import TERMINATED_EXIT, Terminated, interrupt_guard
    from stereonet.errors import BackendError

    label_config: LabelConfig = config.build("labels", disparity_tolerance=BACKEND_SPECS[depth].disparity_tolerance)
    run: LabelRunConfig = config.build("run", {"progress": ("--no-progress", False)} if no_progress else {})
    uncertainty: UncertaintyConfig | None = config.build("uncertainty") if "uncertainty" in config.raw else None
    if uncertainty is not None and depth != "fused":
        raise click.ClickException(f"[uncertainty] is set, but --depth {depth} reports no uncertainty (only fused does)")
    fusion: FusionConfig | None = config.build("fusion") if "fusion" in config.raw else None
    if fusion is not None and depth != "fused":
        raise click.ClickException(f"[fusion] is set, but --depth {depth} fuses nothing (only fused does)")
    confidence: ConfidenceConfig | None = config.build("confidence") if "confidence" in config.raw else None
    if check_only:
        with user_errors():
            check_writable(Path(out))
        click.echo(f"labels: options and --out {out} OK (--check-only: nothing scanned or labelled)", err=True)
        return
    try:
        with user_errors():
            check_writable(Path(out))  # before scanning a large root, not after
            with interrupt_guard():  # from here on a SIGINT always ends the command (exit 130)
                manifest = manifest_or_root(source, progress=run.progress)  # on a terminal: 'scanning ROOT'
                backend = make_backend(depth, checkpoint=checkpoint, device=device, uncertainty=uncertainty,
                                       fusion=fusion, confidence=confidence)
                summary = run_labelling(manifest, out, backend, label_config, run,
                                        frame_errors=(FrameError, BackendError))
    except KeyboardInterrupt as stop:
        # Never exit 0 after Ctrl-C or SIGTERM; 130 and 143 are the shell's codes for those endings.
        how = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
        click.echo(f"labels: {how}; the complete shards in {out} are kept, rerun to resume", err=True)
        raise SystemExit(TERMINATED_EXIT if isinstance(stop, Terminated) else 130) from None
    _report_run(summary, out, as_json)
    listed = _failures_file(summary, out)
    low = summary.low_confidence
    if low:
        click.echo(f"{len(low)} frames left out: depth confidence below --min-confidence {run.min_confidence:g} "
                   f"(listed in {listed}); first: {low[0][0]}: {low[0][1]}", err=True)
    failed = [f for f in summary.failures if f not in low]
    if failed:
        click.echo(f"{len(failed)} frames failed (listed in {listed}); "
                   f"first: {failed[0][0]}: {failed[0][1]}", err=True)
        if len(failed) > allow_failures:
            raise SystemExit(1)


def _failures_file(summary, out: str) -> str:
    """Where this run listed its failed frames: OUT/failures.csv for a whole run; a share of a split
    run writes none (`qseg-pipeline index` does, from every part), so its part index, which holds them."""
    from pipeline.shards.store import INDEX_NAME

    part = summary.index_path
    if part is None or part.name == INDEX_NAME:
        return f"{Path(out) / 'failures.csv'}"
    return (f"{part}, under \"failures\" and \"skipped\"; `qseg-pipeline index {out}` writes "
            f"{Path(out) / 'failures.csv'} once every part is done")


def _report_run(summary, out: str, as_json: bool) -> None:
    """The run's summary line (or JSON), its notes, and its depth scores and gate warnings."""
    from pipeline.shards.store import INDEX_NAME, read_index

    for note in summary.notes:
        click.echo(f"labels: {note}", err=True)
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


@click.command("index")
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@json_option("the merged index")
def index(directory, as_json) -> None:
    """Merge the index-I-of-M.json parts of a split labelling run in DIRECTORY into index.json.

    Each machine of `qseg-pipeline labels ... --num-shards M --shard-index I` writes its part;
    run this once all M are done (it refuses missing parts or differing configs).

    \b
    Example:
      qseg-pipeline index data/shards
    """
    from pipeline.labelling.run import merge_index
    from pipeline.shards.store import read_index

    with user_errors(), writing(directory):  # failures.csv, index.json: a read-only or full folder is one line
        path = merge_index(directory)
        merged = read_index(directory)
    if as_json:
        click.echo(json.dumps(merged, indent=1))
    else:
        click.echo(f"{path}: {merged['num_frames']} frames in {len(merged['shards'])} shards, "
                   f"{merged['num_failures']} failures")
    _report_depth(merged, as_json)
