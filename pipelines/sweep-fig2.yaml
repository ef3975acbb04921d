# A 3 x 3 sweep of the first-order gains on fig2 (polyplan sweep --pipeline pipelines/sweep-fig2.yaml).
# Every point is one pipeline run of `stages`; the table is OUT/sweep-fig2/sweep.md.
description: K_V x K_h on the fig2 corridor
maps: [../maps/fig2.yaml]
stages: [decompose, plan, synthesize, check, refine, simulate]
grid:
  gains.K_V: [0.01, 0.02, 0.03]
  gains.K_h: [0.5, 1.0, 2.0]
