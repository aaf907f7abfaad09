"""The paper's evaluation (section 4) as code: Table 2 metrics with their distributions
(:mod:`.metrics`), the Table 3 weight sweep (:mod:`.sweep`), the imitation-learning baseline
(:mod:`.imitation`), a fast numpy policy rollout (:mod:`.fastpolicy`), the published numbers
(:mod:`.paper`) and the report with figures (:mod:`.report`); :mod:`.run` ties them together
for ``gps-casadi evaluate``.
"""
