"""qseg pipeline: KITTI I/O, manifests, synthetic scenes, HDF5 shards and the `qseg-pipeline` CLI."""

__version__ = "0.1.0"
