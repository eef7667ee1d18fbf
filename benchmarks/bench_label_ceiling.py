"""How high the leaf mIoU of the default labels can go: each part of the labelling swapped for the reference's.

Issue 20 asks the fused labels of the five KITTI GT frames for a painted-leaf mIoU of 80 % or more
against the `--depth gt` labels.  This asks what stands in the way.  Per frame, the fused labels are
made again in-process exactly as `labels --depth fused` makes them (the same crop, seed and config;
`--work` checks this against the stored run), then with one ingredient replaced by the reference's:

- `default`: the fused depth, the plane fitted to it, the stereo backends' 1 px disparity tolerance;
- `reference plane`: the same depth, with the plane the reference fitted to the GT depth;
- `GT depth`: the GT depth on every pixel the GT covers (sigma 0 there), the fused depth elsewhere,
  its own plane, 1 px: what perfect depth would give with the stereo tolerance;
- `GT depth, reference plane`: both;
- `GT depth, 0.5 px` and `fused, 0.5 px`: a disparity tolerance of half a pixel (plane fit and band);
- `reference, other seeds`: the reference itself made with RANSAC seeds 1 to `--seeds` after its own
  (the worst of them), scored against the one made with its own seed: its noise floor.  The reference
  fits a plane too, and where the GT depth supports two planes, which one it drew moves its labels.

A second table gives the fused depth's disparity error on the road (the reference's ground pixels
that SGBM trusted), which is what the tolerance has to cover.  The GT only scores here.
`--odometry` adds the GT-free side of the tolerance: over the 20 consecutive odometry pairs, the
frame-to-frame jitter of the plane fitted to the fused depth (the car's height over the road hardly
changes in 0.1 s) for each tolerance.

    python benchmarks/bench_label_ceiling.py [--work runs/default] [--checkpoint CKPT] [--odometry] [--figure PNG]

`--work`: a `bench_default_labels.py --work` folder; each frame then uses the network adapted to it
there (what `make labels` used), and its stored labels are checked against the in-process ones.
Without it, every frame uses `--checkpoint` (default: the shipped network, no adaptation).  `--figure`
draws, per frame, the painted leaves of the reference, of the default path, of perfect depth with the
reference's plane, and of the reference with its worst other seed.
Prints markdown tables, writes benchmarks/out/label_ceiling.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from labels.calibration import Calibration
from labels.classes import CLASS_NAMES
from labels.config import LabelConfig
from labels.ground import frame_seed
from labels.metrics import confusion_matrix, iou_per_class, mean_iou
from labels.quadtree import compile_quadtree, decode_quadtree
from labels.segment import segment, segment_depth
from pipeline.base.draw import colourise, save_png, tile, titled
from pipeline.base.frames import StereoFrame
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.backends import make_backend
from pipeline.depth.registry import BACKEND_SPECS
from pipeline.inputs.manifest import manifest_or_root
from pipeline.labelling.work import frame_geometry, target_size
from pipeline.shards.store import ShardError, ShardReader, read_index

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_default_labels import frame_tag, run_checkpoint  # noqa: E402
from real_frames import KITTI_FRAMES, ODOMETRY_ROOT, load_real_frame  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "label_ceiling.json"
TOLERANCES = (1.0, 0.5, 0.25)
PANEL = (440, 128)  # W, H of each figure panel
FIGURE_CASES = ("default", "GT depth, reference plane")  # drawn beside the reference and its worst other seed


@dataclass(frozen=True)
class LabelInput:
    """What `labels.segment.segment_depth` reads for one frame, cropped as the labels stage crops it."""

    depth: np.ndarray  # (H, W) float32 Z [m]
    valid: np.ndarray  # (H, W) bool
    sigma: np.ndarray | None  # (H, W) float32 disparity sigma [px], or None
    calib: Calibration
    seed: int


def label_input(frame: StereoFrame, result, config: LabelConfig) -> LabelInput:
    """A depth backend's result on `frame` as the labels stage hands it to the segmenter
    (pipeline.labelling.work: the run's crop of a one-frame run, valid only where depth > 0)."""
    h0, w0 = frame.left.shape[:2]
    geom = frame_geometry(w0, h0, target_size([(w0, h0)], config), config)
    depth = geom.per_pixel(np.asarray(result.depth, dtype=np.float32))
    valid = geom.per_pixel(np.asarray(result.valid, dtype=bool)) & (depth > 0)
    sigma = getattr(result, "uncertainty", None)
    sigma = None if sigma is None else geom.per_pixel(np.asarray(sigma, dtype=np.float32))
    return LabelInput(depth, valid, sigma, geom.calib(frame.calib), frame_seed(frame.frame_id))


def with_reference_depth(scored: LabelInput, reference: LabelInput) -> LabelInput:
    """`scored` with the reference's depth on every pixel the reference has one (sigma 0 there):
    the depth a perfect matcher would give where the GT can tell, the scored depth elsewhere."""
    ref = reference.valid & np.isfinite(reference.depth)
    sigma = None if scored.sigma is None else np.where(ref, np.float32(0), scored.sigma)
    return replace(scored, depth=np.where(ref, reference.depth, scored.depth).astype(np.float32),
                   valid=scored.valid | ref, sigma=sigma)


def painted_leaves(x: LabelInput, config: LabelConfig,
                   plane: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(the /label map, its painted quadtree leaves) of `x`: with its own fitted plane (plane None,
    what the labels stage does) or with the given one."""
    if plane is None:
        label, _ = segment_depth(x.depth, x.valid, x.calib, config, x.seed, x.sigma)
    else:
        label = segment(x.depth, x.valid, x.calib, plane, config, x.sigma)
    return label, decode_quadtree(compile_quadtree(label, config.num_levels), *label.shape)


def road_disparity_error(scored: LabelInput, reference: LabelInput, reference_label: np.ndarray) -> dict[str, float]:
    """|d_scored - d_reference| [px] on the reference's ground pixels where the scored depth is one
    of SGBM's trusted matches (sigma 0): median, 90th percentile, and the shares within 0.5 and 1 px."""
    fb = scored.calib.fx * scored.calib.baseline
    on = (reference_label == 0) & scored.valid & reference.valid & (scored.depth > 0) & (reference.depth > 0)
    if scored.sigma is not None:
        on &= scored.sigma == 0
    err = np.abs(fb / scored.depth[on].astype(np.float64) - fb / reference.depth[on].astype(np.float64))
    if not len(err):
        return {"pixels": 0, "median": float("nan"), "q90": float("nan"), "within_0.5": float("nan"),
                "within_1": float("nan")}
    return {"pixels": int(len(err)), "median": float(np.median(err)), "q90": float(np.quantile(err, 0.9)),
            "within_0.5": float((err <= 0.5).mean()), "within_1": float((err <= 1.0).mean())}


def plane_jitter(planes: np.ndarray) -> dict[str, float]:
    """Root mean square of the frame-to-frame change of consecutive planes (K, 4) (n_x, n_y, n_z, d):
    camera height [cm], pitch and roll [deg]."""
    height = -planes[:, 3] * 100
    pitch = np.degrees(np.arctan2(planes[:, 2], planes[:, 1]))
    roll = np.degrees(np.arctan2(planes[:, 0], planes[:, 1]))
    rms = lambda x: float(np.sqrt(np.mean(np.diff(x) ** 2)))  # noqa: E731
    return {"height_cm": rms(height), "pitch_deg": rms(pitch), "roll_deg": rms(roll)}


def stored_label(run_dir: Path) -> np.ndarray:
    """The /label map of the one frame a one-frame labelling run stored."""
    entry = read_index(run_dir)["shards"][0]
    with ShardReader(run_dir / entry["file"]) as reader:
        return reader.read_label(0)


def score_frame(name: str, checkpoint: str | None, work: Path | None, seeds: int = 4, figure: bool = False) -> dict:
    frame = load_real_frame(name)
    if work is not None:
        checkpoint = str(run_checkpoint(work / frame_tag(name) / "fused"))
    fused_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)
    ref_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    fused = label_input(frame, make_backend("fused", checkpoint, "cpu")(frame), fused_cfg)
    ref = label_input(frame, make_backend("gt")(frame), ref_cfg)
    ref_label, ref_fit = segment_depth(ref.depth, ref.valid, ref.calib, ref_cfg, ref.seed)
    ref_leaves = decode_quadtree(compile_quadtree(ref_label, ref_cfg.num_levels), *ref_label.shape)
    perfect = with_reference_depth(fused, ref)
    half = replace(fused_cfg, disparity_tolerance=0.5)
    cases = {"default": (fused, fused_cfg, None), "reference plane": (fused, fused_cfg, ref_fit.plane),
             "GT depth": (perfect, fused_cfg, None), "GT depth, reference plane": (perfect, fused_cfg, ref_fit.plane),
             "GT depth, 0.5 px": (perfect, half, None), "fused, 0.5 px": (fused, half, None)}
    row: dict = {"frame": name, "checkpoint": checkpoint, "miou": {}, "iou": {}}
    drawn = [(f"{name}: the reference (--depth gt)", ref_leaves, None)]  # (title, painted leaves, leaf mIoU)
    for case, (x, cfg, plane) in cases.items():
        label, leaves = painted_leaves(x, cfg, plane)
        cm = confusion_matrix(leaves, ref_leaves)
        row["miou"][case] = mean_iou(cm)
        if case in FIGURE_CASES:
            drawn.append((case, leaves, row["miou"][case]))
        row["iou"][case] = dict(zip(CLASS_NAMES, map(float, iou_per_class(cm))))
        if case == "default" and work is not None:
            row["matches_stored_run"] = bool(np.array_equal(label, stored_label(work / frame_tag(name) / "fused")))
    other_leaves = [painted_leaves(replace(ref, seed=ref.seed + k), ref_cfg)[1] for k in range(1, seeds + 1)]
    others = [mean_iou(confusion_matrix(leaves, ref_leaves)) for leaves in other_leaves]
    row["reference_seeds"] = others
    if others:
        row["miou"]["reference, other seeds"] = min(others)
        drawn.append(("the reference, its worst other seed", other_leaves[int(np.argmin(others))], min(others)))
    if figure:
        row["panels"] = [panel(leaves, title, miou) for title, leaves, miou in drawn]
    row["road_error_px"] = road_disparity_error(fused, ref, ref_label)
    return row


def panel(leaves: np.ndarray, title: str, miou: float | None) -> np.ndarray:
    """One figure panel: painted leaves in the class colours, titled (with the leaf mIoU if given)."""
    rgb = cv2.resize(colourise(leaves), PANEL, interpolation=cv2.INTER_NEAREST)
    return titled(rgb, title if miou is None else f"{title}: {100 * miou:.1f} %")


def odometry_jitter(checkpoint: str | None) -> dict[str, dict[str, float]]:
    """Per tolerance: the jitter of the plane fitted to the fused depth over the odometry pairs."""
    manifest = manifest_or_root(ODOMETRY_ROOT)
    backend = make_backend("fused", checkpoint, "cpu")
    config = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)
    inputs = [label_input(f, backend(f), config) for f in (manifest.load_frame(i) for i in range(len(manifest)))]
    out = {}
    for tol in TOLERANCES:
        cfg = replace(config, disparity_tolerance=tol)
        planes = np.array([segment_depth(x.depth, x.valid, x.calib, cfg, x.seed, x.sigma)[1].plane for x in inputs])
        out[f"{tol:g}"] = plane_jitter(planes)
    return out


