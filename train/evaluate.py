"""`qseg-train eval`: the paper's four tables for a trained checkpoint on shards.

Every frame's dense map is painted from the network's quadtree (`train.paint.paint`) and compared
with the shard's reference map, ignore pixels excluded:
    Table I    IoU per class and mIoU
    Table II   confusion matrix in percent, one row per *predicted* class (a row sums to 100)
    Table III  share of the image area decided at each quadtree level, predicted vs reference
    Table IV   parameters, FLOPs per frame, peak memory, milliseconds per frame
    Boundary   IoU per class and mean on the pixels within `boundary_width` px of a reference class
               boundary (train.boundary; 3 px by default)
The dense-lite baseline (train.dense_lite) predicts every pixel with no quadtree: its maps are the
argmax of its logits, and Table III does not apply to it (reported as `"applies": false`).
Structure modes: "predicted" (each level's active set from the argmax of the level above, as at
inference) and "oracle" (the reference quadtree's active sets, teacher forcing: isolates the
classification quality from the structure decisions).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from labels.classes import MIXED
from labels.metrics import CLASS_NAMES, confusion_matrix, confusion_percent_by_row, iou_per_class, level_distribution, mean_iou, pixel_accuracy
from pipeline.base.devices import resolve_device
from train.boundary import BOUNDARY_WIDTH_PX, boundary_confusion
from train.checkpoint import Checkpoint, load_checkpoint, load_model_weights
from train.cost import inference_cost
from train.data import ShardDataError, ShardDataset, collate
from train.dense_lite import DenseOutput
from train.model import build_model
from train.paint import paint
from train.shard_check import check_levels, check_shards_against_index

__all__ = ["EvalConfig", "evaluate", "predict_maps", "model_from_checkpoint", "leaf_area", "render_markdown",
           "resolve_device"]

STRUCTURES = ("predicted", "oracle")


@dataclass(frozen=True)
class EvalConfig:
    """shards: directories; split: "auto" = test if the shards have any, else val;
    cost_frames: frames (batch 1) measured for Table IV; device: auto | cpu | cuda;
    boundary_width: px either side of a reference class boundary scored by the boundary IoU."""

    shards: tuple[str, ...]
    split: str = "auto"
    structure: str = "predicted"
    batch_size: int = 4
    num_workers: int = 0
    max_frames: int = 0
    cost_frames: int = 4
    device: str = "auto"
    boundary_width: int = BOUNDARY_WIDTH_PX

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise ValueError(f"structure={self.structure!r}: expected one of {STRUCTURES}")
        if self.batch_size < 1 or self.cost_frames < 0 or self.max_frames < 0:
            raise ValueError(f"batch_size={self.batch_size}, cost_frames={self.cost_frames}, "
                             f"max_frames={self.max_frames}: need batch_size >= 1, the others >= 0")
        if self.boundary_width < 1:
            raise ValueError(f"boundary_width={self.boundary_width}: need >= 1 px")


def model_from_checkpoint(path: str | Path, device: torch.device) -> tuple[torch.nn.Module, Checkpoint]:
    """Rebuild the network from the config stored in the checkpoint, load its weights, eval mode."""
    ckpt = load_checkpoint(path)
    model = build_model(ckpt.fit_config().model)
    load_model_weights(model, ckpt)
    return model.to(device).eval(), ckpt


@torch.no_grad()
def predict_maps(model: torch.nn.Module, images: torch.Tensor, targets=None, amp: bool = False):
    """(maps (B, H, W) uint8 numpy, QuadtreeOutput); targets given = oracle structure."""
    net = model.module if hasattr(model, "module") else model
    with torch.autocast(images.device.type, dtype=torch.float16, enabled=amp):
        output = net(images, targets)
    if isinstance(output, DenseOutput):  # dense-lite: every pixel predicted, no quadtree to paint
        return output.label_map().cpu().numpy(), output
    b, _, h, w = images.shape
    return paint(output, b, h, w).cpu().numpy(), output


def leaf_area(levels, predicted: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per level, coarse to fine: (leaf pixels (L,) int64, nodes (L,) int64).

    predicted: `levels` are LevelOutputs; a node is a leaf when its argmax is not "mixed" (every node
    of the finest level is).  Otherwise `levels` are LevelTargets; a leaf is a value other than 4.
    """
    areas, nodes = [], []
    for k, lvl in enumerate(levels):
        if predicted:
            decided = lvl.logits.argmax(1) != MIXED if k < len(levels) - 1 else torch.ones(
                len(lvl.coords), dtype=torch.bool, device=lvl.coords.device)
        else:
            decided = lvl.value != MIXED
        areas.append(int(decided.sum()) * (1 << (2 * int(lvl.level))))
        nodes.append(len(lvl.coords))
    return np.array(areas, dtype=np.int64), np.array(nodes, dtype=np.int64)


