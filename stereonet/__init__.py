"""qseg stereonet: self-supervised stereo depth compute on arrays (a StereoNet-style network, losses,
warping, the SGBM baseline, depth metrics).

Imports nothing on import (so that `stereonet.errors` is cheap for the CLI's `--help`); the public
modules are `stereonet.config`, `stereonet.model`, `stereonet.sgbm`, `stereonet.evaluate` and
`stereonet.errors` (CONTRACTS section 4).
"""
