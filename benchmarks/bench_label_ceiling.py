"""How high the leaf mIoU of the default labels can go, and how stable the labels are: each part of the
labelling swapped for the reference's, and each frame labelled again under another name and with pixels dropped.

Issue 20 asked the fused labels of the KITTI GT frames for a painted-leaf mIoU of 80 % or more against the
`--depth gt` labels; issue 30 restates it (85 %) against the new reference, whose road is the deterministic
road surface (`labels.road`).  Per frame, the fused labels are made again in-process exactly as
`labels --depth fused` makes them (the same crop and config; `--work` checks this against the stored run),
then with one ingredient replaced by the reference's:

- `default`: the fused depth, the road surface fitted to it, the stereo backends' 1 px disparity tolerance;
- `reference road`: the same depth, with the road surface the reference fitted to the GT depth;
- `GT depth`: the GT depth on every pixel the GT covers (sigma 0 there), the fused depth elsewhere,
  its own road, 1 px: what perfect depth would give with the stereo tolerance;
- `GT depth, reference road`: both;
- `GT depth, 0.5 px` and `fused, 0.5 px`: a disparity tolerance of half a pixel (road fit and band).

The stability table (issue 30: "the same frame under another frame id (another layout or name), and with
1 % of its valid depth pixels dropped at random, gives painted leaves that agree at least 99 %"), for the
reference and the default fused labels alike: the frame copied into the other benchmark layout (stereo
2015 <-> 2012) under another frame id (`frame_rename.py`) and labelled from there (depth made again by the
backend), and the frame's own inputs with DROP_SHARE of the valid depth pixels dropped (`--drops` draws
from one generator seeded DROP_SEED; the worst is reported), each scored against the frame's labels as
they are: the pixel share of equal painted leaves and the leaf mIoU.

A third table gives the fused depth's disparity error on the road (the reference's ground pixels
that SGBM trusted), which is what the tolerance has to cover.  The GT only scores here.
`--odometry` adds the GT-free side of the tolerance: over the 20 consecutive odometry pairs, the
frame-to-frame jitter of the road fitted to the fused depth (its least-squares plane; the car's height
over the road hardly changes in 0.1 s) for each tolerance.

    python benchmarks/bench_label_ceiling.py [--work runs/default] [--checkpoint CKPT] [--drops 4] [--odometry]
        [--figure PNG]

`--work`: a `bench_default_labels.py --work` folder; each frame then uses the network adapted to it
there (what `make labels` used), and its stored labels are checked against the in-process ones.
Without it, every frame uses `--checkpoint` (default: the shipped network, no adaptation).  `--figure`
draws, per frame, the painted leaves of the reference, of the default path, of perfect depth with the
reference's road, and of the reference with its worst drop.
Prints markdown tables, writes benchmarks/out/label_ceiling.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from labels.calibration import Calibration
from labels.classes import CLASS_NAMES
from labels.config import LabelConfig
from labels.metrics import confusion_matrix, iou_per_class, mean_iou
from labels.quadtree import compile_quadtree, decode_quadtree
from labels.road import RoadSurface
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
from frame_rename import renamed_frame  # noqa: E402
from labels_digest import labels_digest  # noqa: E402
from real_frames import KITTI_FRAMES, ODOMETRY_ROOT, load_real_frame  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "label_ceiling.json"
TOLERANCES = (1.0, 0.5, 0.25)
PANEL = (440, 128)  # W, H of each figure panel
FIGURE_CASES = ("default", "GT depth, reference road")  # drawn beside the reference and its worst drop
DROP_SHARE = 0.01  # the share of valid depth pixels a drop removes (issue 30: 1 %)
DROP_SEED = 30  # the one generator all drops of a frame draw from, in turn


@dataclass(frozen=True)
class LabelInput:
    """What `labels.segment.segment_depth` reads for one frame, cropped as the labels stage crops it."""

    depth: np.ndarray  # (H, W) float32 Z [m]
    valid: np.ndarray  # (H, W) bool
    sigma: np.ndarray | None  # (H, W) float32 disparity sigma [px], or None
    calib: Calibration


def label_input(frame: StereoFrame, result, config: LabelConfig) -> LabelInput:
    """A depth backend's result on `frame` as the labels stage hands it to the segmenter
    (pipeline.labelling.work: the run's crop of a one-frame run, valid only where depth > 0)."""
    h0, w0 = frame.left.shape[:2]
    geom = frame_geometry(w0, h0, target_size([(w0, h0)], config), config)
    depth = geom.per_pixel(np.asarray(result.depth, dtype=np.float32))
    valid = geom.per_pixel(np.asarray(result.valid, dtype=bool)) & (depth > 0)
    sigma = getattr(result, "uncertainty", None)
    sigma = None if sigma is None else geom.per_pixel(np.asarray(sigma, dtype=np.float32))
    return LabelInput(depth, valid, sigma, geom.calib(frame.calib))


def with_reference_depth(scored: LabelInput, reference: LabelInput) -> LabelInput:
    """`scored` with the reference's depth on every pixel the reference has one (sigma 0 there):
    the depth a perfect matcher would give where the GT can tell, the scored depth elsewhere."""
    ref = reference.valid & np.isfinite(reference.depth)
    sigma = None if scored.sigma is None else np.where(ref, np.float32(0), scored.sigma)
    return replace(scored, depth=np.where(ref, reference.depth, scored.depth).astype(np.float32),
                   valid=scored.valid | ref, sigma=sigma)


def painted_leaves(x: LabelInput, config: LabelConfig,
                   road: RoadSurface | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(the /label map, its painted quadtree leaves) of `x`: with its own fitted road surface (road
    None, what the labels stage does) or with the given one."""
    if road is None:
        label, _ = segment_depth(x.depth, x.valid, x.calib, config, x.sigma)
    else:
        label = segment(x.depth, x.valid, x.calib, road, config, x.sigma)
    return label, decode_quadtree(compile_quadtree(label, config.num_levels), *label.shape)


def drop_pixels(x: LabelInput, share: float, rng: np.random.Generator) -> LabelInput:
    """`x` with round(share * valid pixels) of its valid pixels, drawn from `rng`, made invalid."""
    flat = np.flatnonzero(x.valid)
    gone = rng.choice(len(flat), size=int(round(share * len(flat))), replace=False)
    valid = x.valid.copy()
    valid.ravel()[flat[gone]] = False
    return replace(x, valid=valid)


def agreement(leaves: np.ndarray, base: np.ndarray) -> dict[str, float]:
    """Two painted-leaf maps of one frame: the share of pixels whose painted leaves are equal (ignore
    included) and the leaf mIoU of `leaves` against `base`."""
    return {"equal": float(np.mean(leaves == base)), "miou": mean_iou(confusion_matrix(leaves, base))}


def stability(x: LabelInput, renamed: LabelInput, config: LabelConfig, drops: int) -> dict:
    """The painted leaves of the frame under another name (`renamed`: the same frame loaded from the
    other layout) and of `drops` copies with DROP_SHARE of the valid pixels dropped, each against the
    frame's own: {"renamed": agreement, "drops": [agreement...], "worst_drop": the lowest equal share
    and mIoU over the drops, "worst_drop_leaves": the painted leaves of the lowest equal share}."""
    _, base = painted_leaves(x, config)
    out = {"renamed": agreement(painted_leaves(renamed, config)[1], base), "drops": []}
    rng = np.random.default_rng(DROP_SEED)
    worst = None
    for _ in range(drops):
        leaves = painted_leaves(drop_pixels(x, DROP_SHARE, rng), config)[1]
        out["drops"].append(agreement(leaves, base))
        if worst is None or out["drops"][-1]["equal"] < worst[0]:
            worst = (out["drops"][-1]["equal"], leaves)
    if drops:
        out["worst_drop"] = {k: min(d[k] for d in out["drops"]) for k in ("equal", "miou")}
        out["worst_drop_leaves"] = worst[1]
    return out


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


def road_summary(road: RoadSurface) -> dict:
    """A fitted road for the report: its source, height under the camera [m], least-squares plane."""
    return {"source": int(road.source), "camera_height": road.camera_height, "plane": road.plane.tolist()}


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


def score_frame(name: str, checkpoint: str | None, work: Path | None, drops: int = 4, figure: bool = False) -> dict:
    frame = load_real_frame(name)
    if work is not None:
        checkpoint = str(run_checkpoint(work / frame_tag(name) / "fused"))
    fused_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)
    ref_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    backend, gt = make_backend("fused", checkpoint, "cpu"), make_backend("gt")
    fused = label_input(frame, backend(frame), fused_cfg)
    ref = label_input(frame, gt(frame), ref_cfg)
    with tempfile.TemporaryDirectory(prefix="renamed-") as tmp:
        other = renamed_frame(name, Path(tmp) / "root")
    fused_renamed, ref_renamed = label_input(other, backend(other), fused_cfg), label_input(other, gt(other), ref_cfg)
    ref_label, ref_fit = segment_depth(ref.depth, ref.valid, ref.calib, ref_cfg)
    ref_leaves = decode_quadtree(compile_quadtree(ref_label, ref_cfg.num_levels), *ref_label.shape)
    perfect = with_reference_depth(fused, ref)
    half = replace(fused_cfg, disparity_tolerance=0.5)
    cases = {"default": (fused, fused_cfg, None), "reference road": (fused, fused_cfg, ref_fit),
             "GT depth": (perfect, fused_cfg, None), "GT depth, reference road": (perfect, fused_cfg, ref_fit),
             "GT depth, 0.5 px": (perfect, half, None), "fused, 0.5 px": (fused, half, None)}
    row: dict = {"frame": name, "checkpoint": checkpoint, "renamed_as": other.frame_id, "miou": {}, "iou": {},
                 "road": {"reference": road_summary(ref_fit), "fused": None}}
    drawn = [(f"{name}: the reference (--depth gt)", ref_leaves, None)]  # (title, painted leaves, leaf mIoU)
    for case, (x, cfg, road) in cases.items():
        label, leaves = painted_leaves(x, cfg, road)
        cm = confusion_matrix(leaves, ref_leaves)
        row["miou"][case] = mean_iou(cm)
        if case in FIGURE_CASES:
            drawn.append((case, leaves, row["miou"][case]))
        row["iou"][case] = dict(zip(CLASS_NAMES, map(float, iou_per_class(cm))))
        if case == "default" and work is not None:
            row["matches_stored_run"] = bool(np.array_equal(label, stored_label(work / frame_tag(name) / "fused")))
    row["road"]["fused"] = road_summary(segment_depth(fused.depth, fused.valid, fused.calib, fused_cfg, fused.sigma)[1])
    row["stability"] = {"reference": stability(ref, ref_renamed, ref_cfg, drops),
                        "fused": stability(fused, fused_renamed, fused_cfg, drops)}
    worst = row["stability"]["reference"].pop("worst_drop_leaves", None)
    row["stability"]["fused"].pop("worst_drop_leaves", None)
    if worst is not None:
        drawn.append(("the reference, its worst 1 % drop", worst, row["stability"]["reference"]["worst_drop"]["miou"]))
    if figure:
        row["panels"] = [panel(leaves, title, miou) for title, leaves, miou in drawn]
    row["road_error_px"] = road_disparity_error(fused, ref, ref_label)
    return row


def panel(leaves: np.ndarray, title: str, miou: float | None) -> np.ndarray:
    """One figure panel: painted leaves in the class colours, titled (with the leaf mIoU if given)."""
    rgb = cv2.resize(colourise(leaves), PANEL, interpolation=cv2.INTER_NEAREST)
    return titled(rgb, title if miou is None else f"{title}: {100 * miou:.1f} %")


def odometry_jitter(checkpoint: str | None) -> dict[str, dict[str, float]]:
    """Per tolerance: the jitter of the road fitted to the fused depth (its least-squares plane) over
    the odometry pairs."""
    manifest = manifest_or_root(ODOMETRY_ROOT)
    backend = make_backend("fused", checkpoint, "cpu")
    config = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)
    inputs = [label_input(f, backend(f), config) for f in (manifest.load_frame(i) for i in range(len(manifest)))]
    out = {}
    for tol in TOLERANCES:
        cfg = replace(config, disparity_tolerance=tol)
        planes = np.array([segment_depth(x.depth, x.valid, x.calib, cfg, x.sigma)[1].plane for x in inputs])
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
    lines += ["", "| the same frame again (painted leaves against its own: equal pixels % / leaf mIoU %) | "
              "reference, renamed | reference, worst 1 % drop | fused, renamed | fused, worst 1 % drop |",
              "|---|---|---|---|---|"]
    for r in rows:
        st = r["stability"]
        cells = [f"{100 * st[who][case]['equal']:.2f} / {100 * st[who][case]['miou']:.2f}" if case in st[who] else "-"
                 for who in ("reference", "fused") for case in ("renamed", "worst_drop")]
        lines.append(f"| {r['frame']} (as {r['renamed_as']}) | " + " | ".join(cells) + " |")
    if jitter:
        lines += ["", "| tolerance (px) | plane jitter: height (cm) | pitch (deg) | roll (deg) |", "|---|---|---|---|"]
        for tol, j in jitter.items():
            lines.append(f"| {tol} | {j['height_cm']:.2f} | {j['pitch_deg']:.3f} | {j['roll_deg']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=None, help="a bench_default_labels.py --work folder")
    parser.add_argument("--checkpoint", default=None, help="the network without --work (default: shipped)")
    parser.add_argument("--drops", type=int, default=4, help="draws of the 1 %% pixel drop per frame (the worst is reported)")
    parser.add_argument("--frames", default=",".join(KITTI_FRAMES), help="comma-separated frame names (default: all six)")
    parser.add_argument("--odometry", action="store_true", help="also the plane jitter on the odometry pairs")
    parser.add_argument("--figure", default=None, help="also draw every frame's painted leaves into this PNG")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    code = labels_digest()  # before the run: the code it imports
    print(f"labels code {code['all']} (benchmarks/labels_digest.py)", flush=True)
    rows, panels = [], []
    names = [n.strip() for n in args.frames.split(",") if n.strip()]
    unknown = [n for n in names if n not in KITTI_FRAMES]
    if unknown or not names:
        raise SystemExit(f"--frames {args.frames!r}: unknown frame(s) {unknown}; choose from {list(KITTI_FRAMES)}")
    for name in names:
        try:
            rows.append(score_frame(name, args.checkpoint, args.work, args.drops, figure=bool(args.figure)))
        except ShardError as err:  # a --work folder without this frame's finished run
            raise SystemExit(f"--work {args.work}: {err}; run bench_default_labels.py --work there first") from None
        panels += rows[-1].pop("panels", [])
        st = rows[-1]["stability"]
        print(f"{name}: " + ", ".join(f"{c} {100 * v:.1f}" for c, v in rows[-1]["miou"].items())
              + "; stable (equal %): " + ", ".join(f"{who} {case} {100 * st[who][case]['equal']:.2f}"
                                                  for who in st for case in ("renamed", "worst_drop") if case in st[who]),
              flush=True)
    mismatched = [r["frame"] for r in rows if r.get("matches_stored_run") is False]
    if mismatched:
        raise SystemExit(f"the in-process labels differ from the stored run on {mismatched}: the work folder "
                         "was labelled with other code or settings; run bench_default_labels.py again")
    jitter = odometry_jitter(args.checkpoint) if args.odometry else None
    print()
    print(tables(rows, jitter))
    report = {"work": str(args.work) if args.work else None, "rows": rows, "odometry_jitter": jitter,
              "drop": {"share": DROP_SHARE, "seed": DROP_SEED, "draws": args.drops}, "labels_code": code,
              "mean": {c: float(np.mean([r["miou"][c] for r in rows])) for c in rows[0]["miou"]}}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")
    if args.figure:
        save_png(args.figure, tile(panels, cols=len(panels) // len(rows)))
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
