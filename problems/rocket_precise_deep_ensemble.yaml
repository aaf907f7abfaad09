# The deep mode as an ensemble (issue 15; decision records 0031 and 0032 in docs/decisions/):
# problems/rocket_precise_deep.yaml with one change, gps.ensemble: 2.
# Two GPS runs of the deep mode (references of 10 optimal steps, the samples' LQR of record 0032) that differ
# only in gps.seed (0, 1) train one after the other under RUN/members/; the deployed policy is the mean of
# their networks, one 3 x 256 network. Measured on the 100 test states: the policy lands at |dr_f| 0.0027,
# |dv_f| 0.0027, attitude 0.04 deg, rate 0.16 deg/U_T (one member 0.0030), every final mass within 1e-3 of the
# optimum; PTR from it takes 1.43 iterations to the paper rule (57 % confirmed by the first subproblem) and
# 12.04 to the optimal stop (straight-line 120.66: 10.0x; one member 12.35). Record 0031's three members of
# the earlier teacher: 0.0055, 1.65, 11.65.
# Twice the training of rocket_precise_deep.yaml: about 2 h on the 2-core machine (estimated from the
# members, which were trained as separate runs: docs/results/2026-12-22/full-size-precise-deep-teacher-ensemble.md).
extends: rocket_precise_deep.yaml

gps:
  ensemble: 2                  # two members (member j trains with gps.seed + j), their mean deployed
