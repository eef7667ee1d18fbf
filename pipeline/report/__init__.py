"""Floor 2 of pipeline, stages: what a run is judged by (the quality gates and their thresholds,
the gates of a `make demo` run, the paper's own figures)."""

FLOOR = "stages"
