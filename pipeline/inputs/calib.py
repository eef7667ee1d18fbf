"""KITTI calibration files: parsing `KEY: v1 v2 ...` text and turning projection matrices into a
`Calibration`.

KITTI writes every calibration (raw `calib_cam_to_cam.txt`, stereo 2015 `calib_cam_to_cam/<id>.txt`,
stereo 2012 and object `calib/<id>.txt`) as one key per line, a colon, then numbers.  Some keys hold
text (`calib_time: 09-Jan-2012 13:57:47`), so values are kept as strings and only the keys a reader
asks for are converted.  A file that holds only those keys is valid.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from labels.calibration import Calibration
from labels.errors import FrameError
from pipeline.inputs.rig_checks import rig_problem

__all__ = ["read_calib_file", "calib_matrix", "stereo_calibration", "format_calib_line"]


def read_calib_file(path: str | os.PathLike) -> dict[str, str]:
    """Key -> raw value text of a KITTI calibration file.

    Raises FrameError (naming the file) when it cannot be read or a non-empty line has no `key:`.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FrameError(f"{path}: calibration file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FrameError(f"{path}: cannot read calibration ({exc})") from None
    entries: dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise FrameError(f"{path}:{lineno}: malformed calibration line (expected 'KEY: values')")
        entries[key.strip()] = value.strip()
    return entries


def calib_matrix(entries: dict[str, str], key: str, path: str | os.PathLike, shape: tuple[int, ...]) -> np.ndarray:
    """The numbers of `key` as a float64 array of `shape` (e.g. (3, 4) for P_rect_02).

    Raises FrameError naming the file and key: missing key, non-numeric value, wrong count of numbers.
    """
    if key not in entries:
        raise FrameError(f"{path}: missing calibration key {key}")
    try:
        values = np.array([float(tok) for tok in entries[key].split()], dtype=np.float64)
    except ValueError:
        raise FrameError(f"{path}: calibration key {key} holds a non-numeric value") from None
    expected = int(np.prod(shape))
    if values.size != expected:
        raise FrameError(f"{path}: calibration key {key} has {values.size} numbers, expected {expected}")
    if not np.all(np.isfinite(values)):
        raise FrameError(f"{path}: calibration key {key} holds a non-finite number")
    return values.reshape(shape)


def stereo_calibration(
    path: str | os.PathLike,
    left_key: str,
    right_key: str,
    width: int,
    height: int,
    entries: dict[str, str] | None = None,
) -> Calibration:
    """Calibration of the left camera of a rectified pair from its two 3x4 projection matrices.

    fx, fy, cx, cy come from the left matrix; baseline (m) = (P_left[0,3] - P_right[0,3]) / fx, the
    KITTI convention (P[0,3] = -fx * camera x offset).  width, height: the image size in pixels.
    Raises FrameError naming the file on a bad key, a baseline that is not positive, a rig
    outside the plausible ranges of `pipeline.inputs.rig_checks` (e.g. a baseline of 5.4e-12 m), or a
    calibration not of a width x height image (its S_rect size or principal point).
    """
    if entries is None:
        entries = read_calib_file(path)
    p_left = calib_matrix(entries, left_key, path, (3, 4))
    p_right = calib_matrix(entries, right_key, path, (3, 4))
    fx, fy, cx, cy = p_left[0, 0], p_left[1, 1], p_left[0, 2], p_left[1, 2]
    if not (fx > 0 and fy > 0):
        raise FrameError(f"{path}: {left_key} focal length must be positive, got fx={fx}, fy={fy}")
    baseline = (p_left[0, 3] - p_right[0, 3]) / fx
    if not baseline > 0:
        raise FrameError(
            f"{path}: baseline from {left_key}/{right_key} is {baseline:.6g} m, must be positive"
        )
    problem = rig_problem(fx, fy, baseline, width, height)
    if problem is not None:
        raise FrameError(f"{path}: implausible stereo rig: {problem} (see pipeline/inputs/rig_checks.py)")
    _check_fits_image(path, entries, left_key, cx, cy, width, height)
    return Calibration(float(fx), float(fy), float(cx), float(cy), float(baseline), int(width), int(height))


def _check_fits_image(path: str | os.PathLike, entries: dict[str, str], left_key: str, cx: float, cy: float,
                      width: int, height: int) -> None:
    """FrameError naming the file when the calibration is not of this width x height image: the
    rectified size it records (`S_rect_02` beside `P_rect_02`, where present) differs, or the
    principal point lies outside the image.  Such a calibration (1242x375 for 320x96 images) puts
    the horizon and the road's rows in the wrong place: every frame would silently fall back to
    the rig prior with no ground, and still be labelled."""
    size_key = left_key.replace("P_rect_", "S_rect_") if left_key.startswith("P_rect_") else None
    if size_key is not None and size_key in entries:
        sw, sh = calib_matrix(entries, size_key, path, (2,))
        if (round(sw), round(sh)) != (width, height):
            raise FrameError(f"{path}: {size_key} says the images are {sw:g}x{sh:g}, the image is {width}x{height}: "
                             "this calibration is not of these images (resized or cropped after calibration?)")
    if not (0 <= cx < width and 0 <= cy < height):
        raise FrameError(f"{path}: {left_key} principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} "
                         "image: this calibration is not of these images (resized or cropped after calibration?)")


def format_calib_line(key: str, values: np.ndarray, digits: int = 6) -> str:
    """One `KEY: v v v` line in KITTI's number format (`%e`; the official files use 6 digits)."""
    return f"{key}: " + " ".join(f"{v:.{digits}e}" for v in np.asarray(values, dtype=np.float64).ravel())
