"""KITTI roots in each official layout: detection, scanning into frame records, loading frames.

Layouts (paths relative to the root; `<sub>` is `training` or `testing`):

    raw         <date>/<date>_drive_<NNNN>_sync/image_02|image_03/data/<10 digits>.png
                calibration <date>/calib_cam_to_cam.txt (P_rect_02, P_rect_03)
                optional GT <drive>/proj_depth/groundtruth/image_02/<frame>.png (KITTI depth, m * 256)
    stereo2015  <sub>/image_2|image_3/<6 digits>_10.png, calibration <sub>/calib_cam_to_cam/<id>.txt
                (P_rect_02, P_rect_03), GT <sub>/disp_occ_0 (else disp_noc_0)/<id>_10.png
    stereo2012  <sub>/colored_0|colored_1/<6 digits>_10.png, calibration <sub>/calib/<id>.txt (P0, P1:
                the colour images are rectified onto the grey cameras 0/1, whose GT they share),
                GT <sub>/disp_occ (else disp_noc)/<id>_10.png
    object      <sub>/image_2|image_3/<6 digits>.png, calibration <sub>/calib/<id>.txt (P2, P3), no GT
    odometry    [dataset/][sequences/]<NN>/image_2|image_3/<6 digits>.png, calibration <NN>/calib.txt
                (P2, P3), no GT; the root may be the folder holding dataset/, dataset/ or sequences/
                (details in pipeline.inputs.odometry)

Images may be `.png` or `.jpg`/`.jpeg` (KITTI raw converted to JPEG as monodepth2 does; the PNG is
read where a frame has both); GT maps are PNG.  Image files the scan does not take (another format,
a name outside the layout's pattern, a raw date or drive folder outside its pattern, a raw drive
under a date folder its name does not carry) are counted with the reason (`ScanResult.ignored`).

Only this module (with pipeline.inputs.odometry and pipeline.inputs.frame_files) knows these paths;
everything else receives `FrameRecord`s and `StereoFrame`s.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from tqdm import tqdm

from labels.calibration import Calibration
from labels.errors import FrameError
from pipeline.inputs.calib import read_calib_file, stereo_calibration
from pipeline.base.errors import PipelineError
from pipeline.inputs.frame_files import READ_SUFFIXES, IgnoredFiles, list_names, stereo_pairs
from pipeline.base.frames import StereoFrame
from pipeline.inputs.odometry import ODOMETRY_KEYS, is_sequence_folder, odometry_candidates, sequences_prefix
from pipeline.base.pngio import image_size, png_size, read_rgb, read_uint16_scaled

__all__ = [
    "LAYOUTS", "LayoutError", "FrameRecord", "ScanResult", "detect_layout", "scan", "scan_root", "load_frame",
    "resolve_inside",
    "RAW_DATE", "RAW_DRIVE",
]

LAYOUTS = ("raw", "stereo2015", "stereo2012", "object", "odometry")
RAW_DATE = re.compile(r"^\d{4}_\d{2}_\d{2}$")
RAW_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_\d{4}_sync$")
_RAW_FRAME = re.compile(r"^\d{10}$")
_SUBSETS = ("training", "testing")


class LayoutError(PipelineError, ValueError):
    """A root that is missing or in no known KITTI layout (message names the root and the cause)."""


@dataclass(frozen=True)
class LayoutSpec:
    """Where one benchmark layout keeps its files, relative to `<sub>`."""

    left: str
    right: str
    pattern: re.Pattern  # a frame's file name without its suffix; group 1 is the frame id
    what: str  # the pattern in words, for the reason a file is not read
    calib_dir: str
    calib_keys: tuple[str, str]
    gt_dirs: tuple[str, ...]
    other: re.Pattern | None = None  # image names of the layout that are not its stereo frames


# stereo 2015/2012 ship the frames before and after the GT one (<id>_00.._20) in the same folders
_MULTIVIEW = re.compile(r"^\d{6}_\d{2}$")
_MULTIVIEW_WHY = "multi-view frames other than <id>_10 are not read (GT is for _10)"


_BENCHMARKS = {
    "stereo2015": LayoutSpec("image_2", "image_3", re.compile(r"^(\d{6})_10$"), "<6 digits>_10", "calib_cam_to_cam",
                             ("P_rect_02", "P_rect_03"), ("disp_occ_0", "disp_noc_0"), _MULTIVIEW),
    "stereo2012": LayoutSpec("colored_0", "colored_1", re.compile(r"^(\d{6})_10$"), "<6 digits>_10", "calib",
                             ("P0", "P1"), ("disp_occ", "disp_noc"), _MULTIVIEW),
    "object": LayoutSpec("image_2", "image_3", re.compile(r"^(\d{6})$"), "<6 digits>", "calib", ("P2", "P3"), ()),
}
_RAW_KEYS = ("P_rect_02", "P_rect_03")
# layout -> the (left, right) projection-matrix keys of its calibration files
_CALIB_KEYS = {"raw": _RAW_KEYS, "odometry": ODOMETRY_KEYS, **{k: v.calib_keys for k, v in _BENCHMARKS.items()}}


@dataclass(frozen=True)
class FrameRecord:
    """One stereo frame found in a root: ids, paths relative to the root ('' = none), size, intrinsics.

    `subset` is training/testing for the benchmark layouts ('' for raw and odometry); `drive` is the
    raw drive folder, the odometry sequence folder (`00`) or, for benchmark frames, the frame id;
    `side` 'l' or 'r' picks the reference camera (`r`: load_frame mirrors the pair so the right camera becomes the left one).
    """

    frame_id: str
    layout: str
    date: str
    drive: str
    frame: str
    subset: str
    left: str
    right: str
    calib: str
    gt: str
    width: int
    height: int
    fx: float
    baseline: float
    side: str = "l"

    @property
    def has_gt(self) -> bool:
        return bool(self.gt)

    @property
    def folder(self) -> str:
        """The first field of a monodepth2 split-file line: `<date>/<drive>` for raw, the sequence as a
        bare integer for odometry (monodepth2's odometry splits write `9 0 l`), else the subset."""
        if self.layout == "raw":
            return f"{self.date}/{self.drive}"
        return str(int(self.drive)) if self.layout == "odometry" else self.subset

    def as_row(self) -> dict[str, Any]:
        row = asdict(self)
        row["has_gt"] = self.has_gt
        return row


def detect_layout(root: str | os.PathLike) -> str:
    """The layout of a KITTI root, one of LAYOUTS; LayoutError names the root and what was expected."""
    root = Path(root)
    if not root.exists():
        raise LayoutError(f"{root}: KITTI root does not exist")
    if not root.is_dir():
        raise LayoutError(f"{root}: KITTI root is not a directory")
    for date_dir in _children(root):
        if RAW_DATE.match(date_dir.name) and any(RAW_DRIVE.match(d.name) for d in _children(date_dir)):
            return "raw"
    for sub in (root / s for s in _SUBSETS):
        if (sub / "colored_0").is_dir():
            return "stereo2012"
        if (sub / "image_2").is_dir():
            stems = [os.path.splitext(n)[0] for n in list_names(sub / "image_2")
                     if os.path.splitext(n)[1].lower() in READ_SUFFIXES]
            if any(_BENCHMARKS["stereo2015"].pattern.match(n) for n in stems):
                return "stereo2015"
            if any(_BENCHMARKS["object"].pattern.match(n) for n in stems):
                return "object"
    if sequences_prefix(root) is not None:
        return "odometry"
    if is_sequence_folder(root):
        raise LayoutError(f"{root}: is one odometry sequence folder; pass its parent {root.parent} "
                          "(the sequences/ folder) as the KITTI root")
    if RAW_DATE.match(root.name) and any(RAW_DRIVE.match(d.name) for d in _children(root)):
        raise LayoutError(f"{root}: is a raw date folder; pass its parent {root.parent} as the KITTI root")
    if root.name in _SUBSETS or (root / "image_2").is_dir() or (root / "colored_0").is_dir():
        raise LayoutError(f"{root}: looks like a benchmark subset folder; pass the folder that holds "
                          "training/ (and testing/) as the KITTI root")
    raise LayoutError(
        f"{root}: unknown KITTI layout (expected <date>/<date>_drive_NNNN_sync/ for raw, or "
        "training|testing/ with image_2 (stereo 2015, object) or colored_0 (stereo 2012), or "
        "[dataset/]sequences/NN/image_2 for odometry)"
    )


@dataclass(frozen=True)
class ScanResult:
    """What a scan found: records (sorted by frame id), skipped frames as (path, reason), and the image
    files it did not take as rows {"reason", "count", "example"} (pipeline.inputs.frame_files.IgnoredFiles)."""

    records: list[FrameRecord]
    skipped: list[tuple[str, str]]
    ignored: list[dict]


def scan(root: str | os.PathLike, decode: bool = False) -> tuple[list[FrameRecord], list[tuple[str, str]]]:
    """Every stereo frame of a root, sorted by frame id, and every frame skipped, as (path, reason)
    (scan_root without the count of files not taken)."""
    result = scan_root(root, decode)
    return result.records, result.skipped


def scan_root(root: str | os.PathLike, decode: bool = False, progress: bool = False) -> ScanResult:
    """Every stereo frame of a root, the frames skipped and the image files not taken.

    Files are checked without decoding (PNG or JPEG header and end, sizes, calibration), or with
    `decode` also fully decoded (slow; catches corrupt data inside an intact file).  A bad frame is
    skipped with its reason, never dropped silently.  Raises LayoutError for a bad root.
    `progress`: show "scanning ROOT: n/N frames" on stderr while checking, when stderr is a terminal
    (the checks take about 50 s on the raw release; a log or a pipe gets nothing).
    """
    root = Path(root)
    layout = detect_layout(root)
    skipped: list[tuple[str, str]] = []
    ignored = IgnoredFiles()
    # disable=None: tqdm shows the line only on a terminal
    with tqdm(desc=f"scanning {root}", unit=" frames", disable=None if progress else True, leave=False) as bar:
        if layout == "raw":
            candidates = _raw_candidates(root, ignored)
        elif layout == "odometry":
            # whole sequences skipped for a bad calib.txt
            candidates, skipped = odometry_candidates(root, ignored)
        else:
            candidates = _benchmark_candidates(root, layout, ignored)
        bar.reset(total=len(candidates))
        records = []
        calib_cache: dict[str, dict[str, str] | FrameError] = {}
        for cand in candidates:
            try:
                record = _check_candidate(root, cand, calib_cache)
                if decode:
                    load_frame(root, record)
                records.append(record)
            except FrameError as exc:
                skipped.append((cand["left"], str(exc)))
            bar.update(1)
    records.sort(key=lambda r: r.frame_id)
    return ScanResult(records, skipped, ignored.rows())


def load_frame(root: str | os.PathLike, record: FrameRecord | Mapping[str, Any]) -> StereoFrame:
    """Decode one frame (a FrameRecord or a manifest row) into a StereoFrame; raises FrameError.

    GT: benchmark layouts read the disparity PNG; raw reads the KITTI depth PNG and converts it to
    disparity fx * baseline / depth.  Side 'r' mirrors both images and swaps them (then no GT).
    """
    root = Path(root)
    rec = record.as_row() if isinstance(record, FrameRecord) else dict(record)
    left = read_rgb(resolve_inside(root, rec["left"]))
    right = read_rgb(resolve_inside(root, rec["right"]))
    if left.shape != right.shape:
        raise FrameError(f"{root / rec['right']}: size {right.shape[1]}x{right.shape[0]} differs from "
                         f"left image {left.shape[1]}x{left.shape[0]}")
    height, width = left.shape[:2]
    calib = _calibration(resolve_inside(root, rec["calib"]), rec["layout"], width, height)
    gt = None
    gt_rel = rec.get("gt") or ""
    if isinstance(gt_rel, float):  # pandas reads an empty cell as NaN when not told otherwise
        gt_rel = ""
    if gt_rel:
        gt_path = resolve_inside(root, gt_rel)
        gt = read_uint16_scaled(gt_path)
        if gt.shape != (height, width):
            raise FrameError(f"{gt_path}: GT size {gt.shape[1]}x{gt.shape[0]} differs from image {width}x{height}")
        if rec["layout"] == "raw":  # KITTI depth PNG (m) -> disparity (px)
            gt = np.where(gt > 0, calib.fx * calib.baseline / np.maximum(gt, 1e-6), 0).astype(np.float32)
    if rec.get("side", "l") == "r":
        left, right = np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1])
        calib = Calibration(calib.fx, calib.fy, width - 1 - calib.cx, calib.cy, calib.baseline, width, height)
        gt = None
    return StereoFrame(
        frame_id=str(rec["frame_id"]), layout=str(rec["layout"]), left=left, right=right, calib=calib,
        gt_disparity=gt, date=str(rec.get("date", "")), drive=str(rec.get("drive", "")),
        frame=str(rec.get("frame", "")),
    )


