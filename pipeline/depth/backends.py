"""Depth backends behind one interface (CONTRACTS section 4).

    backend = make_backend("sgbm")            # or "stereonet" / "fused" with checkpoint=..., or "gt"
    result = backend(frame)                   # DepthResult: disparity px, valid, depth m

Every backend maps a rectified StereoFrame to disparity of the left view, a validity mask and
metric depth Z = fx * baseline / d (0 where invalid), whatever the image size.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
import torch

from pipeline.base.devices import resolve_device
from pipeline.base.frames import StereoFrame
from pipeline.base.io_utils import sha256_file
from pipeline.depth.checkpoint import load_model
from pipeline.depth.registry import BACKEND_SPECS, backend_names
from pipeline.depth.shipped import default_checkpoint
from stereonet.confidence import TERMS, ConfidenceConfig, confidence_terms, frame_confidence
from stereonet.errors import BackendError
from stereonet.evaluate import fill_invalid
from stereonet.fusion import FusionConfig, fused_disparity, network_answered
from stereonet.model import fast_cpu_inference
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_both_views
from stereonet.uncertainty import UncertaintyConfig, disparity_sigma, edge_spread, frame_sigma_model, lr_inconsistency

__all__ = [
    "DepthResult", "BackendError", "BACKENDS", "make_backend", "depth_from_disparity",
    "StereoNetBackend", "SgbmBackend", "GtBackend", "FusedBackend",
]


@dataclass(frozen=True)
class DepthResult:
    """disparity: (H, W) float32 px of the left view (0 where invalid); valid: (H, W) bool;
    depth: (H, W) float32 metres along the optical axis, 0 where invalid; uncertainty: None (the
    backend does not know), or (H, W) float32 disparity sigma px, 0 where the backend is as precise
    as stereo is assumed to be, inf where its value is a fill (see labels.uncertain); confidence:
    None, or the frame's depth confidence without GT {"confidence": float in [0, 1], "terms":
    {name: share}} (stereonet.confidence; the `gt` backend: 1.0 and no terms)."""

    disparity: np.ndarray
    valid: np.ndarray
    depth: np.ndarray
    uncertainty: np.ndarray | None = None
    confidence: dict[str, Any] | None = None


def frame_confidence_of(frame: StereoFrame, disparity: np.ndarray, valid: np.ndarray, trusted: np.ndarray,
                        cfg: ConfidenceConfig, sgbm: np.ndarray | None = None, net: np.ndarray | None = None,
                        net_right: np.ndarray | None = None, row_filled: bool = False) -> dict[str, Any]:
    """{"confidence", "terms"} of one backend's disparity on `frame` (trusted: SGBM's left-right
    consistent pixels; sgbm, net, net_right: SGBM's and the network's disparities for the network
    terms, None for a backend without a network; row_filled: `disparity` is SGBM's trusted matches
    row-filled, the sgbm backend's, which adds `fill_consistency`); the terms rounded to 6 digits,
    as the shards store them."""
    terms = confidence_terms(frame.left, frame.right, disparity, valid, trusted, cfg, sgbm, net, net_right, row_filled)
    return {"confidence": round(frame_confidence(terms, cfg), 6), "terms": {k: round(v, 6) for k, v in terms.items()}}


def depth_from_disparity(disparity: np.ndarray, valid: np.ndarray, fx: float, baseline: float) -> DepthResult:
    """Z = fx * baseline / d on valid pixels with d > 0; disparity and depth set to 0 elsewhere."""
    if not (fx > 0 and baseline > 0):
        raise BackendError(f"depth needs positive fx and baseline, got fx={fx}, baseline={baseline}")
    valid = valid & (disparity > 0) & np.isfinite(disparity)
    disp = np.where(valid, disparity, 0).astype(np.float32)
    depth = np.zeros_like(disp)
    depth[valid] = (fx * baseline) / disp[valid]
    return DepthResult(disp, valid, depth)


def _check_frame(frame: StereoFrame) -> None:
    # StereoFrame validates itself at construction; this catches frames mutated or built by hand.
    if frame.left.shape != frame.right.shape:
        raise BackendError(f"{frame.frame_id}: left/right size mismatch {frame.left.shape} vs {frame.right.shape}")
    if not frame.calib.baseline > 0:
        raise BackendError(f"{frame.frame_id}: baseline must be positive, got {frame.calib.baseline}")


class StereoNetBackend:
    """The self-supervised network, rebuilt from a checkpoint file.

    Pixels whose match would lie left of the right image (x - d < 0) are invalid: the right camera
    saw nothing there, so the network's value is a guess.
    """

    name = "stereonet"

    def __init__(self, checkpoint: str | os.PathLike, device: str | None = None,
                 confidence: ConfidenceConfig | None = None) -> None:
        self.device = resolve_device(device)
        self.checkpoint = Path(checkpoint)
        self.model, payload = load_model(self.checkpoint, self.device)
        if self.device.type == "cpu":  # the same function, faster on CPU (values within float rounding)
            fast_cpu_inference(self.model)
        self._sha256 = sha256_file(self.checkpoint)
        self._step = int(payload.get("step", -1))
        self.confidence = confidence or ConfidenceConfig()
        self._sgbm = SgbmConfig()  # the confidence's SGBM density term

    def config(self) -> dict[str, Any]:
        return {"backend": self.name, "checkpoint": str(self.checkpoint), "checkpoint_sha256": self._sha256,
                "step": self._step, "model_config": self.model.cfg.to_dict(),
                "confidence": self.confidence.to_dict(row_filled=False)}

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB pair -> (H, W) float32 disparity px."""
        to_t = lambda a: torch.from_numpy(a).to(self.device).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
        with torch.inference_mode():
            disp = self.model.predict(to_t(left), to_t(right))
        return disp[0, 0].float().cpu().numpy()

    def right_disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB pair -> (H, W) float32 disparity px of the right view: mirrored, the
        pair (right, left) is an ordinary left-right pair (the network trains on mirrored pairs too)."""
        mirror = lambda a: np.ascontiguousarray(a[:, ::-1])  # noqa: E731
        return mirror(self.disparity(mirror(right), mirror(left)))

    def predict(self, frame: StereoFrame, disparity: np.ndarray | None = None) -> DepthResult:
        """The network's depth alone (no confidence), valid where it answered (`network_answered`);
        disparity: this frame's `disparity()` when the caller already has it (None: computed here)."""
        _check_frame(frame)
        disp = self.disparity(frame.left, frame.right) if disparity is None else disparity
        return depth_from_disparity(disp, network_answered(disp), frame.calib.fx, frame.calib.baseline)

    def __call__(self, frame: StereoFrame) -> DepthResult:
        """The network's depth and its frame confidence (which costs one SGBM pass for its density and
        agreement terms, and a mirrored network pass when `net_lr` is weighted)."""
        result = self.predict(frame)
        d_l, d_r = sgbm_both_views(frame.left, frame.right, self._sgbm)
        trusted = lr_check(d_l, d_r, self._sgbm.lr_tolerance)
        net_right = (self.right_disparity(frame.left, frame.right)
                     if self.confidence.weights[TERMS.index("net_lr")] > 0 else None)
        return replace(result, confidence=frame_confidence_of(frame, result.disparity, result.valid, trusted,
                                                              self.confidence, d_l, result.disparity, net_right))