def _pick_split(shards: tuple[str, ...], split: str, max_frames: int) -> ShardDataset:
    candidates = ("test", "val") if split == "auto" else (split,)
    for name in candidates:
        try:
            return ShardDataset(shards, name, None, 0, max_frames)
        except ShardDataError:
            if name == candidates[-1]:
                raise
    raise AssertionError("unreachable")


def evaluate(checkpoint: str | Path, config: EvalConfig) -> dict:
    """Run the checkpoint over the split; returns the report dict (see `render_markdown`)."""
    device = resolve_device(config.device)
    model, ckpt = model_from_checkpoint(checkpoint, device)
    check_shards_against_index(config.shards)  # a replaced or changed shard is refused, not scored
    dataset = _pick_split(tuple(config.shards), config.split, config.max_frames)
    check_levels(dataset, config.shards, ckpt.fit_config().model.num_levels, f"{checkpoint}'s model.num_levels")
    loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=False, collate_fn=collate,
                        num_workers=config.num_workers)
    conf = np.zeros((5, 4), dtype=np.int64)
    band_conf = np.zeros((5, 4), dtype=np.int64)
    pred_area, pred_nodes = np.zeros(6, np.int64), np.zeros(6, np.int64)
    ref_area, ref_nodes = np.zeros(6, np.int64), np.zeros(6, np.int64)
    oracle = config.structure == "oracle"
    for batch in loader:
        images = batch.images.to(device)
        maps, output = predict_maps(model, images, batch.targets if oracle else None)
        conf += confusion_matrix(maps, batch.labels.numpy())
        band_conf += boundary_confusion(maps, batch.labels.numpy(), config.boundary_width)
        a, n = leaf_area(batch.targets, predicted=False)
        ref_area, ref_nodes = ref_area + a, ref_nodes + n
        if not isinstance(output, DenseOutput):
            a, n = (a, n) if oracle else leaf_area(list(output), predicted=True)
            pred_area, pred_nodes = pred_area + a, pred_nodes + n
    mcfg = ckpt.fit_config().model
    n_cost = min(config.cost_frames, len(dataset))
    return {
        "checkpoint": str(checkpoint), "step": ckpt.step, "config_hash": ckpt.raw.get("config_hash"),
        "arch": mcfg.arch, "encoder": mcfg.encoder, "structure": config.structure, "split": dataset.split,
        "frames": len(dataset), "image_size": [dataset.height, dataset.width],
        "table1": {"iou": dict(zip(CLASS_NAMES, map(float, iou_per_class(conf)))), "miou": mean_iou(conf),
                   "pixel_accuracy": pixel_accuracy(conf)},
        "table2": {"rows": [*CLASS_NAMES, "other"], "cols": list(CLASS_NAMES),
                   "percent": confusion_percent_by_row(conf).tolist(), "counts": conf.tolist()},
        "boundary": {"width_px": config.boundary_width,
                     "iou": dict(zip(CLASS_NAMES, map(float, iou_per_class(band_conf)))),
                     "miou": mean_iou(band_conf), "pixels": int(band_conf.sum())},
        "table3": _table3(mcfg, pred_area, pred_nodes, ref_area, ref_nodes, len(dataset)),
        "table4": inference_cost(lambda x: predict_maps(model, x), model,
                                 [dataset[i]["image"][None].to(device) for i in range(n_cost)], device),
    }


