# The stages `make pipeline` runs, in order (polyplan run MAP --pipeline pipelines/default.yaml).
# Stages a listed stage needs run too; a stage whose inputs did not change is skipped.
description: default pipeline
stages: [decompose, plan, synthesize, check, refine, simulate, deform, report]
