"""The last two steps of `make demo`: figures, then `REPORT.md`, from the artifacts of the run.

    python -m train.demo_report figures DEMO_OUT   # pictures of a few test frames
    python -m train.demo_report report DEMO_OUT    # DEMO_OUT/REPORT.md

Everything here reads what the earlier steps wrote (JSON from `--json` outputs, shards,
checkpoints); no number in the report is typed in, except the paper's own, which are labelled so.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from labels.classes import CLASS_NAMES
from pipeline.report import paper_figures as paper
from pipeline.report.cells import load_json, num, pct
from pipeline.report.demo_gates import demo_gate_results
from pipeline.base.draw import colourise, draw_quadtree_borders, save_png, tile, titled
from pipeline.shard_tools.inspect_shard import render_frame
from pipeline.base.io_utils import atomic_write_text
from pipeline.report.quality_gates import warning_block
from pipeline.shards.store import ShardReader, read_index
from train.evaluate import model_from_checkpoint
from train.predict import predict_image

__all__ = ["pick_frames", "write_figures", "render_report"]

ARCHS = ("sparse", "dense")
# The paper's rows beside ours (pipeline.report.paper_figures, Braun et al. Tables I-IV): label and key.
PAPER_ROWS = (("paper dense ResNet-18", "dense18"), ("paper sparse ResNet-18", "sparse18"),
              ("paper dense ResNet-50", "dense50"), ("paper sparse ResNet-50", "sparse50"))


def pick_frames(shard_dir: Path, split: str = "test", count: int = 2) -> list[tuple[Path, int, str]]:
    """The first `count` frames of `split` (falling back to any split): (shard path, row, frame id)."""
    found: list[tuple[Path, int, str]] = []
    fallback: list[tuple[Path, int, str]] = []
    for entry in read_index(shard_dir)["shards"]:
        path = shard_dir / entry["file"]
        with ShardReader(path) as reader:
            table = reader.frame_table()
        for row, (frame_id, frame_split) in enumerate(zip(table["frame_id"], table["split"])):
            (found if frame_split == split else fallback).append((path, row, frame_id))
    return (found or fallback)[:count]


def _reference_panel(shard_dir: Path, frame_id: str) -> np.ndarray | None:
    """The map of `frame_id` in another labelling (the `gt` shards), with its quadtree; None if absent."""
    if not (shard_dir / "index.json").exists():
        return None
    for entry in read_index(shard_dir)["shards"]:
        with ShardReader(shard_dir / entry["file"]) as reader:
            if frame_id in reader.frame_ids:
                i = reader.frame_ids.index(frame_id)
                return draw_quadtree_borders(colourise(reader.read_label(i)), reader.read_levels(i))
    return None


def write_figures(out: Path) -> list[Path]:
    """figures/levels_<id>.png (input, reference, levels) and figures/compare_<id>.png (input,
    stereonet reference, exact-depth reference, sparse and dense predictions) for test frames."""
    figures = out / "figures"
    models = {}
    for arch in ARCHS:
        ckpt = out / f"train-{arch}" / "last.pt"
        if ckpt.exists():
            model, meta = model_from_checkpoint(ckpt, torch.device("cpu"))
            models[arch] = (model, meta.fit_config().model.num_levels)
    written = []
    for path, row, frame_id in pick_frames(out / "shards-stereonet"):
        levels_png = figures / f"levels_{frame_id}.png"
        save_png(levels_png, render_frame(path, row))
        with ShardReader(path) as reader:
            image, label, levels = reader.read_image(row), reader.read_label(row), reader.read_levels(row)
        panels = [titled(image, f"input {frame_id}"),
                  titled(draw_quadtree_borders(colourise(label), levels), "reference (stereonet depth)")]
        exact = _reference_panel(out / "shards-gt", frame_id)
        if exact is not None:
            panels.append(titled(exact, "reference (exact depth)"))
        for arch, (model, num_levels) in models.items():
            with torch.no_grad():
                _, _, pred, pred_levels = predict_image(model, image, num_levels, torch.device("cpu"))
            panels.append(titled(draw_quadtree_borders(colourise(pred), pred_levels), f"{arch} prediction"))
        compare_png = figures / f"compare_{frame_id}.png"
        save_png(compare_png, tile(panels, cols=2))
        written += [levels_png, compare_png]
    return written


def _depth_section(out: Path) -> list[str]:
    lines = ["## 1. Stereo depth on held-out test frames", "",
             "| backend | frames | EPE (px) | D1-all (%) | bad-3 (%) | abs rel | RMSE (m) | s/frame |",
             "|---|---|---|---|---|---|---|---|"]
    for name, file in (("stereonet (self-supervised)", "stereonet-eval.json"), ("sgbm", "sgbm-eval.json")):
        data = load_json(out / file)
        if data:
            s = data["summary"]
            lines.append(f"| {name} | {s['frames']} | {num(s['epe'], 2)} | {pct(s['d1_all'])} | {pct(s['bad3'])} "
                         f"| {num(s['abs_rel'], 3)} | {num(s['rmse'], 2)} | {num(s['seconds'], 3)} |")
    return lines + [""]


def _labels_section(out: Path) -> list[str]:
    stats, noise = load_json(out / "stats.json"), load_json(out / "label-noise.json")
    lines = ["## 2. Labels made from stereonet depth", ""]
    if stats:
        overall = stats.get("overall", stats)
        lines += [f"{overall['frames']} frames. Class distribution (% of valid pixels), "
                  f"ignore {pct(overall['ignore_fraction'])} % of all pixels:", "",
                  "| " + " | ".join(CLASS_NAMES) + " |", "|" + "---|" * len(CLASS_NAMES),
                  "| " + " | ".join(pct(overall["class_fraction"][c]) for c in CLASS_NAMES) + " |", "",
                  "Image area decided per quadtree level (%), reference maps (the paper's predicted "
                  f"Q5 decides {paper.TABLE3_LEVEL_PERCENT['sparse18'][0]} % (ResNet-18) and "
                  f"{paper.TABLE3_LEVEL_PERCENT['sparse50'][0]} % (ResNet-50), section 5):", "",
                  "| " + " | ".join(overall["level_area_fraction"]) + " | pixels/leaf |",
                  "|" + "---|" * (len(overall["level_area_fraction"]) + 1),
                  "| " + " | ".join(pct(v) for v in overall["level_area_fraction"].values())
                  + f" | {num(overall['pixels_per_leaf'], 1)} |", "", "![stats](stats.png)", ""]
    if noise:
        lines += ["**Label noise**: the stereonet labels scored against labels made from the scenes' exact "
                  f"disparity ({noise['frames']} frames; coverage of the exact labels' valid pixels "
                  f"{pct(noise['coverage'])} %):", "",
                  "| " + " | ".join(CLASS_NAMES) + " | mIoU |", "|" + "---|" * (len(CLASS_NAMES) + 1),
                  "| " + " | ".join(pct(noise["iou"][c]) for c in CLASS_NAMES) + f" | {pct(noise['miou'])} |", ""]
    return lines


def _table1(out: Path) -> list[str]:
    lines = ["## 3. Table I: IoU (%) on the test split", "",
             "| model | structure | reference | " + " | ".join(CLASS_NAMES) + " | mIoU |",
             "|---|---|---|" + "---|" * (len(CLASS_NAMES) + 1)]
    for arch in ARCHS:
        for suffix, structure, reference in (("", "predicted", "stereonet labels"),
                                             ("-oracle", "oracle", "stereonet labels"),
                                             ("-gt", "predicted", "exact labels")):
            data = load_json(out / f"eval-{arch}{suffix}.json")
            if data:
                t1 = data["table1"]
                lines.append(f"| {arch} ResNet-18 | {structure} | {reference} | "
                             + " | ".join(pct(t1["iou"][c]) for c in CLASS_NAMES) + f" | {pct(t1['miou'])} |")
    lines += [f"| {name} | predicted | its stereo labels | "
              + " | ".join(f"{paper.TABLE1_IOU[key][c]:.1f}" for c in CLASS_NAMES) + f" | {paper.TABLE1_IOU[key]['miou']:.1f} |"
              for name, key in PAPER_ROWS]
    lines += ["", "The paper's rows are its Table I on KITTI (real images, its own stereo network and class "
              "thresholds); ours are synthetic scenes, a short CPU run: the rows sit side by side for scale, "
              "they do not measure the same thing."]
    sparse, dense = load_json(out / "eval-sparse.json"), load_json(out / "eval-dense.json")
    if sparse and dense and dense["table1"]["miou"]:
        ratio = sparse["table1"]["miou"] / dense["table1"]["miou"]
        lines += ["", f"Sparse mIoU is {100 * ratio:.1f} % of dense mIoU (predicted structure, same steps)."]
    return lines + [""]


def _table2(out: Path) -> list[str]:
    lines = ["## 4. Table II: confusion (% of each predicted row; columns = reference)", ""]
    for arch in ARCHS:
        data = load_json(out / f"eval-{arch}.json")
        if not data:
            continue
        t2 = data["table2"]
        lines += [f"{arch}:", "", "| predicted \\ reference | " + " | ".join(t2["cols"]) + " |",
                  "|---|" + "---|" * len(t2["cols"])]
        for name, row, counts in zip(t2["rows"], t2["percent"], t2["counts"]):
            if name != "other" or sum(counts):
                lines.append(f"| {name} | " + " | ".join(num(v, 1) for v in row) + " |")
        lines.append("")
    return lines + _table2_diagonal(out)


def _table2_diagonal(out: Path) -> list[str]:
    """The diagonal (% of each predicted class that is right), ours beside the paper's."""
    ours = [(f"{arch} ResNet-18 (this run)", load_json(out / f"eval-{arch}.json")) for arch in ARCHS]
    ours = [(name, data) for name, data in ours if data]
    heads = [name for name, _ in ours] + [name for name, _ in PAPER_ROWS]
    lines = ["Diagonal of Table II beside the paper's:", "", "| class | " + " | ".join(heads) + " |",
             "|---|" + "---|" * len(heads)]
    for c in CLASS_NAMES:
        cells = [num(data["table2"]["percent"][data["table2"]["rows"].index(c)][data["table2"]["cols"].index(c)], 1)
                 for _, data in ours]
        cells += [f"{paper.TABLE2_DIAGONAL[key][c]:.2f}" for _, key in PAPER_ROWS]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return lines + [""]


