"""Floor 2 of pipeline, stages: the labelling run (its options, the worker pool, what one worker does
to one frame, and the shards, index and failure list it writes)."""

FLOOR = "stages"