class SgbmBackend:
    """OpenCV StereoSGBM (3-way) with a left-right consistency check (see stereonet.sgbm)."""

    name = "sgbm"

    def __init__(self, cfg: SgbmConfig | None = None, confidence: ConfidenceConfig | None = None) -> None:
        self.cfg = cfg or SgbmConfig()
        self.confidence = confidence or ConfidenceConfig()

    def config(self) -> dict[str, Any]:
        return {"backend": self.name, **self.cfg.to_dict(), "confidence": self.confidence.to_dict()}

    def __call__(self, frame: StereoFrame) -> DepthResult:
        _check_frame(frame)
        d_l, d_r = sgbm_both_views(frame.left, frame.right, self.cfg)
        valid = lr_check(d_l, d_r, self.cfg.lr_tolerance)
        result = depth_from_disparity(np.where(valid, d_l, 0), valid, frame.calib.fx, frame.calib.baseline)
        # The photometric term reads the depth a run scores and labels: SGBM's, filled KITTI-style,
        # and so does fill_consistency (the fill is where SGBM's errors are).  No network: the network
        # terms (agreement, net_lr) are left out of its confidence.
        filled = fill_invalid(result.disparity, result.valid)
        return replace(result, confidence=frame_confidence_of(frame, filled, np.ones(valid.shape, bool), valid,
                                                              self.confidence, row_filled=True))