def _table3_4(out: Path) -> list[str]:
    lines = ["## 5. Table III: image area decided per level (%)", ""]
    rows = []
    for arch in ARCHS:
        data = load_json(out / f"eval-{arch}.json")
        if data:
            t3 = data["table3"]
            if not rows:
                lines += ["| | " + " | ".join(t3["levels"]) + " |", "|---|" + "---|" * len(t3["levels"])]
                rows.append("| reference | " + " | ".join(num(v, 1) for v in t3["reference_percent"]) + " |")
            rows.append(f"| {arch} predicted | " + " | ".join(num(v, 1) for v in t3["predicted_percent"]) + " |")
    if rows:
        rows += [f"| paper {name.removeprefix('paper ')} predicted | "
                 + " | ".join(f"{v:.1f}" for v in paper.TABLE3_LEVEL_PERCENT[key]) + " |"
                 for name, key in PAPER_ROWS if key in paper.TABLE3_LEVEL_PERCENT]
    return lines + rows + [""] + _table4(out)


def _table4(out: Path) -> list[str]:
    """Our cost per frame beside the paper's Table IV, each number with its convention."""
    lines = ["## 6. Table IV: cost per frame", "",
             f"GFLOPs: {paper.FLOPS_NOTE}. Ours are per frame at the evaluated size; peak memory is ours "
             "as measured (see its kind), the paper's as printed.", "",
             "| model | params (M) | GFLOPs (2 per multiply-add) | at | peak memory | ms/frame |",
             "|---|---|---|---|---|---|"]
    for arch in ARCHS:
        data = load_json(out / f"eval-{arch}.json")
        if data:
            t4, (h, w) = data["table4"], data["image_size"]
            lines.append(f"| {arch} ResNet-18 (this run) | {t4['params_m']:.2f} | {t4['gflops_per_frame']:.2f} "
                         f"| {w}x{h} | {t4['peak_memory_mb']:.0f} MiB ({t4['peak_memory_kind']}) "
                         f"| {t4['ms_per_frame']:.1f} ({t4['device']}) |")
    for name, key in PAPER_ROWS:
        cost = paper.TABLE4_COST[key]
        lines.append(f"| {name} | {cost['params_m']} | {cost['gflops']:.0f} (convention not stated) "
                     f"| not stated | {cost['memory_gb']} GB | not reported |")
    return lines + [""]


