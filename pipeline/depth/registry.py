"""The depth backends by name, and what a command needs to know about each before making one.

Importing this module loads no backend (and no torch), so `--depth` / `--backend` choices and
their help come from here while `qseg-pipeline --help` stays fast; `make_backend(name, ...)`
builds the backend itself.  This table is the list of names: pipeline.depth.backends keys its
builders by each backend class's own `name` and refuses to import if the two sets differ.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BackendSpec", "BACKEND_SPECS", "backend_names", "disparity_tolerance_help"]


@dataclass(frozen=True)
class BackendSpec:
    """What one depth backend is, before it is built.

    summary: one line for --help.
    needs_checkpoint: the backend loads a stereonet checkpoint (`--checkpoint`).
    disparity_tolerance: the disparity error (px) the labels tolerate on the road by default with
        this backend's depth (LabelConfig.disparity_tolerance): exact depth needs almost none,
        stereo matchers are good to about a pixel.
    """

    summary: str
    needs_checkpoint: bool
    disparity_tolerance: float


BACKEND_SPECS: dict[str, BackendSpec] = {
    "stereonet": BackendSpec("the self-supervised stereo network (a checkpoint)", True, 1.0),
    "fused": BackendSpec("SGBM where its left-right check trusts it, the network elsewhere", True, 1.0),
    "sgbm": BackendSpec("OpenCV semi-global matching with a left-right check", False, 1.0),
    "gt": BackendSpec("the frame's ground-truth disparity (oracle runs)", False, 0.1),
}


def backend_names() -> list[str]:
    """Every backend name, sorted (the `--depth` / `--backend` choices)."""
    return sorted(BACKEND_SPECS)


def disparity_tolerance_help() -> str:
    """'gt 0.1, fused 1.0, ...': each backend's default road disparity tolerance, for --help."""
    return ", ".join(f"{name} {spec.disparity_tolerance:g}" for name, spec in sorted(BACKEND_SPECS.items()))
