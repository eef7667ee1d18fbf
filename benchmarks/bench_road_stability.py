"""GT-free: how much the road under the camera moves from frame to frame, the road surface against the old RANSAC plane.

On the 108 consecutive pairs of a real KITTI raw drive (../shared/realdata/kitti-raw-2011_09_26_drive_0001-SOFT,
10 Hz, a residential street) the car's height over the road and its pitch hardly change in 0.1 s, so what the
road fit's height and pitch change from one frame to the next is mostly the fit's own noise.  Per frame: the
fused depth (`--checkpoint`, default the shipped network), cropped as the labels stage crops it
(`bench_label_ceiling.label_input`), the fit on the pixels `labels.segment.segment_depth` fits on (valid,
finite, sigma within disparity_tolerance), and two road models:

- `surface`: the road surface of issue 30 (`labels.road_fit.fit_road`, deterministic);
- `ransac`: the pre-issue-30 RANSAC plane (`benchmarks/legacy_ransac.py`), seeded as it was by
  `frame_seed(frame_id)`.

Both are read through a plane (n, d) (the surface's least-squares plane, `RoadSurface.plane`): plane
height = -d [cm] (the camera's distance to the plane), pitch = atan2(n_z, n_y), roll = atan2(n_x, n_y)
[deg]; and through the road's height Y below the camera's optical axis (X = 0) [cm] at Z = 0 (under the
camera: `RoadSurface.camera_height`, the profile extended to the camera; for the plane -d / n_y) and at
10 m and 20 m ahead (for the surface its profile, for the plane the plane).  Per quantity: the root mean square of the change between consecutive
frames, and its largest change; per model the share of frames that fell back (surface: to the search's
plane or the rig prior; ransac: to the prior), and the fit's median thread CPU time.

    python benchmarks/bench_road_stability.py [ROOT] [--cache DIR] [--checkpoint CKPT] [--out JSON]

`--cache DIR`: the segmenter's inputs as DIR/NNN.pkl (dict depth, valid, sigma, calib, and the frame's
`frame_id` or its old RANSAC `seed`); frames found there are read, the missing ones computed and written.
Prints a table and writes benchmarks/out/road_stability.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.road import SOURCE_NAMES, RoadSurface
from labels.road_fit import fit_road
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.registry import BACKEND_SPECS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from labels_digest import labels_digest  # noqa: E402
from legacy_ransac import FITTED, RansacConfig, RansacPlane, fit_ransac_plane, frame_seed  # noqa: E402
from real_frames import REALDATA  # noqa: E402

RAW_ROOT = REALDATA / "kitti-raw-2011_09_26_drive_0001-SOFT"
OUT = Path(__file__).resolve().parent / "out" / "road_stability.json"
AHEAD = (10.0, 20.0)  # metres ahead at which the road's height is tracked
QUANTITIES = ("height_cm", "pitch_deg", "roll_deg", "camera_height_cm", "at_10m_cm", "at_20m_cm")
MODELS = ("surface", "ransac")


@dataclass(frozen=True)
class RoadInput:
    """What the road fit of one frame reads: (H, W) float32 depth Z [m], bool valid, float32 sigma
    [px] or None, the cropped calibration, and the old RANSAC seed (frame_seed of the frame id)."""

    depth: np.ndarray
    valid: np.ndarray
    sigma: np.ndarray | None
    calib: Calibration
    seed: int


def fit_pixels(x: RoadInput, config: LabelConfig) -> np.ndarray:
    """(H, W) bool: the pixels segment_depth fits the road on (valid, finite, sigma within tolerance)."""
    on = x.valid & np.isfinite(x.depth)
    return on if x.sigma is None else on & (x.sigma <= config.disparity_tolerance)


def plane_angles(plane: np.ndarray) -> dict[str, float]:
    """Height -d [cm], pitch atan2(n_z, n_y) and roll atan2(n_x, n_y) [deg] of a plane (n_x, n_y, n_z, d)."""
    return {"height_cm": float(-plane[3] * 100), "pitch_deg": float(math.degrees(math.atan2(plane[2], plane[1]))),
            "roll_deg": float(math.degrees(math.atan2(plane[0], plane[1])))}


def surface_row(road: RoadSurface) -> dict:
    """One frame's surface: the plane quantities, the profile's height at AHEAD [cm], its source."""
    z = np.array(AHEAD)
    ahead = road.road_y(np.zeros_like(z), z) * 100
    return {**plane_angles(road.plane), **{f"at_{a:g}m_cm": float(h) for a, h in zip(AHEAD, ahead)},
            "camera_height_cm": road.camera_height * 100, "source": SOURCE_NAMES[road.source]}


def ransac_row(fit: RansacPlane) -> dict:
    """One frame's RANSAC plane: the plane quantities, its height at AHEAD [cm] (Y on the plane at
    X = 0: -(d + n_z Z) / n_y), its source."""
    nx, ny, nz, d = fit.plane
    return {**plane_angles(fit.plane), **{f"at_{a:g}m_cm": float(-(d + nz * a) / ny * 100) for a in AHEAD},
            "camera_height_cm": float(-d / ny * 100), "source": "plane" if fit.source == FITTED else "prior"}


def track(inputs, config: LabelConfig) -> dict[str, list[dict]]:
    """Per model, one row per frame of `inputs` (an iterable of RoadInput, in drive order), with the
    fit's thread CPU time [ms]."""
    ransac_cfg = RansacConfig(camera_height=config.camera_height, disparity_tolerance=config.disparity_tolerance)
    rows: dict[str, list[dict]] = {m: [] for m in MODELS}
    for x in inputs:
        on = fit_pixels(x, config)
        t0 = time.thread_time()
        road = fit_road(x.depth, on, x.calib, config)
        t1 = time.thread_time()
        plane = fit_ransac_plane(x.depth, on, x.calib, ransac_cfg, x.seed)
        t2 = time.thread_time()
        rows["surface"].append({**surface_row(road), "fit_ms": (t1 - t0) * 1000})
        rows["ransac"].append({**ransac_row(plane), "fit_ms": (t2 - t1) * 1000})
    return rows


