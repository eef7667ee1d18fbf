"""qseg labels package."""
