"""Click commands of `qseg-pipeline`, one module per stage."""
