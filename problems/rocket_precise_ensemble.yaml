# The precise mode as an ensemble (issue 15; decision records 0028 and 0029 in docs/decisions/):
# problems/rocket_precise.yaml with one change, gps.ensemble: 4.
# Four GPS runs of the precise mode that differ only in gps.seed (0, 1, 2, 3) train one after the
# other under RUN/members/; the deployed policy is the mean of their four networks, written as one
# 3 x 512 network (block-diagonal hidden layers) that PTR, evaluate and export-c take like any
# policy. Each member's landing error between its training points is partly its own draw; the mean
# lands closer and its rollouts are confirmed by PTR's first subproblem on more states (measured:
# 36 % for member 1 alone, 44 % for the mean of three members, 54 % for four). Four times the
# training time of rocket_precise.yaml: 96 min on the 2-core machine.
extends: rocket_precise.yaml

gps:
  ensemble: 4                  # four members (member j trains with gps.seed + j), their mean deployed