def resolve_inside(root: Path, rel: str) -> Path:
    """root / rel, refusing (FrameError) an absolute path or one that escapes the root.

    The check is lexical ('..' after normalisation), not through symlinks: a KITTI root whose
    folders are symlinks to another disk is common and fine."""
    rel = str(rel)
    if not rel or os.path.isabs(rel):
        raise FrameError(f"{rel!r}: path must be relative to the KITTI root {root}")
    norm = os.path.normpath(rel)
    if norm == ".." or norm.startswith(".." + os.sep):
        raise FrameError(f"{rel}: path escapes the KITTI root {root}")
    return Path(root) / norm


def _children(path: Path) -> list[Path]:
    try:
        return sorted(p for p in path.iterdir() if p.is_dir())
    except OSError:
        return []


def _calibration(path: Path, layout: str, width: int, height: int) -> Calibration:
    keys = _CALIB_KEYS[layout]
    return stereo_calibration(path, keys[0], keys[1], width, height)


_RAW_NOT_DATE = "date folder name is not <YYYY>_<MM>_<DD>"
_RAW_NOT_DRIVE = "drive folder name is not <date>_drive_<4 digits>_sync"
_RAW_OTHER_DATE = ("drive folder under a date folder its name does not carry (a copied drive, or a date folder "
                   "reached twice through a link: its frame ids would repeat)")


