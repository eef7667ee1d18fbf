"""Floor 1 of pipeline, formats: what a KITTI root holds (its layouts, calibration files, the
stereo rig's checks, the splits) and the manifest that lists its frames."""

FLOOR = "formats"
