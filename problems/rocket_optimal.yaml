# The paper's experiment at full size with the optimal-mode GPS (decision record 0018 in docs/decisions/):
# problems/rocket_paper.yaml with gps.mode: optimal and nothing else changed.
# The policy learns the optimum's trajectories instead of the paper rule's stopping point.
extends: rocket_paper.yaml

gps:
  mode: optimal
