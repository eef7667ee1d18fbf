"""Floor 2 of pipeline, stages: depth for each frame (the gt / sgbm / stereonet / fused backends, their
scores, the stereo network's training, its data, checkpoint files and the shipped network)."""

FLOOR = "stages"