def stability(rows: list[dict]) -> dict:
    """Frame-to-frame change of one model's rows: per quantity the RMS and the largest |change|, the
    share of frames per source, and the median fit time [ms]."""
    out: dict = {"frames": len(rows)}
    for q in QUANTITIES:
        step = np.diff([r[q] for r in rows])
        out[q] = {"rms": float(np.sqrt(np.mean(step ** 2))) if len(step) else float("nan"),
                  "max": float(np.max(np.abs(step))) if len(step) else float("nan")}
    sources = [r["source"] for r in rows]
    out["sources"] = {s: sources.count(s) / len(rows) for s in sorted(set(sources))}
    out["fit_ms"] = float(np.median([r["fit_ms"] for r in rows]))
    return out


def table(summary: dict[str, dict]) -> str:
    names = {"height_cm": "plane height (cm)", "pitch_deg": "pitch (deg)", "roll_deg": "roll (deg)",
             "camera_height_cm": "road under the camera (cm)", "at_10m_cm": "road at 10 m (cm)",
             "at_20m_cm": "road at 20 m (cm)"}
    lines = ["| frame-to-frame change, RMS / largest | " + " | ".join(names[q] for q in QUANTITIES)
             + " | frames by source | fit ms (median) |", "|---|" + "---|" * (len(QUANTITIES) + 2)]
    for model, s in summary.items():
        cells = [f"{s[q]['rms']:.3f} / {s[q]['max']:.3f}" for q in QUANTITIES]
        falls = ", ".join(f"{k} {100 * v:.0f} %" for k, v in s["sources"].items())
        lines.append(f"| {model} ({s['frames']} frames) | " + " | ".join(cells) + f" | {falls} | {s['fit_ms']:.1f} |")
    return "\n".join(lines)


# --- inputs: the fused depth of each frame, or a cache of it --------------------------------------

def read_cached(path: Path) -> RoadInput:
    """A cache file's RoadInput; SystemExit naming the file when it is not one."""
    try:
        with open(path, "rb") as f:
            d = pickle.load(f)
        seed = frame_seed(d["frame_id"]) if "frame_id" in d else int(d["seed"])
        return RoadInput(d["depth"], d["valid"], d["sigma"], d["calib"], seed)
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, TypeError, ValueError) as err:
        raise SystemExit(f"{path}: not a road-input cache file ({type(err).__name__}: {err})") from None


def write_cached(path: Path, x: RoadInput, frame_id: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        pickle.dump({"depth": x.depth, "valid": x.valid, "sigma": x.sigma, "calib": x.calib, "seed": x.seed,
                     "frame_id": frame_id, "image": None}, f)
    os.replace(tmp, path)


def drive_inputs(root: Path, cache: Path | None, checkpoint: str | None, config: LabelConfig):
    """Yield each frame's RoadInput in manifest order (the cache's where it has one)."""
    from bench_label_ceiling import label_input  # the labels stage's crop; imports the backends
    from pipeline.inputs.manifest import manifest_or_root

    manifest = manifest_or_root(root)
    backend = None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
    for i, frame_id in enumerate(manifest.frame_ids):
        path = None if cache is None else cache / f"{i:03d}.pkl"
        if path is not None and path.exists():
            x = read_cached(path)
            if x.seed != frame_seed(frame_id):
                raise SystemExit(f"{path}: cached for another frame than {frame_id} of {root}")
            yield x
            continue
        if backend is None:
            from pipeline.depth.backends import make_backend
            backend = make_backend("fused", checkpoint, "cpu")
        frame = manifest.load_frame(i)
        li = label_input(frame, backend(frame), config)
        x = RoadInput(li.depth, li.valid, li.sigma, li.calib, frame_seed(frame.frame_id))
        if path is not None:
            write_cached(path, x, frame.frame_id)
        yield x


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", default=str(RAW_ROOT), help="KITTI root or manifest of consecutive pairs")
    parser.add_argument("--cache", type=Path, default=None, help="read / write the segmenter inputs here (NNN.pkl)")
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint of the fused depth (default: shipped)")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args(argv)
    code = labels_digest()  # before the run: the code it imports
    print(f"labels code {code['all']} (benchmarks/labels_digest.py)", flush=True)
    config = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)
    rows = track(drive_inputs(Path(args.root), args.cache, args.checkpoint, config), config)
    summary = {m: stability(r) for m, r in rows.items()}
    print(table(summary))
    report = {"root": str(args.root), "checkpoint": args.checkpoint, "config": config.to_dict(), "labels_code": code,
              "summary": summary, "frames": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
