"""The paper's reported figures, as data, for the side-by-side tables of REPORT.md, the README and
the model benchmark.

Source: A. Braun, O. Morel, P. Vasseur, C. Demonceaux, "Quadtree Segmentation Network for Obstacle
Avoidance in Monocular Navigation", Tables I-IV (KITTI test split; reference maps from a
self-supervised stereo network; 4 classes; 6 levels Q5..Q0).  Transcribed from
/work/shared/PAPER-FIGURES.md; nothing here is measured by qseg.

What the paper does not state, and the tables therefore cannot say either: the input resolution
(its GFLOPs are "at an unknown resolution"), the FLOP convention (papers usually count a
multiply-add as one "FLOP"; torch's FlopCounterMode, which qseg uses, counts it as 2), the class
distance thresholds, the loss weights and the training schedule.

Keys: "dense18", "sparse18", "dense50", "sparse50" (decoder, ResNet depth).  Percentages are in
percent (0..100), as printed in the paper.
"""

from __future__ import annotations

__all__ = ["CITATION", "METHODS", "TABLE1_IOU", "TABLE2_DIAGONAL", "TABLE3_LEVEL_PERCENT",
           "TABLE4_COST", "FLOPS_NOTE", "method_key", "table3_leaf_area"]

CITATION = ("Braun, Morel, Vasseur, Demonceaux: Quadtree Segmentation Network for Obstacle Avoidance "
            "in Monocular Navigation")
METHODS = ("dense18", "sparse18", "dense50", "sparse50")

# Table I: IoU per class and mIoU (%), test split.
TABLE1_IOU = {
    "dense18": {"close": 68.48, "middle": 54.8, "far": 66.5, "ground": 90.7, "miou": 70.1},
    "sparse18": {"close": 65.3, "middle": 50.1, "far": 65.2, "ground": 89.9, "miou": 67.6},
    "dense50": {"close": 72.1, "middle": 60.9, "far": 68.8, "ground": 90.2, "miou": 73.0},
    "sparse50": {"close": 71.9, "middle": 59.4, "far": 70.6, "ground": 91.4, "miou": 73.3},
}

# Table II: the diagonal of the confusion matrix (rows = predicted class, a row sums to 100 %), %.
TABLE2_DIAGONAL = {
    "dense18": {"close": 90.18, "middle": 73.51, "far": 75.24, "ground": 95.06},
    "dense50": {"close": 91.09, "middle": 79.28, "far": 79.39, "ground": 95.79},
    "sparse18": {"close": 88.38, "middle": 67.40, "far": 75.52, "ground": 95.36},
    "sparse50": {"close": 91.22, "middle": 77.55, "far": 79.06, "ground": 95.88},
}

# Table III: share of the image decided by each decoder level (%), Q5 first.  The printed rows
# sum to 100.1 (rounding in the paper).
TABLE3_LEVEL_PERCENT = {
    "sparse18": (42.6, 18.4, 13.6, 9.9, 8.1, 7.5),
    "sparse50": (49.6, 20.4, 13.5, 8.8, 5.2, 2.6),
}

# Table IV: cost.  gflops: as printed ("FLOPs", resolution and convention not stated);
# params_m: millions; memory_gb: GB (what was measured is not stated).
TABLE4_COST = {
    "dense18": {"gflops": 24.0, "params_m": 27.4, "memory_gb": 0.78},
    "sparse18": {"gflops": 10.0, "params_m": 26.5, "memory_gb": 0.83},
    "dense50": {"gflops": 56.0, "params_m": 72.3, "memory_gb": 1.14},
    "sparse50": {"gflops": 19.0, "params_m": 70.7, "memory_gb": 1.27},
}

FLOPS_NOTE = ("the paper states no input resolution for its GFLOPs and no counting convention (papers "
              "often report multiply-adds as \"FLOPs\"); qseg's GFLOPs come from torch's FlopCounterMode, "
              "which counts 2 FLOPs per multiply-add, at the resolution given")


def method_key(arch: str, encoder: str) -> str:
    """"sparse", "resnet18" -> "sparse18"; KeyError for an arch the paper has no row for (dense-lite)."""
    key = f"{arch}{encoder.removeprefix('resnet')}"
    if key not in TABLE4_COST:
        raise KeyError(f"the paper has no row for {arch} {encoder}")
    return key


def table3_leaf_area(encoder: str) -> tuple[float, ...]:
    """The sparse model's Table III for `encoder` ("resnet18" | "resnet50") as fractions summing to 1,
    Q5 first (the printed percentages renormalised: they sum to 100.1)."""
    row = TABLE3_LEVEL_PERCENT[method_key("sparse", encoder)]
    total = sum(row)
    return tuple(v / total for v in row)