def _count_unread_frames(root: Path, drive_dir: Path, reason: str, ignored: IgnoredFiles) -> None:
    """Count the image files of a raw drive folder the scan does not read (under `reason`)."""
    for camera in ("image_02", "image_03"):
        folder = drive_dir / camera / "data"
        rel = folder.relative_to(root).as_posix()
        for name in list_names(folder):
            if os.path.splitext(name)[1].lower() in READ_SUFFIXES:
                ignored.add(reason, f"{rel}/{name}")


def _raw_candidates(root: Path, ignored: IgnoredFiles) -> list[dict[str, str]]:
    """Candidate frames of every `<date>/<date>_drive_NNNN_sync` folder.  A frame id is the drive
    folder's name and the frame's, so a drive is read only under the date folder its name carries:
    a copy under another date, or a date folder that links to another, would repeat every id.  The
    frames of such folders, and of folders outside the patterns, are counted in `ignored`."""
    out = []
    for date_dir in _children(root):
        if not RAW_DATE.match(date_dir.name):
            for drive_dir in _children(date_dir):
                _count_unread_frames(root, drive_dir, _RAW_NOT_DATE, ignored)
            continue
        for drive_dir in _children(date_dir):
            match = RAW_DRIVE.match(drive_dir.name)
            if not match or match.group(1) != date_dir.name:
                _count_unread_frames(root, drive_dir, _RAW_OTHER_DATE if match else _RAW_NOT_DRIVE, ignored)
                continue
            drive_rel = f"{date_dir.name}/{drive_dir.name}"
            pairs = stereo_pairs(root, f"{drive_rel}/image_02/data", f"{drive_rel}/image_03/data",
                                 _RAW_FRAME, "<10 digits>", ignored)
            for frame, left, right in pairs:
                gt = f"{drive_rel}/proj_depth/groundtruth/image_02/{frame}.png"
                out.append(dict(
                    layout="raw", date=date_dir.name, drive=drive_dir.name, frame=frame, subset="",
                    frame_id=f"{drive_dir.name}_{frame}", left=left, right=right,
                    calib=f"{date_dir.name}/calib_cam_to_cam.txt", gt=gt if (root / gt).is_file() else "",
                ))
    return out


