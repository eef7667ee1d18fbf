"""qseg train package."""