def _figures_section(out: Path) -> list[str]:
    pngs = sorted((out / "figures").glob("compare_*.png")) + sorted((out / "figures").glob("levels_*.png"))
    lines = ["## 7. Figures", "",
             "Colours as in the paper: ground gray, close red, middle yellow, far green, mixed white, "
             "ignore black; blue lines are quadtree cell borders.", ""]
    return lines + [f"![{p.stem}](figures/{p.name})" for p in pngs] + [""]


def render_report(out: Path) -> str:
    """The markdown of REPORT.md for the demo run in `out`."""
    index = read_index(out / "shards-stereonet")
    head = ["# qseg demo report", "", *warning_block(demo_gate_results(out)),  # loud when the reference is broken
            f"Synthetic KITTI-format scenes, {index['num_frames']} frames at "
            f"{index['image_width']}x{index['image_height']}; self-supervised stereonet depth -> labels -> "
            "quadtree shards -> sparse and dense ResNet-18 quadtree networks trained for the same steps. "
            "All numbers below were computed by this run from the files beside this report.", ""]
    body = _depth_section(out) + _labels_section(out) + _table1(out) + _table2(out) + _table3_4(out)
    return "\n".join(head + body + _figures_section(out))


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("figures", "report"):
        print("usage: python -m train.demo_report figures|report DEMO_OUT", file=sys.stderr)
        return 2
    out = Path(argv[1])
    if argv[0] == "figures":
        for path in write_figures(out):
            print(path)
    else:
        atomic_write_text(out / "REPORT.md", render_report(out))
        print(out / "REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
