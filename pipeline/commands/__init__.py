"""Floor 3 of pipeline, commands: the click commands of `qseg-pipeline`, one module per stage (thin
shells over the stages, with lazy imports so `--help` and `manifest` never load torch)."""

FLOOR = "commands"