class GtBackend:
    """The frame's own ground-truth disparity (oracle runs)."""

    name = "gt"

    def config(self) -> dict[str, Any]:
        return {"backend": self.name}

    def __call__(self, frame: StereoFrame) -> DepthResult:
        _check_frame(frame)
        if frame.gt_disparity is None:
            raise BackendError(f"{frame.frame_id}: backend 'gt' needs ground-truth disparity, the frame has none")
        gt = frame.gt_disparity.astype(np.float32)
        # The truth needs no confidence: 1, so --min-confidence never drops an oracle frame.
        return replace(depth_from_disparity(gt, gt > 0, frame.calib.fx, frame.calib.baseline),
                       confidence={"confidence": 1.0, "terms": {}})


class FusedBackend:
    """SGBM where its left-right check trusts it; in its holes the network or SGBM's own row fill,
    whichever a GT-free confidence favours per pixel (`--depth fused`, `stereonet.fusion`).

    On real KITTI SGBM is wrong on 2-3 % of the pixels it keeps but keeps only 57-65 % of them.  In
    its holes the network is not always better than SGBM's own fill (the KITTI devkit's background
    fill of each row run): in occlusions beside foreground objects the fill is right and the network
    smears the foreground over the background.  So each hole pixel takes the network only where a
    logistic model of the photometric match of both candidates, the network's left-right
    consistency, SGBM's unchecked match and density, and the hole's width and bounds says the
    network is the better one (config `fusion`, `stereonet.fusion.FusionConfig`).

    The output is 100 % dense, as KITTI's evaluation scores every GT pixel: where neither answers
    (rows without any SGBM match, left of x - d < 0) each row is filled from its nearest answered
    neighbour (`stereonet.evaluate.fill_invalid`).

    It also reports a per-pixel disparity sigma (`stereonet.uncertainty`, config `uncertainty`):
    SGBM's trusted pixels get `sgbm_sigma` (0), the network's pixels a sigma grown from its own
    left-right inconsistency (a second, mirrored network pass), fitted on this frame's trusted pixels,
    scaled by `hole_factor` and at least the disparity spread near an edge of the fused map (where
    the network smears a foreground over its background); hole pixels that took SGBM's fill the same,
    and at least `disagreement` times their gap to the network's value; the border inf.  The labels
    stage leaves the pixels whose class that sigma cannot decide as ignore (`labels.uncertain`); the
    disparity is unchanged.  And the frame's depth confidence (`stereonet.confidence`, config
    `confidence`).
    """

    name = "fused"

    def __init__(self, checkpoint: str | os.PathLike, device: str | None = None,
                 sgbm: SgbmConfig | None = None, uncertainty: UncertaintyConfig | None = None,
                 fusion: FusionConfig | None = None, confidence: ConfidenceConfig | None = None) -> None:
        self.net = StereoNetBackend(checkpoint, device)
        self.sgbm = SgbmBackend(sgbm)
        self.uncertainty = uncertainty or UncertaintyConfig()
        self.fusion = fusion or FusionConfig()
        self.confidence = confidence or ConfidenceConfig()

    def config(self) -> dict[str, Any]:
        net = {k: v for k, v in self.net.config().items() if k != "confidence"}
        sgbm = {k: v for k, v in self.sgbm.config().items() if k != "confidence"}
        return {"backend": self.name, "stereonet": net, "sgbm": sgbm, "uncertainty": self.uncertainty.to_dict(),
                "fusion": self.fusion.to_dict(), "confidence": self.confidence.to_dict(row_filled=False)}

    def __call__(self, frame: StereoFrame) -> DepthResult:
        _check_frame(frame)
        d_l, d_r = sgbm_both_views(frame.left, frame.right, self.sgbm.cfg)
        guess = self.net.disparity(frame.left, frame.right)  # guesses included, for the image border
        net = self.net.predict(frame, guess)
        net_right = self.net.right_disparity(frame.left, frame.right)
        grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (frame.left, frame.right)]
        disp, trusted, took_net = fused_disparity(grey[0], grey[1], d_l, d_r, guess, net_right,
                                                  self.sgbm.cfg.lr_tolerance, self.fusion)
        classic = depth_from_disparity(np.where(trusted, d_l, 0), trusted, frame.calib.fx, frame.calib.baseline)
        result = depth_from_disparity(disp, np.ones(disp.shape, bool), frame.calib.fx, frame.calib.baseline)
        trusted_here = classic.valid
        result = replace(result, confidence=frame_confidence_of(frame, result.disparity, result.valid, trusted_here,
                                                                self.confidence, d_l, net.disparity, net_right))
        if not self.uncertainty.enabled:
            return result
        sigma = self._sigma(frame, classic, net, net_right, d_l, disp, took_net)
        return replace(result, uncertainty=sigma)

    def _sigma(self, frame: StereoFrame, classic: DepthResult, net: DepthResult, net_right: np.ndarray,
               unchecked: np.ndarray, fused: np.ndarray, took_net: np.ndarray) -> np.ndarray:
        """(H, W) float32 disparity sigma px: sgbm_sigma where SGBM is trusted, the network's own
        estimate (fitted on this frame's trusted pixels, raised near the edges of the `fused`
        disparity) in its holes, at least half the gap to the network where the hole took SGBM's
        fill, inf on the filled border."""
        lr = lr_inconsistency(net.disparity, net_right)
        trusted = classic.valid & net.valid
        model = frame_sigma_model(net.disparity, classic.disparity, trusted, lr, self.uncertainty)
        sigma = disparity_sigma(lr, model) * np.float32(self.uncertainty.hole_factor)  # used in SGBM's holes only
        if self.uncertainty.disagreement > 0:
            # Where SGBM matched but failed its own check, or where the hole took SGBM's fill over the
            # network, two estimates disagree: one is off by at least half the gap.
            gap = np.float32(self.uncertainty.disagreement)
            other = unchecked > 0
            sigma = np.where(other, np.maximum(sigma, np.abs(net.disparity - unchecked) * gap), sigma)
            sigma = np.where(~took_net, np.maximum(sigma, np.abs(net.disparity - fused) * gap), sigma)
        sigma = np.maximum(sigma, edge_spread(fused, self.uncertainty.edge_radius, self.uncertainty.edge_jump))
        sigma = np.where(net.valid, sigma, np.float32(np.inf))
        return np.where(classic.valid, np.float32(self.uncertainty.sgbm_sigma), sigma).astype(np.float32)


