"""The scoring steps of `make kitti-demo` (README "The network on real images").

    python -m train.kitti_demo prior OUT     # OUT/prior.npz: the training labels' per-pixel majority class
    python -m train.kitti_demo score OUT     # OUT/scores.json: every GT frame, every network and the prior
    python -m train.kitti_demo report OUT    # OUT/REPORT.md + OUT/figures/ (train.kitti_report)

Layout of OUT (the Makefile's kitti-demo section writes it): shards-raw/ and shards-odometry/ (the
unlabelled pairs' fused labels: the only training data), gt-frames/gt-<root>/ (the six GT frames'
`--depth gt` labels: the reference) and gt-frames/fused-<root>/ (their own fused labels: what training
would have seen there), train-<arch>/last.pt, eval-<arch>-{gt,fused}.json (`qseg-train eval`).

The prior and every network see only the training split of the training shards; the GT frames are
only scored.  Per frame: IoU per class and mIoU against both references, and the ground class against
the human road where KITTI's semantic maps exist (labels.ground_score); per network FLOPs, CPU and
wall time per frame on those frames (each network's own predicted quadtree).
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from labels.classes import CLASS_NAMES
from labels.metrics import confusion_matrix, iou_per_class, mean_iou
from pipeline.base.io_utils import atomic_path, atomic_write_text, canonical_json, json_safe
from train.data import ShardDataError, ShardDataset, image_to_tensor
from train.evaluate import model_from_checkpoint, predict_maps
from train.predict import output_levels
from train.spatial_prior import class_votes, majority_map

__all__ = ["ARCHS", "TRAIN_SHARDS", "gt_frame_dirs", "build_prior", "frame_scores", "score_run"]

ARCHS = ("sparse", "dense", "dense-lite")
TRAIN_SHARDS = ("shards-raw", "shards-odometry")
SEMANTICS = "kitti2015-semantics-CaioChaves"


class KittiDemoError(SystemExit):
    """A missing or unusable step output; the message names the file."""


def gt_frame_dirs(out: Path, kind: str) -> list[Path]:
    """The GT frames' shard dirs of one labelling ("gt" or "fused"), sorted by name."""
    dirs = sorted(d for d in (out / "gt-frames").glob(f"{kind}-*") if (d / "index.json").is_file())
    if not dirs:
        raise KittiDemoError(f"{out / 'gt-frames'}: no {kind}-*/index.json (run the labelling steps first)")
    return dirs


def _frames(dirs: list[Path], split: str = "train") -> dict[str, tuple[np.ndarray, np.ndarray, list]]:
    """frame_id -> (image, label, levels) of every frame of `split` in `dirs` (each dir on its own, so
    that dirs of different sizes could still be read; kitti-demo's are all one size)."""
    out = {}
    for d in dirs:
        try:
            ds = ShardDataset([d], split)
        except ShardDataError:
            continue  # e.g. every frame of that root dropped by the confidence filter
        for i, fid in enumerate(ds.frame_ids):
            out[fid] = ds.read_raw(i)
    return out


def build_prior(out: Path, num_classes: int = 4) -> dict:
    """The spatial prior of the training split of OUT's training shards -> OUT/prior.npz."""
    dirs = [out / name for name in TRAIN_SHARDS]
    ds = ShardDataset(dirs, "train")
    votes = class_votes((ds.read_raw(i)[1] for i in range(len(ds))), num_classes)
    prior = majority_map(votes)
    with atomic_path(out / "prior.npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, prior=prior, votes=votes.astype(np.int32),
                                frames=np.array(ds.frame_ids), shards=np.array([str(d) for d in dirs]))
    return {"frames": len(ds), "shape": list(prior.shape)}


def _ious(pred: np.ndarray, ref: np.ndarray) -> dict:
    conf = confusion_matrix(pred, ref)
    iou = iou_per_class(conf)
    return {"iou": dict(zip(CLASS_NAMES, map(float, iou))), "miou": mean_iou(conf), "confusion": conf.tolist()}


