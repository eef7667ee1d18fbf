"""Floor 1 of pipeline, formats: the per-level HDF5 shard format (its layout table, the label codec,
the writer, the reader and index.json; prose in docs/SHARDS.md)."""

FLOOR = "formats"