# Each backend's builder, (checkpoint, device, confidence) -> backend, keyed by the name the class
# gives itself (the one its provenance records); the names are those of pipeline.depth.registry,
# where --help reads them without importing this module.
BACKENDS: dict[str, Callable[..., Any]] = {cls.name: build for cls, build in (
    (StereoNetBackend, lambda checkpoint, device, confidence=None: StereoNetBackend(checkpoint, device, confidence)),
    (FusedBackend, lambda checkpoint, device, confidence=None: FusedBackend(checkpoint, device, confidence=confidence)),
    (SgbmBackend, lambda checkpoint, device, confidence=None: SgbmBackend(confidence=confidence)),
    (GtBackend, lambda checkpoint, device, confidence=None: GtBackend()),
)}
if set(BACKENDS) != set(BACKEND_SPECS):  # a backend added on one side only
    raise AssertionError(f"backends {sorted(BACKENDS)} differ from pipeline.depth.registry {backend_names()}")


def make_backend(name: str, checkpoint: str | os.PathLike | None = None, device: str | None = None,
                 uncertainty: UncertaintyConfig | None = None, fusion: FusionConfig | None = None,
                 confidence: ConfidenceConfig | None = None):
    """The backend called `name` (one of BACKENDS); `checkpoint` is used by 'stereonet' and 'fused'
    (None: the shipped network, pipeline.depth.shipped), `uncertainty` and `fusion` (None: the defaults)
    by 'fused' only, the one backend that reports an uncertainty and fuses; `confidence` (None: the
    defaults) by every backend but 'gt'.

    Raises BackendError for an unknown name, a missing/unusable checkpoint, or an uncertainty or
    fusion config for another backend.
    """
    if name not in BACKENDS:
        raise BackendError(f"unknown depth backend {name!r}; choose one of {backend_names()}")
    if BACKEND_SPECS[name].needs_checkpoint:
        checkpoint = default_checkpoint(checkpoint)  # None: the network that ships with qseg
    if name == "fused":
        return FusedBackend(checkpoint, device, uncertainty=uncertainty, fusion=fusion, confidence=confidence)
    if uncertainty is not None:
        raise BackendError(f"depth backend {name!r} reports no uncertainty: the uncertainty settings are for 'fused'")
    if fusion is not None:
        raise BackendError(f"depth backend {name!r} fuses nothing: the fusion settings are for 'fused'")
    return BACKENDS[name](checkpoint, device, confidence=confidence)
