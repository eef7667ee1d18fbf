"""qseg stereonet: self-supervised stereo depth (a StereoNet-style network), an SGBM baseline, evaluation.

Public surface: `make_backend`, `BACKENDS`, `DepthResult`, `BackendError` (CONTRACTS section 4), the
network (`StereoNetConfig`, `build_model`), checkpoints (`load_model`, `save_checkpoint`, `CheckpointError`).
"""

from stereonet.backends import BACKENDS, BackendError, DepthResult, make_backend
from stereonet.checkpoint import load_model, save_checkpoint
from stereonet.config import StereoNetConfig
from stereonet.errors import CheckpointError
from stereonet.model import build_model

__all__ = ["BACKENDS", "BackendError", "DepthResult", "make_backend", "load_model", "save_checkpoint",
           "StereoNetConfig", "CheckpointError", "build_model"]
