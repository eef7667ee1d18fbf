"""Floor 2 of pipeline, stages: the tools that read shards (verify, inspect, stats, compare)."""

FLOOR = "stages"
