"""qseg stereonet package."""
