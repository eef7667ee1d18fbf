"""`qseg-train`: fit, evaluate and run the quadtree segmentation network (a thin shell over train/)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from pipeline import __version__
from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.options import config_file_option, device_option, json_option, progress_option, set_option
from pipeline.base.io_utils import json_safe
from train.errors import TrainError

# The library (and torch) is imported by each command when it runs, not for --help.


def _dumps(obj) -> str:
    """Strict JSON: nan/inf become null (Python's json would write bare NaN)."""
    return json.dumps(json_safe(obj), indent=1, sort_keys=True, allow_nan=False)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="qseg-train")
def main() -> None:
    """Train, evaluate and run the quadtree segmentation network.

    \b
      fit      train on shards (sparse or dense decoder, ResNet-18/50), single process or torchrun
      eval     the paper's tables I-IV for a checkpoint on shards
      predict  colourised maps with the quadtree drawn over them, for images or a folder
    """


@main.command()
@config_file_option("[data] [model] [optim] [run]")
@set_option("optim.lr=3e-4")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Run directory: checkpoints (last.pt, best.pt), train.csv, val.csv, summary.json.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last.pt, exactly.")
@progress_option("No progress bar (logs still go to the console and CSV).")
@json_option("the run summary")
def fit(config_file, overrides, out, resume, no_progress, as_json) -> None:
    """Train the network on shards.

    \b
    Example:
      qseg-train fit --set data.shards=data/shards --set model.arch=sparse \\
          --set model.encoder=resnet18 --set run.epochs=20 --out runs/sparse
      qseg-train fit --config run.toml --out runs/sparse --resume
      torchrun --nproc_per_node 4 -m train.cli fit --config run.toml --out runs/ddp
    """
    from pipeline.base.run_interrupt import TERMINATED_EXIT, Terminated, interrupt_guard
    from train.fit_config import load_fit_config
    from train.trainer import fit as run_fit

    try:
        with user_errors(TrainError):
            config = load_fit_config(config_file, overrides)
            with writing(out), interrupt_guard():  # SIGTERM unwinds like Ctrl-C: .lock and temp files go
                summary = run_fit(config, out, resume=resume, progress=not no_progress)
    except KeyboardInterrupt as stop:
        how = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
        kept = f"{out / 'last.pt'} is kept, --resume continues from it" if (out / "last.pt").exists() else (
            "no checkpoint was written yet")
        click.echo(f"fit: {how}; {kept}", err=True)
        raise SystemExit(TERMINATED_EXIT if isinstance(stop, Terminated) else 130) from None
    if summary["rank"] != 0:  # under torchrun only rank 0 reports
        return
    if as_json:
        click.echo(_dumps(summary))
    else:
        best = summary["best_val_miou"]
        val = "no validation (no val frames)" if best is None else f"best val mIoU {100 * best:.1f}%"
        click.echo(f"{out}: {summary['step']} steps, {val} ({summary['seconds']:.0f} s)")


@main.command("eval")
@click.argument("checkpoint", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--shards", "shards", multiple=True, required=True,
              type=click.Path(exists=True, file_okay=False), help="Shard directory (repeatable).")
@click.option("--split", default="auto", show_default=True, help="test, val, train, or auto (test, else val).")
@click.option("--structure", type=click.Choice(["predicted", "oracle"]), default="predicted", show_default=True,
              help="predicted: structure from the network's argmax; oracle: the reference quadtree's.")
@click.option("--batch-size", default=4, show_default=True, type=click.IntRange(1))
@click.option("--max-frames", default=0, show_default=True, type=click.IntRange(0), help="0 = all frames.")
@device_option()
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the report as JSON to this file.")
@click.option("--boundary-width", default=3, show_default=True, type=click.IntRange(1),
              help="Pixels either side of a reference class boundary scored by the boundary IoU.")
@json_option("the report")
def eval_command(checkpoint, shards, split, structure, batch_size, max_frames, device, out_file, boundary_width,
                 as_json) -> None:
    """Tables I-IV (IoU, confusion, level distribution, cost) and the boundary IoU of CHECKPOINT on shards.

    \b
    Example:
      qseg-train eval runs/sparse/best.pt --shards data/shards
      qseg-train eval runs/sparse/best.pt --shards data/shards --structure oracle --json
    """
    from pipeline.base.io_utils import atomic_write_text
    from train.evaluate import EvalConfig, evaluate, render_markdown

    with user_errors(TrainError):
        cfg = EvalConfig(tuple(shards), split, structure, batch_size, 0, max_frames, device=device,
                         boundary_width=boundary_width)
        report = evaluate(checkpoint, cfg)
        text = _dumps(report)
        if out_file is not None:
            with writing(out_file):
                atomic_write_text(out_file, text + "\n")
    click.echo(text if as_json else render_markdown(report))


@main.command()
@click.argument("checkpoint", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("images", type=click.Path(exists=True, path_type=Path))
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for <name>.png (map + quadtree) and <name>.npz (nodes).")
@device_option()
@click.option("--max-megapixels", type=click.FloatRange(min=0), default=None,
              help="Skip images whose crop is larger (0: no limit)  [default: what the memory left holds for "
                   "this model, train/predict_budget.py]")
@json_option("the written files")
def predict(checkpoint, images, out, device, max_megapixels, as_json) -> None:
    """Predict IMAGES (one image file or a folder of .png/.jpg) with CHECKPOINT.

    Each image is cropped as in labelling (bottom rows kept, centred horizontally, to multiples
    of 32), then written as OUT/<name>.png (colourised map, quadtree cells outlined, beside the
    input) and OUT/<name>.npz (per level q5..q0: yx (N, 2) int16, value (N,) uint8, 4 = mixed).
    Images sharing a name (x.png, x.jpg) are written as x_png.*, x_jpg.*.  A bad image
    (unreadable, smaller than one 32x32 cell, larger than the memory left lets this model predict:
    --max-megapixels) is named and skipped; the exit status is then 1.

    \b
    Example:
      qseg-train predict runs/sparse/best.pt data/synth/2011_09_26/.../image_02/data --out pred/
    """
    from train.predict import predict_paths

    with user_errors(TrainError), writing(out):
        written, failed = predict_paths(checkpoint, images, out, device, max_megapixels)
    if as_json:
        click.echo(json.dumps([{k: str(v) for k, v in w.items()} for w in written], indent=1))
    else:
        click.echo(f"{out}: {len(written)} image(s) predicted")
    for message in failed:
        click.echo(f"skipped {message}", err=True)
    if failed:
        raise click.ClickException(f"{len(failed)} of {len(written) + len(failed)} image(s) could not be "
                                   "predicted (listed above)")


if __name__ == "__main__":
    main()
