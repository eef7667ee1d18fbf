"""Floor 0 of pipeline, base: helpers every stage may use (errors, atomic file writes, the frame
record, image readers, locks, signals, devices, config overrides, torchrun, drawing)."""

FLOOR = "base"
