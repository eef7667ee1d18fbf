"""`make kitti-demo`'s REPORT.md and figures, from the files the earlier steps wrote.

    write_report(Path("kitti_out"))    # kitti_out/REPORT.md, kitti_out/figures/<frame_id>.png

No number here is typed in except the paper's (pipeline.report.paper_figures), labelled so; every
other number comes from scores.json (train.kitti_demo score), eval-<arch>-{gt,fused}.json
(`qseg-train eval`) and the shards' index.json.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np
import torch

from labels.classes import CLASS_NAMES
from labels.quadtree import QuadtreeLevel, compile_quadtree
from pipeline.base.draw import colourise, draw_quadtree_borders, save_png, tile, titled
from pipeline.base.io_utils import atomic_write_text
from pipeline.report import paper_figures as paper
from pipeline.report.cells import load_json, num, pct
from train.kitti_demo import ARCHS, TRAIN_SHARDS, _frames, gt_frame_dirs

__all__ = ["write_figures", "render_report", "write_report"]

PAPER_KEYS = {"sparse": "sparse18", "dense": "dense18"}


def write_figures(out: Path) -> list[Path]:
    """figures/<frame_id>.png per GT frame: the image, the --depth gt reference with its quadtree, the
    sparse prediction with its quadtree (and the prior and dense-lite when present)."""
    gt = _frames(gt_frame_dirs(out, "gt"))
    prior = np.load(out / "prior.npz")["prior"] if (out / "prior.npz").is_file() else None
    written = []
    for fid, (image, label, raw_levels) in sorted(gt.items()):
        levels = [QuadtreeLevel(lv, yx.astype(np.int32), v.astype(np.uint8)) for lv, yx, v in raw_levels]
        panels = [titled(image, f"input {fid}"),
                  titled(draw_quadtree_borders(colourise(label), levels), "reference (--depth gt labels)")]
        pred_file = out / "pred" / f"{fid}.npz"
        preds = dict(np.load(pred_file)) if pred_file.is_file() else {}
        if "sparse" in preds:
            own = [QuadtreeLevel(lv, preds[f"sparse_q{lv}_yx"], preds[f"sparse_q{lv}_value"])
                   for lv in range(len(levels) - 1, -1, -1) if f"sparse_q{lv}_yx" in preds]
            panels.append(titled(draw_quadtree_borders(colourise(preds["sparse"]), own or compile_quadtree(
                preds["sparse"], len(levels))), "sparse ResNet-18 prediction + its quadtree"))
        if prior is not None:
            panels.append(titled(colourise(prior), "spatial prior (training labels' majority)"))
        path = out / "figures" / f"{fid}.png"
        save_png(path, tile(panels, cols=2))
        written.append(path)
    return written


def _training_lines(out: Path) -> list[str]:
    lines = []
    for name in TRAIN_SHARDS:
        idx = load_json(out / name / "index.json")
        if idx:
            splits = {}
            for shard in idx["shards"]:
                for s, n in shard.get("splits", {}).items():
                    splits[s] = splits.get(s, 0) + n
            lines.append(f"- `{name}`: {idx['num_frames']} frames ({', '.join(f'{k} {v}' for k, v in sorted(splits.items()))}), "
                         f"{idx['image_width']}x{idx['image_height']}")
    for arch in ARCHS:
        run, cfg = out / f"train-{arch}", load_json(out / f"train-{arch}" / "config.json")
        steps, seconds = _last_row(run / "train.csv")
        if cfg and steps:
            lv = _last_row(run / "val.csv")[1] if (run / "val.csv").is_file() else {}
            lines.append(f"- {arch}: {steps['step']:.0f} steps of batch {cfg['data']['batch_size']}, "
                         f"{num(seconds.get('elapsed_s'), 0)} s wall (of its last process, when resumed); validation (raw drive's held-out frames, fused "
                         f"labels) mIoU {pct(lv.get('val_miou'))} %, close {pct(lv.get('iou_close'))} %; augmentation hflip "
                         f"{cfg['data']['hflip']}, jitter {cfg['data']['jitter']}, scale {cfg['data'].get('scale_jitter', 0)}; "
                         f"class balance {cfg['optim'].get('class_balance', 0)}, weights {cfg['optim'].get('class_weights') or '-'}")
    return lines


def _last_row(path: Path) -> tuple[dict, dict]:
    """(last row, last row that has elapsed_s) of a trainer CSV log as dicts of floats; ({}, {}) if absent.
    (The CSV logs are kept; summary.json is not read: a run resumed at its last step has none of this.)"""
    if not path.is_file():
        return {}, {}
    import csv

    with open(path, newline="") as f:
        rows = [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]
    timed = [r for r in rows if "elapsed_s" in r]
    return (rows[-1] if rows else {}), (timed[-1] if timed else (rows[-1] if rows else {}))


def _per_frame(scores: dict) -> list[str]:
    names = ["prior", *scores["archs"]]
    lines = ["## Per frame, against the `--depth gt` labels", "",
             "mIoU (%) | close IoU (%) per map; `fused ref` is the frame's own fused label scored against its "
             "`--depth gt` label (what a network trained on fused labels could at best reproduce).", "",
             "| frame | " + " | ".join(f"{n} mIoU | {n} close" for n in names) + " | fused ref mIoU |",
             "|---|" + "---|---|" * len(names) + "---|"]
    for f in scores["frames"]:
        cells = []
        for n in names:
            r = f["maps"].get(n)
            cells += [pct(r["vs_gt"]["miou"]), pct(r["vs_gt"]["iou"]["close"])] if r else ["-", "-"]
        ref = f.get("fused_label_vs_gt")
        lines.append(f"| {f['frame_id']} | " + " | ".join(cells) + f" | {pct(ref['miou']) if ref else '-'} |")
    s = scores["summary"]
    lines.append("| **mean** | " + " | ".join(f"{pct(s[n]['miou_vs_gt'])} | {pct(s[n]['close_iou_vs_gt'])}"
                                            for n in names) + " | |")
    lines += ["", "Against the frames' own fused labels (mIoU %):", "",
              "| frame | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for f in scores["frames"]:
        lines.append(f"| {f['frame_id']} | " + " | ".join(
            pct(f["maps"][n]["vs_fused"]["miou"]) if n in f["maps"] and f["maps"][n]["vs_fused"] else "-"
            for n in names) + " |")
    lines.append("| **mean** | " + " | ".join(pct(s[n]["miou_vs_fused"]) for n in names) + " |")
    return lines + [""]


def _ground(scores: dict) -> list[str]:
    names = ["prior", *scores["archs"]]
    rows = [f for f in scores["frames"] if f["has_human_road"]]
    if not rows:
        return ["## Ground against the human road", "", "No frame has a human semantic map here.", ""]
    lines = ["## Ground against the human road (KITTI's semantic labels)", "",
             "IoU of the ground class with road + parking (Cityscapes ids 7, 9); 000005 has a road-only mask, "
             "so its IoU is flagged and only its recall counts (labels.ground_score).", "",
             "| frame | " + " | ".join(names) + " | `--depth gt` labels | fused labels |",
             "|---|" + "---|" * (len(names) + 2)]
    for f in rows:
        def cell(g):
            if not g:
                return "-"
            return f"recall {pct(g['recall'])}" if g["road_only"] else f"{pct(g['iou'])}"
        refs = f["reference_ground_vs_road"]
        lines.append(f"| {f['frame_id']} | " + " | ".join(cell(f["maps"][n]["ground_vs_road"]) for n in names
                                                           if n in f["maps"])
                     + f" | {cell(refs.get('gt'))} | {cell(refs.get('fused'))} |")
    s = scores["summary"]
    lines.append("| **mean IoU (semantic maps)** | " + " | ".join(pct(s[n]["ground_iou_vs_road"]) for n in names)
                 + " | | |")
    return lines + [""]


def _tables(out: Path) -> list[str]:
    lines = ["## Table I: IoU (%) over all six GT frames (pixels pooled)", "",
             "| model | reference | " + " | ".join(CLASS_NAMES) + " | mIoU | boundary mIoU |",
             "|---|---|" + "---|" * (len(CLASS_NAMES) + 2)]
    for arch in ARCHS:
        for ref in ("gt", "fused"):
            d = load_json(out / f"eval-{arch}-{ref}.json")
            if d:
                t1 = d["table1"]
                lines.append(f"| {arch} ResNet-18 | {'--depth gt' if ref == 'gt' else 'own fused'} labels | "
                             + " | ".join(pct(t1["iou"][c]) for c in CLASS_NAMES)
                             + f" | {pct(t1['miou'])} | {pct(d['boundary']['miou'])} |")
    for arch, key in PAPER_KEYS.items():
        t = paper.TABLE1_IOU[key]
        lines.append(f"| paper {arch} ResNet-18 | its stereo labels (KITTI test split) | "
                     + " | ".join(f"{t[c]:.1f}" for c in CLASS_NAMES) + f" | {t['miou']:.1f} | - |")
    lines += ["", "## Table II: confusion against the `--depth gt` labels (% of each predicted row)", ""]
    for arch in ARCHS:
        d = load_json(out / f"eval-{arch}-gt.json")
        if not d:
            continue
        t2 = d["table2"]
        lines += [f"{arch}:", "", "| predicted \\ reference | " + " | ".join(t2["cols"]) + " |",
                  "|---|" + "---|" * len(t2["cols"])]
        for name, row, counts in zip(t2["rows"], t2["percent"], t2["counts"]):
            if name != "other" or sum(counts):
                lines.append(f"| {name} | " + " | ".join(num(v, 1) for v in row) + " |")
        lines.append("")
    lines += ["Paper's diagonal (sparse18 / dense18): " + ", ".join(
        f"{c} {paper.TABLE2_DIAGONAL['sparse18'][c]:.1f} / {paper.TABLE2_DIAGONAL['dense18'][c]:.1f}"
        for c in CLASS_NAMES), "", "## Table III: image area decided per level (%)", ""]
    d = load_json(out / "eval-sparse-gt.json")
    if d:
        t3 = d["table3"]
        lines += ["| | " + " | ".join(t3["levels"]) + " |", "|---|" + "---|" * len(t3["levels"]),
                  "| reference (`--depth gt`) | " + " | ".join(num(v, 1) for v in t3["reference_percent"]) + " |",
                  "| sparse predicted | " + " | ".join(num(v, 1) for v in t3["predicted_percent"]) + " |",
                  "| paper sparse18 predicted | " + " | ".join(f"{v:.1f}" for v in paper.TABLE3_LEVEL_PERCENT["sparse18"])
                  + " |", ""]
    return lines


def _cost(out: Path, scores: dict) -> list[str]:
    lines = ["## Table IV: cost per frame on the six GT frames", "",
             f"GFLOPs: {paper.FLOPS_NOTE}. `scores.json`: median over the six frames of one forward pass "
             f"each (each network's own predicted quadtree), {scores['threads']} torch thread(s), CPU time "
             "(process_time) and wall time; `qseg-train eval`'s Table IV beside it.", "",
             "| model | params (M) | GFLOPs | CPU ms/frame | wall ms/frame | eval ms/frame | peak memory |",
             "|---|---|---|---|---|---|---|"]
    for arch in scores["archs"]:
        c, d = scores["summary"][arch].get("cost", {}), load_json(out / f"eval-{arch}-gt.json")
        t4 = d["table4"] if d else {}
        lines.append(f"| {arch} ResNet-18 | {num(t4.get('params_m'), 2)} | {num(c.get('gflops'), 2)} "
                     f"| {num(c.get('cpu_ms'), 1)} | {num(c.get('wall_ms'), 1)} | {num(t4.get('ms_per_frame'), 1)} "
                     f"| {num(t4.get('peak_memory_mb'), 0)} MiB |")
    for arch, key in PAPER_KEYS.items():
        p = paper.TABLE4_COST[key]
        lines.append(f"| paper {arch} ResNet-18 | {p['params_m']} | {p['gflops']:.0f} (convention, size not stated) "
                     f"| - | - | - | {p['memory_gb']} GB |")
    return lines + [""]


def _acceptance(scores: dict) -> list[str]:
    s = scores["summary"]
    lines = ["## Acceptance targets of issue 32 (against the `--depth gt` labels, per-frame means)", ""]
    if "sparse" not in s:
        return lines + ["No sparse network was scored.", ""]
    sp, pr = s["sparse"]["miou_vs_gt"], s["prior"]["miou_vs_gt"]
    lines.append(f"- sparse >= prior + 15 points: sparse {pct(sp)} %, prior {pct(pr)} %: "
                 f"{'holds' if sp >= pr + 0.15 else 'does NOT hold'} ({100 * (sp - pr):+.1f} points)")
    if "dense" in s:
        de = s["dense"]["miou_vs_gt"]
        lines.append(f"- sparse within 3 points of dense (at most 3 below it): dense {pct(de)} %: "
                     f"{'holds' if sp >= de - 0.03 else 'does NOT hold'} (sparse - dense {100 * (sp - de):+.1f} "
                     "points; equal steps)")
    g = s["sparse"]["ground_iou_vs_road"]
    lines.append(f"- ground IoU vs human road >= 0.80 (frames with semantic maps): {num(g, 3)}: "
                 f"{'holds' if g == g and g >= 0.80 else 'does NOT hold'}")
    return lines + [""]


def _machine() -> str:
    """CPU model and core count of this machine (where the report is written: the run's machine)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, torch {torch.__version__}"


def render_report(out: Path) -> str:
    scores = load_json(out / "scores.json")
    if scores is None:
        raise FileNotFoundError(f"{out / 'scores.json'}: missing (python -m train.kitti_demo score {out})")
    h, w = scores["image_size"]
    head = ["# qseg kitti-demo report: the network on real images", "",
            f"Trained on the unlabelled real pairs' fused labels only, at {w}x{h}; scored on the six KITTI GT "
            "frames (2015 000000, 000001, 000002, 000005; 2012 000000, 000070), which neither train nor tune "
            f"anything. Machine: {_machine()}. "
            "Every number below was computed by this run from the files beside this report, except the "
            "paper's, which are labelled.", "", "## Training", "", *_training_lines(out), ""]
    body = (_acceptance(scores) + _per_frame(scores) + _ground(scores) + _tables(out) + _cost(out, scores))
    figs = sorted((out / "figures").glob("*.png"))
    body += ["## Figures", "", "Per GT frame: the image, the `--depth gt` reference with its quadtree, the sparse "
             "network's prediction with its quadtree, the spatial prior. Colours: ground gray, close red, middle "
             "yellow, far green, ignore black; blue lines are quadtree cell borders.", ""]
    body += [f"![{p.stem}](figures/{p.name})" for p in figs] + [""]
    return "\n".join(head + body)


def write_report(out: Path) -> Path:
    write_figures(out)
    atomic_write_text(out / "REPORT.md", render_report(out))
    return out / "REPORT.md"