def _benchmark_candidates(root: Path, layout: str, ignored: IgnoredFiles) -> list[dict[str, str]]:
    spec = _BENCHMARKS[layout]
    out = []
    for subset in _SUBSETS:
        if not (root / subset / spec.left).is_dir():
            continue
        pairs = stereo_pairs(root, f"{subset}/{spec.left}", f"{subset}/{spec.right}", spec.pattern, spec.what,
                             ignored, spec.other, _MULTIVIEW_WHY)
        for base, left, right in pairs:
            idx = spec.pattern.match(base).group(1)
            gt_name = f"{base}.png"
            gt = next((f"{subset}/{d}/{gt_name}" for d in spec.gt_dirs if (root / subset / d / gt_name).is_file()), "")
            frame_id = f"{layout}_{subset}_{idx}"
            out.append(dict(
                layout=layout, date="", drive=frame_id, frame=idx, subset=subset, frame_id=frame_id,
                left=left, right=right, calib=f"{subset}/{spec.calib_dir}/{idx}.txt", gt=gt,
            ))
    return out


def _check_candidate(root: Path, cand: dict[str, str], calib_cache: dict) -> FrameRecord:
    """Validate one candidate without decoding images; FrameError names the offending file."""
    left_w, left_h = image_size(root / cand["left"])
    right_path = root / cand["right"]
    if not right_path.is_file():
        raise FrameError(f"{right_path}: right image missing")
    right_w, right_h = image_size(right_path)
    if (right_w, right_h) != (left_w, left_h):
        raise FrameError(f"{right_path}: size {right_w}x{right_h} differs from left image {left_w}x{left_h}")
    if cand["gt"]:
        gt_w, gt_h = png_size(root / cand["gt"])
        if (gt_w, gt_h) != (left_w, left_h):
            raise FrameError(f"{root / cand['gt']}: GT size {gt_w}x{gt_h} differs from image {left_w}x{left_h}")
    calib_path = root / cand["calib"]
    entries = calib_cache.get(cand["calib"])
    if entries is None:
        try:
            entries = read_calib_file(calib_path)
        except FrameError as exc:
            entries = exc
        calib_cache[cand["calib"]] = entries
    if isinstance(entries, FrameError):
        raise entries
    keys = _CALIB_KEYS[cand["layout"]]
    calib = stereo_calibration(calib_path, keys[0], keys[1], left_w, left_h, entries=entries)
    return FrameRecord(width=left_w, height=left_h, fx=calib.fx, baseline=calib.baseline, **cand)