def _human_road(real_data: Path, frame_id: str, size: tuple[int, int]):
    """The human road of `frame_id` resized (nearest) to size (W, H), or None (no map, or the ground
    score modules absent)."""
    try:
        from labels.ground_score import human_road_from_mask, human_road_from_semantic
        from pipeline.inputs.semantics import find_human_map
    except ImportError:
        return None
    root = real_data / SEMANTICS
    if not root.is_dir():
        return None
    human = find_human_map(root, frame_id)
    if human is None:
        return None
    raw = cv2.imread(str(human.path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise KittiDemoError(f"{human.path}: not a single-channel map")
    small = cv2.resize(raw, size, interpolation=cv2.INTER_NEAREST)
    return human_road_from_mask(small) if human.kind == "road_mask" else human_road_from_semantic(small)


def frame_scores(pred: np.ndarray, gt_label: np.ndarray, fused_label: np.ndarray | None, human) -> dict:
    """One map's scores on one frame: against the --depth gt label, the frame's fused label, the human road."""
    from labels.ground_score import ground_counts  # present whenever `human` is not None

    row = {"vs_gt": _ious(pred, gt_label), "vs_fused": _ious(pred, fused_label) if fused_label is not None else None}
    row["ground_vs_road"] = ground_counts(pred, human).to_dict() if human is not None else None
    return row


def _cost(model: torch.nn.Module, image: torch.Tensor) -> dict:
    """FLOPs (FlopCounterMode: 2 per multiply-add) and CPU / wall seconds of one forward pass."""
    with torch.no_grad():
        counter = FlopCounterMode(display=False)
        with counter:
            predict_maps(model, image)
        c0, t0 = time.process_time(), time.perf_counter()
        maps, output = predict_maps(model, image)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return {"gflops": counter.get_total_flops() / 1e9, "cpu_ms": 1e3 * cpu, "wall_ms": 1e3 * wall}, maps[0], output


def score_run(out: Path, real_data: Path) -> dict:
    """Every GT frame scored by the prior and by each trained network -> OUT/scores.json (+ OUT/pred/*.npz)."""
    gt = _frames(gt_frame_dirs(out, "gt"))
    fused = _frames(gt_frame_dirs(out, "fused"))
    prior_file = out / "prior.npz"
    if not prior_file.is_file():
        raise KittiDemoError(f"{prior_file}: missing (python -m train.kitti_demo_cli prior {out})")
    prior = np.load(prior_file)["prior"]
    models = {}
    for arch in ARCHS:
        ckpt = out / f"train-{arch}" / "last.pt"
        if ckpt.is_file():
            model, meta = model_from_checkpoint(ckpt, torch.device("cpu"))
            models[arch] = (model, meta.step)
    frames = []
    pred_dir = out / "pred"
    pred_dir.mkdir(parents=True, exist_ok=True)
    for fid in sorted(gt):
        image, gt_label, gt_levels = gt[fid]
        if prior.shape != gt_label.shape:
            raise KittiDemoError(f"{prior_file}: prior is {prior.shape[1]}x{prior.shape[0]}, frame {fid} "
                                 f"{gt_label.shape[1]}x{gt_label.shape[0]} (labelled at another size?)")
        fused_label = fused[fid][1] if fid in fused else None
        human = _human_road(real_data, fid, (gt_label.shape[1], gt_label.shape[0]))
        row = {"frame_id": fid, "has_fused": fused_label is not None, "has_human_road": human is not None,
               "reference_ground_vs_road": {}, "maps": {"prior": frame_scores(prior, gt_label, fused_label, human)}}
        if human is not None:
            from labels.ground_score import ground_counts
            row["reference_ground_vs_road"]["gt"] = ground_counts(gt_label, human).to_dict()
            if fused_label is not None:
                row["reference_ground_vs_road"]["fused"] = ground_counts(fused_label, human).to_dict()
        if fused_label is not None:
            row["fused_label_vs_gt"] = _ious(fused_label, gt_label)
        x = image_to_tensor(image)[None]
        saved = {}
        for arch, (model, _) in models.items():
            cost, pred, output = _cost(model, x)
            row["maps"][arch] = {**frame_scores(pred, gt_label, fused_label, human), "cost": cost}
            saved[arch.replace("-", "_")] = pred
            if arch == "sparse":  # its own predicted quadtree, for the figure
                for q in output_levels(output):
                    saved[f"sparse_q{q.level}_yx"], saved[f"sparse_q{q.level}_value"] = q.yx, q.value
        with atomic_path(pred_dir / f"{fid}.npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **saved)
        frames.append(row)
    report = {"frames": frames, "archs": list(models), "steps": {a: s for a, (_, s) in models.items()},
              "prior": {"file": str(prior_file)}, "image_size": list(prior.shape),
              "threads": torch.get_num_threads(), "summary": summarise(frames, ["prior", *models])}
    atomic_write_text(out / "scores.json", canonical_json(json_safe(report)) + "\n")
    return report


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v is not None and v == v]
    return float(np.mean(finite)) if finite else float("nan")


def summarise(frames: list[dict], names: list[str]) -> dict:
    """Per map: the per-frame mean of mIoU (vs gt, vs fused), close IoU (vs gt) and ground IoU vs the
    human road (semantic maps only; recall on every frame with a human map), and the median cost."""
    out = {}
    for name in names:
        rows = [f["maps"][name] for f in frames if name in f["maps"]]
        road = [r["ground_vs_road"] for r in rows if r["ground_vs_road"]]
        s = {"frames": len(rows),
             "miou_vs_gt": _mean([r["vs_gt"]["miou"] for r in rows]),
             "miou_vs_fused": _mean([r["vs_fused"]["miou"] for r in rows if r["vs_fused"]]),
             "close_iou_vs_gt": _mean([r["vs_gt"]["iou"]["close"] for r in rows]),
             "ground_iou_vs_road": _mean([g["iou"] for g in road if not g["road_only"]]),
             "ground_recall_vs_road": _mean([g["recall"] for g in road])}
        costs = [r["cost"] for r in rows if "cost" in r]
        if costs:
            s["cost"] = {k: float(np.median([c[k] for c in costs])) for k in ("gflops", "cpu_ms", "wall_ms")}
        out[name] = s
    return out
