"""qseg stereonet: stereo depth compute on arrays and tensors (floor 1; imports only `labels`).

The StereoNet-style network (`stereonet.config`, `stereonet.model`), its losses and objective
(`stereonet.losses`, `stereonet.warp`, `stereonet.objective`), the SGBM baseline and its proxy
targets (`stereonet.sgbm`, `stereonet.proxy`), depth metrics (`stereonet.evaluate`), disparity
pictures (`stereonet.colorize`) and the errors (`stereonet.errors`).  Nothing here reads or writes
files: the stereo training run, its checkpoints and the named depth backends are in `pipeline`
(`pipeline.depth.training`, `pipeline.depth.checkpoint`, `pipeline.depth.backends`).

Imports nothing on import, so that `stereonet.errors` stays cheap for the CLI's `--help`.
"""