def _table3(mcfg, pred_area, pred_nodes, ref_area, ref_nodes, frames: int) -> dict:
    """Table III; for dense-lite (no quadtree) only the reference side, with `applies` false."""
    applies = mcfg.arch != "dense-lite"
    nan = [float("nan")] * len(mcfg.levels)
    return {"applies": applies, "levels": [f"Q{lv}" for lv in mcfg.levels],
            "predicted_percent": level_distribution(pred_area).tolist() if applies else nan,
            "reference_percent": level_distribution(ref_area).tolist(),
            "predicted_nodes_per_frame": (pred_nodes / frames).tolist() if applies else nan,
            "reference_nodes_per_frame": (ref_nodes / frames).tolist()}


def _pct(v: float) -> str:
    return "-" if v != v else f"{v:.1f}"


def _boundary_lines(report: dict) -> list[str]:
    b = report.get("boundary")
    if not b:  # a report written before the boundary score existed
        return []
    return ["", f"Boundary IoU (%): pixels within {b['width_px']} px of a reference class boundary "
            f"({b['pixels']} pixels)", "", "| " + " | ".join([*CLASS_NAMES, "mean"]) + " |",
            "|" + "---|" * (len(CLASS_NAMES) + 1),
            "| " + " | ".join(_pct(100 * b["iou"][c]) for c in CLASS_NAMES) + f" | {_pct(100 * b['miou'])} |"]


def render_markdown(report: dict) -> str:
    """The four tables as GitHub markdown."""
    t1, t2, t3, t4 = (report[f"table{i}"] for i in range(1, 5))
    lines = [f"## {report['arch']} {report['encoder']}: {report['frames']} {report['split']} frames, "
             f"{report['structure']} structure (step {report['step']})", "",
             "Table I: IoU (%)", "", "| " + " | ".join([*CLASS_NAMES, "mIoU"]) + " |",
             "|" + "---|" * (len(CLASS_NAMES) + 1),
             "| " + " | ".join(_pct(100 * t1["iou"][c]) for c in CLASS_NAMES) + f" | {_pct(100 * t1['miou'])} |",
             "", "Table II: confusion (% of each predicted row; columns = reference)", "",
             "| predicted \\ reference | " + " | ".join(t2["cols"]) + " |", "|---|" + "---|" * len(t2["cols"])]
    for name, row, counts in zip(t2["rows"], t2["percent"], t2["counts"]):
        if name != "other" or sum(counts):
            lines.append(f"| {name} | " + " | ".join(_pct(v) for v in row) + " |")
    lines += _boundary_lines(report)
    if t3.get("applies", True):
        lines += ["", "Table III: image area decided per level (%)", "",
                  "| | " + " | ".join(t3["levels"]) + " |", "|---|" + "---|" * len(t3["levels"]),
                  "| predicted | " + " | ".join(_pct(v) for v in t3["predicted_percent"]) + " |",
                  "| reference | " + " | ".join(_pct(v) for v in t3["reference_percent"]) + " |",
                  "| nodes/frame (pred) | " + " | ".join(f"{v:.0f}" for v in t3["predicted_nodes_per_frame"])
                  + " |"]
    else:
        lines += ["", f"Table III: does not apply to {report['arch']} (it predicts every pixel; no quadtree levels)"]
    lines += ["", "Table IV: cost per frame (GFLOPs: FlopCounterMode, 2 per multiply-add, at the evaluated size)", "",
              "| params (M) | GFLOPs | peak memory (MiB) | ms/frame | device |",
              "|---|---|---|---|---|",
              f"| {t4['params_m']:.2f} | {t4['gflops_per_frame']:.2f} | {t4['peak_memory_mb']:.0f} "
              f"({t4['peak_memory_kind']}) | {t4['ms_per_frame']:.1f} | {t4['device']} |", ""]
    return "\n".join(lines)