def tables(rows: list[dict], jitter: dict | None) -> str:
    cases = list(rows[0]["miou"])
    lines = ["| leaf mIoU % | " + " | ".join(cases) + " |", "|---|" + "---|" * len(cases)]
    for r in rows:
        lines.append(f"| {r['frame']} | " + " | ".join(f"{100 * r['miou'][c]:.1f}" for c in cases) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{100 * np.mean([r['miou'][c] for r in rows]):.1f}**"
                                            for c in cases) + " |")
    lines += ["", "| fused disparity error on the road (SGBM-trusted, px) | median | 90th percentile | "
              "within 0.5 px | within 1 px |", "|---|---|---|---|---|"]
    for r in rows:
        e = r["road_error_px"]
        lines.append(f"| {r['frame']} | {e['median']:.2f} | {e['q90']:.2f} | {100 * e['within_0.5']:.0f} % | "
                     f"{100 * e['within_1']:.0f} % |")
    if jitter:
        lines += ["", "| tolerance (px) | plane jitter: height (cm) | pitch (deg) | roll (deg) |", "|---|---|---|---|"]
        for tol, j in jitter.items():
            lines.append(f"| {tol} | {j['height_cm']:.2f} | {j['pitch_deg']:.3f} | {j['roll_deg']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=None, help="a bench_default_labels.py --work folder")
    parser.add_argument("--checkpoint", default=None, help="the network without --work (default: shipped)")
    parser.add_argument("--seeds", type=int, default=4, help="the reference's other RANSAC seeds to try")
    parser.add_argument("--odometry", action="store_true", help="also the plane jitter on the odometry pairs")
    parser.add_argument("--figure", default=None, help="also draw every frame's painted leaves into this PNG")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    rows, panels = [], []
    for name in KITTI_FRAMES:
        try:
            rows.append(score_frame(name, args.checkpoint, args.work, args.seeds, figure=bool(args.figure)))
        except ShardError as err:  # a --work folder without this frame's finished run
            raise SystemExit(f"--work {args.work}: {err}; run bench_default_labels.py --work there first") from None
        panels += rows[-1].pop("panels", [])
        print(f"{name}: " + ", ".join(f"{c} {100 * v:.1f}" for c, v in rows[-1]["miou"].items()), flush=True)
    mismatched = [r["frame"] for r in rows if r.get("matches_stored_run") is False]
    if mismatched:
        raise SystemExit(f"the in-process labels differ from the stored run on {mismatched}: the work folder "
                         "was labelled with other code or settings; run bench_default_labels.py again")
    jitter = odometry_jitter(args.checkpoint) if args.odometry else None
    print()
    print(tables(rows, jitter))
    report = {"work": str(args.work) if args.work else None, "rows": rows, "odometry_jitter": jitter,
              "mean": {c: float(np.mean([r["miou"][c] for r in rows])) for c in rows[0]["miou"]}}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")
    if args.figure:
        save_png(args.figure, tile(panels, cols=len(panels) // len(rows)))
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
